"""Closed-loop collision experiments: the verified controller, an impedance-controlled arm and a person (Sec. V-B, live).

Why: the paper's central claim is about a robot *driven by* the online verification: a person
striking it at random times and speeds never feels more than the transient force the controller
predicted for the cycle in which the contact began. Replaying recordings cannot show that, since
the recorded motion was not the verified one. Here every episode closes the loop:

* the controller (``nmrf.OnlineVerifier``; Alg. 1 at the control cycle) decides each cycle
  between the intended motion along a pick-and-place path and the fail-safe brake, from the
  mocap frames it has received so far, and commands the joints for the next cycle;
* the arm follows that command through its Cartesian impedance (target m_r, d_r, k_r of the
  model's robot section) with the collision simulator's arm truth (``sessions._arm_params``:
  apparent mass, mass-estimate error, force feedback one or two 1 kHz cycles late, friction), so
  it lags the command by a tracking error and yields to contact forces;
* a person (``person.Person``) works beside it, reaches in, rests a hand on the path and strikes
  the tool with closing speeds up to 2 m/s, its hand never faster than ``Setup.v_hand_max`` (ISO
  13855's 2 m/s by default; a lower value is an assumption about the person that the controller
  then shares, since at 2 m/s the tissue truth alone exceeds the hands' 280 N against an arm at
  rest, so that no sound verifier verifies anything within a 2 m/s hand's reach); the hand is
  tracked at ``MOCAP_HZ`` with noise,
  latency and dropouts; contact forces come from the Hunt–Crossley tissue truth and are measured
  by a simulated F/T sensor (bias, noise, low-pass, quantisation, range);
* a detected collision (the F/T force less the known tool weight above ``DETECT_N``) makes the
  controller brake along the path until the measured force has stayed below ``RELEASE_N`` for
  ``RELEASE_S``; then the verification resumes from where the arm stopped. The brake is the
  maneuver in force -- the last verified candidate, whose fail-safe stops the arm on the path --
  run out without asking the verifier for a new one (``OnlineVerifier.hold``), and ``step``
  resumes from where that maneuver brought the arm. The controller also holds while the arm is
  farther from its command than the tracking error the verification assumes (a hand pushing it
  below the detection threshold, or the arm still recovering from a collision), until it is back
  within it: no verdict rests on a violated assumption (``tracking_error_bound``).

Each collision (one contact, bounces within ``MERGE_S`` included) is compared with the transient
bound f_tra of the cycle in which it began: ``within_bound`` is true exactly when the true peak
contact force is at most that bound, and ``verified`` that the cycle was verified with a bound (a
cycle after the path is done, where the controller holds the arm at its end and asks nothing, is
not; nor is a cycle of a collision reaction, whose brake was verified when it was chosen: such a
contact has no bound of its own, f_tra_pred_N is empty and within_bound false). Every episode is also run with hand tracking switched the other
way (same seed, same person), for the efficiency comparison of Sec. V-B.

Episodes are independent: episode i gets the i-th child of ``numpy.random.SeedSequence(seed)``,
so the results do not depend on how many Dask workers run them or in which order.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any, cast

import numpy as np

from nmrf.conventions import GRAVITY_MPS2, TOPIC_HAND, TOPIC_JOINTS
from nmrf.errors import InputError

from ...models.collision import RobotImpedance
from ...models.lwa4p import DEFAULT_TOOL_M, LWA4P
from ..recordings.ros2msg import encode_joint_state
from ..verification.hand import HandMonitor
from ..verification.online import OnlineVerifier
from ..verification.path import PathKinematics
from ..verification.settings import VerifySettings
from ..verification.verifier import Verifier
from .person import STRIKE_CLOSING_MPS, V_HAND_LIMIT_MPS, Person, TissueTruth, Workspace
from .sessions import (ARM_RANGES, EPOCH_NS, FT_LSB, FT_RANGE, HC_FADE_M, HC_REF_DEPTH_M, IMPACTOR_RADIUS, TOOL_MASS, TORQUE_LSB, Stream,
                       _arm_params, _stream)
from .trajectories import PAUSE_S, Q1, Q2, TOOL_OFFSET_M, poses_for, trapezoid

#: the model shipped for the closed loop: identified from simulated collision experiments on the
#: default tissue truth (models/data/closed_loop_model.json; its "made_by" field has the commands)
DEFAULT_MODEL = "closed_loop_model.json"
MOCAP_HZ = 200.0
MOCAP_NOISE_M = 0.00025          # the collision simulator's Vicon noise
MOCAP_LATENCY_S = (0.003, 0.002)  # base + exponential mean: measurement to arrival at the controller
MOCAP_FRAME_LOSS = 0.005         # single frames lost
MOCAP_OCCLUSIONS_PER_S = 0.2     # occlusion bursts (some longer than the verifier's dropout time)
MOCAP_OCCLUSION_S = (0.02, 0.25)
FT_HZ = 1000.0
DETECT_N = 8.0                   # collision detection on the compensated F/T force [N]: far above its
                                 # noise (0.05–0.15 N) and the tool's inertia (0.15 kg × a few m/s²)
RELEASE_N = 2.0                  # the force has vanished: below this [N] ...
RELEASE_S = 0.1                  # ... for this long [s]
MERGE_S = 0.05                   # contacts closer than this [s] are one collision (bounces)
FINE_H = 1e-4                    # integration step near or in contact [s] (the collision simulator's)
COARSE_H = 1e-3                  # in free motion [s] (the impedance's modes are below 10 Hz)
NEAR_M = 0.03                    # hand–tool gap below which the fine step is used [m]
CONTROL_HZ = 1000.0              # the impedance controller
END_HOLD_S = 0.3                 # the episode ends this long after the path is done and the arm settled
CAP_FACTOR = 4.0                 # an episode ends at CAP_FACTOR × nominal + CAP_EXTRA_S at the latest
CAP_EXTRA_S = 5.0
G = np.array(GRAVITY_MPS2)
#: ``tracking_error_bound``: the simulated arm's largest lag at the corners of its ranges, times this
#: (the episodes' maneuvers differ from the calibration's; each episode checks its own)
TRACKING_MARGIN = 1.5
CALIBRATION_BRAKES = 8           # fail-safe brakes from full speed along the path in that calibration


@dataclass(frozen=True)
class Setup:
    """What every episode shares (picklable: it travels to the Dask workers)."""

    robot: str = "lwa4p"
    tip_link: str | None = None
    model: str = "default"          # 'default' (shipped), 'paper', or a model file path
    tissue: TissueTruth | None = None
    tracking: bool = True
    f_tra_lim: float = 280.0
    f_qs_lim: float = 140.0
    cycle_s: float = 0.01
    v_hand_impact: float | None = None
    compare: bool = True            # also run each episode with tracking switched the other way
    #: the controller's tracking-error bound (m, m/s); None: ``tracking_error_bound`` of the simulated arm
    tracking_error: tuple[float, float] | None = None
    #: the hand speed both sides assume [m/s]: the person never moves a hand faster of its own accord,
    #: and the controller's occupancy (and, unless ``v_hand_impact``, its force model) use it. The
    #: default is ISO 13855's 2 m/s; a lower value is a stated assumption about the person
    v_hand_max: float = V_HAND_LIMIT_MPS


def check_setup(setup: Setup) -> None:
    """Refuse, in one line, a setup no episode can be run with (before any work)."""
    lo = STRIKE_CLOSING_MPS[0]
    v = setup.v_hand_max
    if not (isinstance(v, int | float) and math.isfinite(v) and lo < v <= V_HAND_LIMIT_MPS):
        raise InputError(f"{{option}}: must be a hand speed above {lo:g} (the slowest strike) and at most "
                         f"{V_HAND_LIMIT_MPS:g} m/s (ISO 13855, the person's own bound), got {v}", option="v_hand_max")


# ---------------------------------------------------------------- shared, built once per process
def model_source(name: str):
    from ...models import modelfile
    if name == "default":
        text = resources.files("nmrf.models").joinpath("data", DEFAULT_MODEL).read_text()
        return modelfile.from_dict(json.loads(text), source=DEFAULT_MODEL)
    return modelfile.load(name)


def resolve_arm(robot: str, tip_link: str | None):
    if robot == "lwa4p" and tip_link is None:
        return LWA4P(DEFAULT_TOOL_M)
    from ...models.urdf import default_tool, resolve_robot
    arm = resolve_robot(robot, tip_link)
    return arm.with_tool(*default_tool(arm))


def pick_and_place(arm) -> tuple[np.ndarray, np.ndarray]:
    """The desired path (t [s], q [rad]) at 100 Hz: pick at q1, place at q2, back to q1, each move
    a synchronised joint trapezoid at the arm's limits, with pauses at standstill between."""
    q_a, q_b = (Q1, Q2) if isinstance(arm, LWA4P) else poses_for(arm)
    pieces, t = [], PAUSE_S
    for qa, qb in ((q_a, q_b), (q_b, q_a)):
        T, f = trapezoid(qa, qb, arm)
        pieces.append((t, T, f, qa))
        t += T + PAUSE_S
    tt = np.arange(int(round(t * 100)) + 1) / 100.0
    q = np.tile(q_a, (tt.size, 1))
    for t0, T, f, _qa in pieces:
        sel = tt >= t0
        q[sel] = f(np.minimum(tt[sel] - t0, T))[0]
    return tt, q


@dataclass
class _Shared:
    arm: Any
    impactor: Any
    path: PathKinematics
    verifiers: dict
    settings: dict
    ws: Workspace
    model_robot: RobotImpedance
    tool_offset: float


@lru_cache(maxsize=4)
def shared(setup_key: tuple) -> _Shared:
    setup = Setup(*setup_key)
    check_setup(setup)
    arm = resolve_arm(setup.robot, setup.tip_link)
    mf = model_source(setup.model)
    t, q = pick_and_place(arm)
    path = PathKinematics(t, q, arm, "pick-and-place path")
    tool_len = arm.tool.length if arm.tool.length > IMPACTOR_RADIUS else DEFAULT_TOOL_M[0]
    offset = tool_len - IMPACTOR_RADIUS if not isinstance(arm, LWA4P) else TOOL_OFFSET_M
    impactor = arm.with_tool(offset, 0.0)
    e_pos, e_vel = setup.tracking_error or tracking_error_bound(impactor, path, mf.robot)
    verifiers, settings = {}, {}
    for tracking in (True, False):
        s = VerifySettings(cycle_s=setup.cycle_s, tracking=tracking, f_tra_lim=setup.f_tra_lim, f_qs_lim=setup.f_qs_lim,
                           limit_speed=True, v_hand_impact=setup.v_hand_impact, e_pos=e_pos, e_vel=e_vel,
                           v_hand_max=setup.v_hand_max)
        settings[tracking] = s
        v = Verifier(path, mf, s, None, model_name=setup.model)
        if tracking:             # a streaming monitor: ``OnlineVerifier.from_parts`` then takes hand frames
            v.monitor = cast(Any, HandMonitor(s))
        verifiers[tracking] = v
    tip = impactor.tool_point(path.q)
    r = np.hypot(tip[:, 0], tip[:, 1])
    phi = np.unwrap(np.arctan2(tip[:, 1], tip[:, 0]))
    ws = Workspace(float(np.median(r)), float(np.median(tip[:, 2])), float(phi.min()), float(phi.max()))
    return _Shared(arm, impactor, path, verifiers, settings, ws, mf.robot, offset)


def setup_key(setup: Setup) -> tuple:
    return (setup.robot, setup.tip_link, setup.model, setup.tissue, setup.tracking, setup.f_tra_lim, setup.f_qs_lim,
            setup.cycle_s, setup.v_hand_impact, setup.compare, setup.tracking_error, setup.v_hand_max)


def impedance_lag(impactor, path: PathKinematics, robot: RobotImpedance, arm_truths: list[dict],
                  brakes: list[tuple[float, float]], h: float = COARSE_H) -> tuple[float, float]:
    """(largest |x - x_d| [m], largest |v - v_d| [m/s]) of the simulated arm outside contact (the
    free-motion equations of ``_episode``: M̂ ẍ_d - (M̂/m_r)(d_r ė + k_r e) - b v = M ẍ, semi-implicit
    Euler at the controller's 1 kHz) following the path at full speed, once without a stop and once
    per (σ [s], β [1/s]) of ``brakes``: braked from σ' = 1 at β to rest and started again at β, for
    every arm truth of ``arm_truths`` (dicts as ``_arm_params`` draws)."""
    tip = impactor.tool_point(path.q)
    grid = np.arange(tip.shape[0])
    runs = []
    for sig_b, beta in [(math.inf, 1.0), *brakes]:
        sig, sd, phase, out = 0.0, 1.0, 0, []
        while sig < path.T:
            out.append(sig)
            if phase == 0 and sig >= sig_b:
                phase = 1
            if phase == 1:
                sd = max(sd - beta * h, 0.0)
                phase = 2 if sd == 0.0 else 1
            elif phase == 2:
                sd = min(sd + beta * h, 1.0)
            sig += sd * h
        runs.append(np.asarray(out))
    n = max(r.size for r in runs) + int(1.0 / h)                  # and 1 s at rest at the end
    xd = np.stack([np.stack([np.interp(np.concatenate([r, np.full(n - r.size, path.T)]) / path.h, grid, tip[:, i])
                             for i in range(3)], axis=1) for r in runs])      # (runs, n, 3)
    vd = np.gradient(xd, h, axis=1)
    ad = np.gradient(vd, h, axis=1)
    M = np.array([a["apparent_mass_kg"] for a in arm_truths])[:, None, None]       # (truths, 1, 1)
    Mh = M * (1.0 + np.array([a["mass_estimate_error"] for a in arm_truths])[:, None, None])
    b = np.array([a["joint_friction_Ns_per_m"] for a in arm_truths])[:, None, None]
    gm = Mh / robot.m_r
    x = np.broadcast_to(xd[None, :, 0], (len(arm_truths), len(runs), 3)).copy()
    v = np.zeros_like(x)
    e_max = v_max = 0.0
    for k in range(n):
        fc = Mh * ad[None, :, k] - gm * (robot.d_r * (v - vd[None, :, k]) + robot.k_r * (x - xd[None, :, k]))
        v = v + (fc - b * v) / M * h
        x = x + v * h
        e_max = max(e_max, float(np.sqrt(((x - xd[None, :, k]) ** 2).sum(axis=2)).max()))
        v_max = max(v_max, float(np.sqrt(((v - vd[None, :, k]) ** 2).sum(axis=2)).max()))
    return e_max, v_max


def tracking_error_bound(impactor, path: PathKinematics, robot: RobotImpedance) -> tuple[float, float]:
    """(e_pos [m], e_vel [m/s]): the tracking errors the closed loop's controller assumes, chosen from
    the simulated arm (an assumption the simulated arm violated would leave every verdict resting on
    nothing; the verify default of 10 mm was exceeded at 15 mm).

    The lag of ``impedance_lag`` at every corner of the arm truth's ranges (``ARM_RANGES``: apparent
    mass, mass-estimate error, friction), along the path at full speed and with a fail-safe brake
    from full speed at each of ``CALIBRATION_BRAKES`` points (at the rate the brake table proves
    there), times ``TRACKING_MARGIN``. A choice, not a proof: the controller's own maneuvers (ramps,
    brakes at other points and speeds, the cubic the impedance interpolates between setpoints)
    differ, so every episode measures its own largest error and the summary flags any episode above
    this bound. (The rigorous linear bound ‖h‖₁ sup|ε ẍ_d - (b/M) ẋ_d| of the same equations, with
    ẍ_d bounded by the joint limits, is 3-5 × larger and would leave nothing verifiable near a hand.)"""
    import itertools
    r = ARM_RANGES
    corners = [{"apparent_mass_kg": m, "mass_estimate_error": e, "joint_friction_Ns_per_m": b}
               for m, e, b in itertools.product(r["apparent_mass_kg"], r["mass_estimate_error"],
                                                r["joint_friction_Ns_per_m"])]
    brakes = []
    for f in np.linspace(0.0, 1.0, CALIBRATION_BRAKES + 2)[1:-1]:
        sig = float(f * path.T)
        beta = float(path.brake_tables[0][path.cell(sig)])
        if beta > 0.0:
            brakes.append((sig, beta))
    e, v = impedance_lag(impactor, path, robot, corners, brakes)
    return e * TRACKING_MARGIN, v * TRACKING_MARGIN


# ---------------------------------------------------------------- one episode
@dataclass
class EpisodeResult:
    episode: int
    tracking: bool
    completed: bool
    completion_s: float
    nominal_s: float
    collisions: list = field(default_factory=list)
    rows: list = field(default_factory=list)             # per cycle: t, mode, verified, path_s, speed, f_tra, ...
    streams: list = field(default_factory=list)          # for the MCAP recording
    truth: dict = field(default_factory=dict)
    force_trace: tuple = ()                               # (t, f_true, f_meas) at 1 kHz, for plots and checks
    contact_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 13)))   # t, x_r, v_r, x_h, v_h in contact
    counterpart: dict | None = None                       # the same episode with tracking switched
    failsafe_activations: int = 0
    max_tracking_error_m: float = 0.0
    max_tracking_error_mps: float = 0.0
    max_hand_speed_mps: float = 0.0                       # the hand's largest speed outside contact


class _Sensor:
    """F/T sensor: contact force plus the tool's weight and inertia through a 2nd-order Butterworth
    low-pass (exact discretisation for each step size), bias, white noise, 2^-5 N steps, ±290 N."""

    def __init__(self, rng):
        self.bias_f = rng.uniform(-3, 3, 3)
        self.bias_t = rng.uniform(-0.15, 0.15, 3)
        self.noise_f = float(rng.uniform(0.05, 0.15))
        self.noise_t = 0.003
        self.bw = float(rng.uniform(300, 600))
        w = 2 * math.pi * self.bw
        A = np.array([[0.0, 1.0], [-w * w, -math.sqrt(2.0) * w]])
        self._disc = {}
        import scipy.linalg
        for n in (1, int(round(COARSE_H / FINE_H))):
            M = scipy.linalg.expm(np.block([[A, np.array([[0.0], [w * w]])], [np.zeros((1, 3))]]) * n * FINE_H)
            self._disc[n] = (M[:2, :2], M[:2, 2])
        self.state = None            # (2, 3): filtered value and its rate, per axis

    def filter(self, f, n_fine):
        """One step of n_fine × FINE_H with input f (3,) [N]; returns the filtered force."""
        if self.state is None:
            self.state = np.stack([f, np.zeros(3)])
        Ad, Bd = self._disc[n_fine]
        self.state = Ad @ self.state + np.outer(Bd, f)
        return self.state[0]

    def info(self) -> dict:
        return {"bias_force_N": self.bias_f.tolist(), "bias_torque_Nm": self.bias_t.tolist(),
                "noise_force_N": self.noise_f, "noise_torque_Nm": self.noise_t, "bandwidth_Hz": self.bw}


def run_episode(setup: Setup, index: int, seq: np.random.SeedSequence, record: bool = True) -> EpisodeResult:
    """Episode ``index`` with its own seed sequence; plus, with ``setup.compare``, the counterpart."""
    main = _episode(setup, index, seq, setup.tracking, record)
    if setup.compare:
        other = _episode(setup, index, seq, not setup.tracking, False)
        main.counterpart = {"tracking": other.tracking, "completed": other.completed,
                            "completion_s": other.completion_s, "collisions": len(other.collisions),
                            "above_bound_verified": sum(1 for c in other.collisions if c["verified"] and not c["within_bound"]),
                            "above_limit": sum(1 for c in other.collisions if c["f_true_peak_N"] > setup.f_tra_lim)}
    return main


def _kin(imp, q):
    """(impactor centre (3,), its translational Jacobian (3, n), flange rotation (3, 3)) from one FK call."""
    F = imp.frames(q)
    Ff = F[imp.flange_frame]
    p = Ff[:3, 3] + Ff[:3, 2] * (imp.flange_face_m + imp.tool.length)
    o, z = imp.joint_axes(F)
    J = np.cross(z, p - o).T * (np.array(imp.first_moved) <= imp.flange_frame)
    return p, J, Ff[:3, :3]


def _episode(setup: Setup, index: int, seq: np.random.SeedSequence, tracking: bool, record: bool) -> EpisodeResult:
    """One episode. The physics runs in plain floats (this loop is the hot path): the impactor and
    the hand as points, the impedance controller at 1 kHz, the F/T filter on every step."""
    from .person import default_tissue
    sh = shared(setup_key(setup))
    path, arm, imp = sh.path, sh.arm, sh.impactor
    settings = sh.settings[tracking]
    ctl = OnlineVerifier.from_parts(path, sh.verifiers[tracking], settings)
    # one generator per concern, all from the episode's seed: the person does the same whatever the controller
    r_person, r_tissue, r_arm, r_mocap, r_ft = (np.random.default_rng(s) for s in seq.spawn(5))
    tissue = (setup.tissue or default_tissue()).draw(r_tissue)
    arm_t = _arm_params(r_arm)
    sensor = _Sensor(r_ft)
    person = Person(r_person, sh.ws, setup.v_hand_max)
    rob = sh.model_robot                       # target impedance m_r, d_r, k_r
    mr, dr, kr = rob.m_r, rob.d_r, rob.k_r
    Ma = arm_t["apparent_mass_kg"]
    Mh = Ma * (1.0 + arm_t["mass_estimate_error"])
    gm = Mh / mr
    b_fr = arm_t["joint_friction_Ns_per_m"]
    delay = int(arm_t["delay_cycles"])
    R_sum = IMPACTOR_RADIUS + tissue["hand_radius_m"]
    mh, ka, da = tissue["hand_mass_kg"], tissue["arm_stiffness_N_per_m"], tissue["arm_damping_Ns_per_m"]
    t_react, v_ret_rel = tissue["reaction_time_s"], tissue["retreat_speed_rel_mps"]
    hc_p = tissue["exponent"]
    hc_k = tissue["k_eq_N_per_m_at_3mm"] * HC_REF_DEPTH_M ** (1.0 - hc_p)
    hc_c, hc_b = tissue["hc_damping_s_per_m"], tissue["viscous_damping_Ns_per_m"]
    fade = 1.0 / HC_FADE_M
    dt = settings.cycle_s
    cap = CAP_FACTOR * path.T + CAP_EXTRA_S
    n_ticks = int(round(dt / FINE_H))
    coarse = int(round(COARSE_H / FINE_H))
    (A11, A12), (A21, A22) = sensor._disc[1][0].tolist()
    B1, B2 = sensor._disc[1][1].tolist()
    (C11, C12), (C21, C22) = sensor._disc[coarse][0].tolist()
    D1, D2 = sensor._disc[coarse][1].tolist()
    gx, gy, gz = (TOOL_MASS * G).tolist()
    bfx, bfy, bfz = sensor.bias_f.tolist()

    # ---- mocap: stamps on the episode clock, arrivals with latency, losses and occlusions drawn up front
    n_frames = int((cap + 6.0) * MOCAP_HZ) + 1
    t_frames = (np.arange(n_frames) + float(r_mocap.uniform(0, 1))) / MOCAP_HZ
    lat = MOCAP_LATENCY_S[0] + r_mocap.exponential(MOCAP_LATENCY_S[1], n_frames)
    keep = r_mocap.random(n_frames) > MOCAP_FRAME_LOSS
    for _ in range(int(r_mocap.poisson(MOCAP_OCCLUSIONS_PER_S * cap))):
        t0 = float(r_mocap.uniform(0, cap))
        keep &= ~((t_frames >= t0) & (t_frames < t0 + float(r_mocap.uniform(*MOCAP_OCCLUSION_S))))
    arrive = np.maximum.accumulate(t_frames + lat)
    noise = r_mocap.normal(0.0, MOCAP_NOISE_M, (n_frames, 3))
    n_ft = int((cap + 6.0) * FT_HZ) + 2
    noise_f = r_ft.normal(0.0, sensor.noise_f, (n_ft, 3))
    noise_t = r_ft.normal(0.0, sensor.noise_t, (n_ft, 3))

    # ---- state (floats)
    q_cmd = path.spline(0.0)
    p0, _, R_fl = _kin(imp, q_cmd)
    x0, x1, x2 = p0.tolist()
    v0 = v1 = v2 = 0.0
    cx_prev, cv_prev = p0.copy(), np.zeros(3)
    fhist = [(0.0, 0.0, 0.0)] * (delay + 1)
    xd = p0.tolist()                              # the impedance's target (updated at 1 kHz)
    fc0 = fc1 = fc2 = 0.0
    hp_a, hv_a = person.intended(0.0, COARSE_H, p0, np.zeros(3))
    h0, h1, h2 = hp_a.tolist()
    u0, u1, u2 = hv_a.tolist()
    dyn: dict | None = None                       # the hand's contact dynamics while active
    hand_ms: list[tuple[float, float, float]] = [(h0, h1, h2)]   # true hand centre at every ms
    sy = [gx, gy, gz]                             # F/T filter state (world frame): value and rate
    sr = [0.0, 0.0, 0.0]
    i_frame = 0
    pending: list[int] = []
    mocap_rows: list[tuple[float, float, np.ndarray]] = []
    ft_t: list[float] = []
    ft_w: list[tuple] = []                         # sensor-frame force per sample (before quantisation)
    ft_R: list[np.ndarray] = []                    # flange rotation per sample
    trace_true: list[float] = []
    contacts: list[dict] = []
    cstates: list[tuple] = []                      # (t, impactor x, v, hand x, v) at every step in contact
    in_contact = False
    cur: dict | None = None
    reacting = False
    below_since: float | None = None
    tare: tuple[float, float, float] | None = None
    rows: list[dict] = []
    joint_rows = []
    completed, t_done, settle_until = False, math.nan, math.inf
    max_e = max_de = 0.0
    lag_ok = True                                 # the arm is within the assumed tracking error of its command
    e_pos_ok, e_vel_ok = settings.e_pos, settings.e_vel
    f_meas_mag = 0.0
    max_hand_sq = 0.0                             # squared, of the free hand at the 1 kHz updates
    n_ft_done = 0
    k = 0
    while True:
        t = k * dt
        # ---- mocap frames measured by now (true hand at their stamp, interpolated between ms ticks);
        # the controller gets them when they arrive
        while i_frame < n_frames and t_frames[i_frame] <= t:
            pending.append(i_frame)
            i_frame += 1
        while pending and arrive[pending[0]] <= t:
            j = pending.pop(0)
            if keep[j]:
                ts = float(t_frames[j])
                m = ts * 1000.0
                i0 = min(int(m), len(hand_ms) - 1)
                i1 = min(i0 + 1, len(hand_ms) - 1)
                w = m - i0
                pt = (1 - w) * np.array(hand_ms[i0]) + w * np.array(hand_ms[i1])
                pm = pt + noise[j]
                ctl.hand(ts, pm)
                mocap_rows.append((ts, float(arrive[j]), pm))
        # ---- collision reaction from the F/T measurement (the controller's view)
        if tare is not None:
            if not reacting and f_meas_mag > DETECT_N:
                reacting, below_since = True, None
            elif reacting:
                if f_meas_mag < RELEASE_N:
                    below_since = t if below_since is None else below_since
                    if t - below_since >= RELEASE_S and ctl.at_rest(t):
                        reacting = False
                else:
                    below_since = None
        # a collision reaction holds the maneuver in force: its verified fail-safe brakes along the path
        # so does an arm farther from its command than the tracking error the verdicts assume (pushed by
        # a hand below the detection threshold, or still recovering from a collision): no verdict may
        # rest on a violated assumption, so the controller holds until the arm is back within it
        holding = reacting or not lag_ok
        dec = ctl.hold(t) if holding else ctl.step(t)
        q_new, qd_new = np.asarray(dec.q), np.asarray(dec.qd)
        row_mode, row_ver, row_fra, row_fqs, row_tc = dec.mode, dec.verified, dec.f_tra_N, dec.f_qs_N, dec.t_c_s
        fault = dec.hand_fault is not None
        path_s, path_speed = dec.path_s, dec.path_speed
        gap_now = math.sqrt((h0 - x0) ** 2 + (h1 - x1) ** 2 + (h2 - x2) ** 2) - R_sum
        rows.append({"t": round(t, 9), "mode": row_mode, "verified": row_ver, "path_s": path_s,
                     "path_speed": path_speed, "f_tra_pred": row_fra, "f_qs_pred": row_fqs,
                     "t_c": row_tc, "reacting": reacting, "lag_hold": not lag_ok, "hand_fault": fault,
                     "gap_m": gap_now})
        if row_mode == "done" and not completed:
            completed, t_done = True, t
            settle_until = t + END_HOLD_S
        # ---- the command for the end of this cycle, as the impedance's Cartesian target: a cubic
        # from the previous command (position, velocity) to this one
        x_new, J_new, R_new = _kin(imp, q_new)
        v_new = J_new @ qd_new
        dP = x_new - cx_prev
        c2 = (3 * dP - (2 * cv_prev + v_new) * dt) / dt ** 2
        c3 = (-2 * dP + (cv_prev + v_new) * dt) / dt ** 3
        P0, V0, C2, C3 = cx_prev.tolist(), cv_prev.tolist(), c2.tolist(), c3.tolist()
        R_fl = R_new if k == 0 else R_fl
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_fl.tolist()
        # ---- physics over [t, t + dt] in ticks of FINE_H; COARSE_H steps in free motion
        i_tick = 0
        touched = in_contact
        while i_tick < n_ticks:
            dx, dy, dz = h0 - x0, h1 - x1, h2 - x2
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            fine = dyn is not None or dist - R_sum < NEAR_M or i_tick % coarse != 0
            n_step = 1 if fine else coarse
            h = FINE_H * n_step
            ts_ = t + i_tick * FINE_H
            # contact force on the impactor (Hunt–Crossley between two spheres), world frame
            delta = R_sum - dist
            F = 0.0
            if delta > 0.0:
                ex, ey, ez = dx / dist, dy / dist, dz / dist
                ddot = (v0 - u0) * ex + (v1 - u1) * ey + (v2 - u2) * ez
                F = hc_k * delta ** hc_p * (1.0 + hc_c * ddot) + hc_b * min(1.0, delta * fade) * ddot
                F = F if F > 0.0 else 0.0
            if F > 0.0:
                fx, fy, fz = -F * ex, -F * ey, -F * ez
                touched = True
                if not in_contact:
                    in_contact = True
                    if cur is None or ts_ - cur["end"] >= MERGE_S:       # else a bounce: the same collision
                        cur = {"onset": ts_, "end": ts_, "peak": 0.0, "closing": ddot,
                               "e_onset": math.sqrt((x0 - xd[0]) ** 2 + (x1 - xd[1]) ** 2 + (x2 - xd[2]) ** 2),
                               "n": [ex, ey, ez], "v_r": v0 * ex + v1 * ey + v2 * ez,
                               "v_h": u0 * ex + u1 * ey + u2 * ez, "activity": person.activity}
                        contacts.append(cur)
                    if dyn is None:
                        dyn = {"onset": ts_, "anchor": [h0, h1, h2], "avel0": [u0, u1, u2], "n": [ex, ey, ez],
                               "ret": None, "free_since": None}
                assert cur is not None
                cstates.append((ts_, x0, x1, x2, v0, v1, v2, h0, h1, h2, u0, u1, u2))
                cur["end"] = ts_
                if F > cur["peak"]:
                    cur["peak"] = F
            else:
                fx = fy = fz = 0.0
                in_contact = False
            # impedance controller at 1 kHz, force feedback delayed by whole controller cycles
            if i_tick % coarse == 0:
                fhist.append((fx, fy, fz))
                fhist.pop(0)
                mx, my, mz = fhist[0]
                tau = i_tick * FINE_H
                t2, t3 = tau * tau, tau * tau * tau
                xd = [P0[i] + V0[i] * tau + C2[i] * t2 + C3[i] * t3 for i in range(3)]
                vd = [V0[i] + 2 * C2[i] * tau + 3 * C3[i] * t2 for i in range(3)]
                ad = [2 * C2[i] + 6 * C3[i] * tau for i in range(3)]
                fc0 = Mh * ad[0] - gm * (dr * (v0 - vd[0]) + kr * (x0 - xd[0])) + (gm - 1.0) * mx
                fc1 = Mh * ad[1] - gm * (dr * (v1 - vd[1]) + kr * (x1 - xd[1])) + (gm - 1.0) * my
                fc2 = Mh * ad[2] - gm * (dr * (v2 - vd[2]) + kr * (x2 - xd[2])) + (gm - 1.0) * mz
                if dyn is None:                   # the person's intended hand motion, at 1 kHz
                    hp_a, hv_a = person.intended(ts_ + COARSE_H, COARSE_H, np.array([x0, x1, x2]), np.array([v0, v1, v2]))
                    u0, u1, u2 = ((hp_a - np.array([h0, h1, h2])) / COARSE_H).tolist()
                    sp_h = u0 * u0 + u1 * u1 + u2 * u2
                    if sp_h > max_hand_sq:
                        max_hand_sq = sp_h
            a0 = (fc0 - b_fr * v0 + fx) / Ma
            a1 = (fc1 - b_fr * v1 + fy) / Ma
            a2 = (fc2 - b_fr * v2 + fz) / Ma
            if dyn is not None:
                # in contact: the forearm spring-damper around an anchor that keeps the pre-contact
                # velocity and, after the reaction time, pulls back away from the tool (relative to it)
                tr = ts_ - dyn["onset"]
                if tr > t_react:
                    if dyn["ret"] is None:
                        n_ = dyn["n"]
                        ret = [v0 + v_ret_rel * n_[0], v1 + v_ret_rel * n_[1], v2 + v_ret_rel * n_[2]]
                        sp = math.sqrt(sum(c * c for c in ret))
                        sc = setup.v_hand_max / sp if sp > setup.v_hand_max else 1.0
                        dyn["ret"] = [c * sc for c in ret]
                    bl = min(1.0, (tr - t_react) / 0.1)
                    av = [(1 - bl) * dyn["avel0"][i] + bl * dyn["ret"][i] for i in range(3)]
                else:
                    av = dyn["avel0"]
                an = dyn["anchor"]
                an[0] += av[0] * h
                an[1] += av[1] * h
                an[2] += av[2] * h
                u0 += (-fx - ka * (h0 - an[0]) - da * (u0 - av[0])) / mh * h
                u1 += (-fy - ka * (h1 - an[1]) - da * (u1 - av[1])) / mh * h
                u2 += (-fz - ka * (h2 - an[2]) - da * (u2 - av[2])) / mh * h
                if F == 0.0 and tr > t_react:
                    dyn["free_since"] = ts_ if dyn["free_since"] is None else dyn["free_since"]
                    if ts_ - dyn["free_since"] > 0.1 and dist - R_sum > 0.01:
                        person.after_contact(ts_ + h, np.array([h0, h1, h2]), np.array([u0, u1, u2]))
                        dyn = None
                        # the person's next leg starts at rest from here: the hand must not run on at the
                        # reflex's speed to the next 1 kHz update, which would then snap it back onto the
                        # leg (a one-tick speed above v_hand_max)
                        u0 = u1 = u2 = 0.0
                else:
                    dyn["free_since"] = None
            v0 += a0 * h
            v1 += a1 * h
            v2 += a2 * h
            x0 += v0 * h
            x1 += v1 * h
            x2 += v2 * h
            h0 += u0 * h
            h1 += u1 * h
            h2 += u2 * h
            # the F/T sensor's low-pass on contact force plus the tool's weight and inertia (world frame)
            if n_step == 1:
                a11, a12, a21, a22, b1, b2 = A11, A12, A21, A22, B1, B2
            else:
                a11, a12, a21, a22, b1, b2 = C11, C12, C21, C22, D1, D2
            for i, fin in enumerate((fx + gx - TOOL_MASS * a0, fy + gy - TOOL_MASS * a1, fz + gz - TOOL_MASS * a2)):
                y_, r_ = sy[i], sr[i]
                sy[i] = a11 * y_ + a12 * r_ + b1 * fin
                sr[i] = a21 * y_ + a22 * r_ + b2 * fin
            i_tick += n_step
            if i_tick % coarse == 0:
                hand_ms.append((h0, h1, h2))
                # an F/T sample (sensor frame: R^T f), and the controller's compensated force: less the
                # tool's weight (known) and the tare; quantisation and range are applied to the record below
                nf = noise_f[n_ft_done]
                fsx = r00 * sy[0] + r10 * sy[1] + r20 * sy[2] + bfx + nf[0]
                fsy = r01 * sy[0] + r11 * sy[1] + r21 * sy[2] + bfy + nf[1]
                fsz = r02 * sy[0] + r12 * sy[1] + r22 * sy[2] + bfz + nf[2]
                ft_t.append(t + i_tick * FINE_H)
                ft_w.append((fsx, fsy, fsz))
                ft_R.append(R_fl)
                n_ft_done += 1
                cmx = fsx - (r00 * gx + r10 * gy + r20 * gz)
                cmy = fsy - (r01 * gx + r11 * gy + r21 * gz)
                cmz = fsz - (r02 * gx + r12 * gy + r22 * gz)
                if tare is None and ft_t[-1] >= 0.1:
                    tare = (cmx, cmy, cmz)       # the arm is at rest: what is left is the sensor's bias
                f_meas_mag = (math.sqrt((cmx - tare[0]) ** 2 + (cmy - tare[1]) ** 2 + (cmz - tare[2]) ** 2)
                              if tare is not None else 0.0)
                trace_true.append(F)
        # ---- end of cycle: tracking error, joint state record
        e = np.array([x0, x1, x2]) - x_new
        de = np.array([v0, v1, v2]) - v_new
        e_n, de_n = float(np.linalg.norm(e)), float(np.linalg.norm(de))
        if not (holding or touched or dyn is not None):      # a cycle the verifier stepped, free of contact
            max_e, max_de = max(max_e, e_n), max(max_de, de_n)
        lag_ok = e_n <= e_pos_ok and de_n <= e_vel_ok
        if record:
            Jp = np.linalg.pinv(J_new)
            joint_rows.append((t + dt, q_new + Jp @ e, qd_new + Jp @ de))
        cx_prev, cv_prev = x_new, v_new
        R_fl = R_new
        k += 1
        speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if completed and t + dt >= settle_until and speed < 0.01 and dyn is None:
            break
        if t + dt >= cap and speed < 0.01 and ctl.at_rest(t + dt) and dyn is None:
            break
        if t + dt >= cap + 5.0:
            break
        if (not tracking and row_mode == "standstill" and not holding and ctl.refused_at_rest and ctl.maneuver_in_force is None
                and dyn is None and not in_contact and t > 1.0):
            break                      # without tracking nothing will ever change: stuck at the start

    trace_t = np.asarray(ft_t)
    # the sensor's record: 2^-5 N steps within ±290 N; the measured force magnitude compensated as online
    fs = np.clip(np.round(np.array(ft_w) / FT_LSB) * FT_LSB, -FT_RANGE, FT_RANGE)
    tare_a = np.asarray(tare if tare is not None else (0.0, 0.0, 0.0))
    Rs = np.array([r.T for r in ft_R])
    meas = np.linalg.norm(fs - np.einsum("kij,j->ki", Rs, TOOL_MASS * G) - tare_a, axis=1)
    cols = []
    for c in contacts:
        kk = min(int(math.floor(c["onset"] / dt + 1e-9)), len(rows) - 1)
        row = rows[kk]
        bound = row["f_tra_pred"]
        sel = (trace_t >= c["onset"] - 1e-9) & (trace_t <= c["end"] + 0.03)
        cols.append({"episode": index, "t_s": round(c["onset"], 6), "closing_speed_mps": c["closing"],
                     "f_true_peak_N": c["peak"], "f_meas_peak_N": float(meas[sel].max()) if np.any(sel) else math.nan,
                     "f_tra_pred_N": bound, "verified": bool(row["verified"] and math.isfinite(bound)),
                     "within_bound": bool(math.isfinite(bound) and c["peak"] <= bound),
                     "mode": row["mode"], "activity": c["activity"], "duration_s": c["end"] - c["onset"],
                     "robot_speed_mps": c["v_r"], "hand_speed_mps": -c["v_h"],
                     "tracking_error_at_onset_m": c["e_onset"]})
    res = EpisodeResult(index, tracking, completed, t_done if completed else math.nan, path.T, cols, rows,
                        failsafe_activations=ctl.failsafe_activations, max_tracking_error_m=max_e,
                        max_tracking_error_mps=max_de, max_hand_speed_mps=math.sqrt(max_hand_sq))
    res.force_trace = (trace_t, np.asarray(trace_true), meas)
    res.contact_states = np.array(cstates, dtype=float).reshape(-1, 13)
    res.truth = {"tissue": tissue, "arm": arm_t, "sensor": sensor.info(), "person": person.log,
                 "contacts": contacts}
    if record:
        # torques: the sensor-frame force acting at the impactor centre, on the flange axis
        r_s = np.array([0.0, 0.0, sh.tool_offset + imp.flange_face_m])
        tq = np.cross(r_s, fs - sensor.bias_f) + sensor.bias_t + noise_t[:fs.shape[0]]
        tq = np.round(tq / TORQUE_LSB) * TORQUE_LSB
        res.streams = _streams(joint_rows, mocap_rows, np.column_stack([trace_t, fs, tq]), arm, q_cmd, r_ft)
    return res


def _streams(joint_rows, mocap_rows, ft_rows, arm, q0, rng) -> list:
    """The episode as the topics of ``simulate --kind trajectory`` (joint states 100 Hz, hand
    TransformStamped at the mocap rate, wrench 1 kHz), header stamps on the episode clock."""
    names = list(arm.joint_names)
    tj = np.array([0.0] + [r[0] for r in joint_rows])
    qj = np.vstack([q0] + [r[1] for r in joint_rows])
    vj = np.vstack([np.zeros_like(q0)] + [r[2] for r in joint_rows])
    stamps = EPOCH_NS + np.round(tj * 1e9).astype(np.int64)
    joints = Stream(TOPIC_JOINTS, "sensor_msgs/msg/JointState", "", None, stamps, qj, stamps + 300_000)
    joints.payloads = [encode_joint_state(int(s), "", names, qq, vv, []) for s, qq, vv in zip(stamps, qj, vj)]
    th = np.array([r[0] for r in mocap_rows])
    ta = np.array([r[1] for r in mocap_rows])
    ph = np.array([r[2] for r in mocap_rows]).reshape(-1, 3)
    hs = EPOCH_NS + np.round(th * 1e9).astype(np.int64)
    hand = Stream(TOPIC_HAND, "geometry_msgs/msg/TransformStamped", "world", "hand", hs,
                  np.column_stack([ph, np.tile([0.0, 0.0, 0.0, 1.0], (th.size, 1))]),
                  EPOCH_NS + np.round(ta * 1e9, -3).astype(np.int64))
    wrench = _stream("wrench", ft_rows[:, 0], ft_rows[:, 1:], rng, latency_ms=(0.3, 0.7))
    return [joints, hand, wrench]


def iso_completion_s(path: PathKinematics, v_iso: float) -> float:
    """The path run as a whole slower, so that no point of the robot exceeds the ISO/TS 15066
    power-and-force-limiting speed: nominal × max(1, peak body-point speed / v_iso)."""
    return float(path.T * max(1.0, float(np.max(path.speed_sup)) / v_iso))
