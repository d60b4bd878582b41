"""Differential run of ``OnlineVerifier.step`` for the review of issue 19's kernels (not collected
by pytest: it needs a second source tree). Why: the kernels claim the numbers of the numpy code
they replaced, so a run of the same cycles with the same hand frames must give the very same
decisions; the sample run's verification.csv exercises one recorded hand only, this one random
hands (resting, reaching, moving at up to 1.5 m/s), dropouts, NaN frames and frames stamped ahead
of the robot's clock, in both modes and at several limits.

    python tests/review_differential_online.py SEED LIMIT_SPEED(0|1) F_TRA_LIM STEPS [P_AHEAD] > rows.txt

Run it once with this tree and once with the tree before the kernels on PYTHONPATH (a link tree
of ``git archive 2e3d48b`` laid out as the package-dir mapping: nmrf/ with cli, models, pipeline
linked in), then ``cmp`` the two outputs: one line per decision, every field, floats by repr."""

import sys
from pathlib import Path

import numpy as np

import nmrf
from nmrf.pipeline.recordings.trajectory import read_trajectory

RUNS = Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap"


def main(argv: list[str]) -> None:
    seed, limit_speed, lim, n = int(argv[0]), argv[1] == "1", float(argv[2]), int(argv[3])
    p_ahead = float(argv[4]) if len(argv) > 4 else 0.0
    tr = read_trajectory(RUNS)
    v = nmrf.OnlineVerifier(nmrf.load_robot("lwa4p"), "paper", tr.t - float(tr.t[0]), tr.q, f_tra_lim=lim,
                            f_qs_lim=140.0, limit_speed=limit_speed)
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-0.3, -0.6, 0.1]), np.array([0.8, 0.6, 1.0])
    pts, seg_t = [rng.uniform(lo, hi)], [0.0]
    for _ in range(40):                       # waypoints near the arm; a third of the legs rest
        nxt = pts[-1] if rng.random() < 0.3 else rng.uniform(lo, hi)
        d = float(np.linalg.norm(nxt - pts[-1]))
        seg_t.append(seg_t[-1] + max(d / float(rng.uniform(0.1, 1.5)), float(rng.uniform(0.05, 0.8))))
        pts.append(nxt)
    P, T = np.array(pts), np.array(seg_t)
    out = []
    for k in range(n):
        t = 0.01 * k
        if rng.random() > 0.03:                                   # 3 % dropouts
            p = np.array([np.interp(t, T, P[:, i]) for i in range(3)]) + rng.normal(0.0, 0.002, 3)
            if rng.random() < 0.005:
                p = np.array([np.nan, 0.0, 0.0])
            ahead = rng.random() < p_ahead
            v.hand(t + (float(rng.uniform(0.001, 0.03)) if ahead else -float(rng.uniform(0.0, 0.004))), p)
        d = v.step(t)
        row = []
        for key, val in d.as_dict().items():
            if isinstance(val, (tuple, list)):
                val = tuple(float(x) for x in val)
            elif isinstance(val, (float, np.floating, int, np.integer)) and not isinstance(val, bool):
                val = float(val)
            row.append(f"{key}={val!r}")
        out.append(", ".join(row))
        if d.mode == "done":
            break
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1:])
