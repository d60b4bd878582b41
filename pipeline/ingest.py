"""Collision test cases from force-sensor and Vicon recordings (paper Sec. III-B).

A test case is what identification needs per collision: the initial state z(0) (robot
and hand velocity along the contact normal, positions 0), the input u(t) of eq. 9 along
the normal, and the measured force f(t), on a uniform grid from the onset to the horizon.

Choices, and why:

* Time base: header stamps. Log times are when the recorder received a message and
  jitter by milliseconds; the stamps are when the sensor sampled.
* Cleaning: each stream is sorted by stamp, rows with NaN/inf fields are dropped, and
  of duplicate stamps the first is kept; a real bag has all three.
* Gravity: the sensor also feels the impactor's weight, which turns with the tool. Over the
  whole log, F_sensor ≈ b + m R(t)^T g is fitted to the samples without contact (an
  iteratively trimmed least-squares fit: samples more than 1.5 N off are dropped and the
  fit repeated), and subtracted, so a re-orienting tool is not mistaken for a contact.
* Detection: a collision starts when the force, less a trailing baseline (median of the
  sensor-frame force over the 60 ms ending 20 ms earlier), exceeds ``ONSET_THRESHOLD_N`` =
  3 N: well above sensor noise (≈0.1–0.2 N per axis), below the smallest impacts worth
  verifying. The short window follows slow changes of the tool's weight in the sensor frame
  while the robot re-orients, which a collision (3 N within a few ms) cannot hide in. It ends when the force stays within 3 N of the pre-collision baseline for
  ``QUIET_S`` = 0.15 s, so bounces and re-contacts belong to the collision that caused them.
* Bias: the sensor-frame median over [onset − 0.30 s, onset − 0.03 s] (the contact-free
  approach, same tool orientation) is subtracted. It holds the sensor bias and the
  impactor's weight, which is constant while the orientation is.
* Onset: the force is projected on its own direction during the first impact, which
  leaves 1-D noise of standard deviation σ (from the baseline window). The onset is where
  the projection first exceeds L = max(4σ, 0.25 N), moved back by the time the force
  would need to reach L at the slope it has between L and 3L (never by more than 3 ms).
  A threshold crossing alone would be late by the rise time to L.
* Frame: the wrench is rotated into ``world`` with the impactor orientation from Vicon,
  interpolated (normalised linear interpolation of quaternions) to the wrench stamps.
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

Rejections (the case is dropped with the reason, the others are kept): fewer than 6 Vicon
frames or a gap of more than 15 ms around the onset; no contact-free window before the
onset because the previous collision is too close, or another collision starting within
the horizon; the sensor saturating (three or more equal samples at the extreme of an
axis); the log, or the desired pose, ending before the horizon; wrench gaps over 5 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.signal

from nmrf.conventions import (EXPERIMENT_METADATA, HORIZON_DEFAULT_S, RATE_HZ_DEFAULT, TOPIC_DESIRED, TOPIC_HAND,
                              TOPIC_ROBOT, TOPIC_WRENCH)
from nmrf.errors import InputError
from nmrf.models.collision import KINDS, RobotImpedance
from nmrf.pipeline.mcapscan import McapScan
from nmrf.pipeline.topics import POSE, WRENCH, clean, decode, find_channel

ONSET_THRESHOLD_N = 3.0
QUIET_S = 0.15
BASELINE_S = (0.30, 0.03)
VEL_WINDOW_S = 0.06
MAX_VICON_GAP_S = 0.015
MIN_VICON_FRAMES = 6
COLUMNS = ["case_id", "kind", "source", "onset_ns", "t", "f", "u", "v_r0", "v_h0", "m_r", "d_r", "k_r"]
DEFAULT_TOPICS = {"wrench": TOPIC_WRENCH, "hand": TOPIC_HAND, "robot": TOPIC_ROBOT, "desired": TOPIC_DESIRED}


@dataclass
class IngestSettings:
    topics: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    kind: str | None = None                      # None: from the file's metadata
    impedance: RobotImpedance | None = None       # None: from the file's metadata
    horizon_s: float | None = None                # None: per kind default
    rate_hz: float = RATE_HZ_DEFAULT


@dataclass
class FileResult:
    source: str
    kind: str
    cases: list[pd.DataFrame]
    rejected: list[tuple[str, str, int]]         # (case id, reason, onset [ns])
    detected: int
    notes: list[str] = field(default_factory=list)


def experiment_settings(scan: McapScan, settings: IngestSettings) -> tuple[str, RobotImpedance]:
    meta = scan.metadata.get(EXPERIMENT_METADATA, {})
    kind = settings.kind or meta.get("kind")
    if kind is None:
        raise InputError(f"{scan.path}: collision kind unknown: no 'nmrf.experiment' metadata with 'kind'; "
                         "set {option} to unconstrained or constrained", option="kind")
    if kind not in KINDS:
        raise InputError(f"{scan.path}: collision kind {kind!r} in metadata is not unconstrained or constrained")
    imp = settings.impedance
    if imp is None:
        try:
            imp = RobotImpedance(float(meta["m_r"]), float(meta["d_r"]), float(meta["k_r"]))
        except KeyError:
            raise InputError(f"{scan.path}: robot impedance unknown: no m_r, d_r, k_r in 'nmrf.experiment' "
                             "metadata; set {option} to M,D,K", option="impedance") from None
        except (ValueError, InputError) as exc:
            raise InputError(f"{scan.path}: bad impedance in metadata ({exc})") from None
    return kind, imp


# ------------------------------------------------------------------ small numeric helpers
def _quat_interp(t_q: np.ndarray, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    flip = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
    q = q * np.cumprod(np.where(flip == 0, 1.0, flip))[:, None]
    out = np.column_stack([np.interp(t, t_q, q[:, j]) for j in range(4)])
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (K, 3) by unit quaternions q (K, 4) given as (x, y, z, w)."""
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def gravity_compensate(F: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, dict]:
    """F less the fitted sensor offset and tool weight (see module doc); q: sensor orientation."""
    g_s = _rotate(q * np.array([-1.0, -1.0, -1.0, 1.0]), np.tile([0.0, 0.0, -9.81], (q.shape[0], 1)))
    A = np.zeros((3 * F.shape[0], 4))
    A[0::3, 0] = A[1::3, 1] = A[2::3, 2] = 1.0
    A[:, 3] = g_s.reshape(-1)
    y = F.reshape(-1)
    keep = np.ones(F.shape[0], dtype=bool)
    coef = np.zeros(4)
    for _ in range(4):
        rows = np.repeat(keep, 3)
        coef, *_ = np.linalg.lstsq(A[rows], y[rows], rcond=None)
        resid = np.linalg.norm(F - coef[:3] - coef[3] * g_s, axis=1)
        new = resid < 1.5
        if new.sum() < 0.2 * F.shape[0] or np.array_equal(new, keep):
            break
        keep = new
    mass = float(coef[3])
    if not (0.0 <= mass <= 10.0):           # implausible: leave the weight in, keep the offset only
        mass = 0.0
        coef[:3] = np.median(F[keep], axis=0)
    return F - coef[:3] - mass * g_s, {"offset_N": coef[:3].tolist(), "tool_mass_kg": mass}


def _first_run(mask: np.ndarray, length: int) -> int:
    """Index of the first position where mask is True for `length` samples in a row, or -1."""
    if length <= 1:
        idx = np.flatnonzero(mask)
        return int(idx[0]) if idx.size else -1
    c = np.convolve(mask.astype(np.int32), np.ones(length, dtype=np.int32), mode="valid")
    idx = np.flatnonzero(c == length)
    return int(idx[0]) if idx.size else -1


@dataclass
class Event:
    i_cross: int          # first wrench sample above threshold
    i_end: int            # first sample of the quiet run that ends it
    baseline: np.ndarray  # sensor frame [N]


def detect_events(t_ns: np.ndarray, F: np.ndarray) -> list[Event]:
    """Collisions in a sensor-frame force stream (see module doc)."""
    n = t_ns.size
    if n < 10:
        return []
    dt = float(np.median(np.diff(t_ns))) * 1e-9
    w_len = max(3, int(round(0.06 / dt)))
    w_lag = max(1, int(round(0.02 / dt)))
    base = pd.DataFrame(F).rolling(w_len, min_periods=max(3, w_len // 3)).median().shift(w_lag).to_numpy()
    dev = np.linalg.norm(F - base, axis=1)
    above = np.nan_to_num(dev, nan=0.0) > ONSET_THRESHOLD_N
    quiet = max(1, int(round(QUIET_S / dt)))
    events: list[Event] = []
    i = 0
    while i < n:
        nxt = np.flatnonzero(above[i:])
        if nxt.size == 0:
            break
        i0 = i + int(nxt[0])
        t_lo, t_hi = t_ns[i0] - BASELINE_S[0] * 1e9, t_ns[i0] - BASELINE_S[1] * 1e9
        if events and t_ns[events[-1].i_end - 1] > t_lo:
            t_lo = t_ns[events[-1].i_end - 1]          # never take the baseline from a contact
        win = (t_ns >= t_lo) & (t_ns <= t_hi)
        if np.count_nonzero(win) >= 3:
            b = np.median(F[win], axis=0)
        else:
            b = events[-1].baseline if events else base[i0]
        if not np.all(np.isfinite(b)) or np.linalg.norm(F[i0] - b) <= ONSET_THRESHOLD_N:
            i = i0 + 1          # a drift of the short baseline, not a departure from the long one
            continue
        calm = np.linalg.norm(F[i0:] - b, axis=1) <= ONSET_THRESHOLD_N
        k = _first_run(calm, quiet)
        end = n if k < 0 else i0 + k
        events.append(Event(i0, end, b))
        i = max(end, i0 + 1) + w_len + w_lag    # the short baseline must first forget the contact
    return events


def refine_onset(t_ns: np.ndarray, F: np.ndarray, ev: Event) -> tuple[float, float]:
    """Onset time [ns, float] and noise σ [N] (see module doc)."""
    t_lo, t_hi = t_ns[ev.i_cross] - BASELINE_S[0] * 1e9, t_ns[ev.i_cross] - BASELINE_S[1] * 1e9
    win = (t_ns >= t_lo) & (t_ns <= t_hi)
    d_first = F[ev.i_cross:min(ev.i_end, ev.i_cross + 20)] - ev.baseline
    direction = d_first.sum(axis=0)
    direction /= max(np.linalg.norm(direction), 1e-12)
    proj = (F - ev.baseline) @ direction
    sigma = float(np.std(proj[win])) if np.count_nonzero(win) >= 5 else 0.1
    level = max(4.0 * sigma, 0.25)
    j = ev.i_cross
    while j > 0 and proj[j - 1] >= level and t_ns[ev.i_cross] - t_ns[j - 1] < 20e6:
        j -= 1
    # crossing of `level` between samples j-1 and j
    if j == 0:
        return float(t_ns[0]), sigma
    p0, p1 = proj[j - 1], proj[j]
    t_level = t_ns[j - 1] + (t_ns[j] - t_ns[j - 1]) * (level - p0) / max(p1 - p0, 1e-12)
    k = j
    while k < ev.i_end - 1 and proj[k] < 3 * level:
        k += 1
    if k > j and proj[k] > level:
        q0, q1 = proj[k - 1], proj[k]
        t_3 = t_ns[k - 1] + (t_ns[k] - t_ns[k - 1]) * (3 * level - q0) / max(q1 - q0, 1e-12)
        slope = 2 * level / max(t_3 - t_level, 1.0)           # N per ns
        back = min(level / slope, 3e6)
    else:
        back = 0.0
    return float(t_level - back), sigma


def _line_fit(t_s: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line through x(t): value and slope at t = 0."""
    A = np.column_stack([np.ones_like(t_s), t_s])
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    return coef[0], coef[1]


def _track_at_onset(t_ns, pos, onset, what) -> tuple[np.ndarray, np.ndarray] | str:
    lo, hi = onset - VEL_WINDOW_S * 1e9, onset
    sel = (t_ns >= lo) & (t_ns <= hi)
    around = (t_ns >= lo) & (t_ns <= onset + 5e6)
    ts = t_ns[around]
    edges = np.concatenate([[lo], ts, [onset + 5e6]])
    if np.count_nonzero(sel) < MIN_VICON_FRAMES or np.max(np.diff(edges)) > MAX_VICON_GAP_S * 1e9:
        return f"{what} Vicon frames drop out around the onset"
    return _line_fit((t_ns[sel] - onset) * 1e-9, pos[sel])


def _saturated(raw: np.ndarray, extremes: np.ndarray) -> bool:
    for j in range(raw.shape[1]):
        col = raw[:, j]
        if extremes[j] < 20.0:
            continue
        at_edge = np.abs(col) >= 0.999 * extremes[j]
        same = np.concatenate([[False], col[1:] == col[:-1]]) & at_edge
        if _first_run(same, 2) >= 0:
            return True
    return False


# ------------------------------------------------------------------ one file
def ingest_scan(scan: McapScan, settings: IngestSettings, file_index: int = 0) -> FileResult:
    kind, imp = experiment_settings(scan, settings)
    horizon = settings.horizon_s or HORIZON_DEFAULT_S[kind]
    topics = settings.topics
    ch_w = find_channel(scan, topics["wrench"], WRENCH, "wrench")
    ch_r = find_channel(scan, topics["robot"], POSE, "robot")
    ch_d = find_channel(scan, topics["desired"], POSE, "desired")
    ch_h = find_channel(scan, topics["hand"], POSE, "hand") if kind == "unconstrained" else None

    notes = []
    streams = {}
    for role, ch in (("wrench", ch_w), ("robot", ch_r), ("desired", ch_d), ("hand", ch_h)):
        if ch is None:
            continue
        st, val, bad = decode(scan, ch)
        st, val, info = clean(st, val)
        if bad or info["non_finite"] or info["duplicates"]:
            notes.append(f"{role}: dropped {bad} undecodable, {info['non_finite']} non-finite, "
                         f"{info['duplicates']} duplicate-stamp messages")
        if st.size < 2:
            raise InputError(f"{scan.path}: {role} topic {ch.topic!r} has fewer than 2 usable messages")
        streams[role] = (st, val)

    tw, W = streams["wrench"]
    tr, R = streams["robot"]
    qn = np.linalg.norm(R[:, 3:], axis=1)
    valid_q = (qn > 0.5) & (qn < 1.5)
    if np.count_nonzero(valid_q) < 2:
        raise InputError(f"{scan.path}: robot topic {ch_r.topic!r} has no valid orientation (needed to rotate the wrench)")
    tr, R = tr[valid_q], R[valid_q]
    q_w = _quat_interp(tr, R[:, 3:], tw)
    F, grav = gravity_compensate(W[:, :3], q_w)
    notes.append(f"tool weight fitted: {grav['tool_mass_kg']:.3f} kg")
    events = detect_events(tw, F)
    if not events:
        raise InputError(f"{scan.path}: no collision found on {ch_w.topic!r} "
                         f"(no force rise above {ONSET_THRESHOLD_N:g} N)")
    td, D = streams["desired"]
    extremes = np.max(np.abs(W[:, :3]), axis=0)
    grid = np.arange(int(round(horizon * settings.rate_hz)) + 1) / settings.rate_hz
    source = scan.path.name
    stem = scan.path.stem if file_index == 0 else f"{scan.path.stem}.{file_index}"
    onsets = [refine_onset(tw, F, ev) for ev in events]
    cases, rejected = [], []
    for n_ev, (ev, (onset, _sigma)) in enumerate(zip(events, onsets)):
        case_id = f"{stem}-{n_ev:03d}"
        reason = _check_case(n_ev, events, onsets, tw, tr, td, streams, horizon, onset, W[:, :3], extremes, ev)
        if reason is None:
            result = _build_case(onset, ev, tw, F, q_w, tr, R, td, D, streams.get("hand"), kind, imp, grid)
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
    return FileResult(source, kind, cases, rejected, len(events), notes)


def _check_case(n_ev, events, onsets, tw, tr, td, streams, horizon, onset, F, extremes, ev) -> str | None:
    end_ns = onset + horizon * 1e9
    if n_ev > 0 and tw[events[n_ev - 1].i_end - 1] > onset - BASELINE_S[0] * 1e9:
        return "overlaps the previous collision (no contact-free window before the onset)"
    if n_ev + 1 < len(events) and onsets[n_ev + 1][0] < end_ns:
        return "another collision starts within the horizon"
    if tw[-1] < end_ns:
        return "the log ends before the horizon (mid-collision)"
    if np.count_nonzero((tw >= onset - BASELINE_S[0] * 1e9) & (tw <= onset - BASELINE_S[1] * 1e9)) < 10:
        return "no force samples in the contact-free window before the onset"
    in_case = (tw >= onset - 1e6) & (tw <= end_ns + 1e6)
    ts = tw[in_case]
    if ts.size < 2 or np.max(np.diff(np.concatenate([[onset], ts, [end_ns]]))) > 5e6:
        return "force samples missing within the horizon (gap over 5 ms)"
    if _saturated(F[in_case], extremes):
        return "the force sensor saturates (clipped samples)"
    if td[-1] < end_ns + 20e6 or td[0] > onset - 0.05e9:
        return "the desired pose does not cover the horizon"
    dsel = td[(td >= onset - 0.05e9) & (td <= end_ns + 20e6)]
    if dsel.size < 2 or np.max(np.diff(dsel)) > 20e6:
        return "desired-pose messages missing within the horizon (gap over 20 ms)"
    return None


def _build_case(onset, ev, tw, F, q_w, tr, R, td, D, hand, kind, imp, grid):
    # bias-free force, rotated to world with the interpolated impactor orientation
    sel = (tw >= onset - 2e6) & (tw <= onset + grid[-1] * 1e9 + 2e6)
    fb = F[sel] - ev.baseline
    fw = _rotate(q_w[sel], fb)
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
    dsel = (td >= onset - 0.1e9) & (td <= onset + grid[-1] * 1e9 + 0.1e9)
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


def assemble(results: list[FileResult]) -> pd.DataFrame:
    frames = [c for r in results for c in r.cases]
    if not frames:
        return pd.DataFrame({c: [] for c in COLUMNS})
    df = pd.concat(frames, ignore_index=True)
    df["onset_ns"] = df["onset_ns"].astype(np.int64)
    for c in ("case_id", "kind", "source"):
        df[c] = df[c].astype(str)
    return df[COLUMNS]
