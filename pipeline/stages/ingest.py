"""Collision test cases from force-sensor and Vicon recordings (paper Sec. III-B).

A test case is what identification needs per collision: the initial state z(0) (robot
and hand velocity along the contact normal, positions 0), the input u(t) of eq. 9 along
the normal, and the measured force f(t), on a uniform grid from the onset to the horizon.

Recordings come as labs make them (``pipeline.bags`` opens MCAP files, rosbag2 directories
and ``.db3`` files): one continuous log per session, a log paused between trials, one bag per
trial; the sensor may be re-tared between trials. Choices, and why:

* Time base: header stamps. Log times are when the recorder received a message and
  jitter by milliseconds; the stamps are when the sensor sampled.
* Cleaning: each stream is sorted by stamp, rows with NaN/inf fields are dropped, and
  of duplicate stamps the first is kept; a real bag has all three. Payloads that decode to
  implausible values (a force beyond ``FORCE_PLAUSIBLE_N``, a quaternion whose norm is off 1 by
  more than ``QUAT_NORM_TOL``, a position beyond ``POSITION_PLAUSIBLE_M``, a stamp that
  disagrees with the recorder's clock by more than ``STAMP_LOG_TOL_S`` where 99 % of the stamps
  agree with it to a tenth of that) are dropped and counted
  in the notes: rosbag2 writes no CRCs, so a flipped bit reaches us as a number.
* Segments: a pause of the force stream longer than ``GAP_PERIODS`` of its own median sample
  period ends a segment. Fewer missing samples are ordinary drops of a loaded recorder and
  are interpolated over; after a longer silence nothing about the force (nor the sensor's
  bias, which may have been re-tared meanwhile) is known, so baselines and detection start
  afresh in the next segment.
* Gravity: the sensor also feels the impactor's weight, which turns with the tool. The tool
  mass m is fitted to changes of the force over 50 ms within segments, ΔF ≈ m Δ(R^T g)
  (iteratively trimmed: pairs more than 4 median residuals, at most 1.5 N, off are dropped), so that a bias that differs
  between segments, or jumps at a re-tare, does not enter the fit. m R^T g is then
  subtracted, so a re-orienting tool is not mistaken for a contact. When the orientation
  hardly changes, the data cannot determine m (standard error over ``MASS_SE_MAX_KG`` = 0.03 kg:
  the weight error over a quarter turn would exceed 0.4 N); the notes say so, nothing is subtracted,
  and the bias window before each onset (same orientation) holds the weight.
* Detection: a collision starts when the force, less a trailing baseline (median of the
  sensor-frame force over the 60 ms ending 20 ms earlier), exceeds the onset threshold
  (``ONSET_THRESHOLD_N`` = 3 N by default, ``--onset-threshold``): well above sensor noise
  (≈0.1–0.2 N per axis), below the smallest impacts worth verifying. The short window follows
  slow changes of the tool's weight in the sensor frame while the robot re-orients, which a
  collision (3 N within a few ms) cannot hide in.
* Bias steps: a re-tare shifts the reading within the sensor's settling time and leaves it
  flat. A departure whose force is flat (within max(6σ, 0.5 N) of its median) for
  ``STEP_FLAT_S`` from ``STEP_SETTLE_S`` after the crossing, at a level more than that
  tolerance away from the old baseline, is a bias step, not a collision: no impact is flat
  10 ms after it starts (it peaks and decays, or keeps growing while a hand is clamped), and
  a tap that is over within 10 ms returns to the old level.
  The new level is the baseline from then on.
* One collision, one event: a collision ends when the force has stayed within the threshold
  of its pre-collision baseline for the grouping time T, or steady (every axis within
  max(10σ, 0.5 N)) at another level for T, which a re-tare soon after a collision leaves and
  which then is the baseline; bounces and re-contacts before that belong to it. T is the longer of the times a rebounding body needs to come back: half the
  natural period of the robot's target impedance, π √(m_r/k_r) (0.57 s for 5 kg, 150 N/m),
  and of a relaxed forearm holding the hand, π √(0.6 kg / 20 N/m) = 0.54 s (the softest
  coupling of ``datasets/README.md``). A new trial needs a new approach after the robot has been
  moved back, which takes seconds. Case ids count these collisions.
* Bias: the sensor-frame median over the contact-free window [onset − 0.30 s, onset − 0.03 s],
  clipped to the segment and to the last bias step or collision, is subtracted (at least
  70 ms remain with a lead-in of 100 ms). It holds the sensor bias and the impactor's weight,
  which is constant while the orientation is.
* Onset: the force is projected on its own direction during the first impact, which
  leaves 1-D noise of standard deviation σ (from the baseline window). The onset is where
  the projection first exceeds L = max(4σ, 0.25 N), moved back by the time the force
  would need to reach L at the slope it has between L and 3L (never by more than 3 ms).
  A threshold crossing alone would be late by the rise time to L.
* Frame: the wrench is rotated into ``world`` with the impactor orientation from Vicon,
  interpolated (slerp) to the wrench stamps.
* Normal: minus the direction of the mean world-frame force on the impactor over the
  first 20 ms of contact (or the horizon, if shorter). For a blunt, nearly frictionless
  impact the contact force is along the normal; Vicon marker positions are not on the
  contact surface and would bias it.
* Velocities at onset: a one-sided Savitzky–Golay derivative of polynomial order 1 — a
  least-squares line — through the Vicon positions of the 60 ms before the onset, on their
  actual stamps (dropped frames leave no holes). One-sided because the impact decelerates
  the robot within milliseconds; a centred window would average that in.
* Input u: x_d is the desired position along the normal, measured from the robot position
  at onset (the fitted line at t = 0); its first and second derivatives come from a
  Savitzky–Golay filter (order 3, 41 ms) on the desired-pose stream, then
  u = x_d'' + (d_r/m_r) x_d' + (k_r/m_r) x_d.
* Force: f(t) = magnitude of the bias-free force, linearly interpolated to the grid.
* Clipping: a sensor at its range reads the range, however far the force goes beyond it; a model
  fitted to such a peak under-predicts the force, an unsafe error. Three rules, on the raw
  readings of each force axis, each rejecting every case that holds such a reading:
  (1) three or more equal readings in a row at 99.9 % of the axis's extreme or more (a sensor held
  at its range); (2) with the range unknown: a reading equal, to the bit, to the axis's largest
  value, its smallest value or its largest magnitude, where more than one reading of the recording
  does. A real peak does not repeat to the bit — its top lies anywhere between counts — while a
  clipped sensor reads the same range every time, however briefly: a fast strike at 500 Hz clips
  one or two readings, too few in a row for (1). Only readings at least ``CLIP_MIN_EXTREME_N``
  (20 N) from the axis's rest level (median) count: near it readings are noise, whose quantized
  maximum repeats by chance (and the rest level holds the tool's weight). A sensor with coarse
  counts repeats the top of a real peak where the force there changes by less than a count between
  readings; such a top is entered and left from readings within ``FLAT_COUNTS`` counts (the
  smallest step between the axis's readings) or ``FLAT_MIN_N`` (1 N, 5 σ of the noise) of it, and
  proves nothing; a clipped top is entered from a force still rising and left falling. What (2)
  cannot see: a recording whose range clips a single reading in all, and a clip whose neighbours
  lie within that flatness of the range (the force then exceeded the range by about as little).
  (3) With the range known (``IngestSettings.ft_range_n``, ``--ft-range``): any reading at or above
  ``RANGE_SHARE`` (99.9 %) of it in magnitude; the last counts before the limit cannot be told
  from it. Where the range is known, give it: (3) has neither blind spot.

Rejections (the case is dropped with the reason, the others are kept): fewer than 6 Vicon
frames or a gap of more than 15 ms around the onset; no contact-free window before the
onset; another collision starting within the horizon; the sensor saturating (see Clipping); the segment, or the desired pose, ending before
the horizon (a log that ends while a hand is still clamped is fine once the horizon is
covered); wrench gaps over 5 ms.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.signal
from scipy.spatial.transform import Rotation, Slerp

from nmrf.conventions import (
    EXPERIMENT_METADATA,
    GRAVITY_MPS2,
    HORIZON_DEFAULT_S,
    RATE_HZ_DEFAULT,
    TOPIC_DESIRED,
    TOPIC_HAND,
    TOPIC_ROBOT,
    TOPIC_WRENCH,
    TRACKING_ERROR_DEFAULT,
)
from nmrf.errors import InputError

from ...models.collision import KINDS, RobotImpedance
from ..recordings.topics import POSE, TF, WRENCH, clean, decode, find_channel, is_tf, read_tf_pose
from .cases import COLUMNS
from .events import (
    BASELINE_S,
    ONSET_THRESHOLD_N,
    QUIET_S,
    Event,
    Step,
    _first_run,
    _span,
    detect_events,
    grouping_time,
    refine_onset,
)

GAP_PERIODS = 5
MASS_SE_MAX_KG = 0.03
VEL_WINDOW_S = 0.06
MAX_VICON_GAP_S = 0.015
MIN_VICON_FRAMES = 6
FORCE_PLAUSIBLE_N = 1e4
TORQUE_PLAUSIBLE_NM = 1e3
POSITION_PLAUSIBLE_M = 100.0
QUAT_NORM_TOL = 0.05
STAMP_LOG_TOL_S = 1.0
DEFAULT_TOPICS = {"wrench": TOPIC_WRENCH, "hand": TOPIC_HAND, "robot": TOPIC_ROBOT, "desired": TOPIC_DESIRED}
__all__ = [
    "COLUMNS",
    "ONSET_THRESHOLD_N",
    "QUIET_S",
    "Event",
    "FileResult",
    "IngestSettings",
    "Step",
    "assemble",
    "clipped_readings",
    "detect_events",
    "ft_range",
    "grouping_time",
    "ingest_scan",
    "refine_onset",
    "split_segments",
]


@dataclass
class IngestSettings:
    topics: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    kind: str | None = None                      # None: from the file's metadata
    impedance: RobotImpedance | None = None       # None: from the file's metadata
    horizon_s: float | None = None                # None: per kind default
    rate_hz: float = RATE_HZ_DEFAULT
    onset_threshold_n: float = ONSET_THRESHOLD_N
    #: per pose role (hand, robot, desired), the child frame to take where its topic is /tf (TFMessage)
    frames: dict[str, str] = field(default_factory=dict)
    #: the F/T sensor's range per force axis (x, y, z) [N]; None: unknown (clipping is then seen
    #: only where the readings repeat the recording's extreme)
    ft_range_n: tuple[float, float, float] | None = None


@dataclass
class FileResult:
    source: str
    kind: str
    cases: list[pd.DataFrame]
    rejected: list[tuple[str, str, int]]         # (case id, reason, onset [ns])
    detected: int
    notes: list[str] = field(default_factory=list)
    tool_mass_kg: float | None = None             # None: the data cannot determine it


def experiment_settings(scan, settings: IngestSettings) -> tuple[str, RobotImpedance]:
    """The collision kind and the robot's target impedance: the settings', else the file's metadata.
    Every setting that is missing or wrong is reported at once, the topics included."""
    kind, imp, errors = _experiment_settings(scan, settings)
    errors += _topic_errors(scan, settings, kind)
    if errors:
        raise InputError.several(f"{scan.path}: {len(errors)} settings missing or wrong", errors)
    assert kind is not None and imp is not None
    return kind, imp


def _experiment_settings(scan, settings: IngestSettings):
    meta = scan.metadata.get(EXPERIMENT_METADATA, {})
    errors: list[InputError] = []
    kind = settings.kind or meta.get("kind")
    if kind is None:
        errors.append(InputError(f"{scan.path}: collision kind unknown: no 'nmrf.experiment' metadata with 'kind'; "
                                 "set {option} to unconstrained or constrained", option="kind"))
    elif kind not in KINDS:
        errors.append(InputError(f"{scan.path}: collision kind {kind!r} in metadata is not unconstrained or constrained"))
        kind = None
    imp = settings.impedance
    if imp is None:
        try:
            imp = RobotImpedance(float(meta["m_r"]), float(meta["d_r"]), float(meta["k_r"]))
        except KeyError:
            errors.append(InputError(f"{scan.path}: robot impedance unknown: no m_r, d_r, k_r in 'nmrf.experiment' "
                                     "metadata; set {option} to M,D,K", option="impedance"))
        except (ValueError, InputError) as exc:
            errors.append(InputError(f"{scan.path}: bad impedance in metadata ({exc})"))
    return kind, imp, errors


def _topic_errors(scan, settings: IngestSettings, kind: str | None) -> list[InputError]:
    """The problems with the topics the kind needs (the hand's only where the kind is known to need it)."""
    roles = [("wrench", WRENCH), ("robot", POSE + (TF,)), ("desired", POSE + (TF,))]
    if kind == "unconstrained":
        roles.append(("hand", POSE + (TF,)))
    errors = []
    for role, accepted in roles:
        try:
            find_channel(scan, settings.topics[role], accepted, role)
        except InputError as exc:
            errors.append(exc)
    return errors


# ------------------------------------------------------------------ orientation and weight
def _quat_interp(t_q: np.ndarray, q: np.ndarray, t: np.ndarray) -> Rotation:
    """Orientations at times t, by slerp between the frames at t_q (held beyond the ends)."""
    rot = Rotation.from_quat(q)
    if t_q.size == 1:
        return Rotation.from_quat(np.tile(q[0], (t.size, 1)))
    return Slerp(t_q.astype(float), rot)(np.clip(t, t_q[0], t_q[-1]).astype(float))


def split_segments(t_ns: np.ndarray, gap_periods: float = GAP_PERIODS) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the stretches without a pause longer than gap_periods
    median sample periods (see module doc)."""
    n = t_ns.size
    if n < 2:
        return [(0, n)] if n else []
    d = np.diff(t_ns)
    period = float(np.median(d))
    cut = np.flatnonzero(d > gap_periods * max(period, 1.0)) + 1
    edges = np.concatenate([[0], cut, [n]])
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def fit_tool_weight(t_ns: np.ndarray, F: np.ndarray, g_s: np.ndarray, segments) -> dict:
    """Tool mass from force changes within segments: ΔF ≈ m Δg_s (see module doc)."""
    dF_parts: list[np.ndarray] = []
    dg_parts: list[np.ndarray] = []
    for a, b in segments:
        if b - a < 3:
            continue
        period = float(np.median(np.diff(t_ns[a:b])))
        lag = max(1, int(round(0.05e9 / max(period, 1.0))))
        i = np.arange(a, b - lag, lag)
        if i.size:
            dF_parts.append(F[i + lag] - F[i])
            dg_parts.append(g_s[i + lag] - g_s[i])
    angle = 0.0
    for a, b in segments:
        if b > a:
            u = g_s[a:b] / np.linalg.norm(g_s[a:b], axis=1, keepdims=True)
            angle = max(angle, float(np.degrees(np.arccos(np.clip(np.min(u @ u[0]), -1.0, 1.0)))))
    out = {"tool_mass_kg": None, "max_turn_deg": angle, "se_kg": math.inf}
    if not dF_parts:
        return out
    dF, dg = np.concatenate(dF_parts), np.concatenate(dg_parts)
    keep = np.ones(dF.shape[0], dtype=bool)
    m = 0.0
    for _ in range(6):
        s = float(np.sum(dg[keep] * dg[keep]))
        if s <= 0.0 or keep.sum() < 10:
            return out
        m = float(np.sum(dF[keep] * dg[keep]) / s)
        resid = np.linalg.norm(dF - m * dg, axis=1)
        new = resid < min(1.5, max(0.3, 4.0 * float(np.median(resid[keep]))))
        if np.array_equal(new, keep):
            break
        keep = new
    s = float(np.sum(dg[keep] * dg[keep]))
    r = (dF - m * dg)[keep]
    dof = max(1, 3 * int(keep.sum()) - 1)
    se = math.sqrt(float(np.sum(r * r)) / dof / s) if s > 0 else math.inf
    out["se_kg"] = se
    if se <= MASS_SE_MAX_KG and 0.0 <= m <= 10.0:
        out["tool_mass_kg"] = m
    return out


def _line_fit(t_s: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line through x(t): value and slope at t = 0."""
    A = np.column_stack([np.ones_like(t_s), t_s])
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    return coef[0], coef[1]


def _track_at_onset(t_ns, pos, onset, what) -> tuple[np.ndarray, np.ndarray] | str:
    lo, hi = onset - VEL_WINDOW_S * 1e9, onset
    sel = _span(t_ns, lo, hi)
    ts = t_ns[_span(t_ns, lo, onset + 5e6)]
    edges = np.concatenate([[lo], ts, [onset + 5e6]])
    if sel.stop - sel.start < MIN_VICON_FRAMES or np.max(np.diff(edges)) > MAX_VICON_GAP_S * 1e9:
        return f"{what} Vicon frames drop out around the onset"
    return _line_fit((t_ns[sel] - onset) * 1e-9, pos[sel])


#: clipping evidence without a known range counts only readings at least this far [N] from the
#: axis's rest level (its median): nearer, the readings are noise about the rest level (which
#: holds the bias and the tool's weight), whose quantized maximum repeats by chance; and no F/T
#: sensor used for impacts on people has a range this small
CLIP_MIN_EXTREME_N = 20.0
#: a reading held at the extreme is told from the flat top of a real peak by its neighbours: where
#: the readings just before and after its run of equal readings are within this many of the
#: sensor's counts (its resolution) of it, or within ``FLAT_MIN_N`` [N] (5 σ of the sensor's noise
#: of 0.1–0.2 N), the signal was flat at the sensor's resolution and the repeat proves nothing
FLAT_COUNTS = 4
FLAT_MIN_N = 1.0
#: with a known range, a reading at or above this share of it counts as clipped: the sensor's
#: last counts before its limit cannot be told from the limit itself
RANGE_SHARE = 0.999


def ft_range(values) -> tuple[float, float, float]:
    """The F/T sensor's range per force axis [N] from one number (every axis) or three (x, y, z;
    many sensors have a larger range along z), as numbers or the text "N" or "FX,FY,FZ", each a
    force in (0, ``FORCE_PLAUSIBLE_N``]."""
    vals = values.split(",") if isinstance(values, str) else list(values) if isinstance(values, (list, tuple)) else [values]
    try:
        nums = [float(v) for v in vals if not isinstance(v, bool)]
    except (TypeError, ValueError):
        nums = []
    if len(nums) != len(vals) or len(nums) not in (1, 3):
        raise InputError(f"{{option}} must be one force or three (x, y, z) in N, got {values!r}", option="ft_range")
    if not all(math.isfinite(v) and 0.0 < v <= FORCE_PLAUSIBLE_N for v in nums):
        raise InputError(f"{{option}} must be forces of (0, {FORCE_PLAUSIBLE_N:g}] N per axis, got "
                         + ",".join(f"{v:g}" for v in nums), option="ft_range")
    return (nums[0],) * 3 if len(nums) == 1 else (nums[0], nums[1], nums[2])


def resolution(col: np.ndarray) -> float:
    """The sensor's count on one axis [N]: the smallest step between its distinct readings (0 for a
    recording with a single value). Noise visits every count near the rest level; where readings
    lie on several grids (a re-tare off the count), the step is smaller, which only makes the flat
    test stricter."""
    steps = np.diff(np.unique(col))
    return float(steps.min()) if steps.size else 0.0


def _held(v: np.ndarray, at: np.ndarray, flat: float) -> np.ndarray:
    """The readings of ``at`` (all equal to v's maximum) whose run of equal readings is entered and
    left from readings more than ``flat`` below it (a run at either end of the recording counts)."""
    top = float(v.max())
    d = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
    out = np.zeros_like(at)
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        before = top - v[a - 1] if a > 0 else math.inf
        after = top - v[b] if b < v.size else math.inf
        if before > flat and after > flat:
            out[a:b] = True
    return out


def clipped_readings(F: np.ndarray, ft_range_n: np.ndarray | None = None) -> np.ndarray:
    """Which readings of a whole recording (rows of F, force axes as columns [N]) show the sensor at
    its range (see module doc). On each axis: the readings equal to its largest value, to its
    smallest value, or in magnitude to its largest magnitude, at least ``CLIP_MIN_EXTREME_N`` from
    the axis's rest level and held there (``_held``), where more than one reading is; with a known
    range per axis (ft_range_n [N]), also every reading at or above ``RANGE_SHARE`` of it in magnitude."""
    F = np.asarray(F, dtype=float)
    mask = np.zeros(F.shape[0], dtype=bool)
    if F.shape[0] == 0:
        return mask
    for j in range(F.shape[1]):
        col = F[:, j]
        if ft_range_n is not None:
            mask |= np.abs(col) >= RANGE_SHARE * float(ft_range_n[j])
        loaded = np.abs(col - float(np.median(col))) >= CLIP_MIN_EXTREME_N
        flat = max(FLAT_COUNTS * resolution(col), FLAT_MIN_N)
        for v in (col, -col, np.abs(col)):
            held = _held(v, (v == v.max()) & loaded, flat)
            if np.count_nonzero(held) > 1:
                mask |= held
    return mask


def _saturated(raw: np.ndarray, extremes: np.ndarray) -> bool:
    """Three or more equal readings in a row at the extreme of an axis (a sensor held at its range)."""
    for j in range(raw.shape[1]):
        col = raw[:, j]
        if extremes[j] < CLIP_MIN_EXTREME_N:
            continue
        at_edge = np.abs(col) >= 0.999 * extremes[j]
        same = np.concatenate([[False], col[1:] == col[:-1]]) & at_edge
        if _first_run(same, 2) >= 0:
            return True
    return False


# ------------------------------------------------------------------ implausible payloads
def _implausible(role: str, st: np.ndarray, val: np.ndarray, logs: np.ndarray | None) -> np.ndarray:
    """Rows that decode to values no sensor of this role delivers (see module doc)."""
    bad = np.zeros(st.size, dtype=bool)
    if role == "wrench":
        bad |= np.any(np.abs(val[:, :3]) > FORCE_PLAUSIBLE_N, axis=1)
        bad |= np.any(np.abs(val[:, 3:6]) > TORQUE_PLAUSIBLE_NM, axis=1)
    else:
        bad |= np.any(np.abs(val[:, :3]) > POSITION_PLAUSIBLE_M, axis=1)
        if role != "desired":        # ingest never uses x_d's orientation; controllers may leave it zero
            qn = np.linalg.norm(val[:, 3:7], axis=1)
            bad |= ~(np.abs(qn - 1.0) <= QUAT_NORM_TOL)
    if logs is not None and logs.size == st.size and st.size:
        dev = np.abs((logs - st).astype(float) - float(np.median(logs - st)))
        if np.quantile(dev, 0.99) < 0.1 * STAMP_LOG_TOL_S * 1e9:   # a recorder with a steady latency
            bad |= dev > STAMP_LOG_TOL_S * 1e9
    return bad


def _read_streams(scan, topics, kind, frames=None):
    frames = frames or {}
    ch_w = find_channel(scan, topics["wrench"], WRENCH, "wrench")
    ch_r = find_channel(scan, topics["robot"], POSE + (TF,), "robot")
    ch_d = find_channel(scan, topics["desired"], POSE + (TF,), "desired")
    ch_h = find_channel(scan, topics["hand"], POSE + (TF,), "hand") if kind == "unconstrained" else None
    notes, streams = [], {}
    for role, ch in (("wrench", ch_w), ("robot", ch_r), ("desired", ch_d), ("hand", ch_h)):
        if ch is None:
            continue
        if is_tf(ch):
            st, val, chain = read_tf_pose(scan, ch.topic, frames.get(role), role)
            bad, logs = 0, None
            notes.append(f"{role}: frame {chain} on {ch.topic!r}")
        else:
            st, val, bad, logs = decode(scan, ch, with_log_times=True)
        finite = np.all(np.isfinite(val), axis=1)
        odd = _implausible(role, st, np.where(finite[:, None], val, 0.0), logs) & finite
        st, val = st[~odd], val[~odd]
        st, val, info = clean(st, val)
        if bad or info["non_finite"] or info["duplicates"]:
            notes.append(f"{role}: dropped {bad} undecodable, {info['non_finite']} non-finite, "
                         f"{info['duplicates']} duplicate-stamp messages")
        if odd.any():
            what = ("a force or torque beyond any F/T sensor's range" if role == "wrench"
                    else "a non-unit quaternion or a position far outside any lab")
            notes.append(f"{role}: dropped {int(odd.sum())} messages with implausible values ({what}, "
                         "or a stamp off the recorder's clock by over 1 s): corrupt payloads")
        if st.size < 2:
            raise InputError(f"{scan.path}: {role} topic {ch.topic!r} has fewer than 2 usable messages")
        streams[role] = (st, val)
    return streams, notes, ch_w


# ------------------------------------------------------------------ plausibility of the topics' roles
#: before contact the robot's motion must follow the desired pose's within this [m] (the
#: position tracking error bound the verification assumes)
FOLLOW_TOL_M = TRACKING_ERROR_DEFAULT[0]
#: a hand whose motion before contact differs from the robot's by less than this share of the
#: robot's own motion moves with the robot: it is the robot's pose again, not a hand's
WITH_ROBOT_SHARE = 0.1


def _window_motion(t_ns, P, a_ns, b_ns, grid_n=20):
    """Displacement [m] of track (t_ns, P) from a_ns on a grid over [a_ns, b_ns], or None if it does not cover it."""
    if t_ns.size < 2 or t_ns[0] > a_ns or t_ns[-1] < b_ns:
        return None
    g = np.linspace(float(a_ns), float(b_ns), grid_n)
    x = np.column_stack([np.interp(g, t_ns.astype(float), P[:, k]) for k in range(3)])
    return x - x[0]


def _check_roles(scan, topics, events, tr, R, td, D, hand) -> None:
    """Refuse a recording whose pose topics do not play their roles before contact, in the
    contact-free window [onset - 0.30 s, onset - 0.03 s] of every collision: the robot's motion
    follows the desired pose's within FOLLOW_TOL_M, and a hand's motion is not the robot's. In
    most windows otherwise the topics look swapped (or carry other signals): cases built from
    them would have v_r0 and v_h0 exchanged, and identification would trust them."""
    gaps, along = [], []
    for ev in events:
        a, b = ev.onset_ns - BASELINE_S[0] * 1e9, ev.onset_ns - BASELINE_S[1] * 1e9
        xr, xd = _window_motion(tr, R, a, b), _window_motion(td, D, a, b)
        if xr is None or xd is None:
            continue
        gaps.append(float(np.linalg.norm(xr - xd, axis=1).max()))
        xh = _window_motion(hand[0], hand[1], a, b) if hand is not None else None
        moved = float(np.linalg.norm(xr, axis=1).max())
        if xh is not None and moved > 2 * FOLLOW_TOL_M:
            along.append(float(np.linalg.norm(xh - xr, axis=1).max()) < WITH_ROBOT_SHARE * moved)
    if gaps and np.mean(np.asarray(gaps) > FOLLOW_TOL_M) > 0.5:
        raise InputError(f"{scan.path}: before contact the robot pose on {topics['robot']!r} does not follow the "
                         f"desired pose on {topics['desired']!r} (median deviation {np.median(gaps):.3f} m over the "
                         f"300 ms before the onsets, tracking error {FOLLOW_TOL_M:g} m): the topics look swapped "
                         "(robot, hand or desired); check {option} and the other topic settings", option="robot_topic")
    if along and np.mean(along) > 0.5:
        raise InputError(f"{scan.path}: before contact the hand on {topics['hand']!r} moves with the robot on "
                         f"{topics['robot']!r} in {sum(along)} of {len(along)} collisions: the topics look swapped "
                         "or both carry the robot; check {option}", option="hand_topic")


# ------------------------------------------------------------------ one file
def ingest_scan(scan, settings: IngestSettings, file_index: int = 0) -> FileResult:
    """Cases of one recording (an ``McapScan`` or ``bags.BagScan``)."""
    kind, imp = experiment_settings(scan, settings)
    horizon = settings.horizon_s or HORIZON_DEFAULT_S[kind]
    thr = settings.onset_threshold_n
    streams, notes, ch_w = _read_streams(scan, settings.topics, kind, settings.frames)

    tw, W = streams["wrench"]
    tr, R = streams["robot"]
    rot_w = _quat_interp(tr, R[:, 3:], tw)
    segments = split_segments(tw)
    g_s = rot_w.inv().apply(np.array(GRAVITY_MPS2))
    grav = fit_tool_weight(tw, W[:, :3], g_s, segments)
    if grav["tool_mass_kg"] is None:
        notes.append(f"tool weight: not determined (the impactor turns by at most {grav['max_turn_deg']:.1f}° "
                     "within a continuous stretch); not subtracted, the bias before each onset holds it")
        F = W[:, :3].copy()
    else:
        notes.append(f"tool weight fitted: {grav['tool_mass_kg']:.3f} kg (± {grav['se_kg']:.3f})")
        F = W[:, :3] - grav["tool_mass_kg"] * g_s
    if len(segments) > 1:
        notes.append(f"{len(segments)} segments: the force stream pauses {len(segments) - 1} time(s) "
                     f"(gaps over {GAP_PERIODS} sample periods); detection restarts after each")
    quiet = grouping_time(imp)
    events, seg_of, steps = [], [], []
    for k, (a, b) in enumerate(segments):
        seg_steps: list[Step] = []
        for ev in detect_events(tw[a:b], F[a:b], thr, quiet, seg_steps):
            events.append(Event(ev.i_cross + a, ev.i_end + a, ev.baseline, ev.i_base + a, ev.onset_ns, ev.sigma))
            seg_of.append(k)
        steps.extend(seg_steps)
    if steps:
        notes.append(f"{len(steps)} bias step(s) (re-tare) of "
                     f"{min(np.linalg.norm(s.jump) for s in steps):.1f}–{max(np.linalg.norm(s.jump) for s in steps):.1f} N; "
                     "the baseline restarts after each")
    if not events:
        raise InputError(f"{scan.path}: no collision found on {ch_w.topic!r} "
                         f"(no force rise above {thr:g} N)")
    td, D = streams["desired"]
    _check_roles(scan, settings.topics, events, tr, R, td, D, streams.get("hand"))
    extremes = np.max(np.abs(W[:, :3]), axis=0)
    clipped = clipped_readings(W[:, :3], None if settings.ft_range_n is None else np.asarray(settings.ft_range_n))
    grid = np.arange(int(round(horizon * settings.rate_hz)) + 1) / settings.rate_hz
    source = scan.path.name
    stem = (scan.path.name if scan.path.is_dir() else scan.path.stem)
    stem = stem if file_index == 0 else f"{stem}.{file_index}"
    cases, rejected = [], []
    for n_ev, ev in enumerate(events):
        onset = ev.onset_ns
        case_id = f"{stem}-{n_ev:03d}"
        seg = segments[seg_of[n_ev]]
        reason = _check_case(n_ev, events, seg_of, seg, len(segments), tw, td, horizon, onset, W[:, :3], extremes,
                             clipped)
        if reason is None:
            result = _build_case(onset, ev, tw, F, rot_w, tr, R, td, D, streams.get("hand"), kind, imp, grid)
            if isinstance(result, str):
                reason = result
        if reason is not None:
            rejected.append((case_id, reason, int(round(onset))))
            continue
        f, u, v_r0, v_h0 = result
        n = grid.size
        cases.append(pd.DataFrame({
            "case_id": [case_id] * n, "kind": [kind] * n, "source": [source] * n,
            "onset_ns": np.full(n, int(round(onset)), dtype=np.int64), "t": grid, "f": f, "u": u,
            "v_r0": np.full(n, v_r0), "v_h0": np.full(n, v_h0),
            "m_r": np.full(n, imp.m_r), "d_r": np.full(n, imp.d_r), "k_r": np.full(n, imp.k_r)}))
    return FileResult(source, kind, cases, rejected, len(events), notes, grav["tool_mass_kg"])


def _check_case(n_ev, events, seg_of, seg, n_segments, tw, td, horizon, onset, F, extremes,
                clipped) -> str | None:
    end_ns = onset + horizon * 1e9
    _, b = seg
    prev = events[n_ev - 1] if n_ev > 0 and seg_of[n_ev - 1] == seg_of[n_ev] else None
    if prev is not None and tw[prev.i_end - 1] > onset - BASELINE_S[0] * 1e9:
        return "overlaps the previous collision (no contact-free window before the onset)"
    nxt = events[n_ev + 1] if n_ev + 1 < len(events) and seg_of[n_ev + 1] == seg_of[n_ev] else None
    if nxt is not None and nxt.onset_ns < end_ns:
        return "another collision starts within the horizon"
    if tw[b - 1] < end_ns:
        if b == tw.size:
            return "the log ends before the horizon (mid-collision)"
        return "the recording pauses before the horizon (force samples missing)"
    lo = max(onset - BASELINE_S[0] * 1e9, tw[events[n_ev].i_base])
    win = _span(tw, lo, onset - BASELINE_S[1] * 1e9)
    if win.stop - win.start < 10:
        return "no force samples in the contact-free window before the onset"
    in_case = _span(tw, onset - 1e6, end_ns + 1e6)
    ts = tw[in_case]
    if ts.size < 2 or np.max(np.diff(np.concatenate([[onset], ts, [end_ns]]))) > 5e6:
        return "force samples missing within the horizon (gap over 5 ms)"
    if _saturated(F[in_case], extremes) or bool(np.any(clipped[in_case])):
        return "the force sensor saturates (clipped samples)"
    if td[-1] < end_ns + 20e6 or td[0] > onset - 0.05e9:
        return "the desired pose does not cover the horizon"
    dsel = td[_span(td, onset - 0.05e9, end_ns + 20e6)]
    if dsel.size < 2 or np.max(np.diff(dsel)) > 20e6:
        return "desired-pose messages missing within the horizon (gap over 20 ms)"
    return None


def _build_case(onset, ev, tw, F, rot_w, tr, R, td, D, hand, kind, imp, grid):
    # bias-free force, rotated to world with the interpolated impactor orientation
    sel = _span(tw, onset - 2e6, onset + grid[-1] * 1e9 + 2e6)
    fb = F[sel] - ev.baseline
    fw = rot_w[sel].apply(fb)
    t_rel = (tw[sel] - onset) * 1e-9
    first = (t_rel >= 0) & (t_rel <= min(0.02, grid[-1]))
    mean_f = fw[first].mean(axis=0) if np.any(first) else fw.mean(axis=0)
    if np.linalg.norm(mean_f) < 1e-6:
        return "no force direction at the onset"
    normal = -mean_f / np.linalg.norm(mean_f)

    fit = _track_at_onset(tr, R[:, :3], onset, "robot")
    if isinstance(fit, str):
        return fit
    p_r0, v_r = fit
    v_r0 = float(v_r @ normal)
    v_h0 = math.nan
    if kind == "unconstrained":
        th, H = hand
        fit_h = _track_at_onset(th, H[:, :3], onset, "hand")
        if isinstance(fit_h, str):
            return fit_h
        v_h0 = float(fit_h[1] @ normal)

    f = np.interp(grid, t_rel, np.linalg.norm(fb, axis=1))
    # desired position along the normal, relative to the robot at onset, and its derivatives
    dsel = _span(td, onset - 0.1e9, onset + grid[-1] * 1e9 + 0.1e9)
    seg = [(a, b) for a, b in split_segments(td[dsel]) if td[dsel][a] <= onset <= td[dsel][b - 1]]
    if seg:                                         # never interpolate x_d across a pause
        dsel = slice(dsel.start + seg[0][0], dsel.start + seg[0][1])
    t_d = (td[dsel] - onset) * 1e-9
    x_d = (D[dsel, :3] - p_r0) @ normal
    h = float(np.median(np.diff(t_d)))
    tu = np.arange(t_d[0], t_d[-1] + 0.5 * h, h)
    xu = np.interp(tu, t_d, x_d)
    win = max(5, int(round(0.041 / h)) | 1)
    if win >= tu.size:
        return "the desired pose is too short around the onset"
    xd1 = scipy.signal.savgol_filter(xu, win, 3, deriv=1, delta=h)
    xd2 = scipy.signal.savgol_filter(xu, win, 3, deriv=2, delta=h)
    x0 = np.interp(grid, tu, xu)
    v0 = np.interp(grid, tu, xd1)
    a0 = np.interp(grid, tu, xd2)
    u = imp.input(x0, v0, a0)
    return f, u, v_r0, v_h0


def drop_duplicates(results: list[FileResult]) -> int:
    """Count every collision once: a case whose onset stamp (to 1 ms), kind and force samples
    equal an earlier one's is the same collision recorded again (the same session as .mcap and
    as .db3, two recorders on one sensor), not independent evidence; identification would count
    it twice and cross-validate it against itself. Such cases move to the rejected ones with
    the case they repeat; each file with some gets a note. Returns how many were dropped."""
    seen: dict[tuple[str, int], list[tuple[pd.DataFrame, str]]] = {}
    dropped = 0
    for r in results:
        kept, again = [], []
        for c in r.cases:
            key = (str(c["kind"].iloc[0]), int(round(int(c["onset_ns"].iloc[0]) / 1e6)))
            twin = next((cid for other, cid in seen.get(key, [])
                         if other.shape == c.shape and np.allclose(other["f"].to_numpy(), c["f"].to_numpy(),
                                                                   rtol=0.0, atol=1e-9)), None)
            if twin is None:
                seen.setdefault(key, []).append((c, str(c["case_id"].iloc[0])))
                kept.append(c)
            else:
                again.append(twin)
                r.rejected.append((str(c["case_id"].iloc[0]), f"the same collision as {twin} (same onset stamp "
                                   "and forces): counted once", int(c["onset_ns"].iloc[0])))
        if again:
            dropped += len(again)
            r.notes.append(f"{len(again)} of {len(r.cases)} collisions repeat ones already read "
                           f"({', '.join(again[:3])}{' …' if len(again) > 3 else ''}): counted once")
        r.cases = kept
    return dropped


def assemble(results: list[FileResult]) -> pd.DataFrame:
    frames = [c for r in results for c in r.cases]
    if not frames:
        return pd.DataFrame({c: [] for c in COLUMNS})
    df = pd.concat(frames, ignore_index=True)
    df["onset_ns"] = df["onset_ns"].astype(np.int64)
    for c in ("case_id", "kind", "source"):
        df[c] = df[c].astype(str)
    return df[COLUMNS]
