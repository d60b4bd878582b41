"""The hand monitor: which hand frames, and so which cycles, may be trusted.

Frames arrive one at a time, at any rate, and may be faulty; the monitor is a small state
machine fed frame by frame (``push``) and asked once per cycle (``at``). A frame stamped later
than the cycle it is asked for waits (it cannot have been measured yet on the robot's clock);
frames are consumed in arrival order.

Why a rule is needed at all: the verification grows a ball around the hand's last tracked
position at v_hand_max. That ball contains the real hand only if the frame it grows from was the
real hand. A frame is therefore *trusted* only if it is a motion the hand could have made from
the last trusted frame, and every cycle that cannot name a trusted, fresh frame is verified as
without tracking (t_c = t_k, contact possible now): sound whatever the hand does.

The rules, per frame (in arrival order):

* **implausible**: a position that is not finite or lies farther than ``hand_range_m`` from
  the base (outside any cell: a track in millimetres). The frame carries no position.
* **late** (not a fault): a frame stamped earlier than one already consumed, by less than
  ``HAND_REORDER_S``, at a position consistent with the last trusted frame (inside the ball grown
  from it at v_hand_max over the stamps' difference, either way in time). Middleware delivers
  frames out of order by a few ms (the recorder logs arrival, the tracker stamps measurement); such
  a frame is older news than the frame the occupancy already grows from, so leaving it out cannot
  make a verdict unsound, and a frame that is not consistent is still a fault.
* **stamp**: a stamp that is not finite, equal to an earlier frame's (a duplicate), earlier than a
  consumed frame's by ``HAND_REORDER_S`` or more (time running backwards: the clock, not the
  network), or later than the stamp of a frame that arrived after it by that much: the frame's age
  is unknown; likewise a frame delivered before a cycle at t_k but stamped after t_k + the latency
  bound (its clock runs ahead of the robot's). It carries no position. Frames that arrive out of
  stamp order by less than ``HAND_REORDER_S`` are taken in stamp order.
* **jump**: a finite frame farther from the last trusted frame than the hand can move at
  v_hand_max over the elapsed time (plus the hand latency bound on both stamps and twice the
  measurement error). The track is then *untrusted*: its frames may follow a wrong marker (a
  swapped marker, a reflection). While untrusted, a frame that continues the wrong track
  (consistent with the previous, untrusted frame) stays untrusted, even once the ball of the
  last trusted frame has grown enough to contain it -- a wrong marker that sits still would
  otherwise be trusted again as soon as the real hand *could* have walked there. The track is
  trusted again only by a frame that breaks away from the untrusted track and is consistent
  with the last trusted frame: that is what the real hand's track looks like when the tracker
  returns to it (by physics the real hand is always inside the ball of the last trusted frame).
* **dropout**: the newest usable frame is older than ``hand_dropout_s`` at the cycle. The frame
  that ends a dropout is checked against the last trusted frame like any other.

A cycle has a hand fault (verified as without tracking) if there is no trusted frame yet, the
newest frame was faulty, the track is untrusted, the newest usable frame is older than
``hand_dropout_s``, or a fault (any of the above, the end of a dropout included) lies within
``hand_recover_s`` before the newest trusted frame: the track must be consistent for that long
before it is used again. The last rule is a margin, not what makes the verdicts sound: a
trusted frame is a position the real hand could have had, and the occupancy grows from it.

What it assumes: a frame consistent with its predecessor comes from the same marker. A tracker
that swaps to a wrong marker and later *jumps* back to a place the real hand could have
reached is trusted there; one that follows a wrong marker forever keeps the run in
no-tracking mode (the safe direction).
"""

from __future__ import annotations

import math

import numpy as np

from .settings import VerifySettings

#: frames may arrive out of stamp order by less than this [s] (transport, not the clock): such a
#: frame is taken in stamp order, or left out as older news ("late" in the module docstring)
HAND_REORDER_S = 0.01
#: fault reasons, in the order ``summary.json`` counts them
REASONS = ("no_frame", "dropout", "jump", "implausible", "stamp")


class HandMonitor:
    """Streaming monitor of one hand track (see the module docstring for the rules).

    ``push(t, p)`` queues a frame; ``at(t_abs)`` consumes every queued frame stamped at or before
    ``t_abs`` and returns ``(t_m, p_m, fault)``: the newest trusted frame's stamp [s] and position
    (x, y, z) [m], and the cycle's fault reason (one of ``REASONS``) or None.
    """

    def __init__(self, settings: VerifySettings):
        s = settings
        self._v = float(s.v_hand_max)
        self._slack = 2.0 * float(s.hand_meas_error) + self._v * float(s.hand_latency_s)
        self._latency = float(s.hand_latency_s)
        self._range2 = float(s.hand_range_m) ** 2
        self._dropout = float(s.hand_dropout_s)
        self._recover = float(s.hand_recover_s)
        self._queue: list[tuple[float, float, float, float]] = []
        self._qi = 0
        self.t_last = -math.inf         # newest finite stamp consumed (frames must come later)
        self.t_end = -math.inf          # newest stamp pushed (for "the track has ended")
        self._lt: tuple[float, float, float, float] | None = None    # last trusted (t, x, y, z)
        self._prev: tuple[float, float, float, float] | None = None  # newest usable frame
        self._untrusted = False
        self._newest_bad: str | None = None     # reason if the newest consumed frame was faulty
        self._bad_t = -math.inf                 # stamp of the newest fault event
        self._bad_reason: str | None = None
        self.frames = 0
        self.late = 0                           # frames left out as late (module docstring)

    # ---- feeding
    def push(self, t: float, p) -> None:
        """Queue one frame: stamp t [s] on the robot's clock, position p (3,) [m] in the base frame."""
        try:
            if type(p) is np.ndarray and p.shape == (3,) and p.dtype == np.float64:
                x, y, z = p.tolist()          # the same floats, without three numpy scalars (a replay's rows)
            else:
                x, y, z = (float(c) for c in p)
        except (TypeError, ValueError):
            x = y = z = math.nan
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        self._queue.append((t, x, y, z))
        if t > self.t_end:
            self.t_end = t

    def _consume(self, t_abs: float) -> None:
        q, i = self._queue, self._qi
        n = len(q)
        while i < n:
            f = q[i]
            if t_abs + self._latency < f[0] < math.inf:
                # delivered before the cycle at t_abs, yet stamped later than t_abs + the latency
                # bound: measured before t_abs, so its stamp runs ahead of the robot's clock by more
                # than hand_latency_s and its age is unknown (held back, it would shrink the reach)
                self._newest_bad = "stamp"
                self._fault(self.t_last, "stamp")
                self.frames += 1
                i += 1
                continue
            if f[0] > t_abs and f[0] != math.inf:      # not measured yet on the robot's clock (NaN: False)
                if i + 1 < n and 0.0 < f[0] - q[i + 1][0] < HAND_REORDER_S:
                    q[i], q[i + 1] = q[i + 1], f           # out of order by transport: stamp order
                    continue
                if i + 1 < n and not q[i + 1][0] >= f[0]:
                    # a frame that arrived after it is stamped earlier: this stamp is wrong, not early
                    self._newest_bad = "stamp"
                    self._fault(self.t_last, "stamp")
                    self.frames += 1
                    i += 1
                    continue
                break
            self._frame(*f)
            i += 1
        if i > 256:
            del q[:i]
            i = 0
        self._qi = i

    def _fault(self, t: float, reason: str) -> None:
        self._bad_t, self._bad_reason = t, reason

    def _frame(self, t: float, x: float, y: float, z: float) -> None:
        self.frames += 1
        if not (math.isfinite(t) and t > self.t_last):
            lt = self._lt
            if (math.isfinite(t) and 0.0 < self.t_last - t < HAND_REORDER_S and lt is not None
                    and not self._untrusted and self._newest_bad is None
                    and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
                    and _within(lt, lt[0] + abs(t - lt[0]), x, y, z, self._v, self._slack)):
                self.late += 1                  # older news, consistent with the track: left out
                return
            self._newest_bad = "stamp"
            self._fault(self.t_last, "stamp")
            return
        self.t_last = t
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)) or x * x + y * y + z * z > self._range2:
            self._newest_bad = "implausible"
            self._fault(t, "implausible")
            return
        self._newest_bad = None
        prev, lt = self._prev, self._lt
        if prev is not None and t - prev[0] > self._dropout:
            self._fault(t, "dropout")           # a dropout ends: the recovery margin starts here
        if lt is None:
            ok = True
        else:
            ok = _within(lt, t, x, y, z, self._v, self._slack)
            if ok and self._untrusted and prev is not None:
                # consistent with the last trusted frame, but also with the untrusted track: it
                # may be the wrong marker standing where the real hand could be by now
                ok = not _within(prev, t, x, y, z, self._v, self._slack)
        f = (t, x, y, z)
        self._prev = f
        if ok:
            self._lt, self._untrusted = f, False
        else:
            self._untrusted = True
            self._fault(t, "jump")

    # ---- asking
    def at(self, t_abs: float) -> tuple[float, tuple[float, float, float], str | None]:
        """(t_m [s], p_m [m], fault reason or None) for the cycle starting at t_abs [s]."""
        self._consume(t_abs)
        lt = self._lt
        if lt is None:
            return math.nan, (math.nan, math.nan, math.nan), self._bad_reason or "no_frame"
        p = (lt[1], lt[2], lt[3])
        if self._newest_bad is not None:
            return lt[0], p, self._newest_bad
        if self._untrusted:
            return lt[0], p, "jump"
        if t_abs - lt[0] > self._dropout:
            return lt[0], p, "dropout"
        if lt[0] - self._bad_t < self._recover:
            return lt[0], p, self._bad_reason
        return lt[0], p, None

    @property
    def pending(self) -> int:
        return len(self._queue) - self._qi


def _within(a, t, x, y, z, v, slack) -> bool:
    dx, dy, dz = x - a[1], y - a[2], z - a[3]
    r = v * (t - a[0]) + slack
    return dx * dx + dy * dy + dz * dz <= r * r


def arrival_times(t) -> np.ndarray:
    """When each frame of a recorded track arrived, for replays [s]: in recorded order, and not
    before its own stamp (a frame cannot be received before it is measured, with no latency), but
    no later than ``HAND_REORDER_S`` after the next finite stamp (a stamp far ahead of its
    successors is wrong, and must not hold the track back: it arrives and is found faulty).
    Frames with a non-finite stamp arrive with their predecessor (-inf first): they are faults."""
    t = np.asarray(t, dtype=float)
    if not t.size:
        return t
    finite = np.isfinite(t)
    later = np.where(finite, t, np.inf)
    nxt = np.append(np.minimum.accumulate(later[::-1])[::-1][1:], np.inf)    # next finite stamp after each
    raw = np.where(finite, np.minimum(t, nxt + HAND_REORDER_S), -np.inf)
    return np.maximum.accumulate(raw)


class TrackMonitor:
    """The monitor over a whole recorded track, for any cycle in any order (replays, tests).

    It feeds the track frame by frame through ``HandMonitor`` once and keeps its state after every
    frame, so ``at(t_abs)`` answers exactly what a streaming monitor fed the same frames in the
    same order would answer at t_abs.
    """

    def __init__(self, t, p, settings: VerifySettings):
        t = np.asarray(t, dtype=float)
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        self.t, self.p = t, p
        m = HandMonitor(settings)
        # frames a cycle at t_abs has seen: those that had arrived by then (``arrival_times``), fed
        # and consumed exactly as ``loop.run`` feeds a streaming monitor
        self._arrival = arrival_times(t)
        self._states = [_snap(m)]
        for k in range(t.size):
            m.push(t[k], p[k])
            m._consume(self._arrival[k])
            self._states.append(_snap(m))
        self._m = m

    def at(self, t_abs: float):
        k = int(np.searchsorted(self._arrival, t_abs, side="right"))
        _restore(self._m, self._states[k])
        return self._m.at(t_abs)

    @property
    def t_end(self) -> float:
        return float(np.nanmax(self.t)) if self.t.size else -math.inf


_FIELDS = ("t_last", "_lt", "_prev", "_untrusted", "_newest_bad", "_bad_t", "_bad_reason")


def _snap(m: HandMonitor) -> tuple:
    return (*(getattr(m, f) for f in _FIELDS), tuple(m._queue[m._qi:]))


def _restore(m: HandMonitor, state: tuple) -> None:
    for f, v in zip(_FIELDS, state):
        setattr(m, f, v)
    m._queue, m._qi = list(state[-1]), 0
