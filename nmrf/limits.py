"""Plausibility limits: the one place that says what values nmrf accepts at all.

Why a separate module: a model file with ``k_h = 1e300`` or ``m_r = 1e-300`` is not a stiff
hand or a light robot, it is a typing error or a broken file, and computing with it either
overflows (non-finite bounds, RuntimeWarnings) or allocates without end (the reach engine's
sub-step count grows with the stiffness, its tables with the horizon). Every reader of user
input (model files, cases, command options) checks against these numbers, so the commands
agree on what is absurd, and the message can name the file and the key before any work starts.

The ranges are deliberately wide — far outside anything measured on people or cobots — so
they never reject a real model: they are not fitting bounds. ``nmrf identify`` searches a
narrower box (``pipeline.stages.identify.BOUNDS``); ``tests/test_bad_input.py`` checks that the box
lies inside these ranges, so every identified model loads again.

Units are SI throughout (kg, N·s/m, N/m, s, m/s, m/s², N, Hz).
"""

from __future__ import annotations

import math

from nmrf.errors import InputError

#: (lowest, highest, unit) of each physical parameter of a collision model. ISO/TS 15066 lists
#: effective human masses of 0.6..40 kg and spring constants up to 150 N/mm (1.5e5 N/m); a
#: cobot's target impedance lies well within the robot ranges.
PARAMETERS = {
    "m_r": (1e-3, 1e4, "kg"),
    "d_r": (0.0, 1e6, "N·s/m"),
    "k_r": (1e-6, 1e8, "N/m"),
    "m_h": (1e-3, 1e3, "kg"),
    "d_h": (0.0, 1e6, "N·s/m"),
    "k_h": (1e-6, 1e8, "N/m"),
    "k_s": (1e-6, 1e8, "N/m"),      # series spring of the Zener contact's Maxwell branch
}

#: largest magnitude of an entry of W (on dz/dt: m/s for position rows, m/s² for velocity rows)
MAX_W = 1e5
#: largest |W| entry on a force state [N/s] (the Zener contact's branch force, models/collision.py):
#: 10 kN (a large sensor's range) built within 0.1 ms; fitted sets of that class need far less
MAX_W_FORCE_RATE_NPS = 1e8
#: largest magnitude of a force [N]: of V's end points and of a measured force (ten times the
#: range of the largest six-axis force/torque sensors)
MAX_FORCE_N = 1e5
#: largest slope of the speed-dependent part of V [N·s/m] (``V_speed``; like a damping, as d_h)
MAX_V_SPEED_NS_PER_M = 1e6
#: largest magnitude of a robot or hand velocity [m/s]
MAX_SPEED_MPS = 100.0
#: largest magnitude of the input u of eq. 9 [m/s²]
MAX_INPUT_MPS2 = 1e5
#: longest reachability horizon or test case [s]; a collision is over within a second
MAX_HORIZON_S = 10.0
#: the reach engine's tables hold this many sub-steps at most (about 0.6 GB for the
#: unconstrained model, measured): the horizon / dt times the sub-steps per step, which
#: grow with the model's stiffness
MAX_SUBSTEPS = 1_000_000
#: sample rate of ingest's output grid [Hz]: slower than 50 Hz cannot resolve an impact of
#: tens of ms, faster than 100 kHz is far beyond any force sensor
RATE_HZ = (50.0, 1e5)
#: control/verification cycle of verify-trajectory [s]: 1 kHz (a fast robot controller) to 2 Hz
CYCLE_S = (1e-3, 0.5)
#: largest bound on the age of a hand frame beyond its stamp [s] (sensing, transport, clock offset)
MAX_HAND_LATENCY_S = 10.0
#: largest length and radius of a tool (force sensor + impactor) on the flange [m]
MAX_TOOL_M = 2.0
#: largest distance in a robot description [m]: origins, axes, shape sizes, prismatic travel.
#: No arm is 100 m long; 1e300 in an origin is a broken file whose capsules lie nowhere
MAX_ROBOT_SIZE_M = 100.0
#: largest magnitude of an angle in a robot description [rad] (roll-pitch-yaw of an origin)
MAX_ANGLE_RAD = 1e3
#: largest joint velocity limit [rad/s or m/s] and acceleration limit [rad/s² or m/s²] accepted
MAX_JOINT_SPEED = 1e3
MAX_JOINT_ACC = 1e5
#: largest position tracking error bound [m]: a robot farther than this from its path is not tracking it
MAX_TRACKING_ERROR_M = 1.0
#: seeds of the random generators (simulate, identify): what every generator accepts
SEED_MAX = 2**32 - 1
#: zstd's compression levels, for the chunks of the MCAP logs nmrf writes (simulate --zstd-level)
ZSTD_LEVELS = (1, 22)


def check_parameter(name: str, value: float, where: str = "") -> float:
    """``value`` if it lies in ``PARAMETERS[name]``, else an InputError naming ``where`` and the key."""
    lo, hi, unit = PARAMETERS[name]
    prefix = f"{where}: " if where else ""
    value = float(value)
    if not math.isfinite(value) or not (lo <= value <= hi):
        raise InputError(f"{prefix}{name!r} = {value:g} {unit} is outside the plausible range "
                         f"{lo:g}..{hi:g} {unit}")
    return value


def check_magnitude(name: str, value: float, limit: float, unit: str, where: str = "") -> float:
    """``value`` if finite with ``|value| <= limit``."""
    prefix = f"{where}: " if where else ""
    value = float(value)
    if not math.isfinite(value) or abs(value) > limit:
        raise InputError(f"{prefix}{name} = {value:g} {unit} is implausible (at most {limit:g} {unit} in magnitude)")
    return value


def check_horizon(value: float, where: str = "", name: str = "horizon_s", min_s: float = 0.0) -> float:
    """A horizon [s] in (min_s, MAX_HORIZON_S] (``min_s`` itself allowed when it is positive)."""
    prefix = f"{where}: " if where else ""
    value = float(value)
    ok = math.isfinite(value) and value > 0.0 and value >= min_s and value <= MAX_HORIZON_S
    if not ok:
        rng = f"{min_s:g}..{MAX_HORIZON_S:g} s" if min_s > 0 else f"(0, {MAX_HORIZON_S:g}] s"
        raise InputError(f"{prefix}{name!r} = {value:g} s is outside the plausible range {rng}")
    return value
