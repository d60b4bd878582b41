"""One control cycle through ``OnlineVerifier.step`` (everything a cycle does: hand frames, the
candidates, their brake plans, occupancy, both reachable sets, the setpoint), one
``Verifier.check``, and the whole sample run in --limit-speed mode (run with ``./dev bench``).
Targets (issue 19): step ≤ 100 µs median and ≤ 1 ms p99 of thread CPU time for the LWA 4P with
tracking; the per-step figures are in ``extra_info`` (``step_cpu_median_us``, ``step_cpu_p99_us``)."""

import time
from pathlib import Path

import numpy as np
import pytest

import nmrf
from nmrf.pipeline.verification.hand import arrival_times
from nmrf.models import modelfile
from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
from nmrf.pipeline.recordings.trajectory import read_hand, read_trajectory
from nmrf.pipeline.verification.loop import run
from nmrf.pipeline.verification.maneuver import _candidate
from nmrf.pipeline.verification.path import PathKinematics
from nmrf.pipeline.verification.settings import VerifySettings
from nmrf.pipeline.verification.verifier import Verifier

RUNS = Path(__file__).resolve().parents[2] / "datasets" / "sample" / "lwa4p_runs.mcap"


def _setup(tracking=True, limit=False):
    tr, hand = read_trajectory(RUNS), read_hand(RUNS)
    path = PathKinematics(tr.t, tr.q, LWA4P().with_tool(*DEFAULT_TOOL_M))
    s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, tracking=tracking, limit_speed=limit)
    return path, Verifier(path, modelfile.load("paper"), s, hand), s


def test_one_cycle_with_tracking(benchmark):
    path, v, _ = _setup()
    rng = np.random.default_rng(0)
    mans = []
    for _ in range(200):
        sig = float(rng.uniform(0.5, path.T - 0.5))
        mans.append(_candidate(path, sig, sig, 1.0, 1.0, 0.01))     # as run() builds it (brake proven or not)
    it = iter(range(10**9))
    benchmark(lambda: v.check(mans[next(it) % len(mans)]))


def test_sample_run_limit_speed(benchmark):
    path, v, s = _setup(limit=True)
    check, cpu = v.check, []

    def timed(man, *args):          # CPU time of the cycle too: wall-clock p99 on a shared machine is preemption
        c0 = time.thread_time()
        res = check(man, *args)
        cpu.append(time.thread_time() - c0)
        return res
    v.check = timed
    r = benchmark.pedantic(lambda: run(path, v, s), rounds=1, iterations=1)
    benchmark.extra_info["cycle_cpu_median_us"] = float(np.median(cpu) * 1e6)
    benchmark.extra_info["cycle_cpu_p99_us"] = float(np.percentile(cpu, 99) * 1e6)
    c = np.array(r.cycle_seconds) * 1e6
    benchmark.extra_info["cycle_median_us"] = float(np.median(c))
    benchmark.extra_info["cycle_p99_us"] = float(np.percentile(c, 99))
    benchmark.extra_info["completion_s"] = r.completion_s


def test_one_cycle_without_tracking(benchmark):
    path, v, _ = _setup(tracking=False)
    rng = np.random.default_rng(1)
    mans = []
    for _ in range(200):
        sig = float(rng.uniform(0.5, path.T - 0.5))
        sd = float(rng.uniform(0.0, 1.0))
        mans.append(_candidate(path, sig, sig, sd, sd, 0.01))
    it = iter(range(10**9))
    benchmark(lambda: v.check(mans[next(it) % len(mans)]))


def _steps(limit_speed=True, tracking=True):
    """Every cycle of the sample run through the online API: per-step thread CPU times [µs]."""
    tr, hand = read_trajectory(RUNS), read_hand(RUNS)
    v = nmrf.OnlineVerifier(nmrf.load_robot("lwa4p"), nmrf.load_model("paper"), tr.t, tr.q, f_tra_lim=220.0,
                            f_qs_lim=140.0, limit_speed=limit_speed, tracking=tracking)
    arrived = arrival_times(hand.t)
    clock = time.thread_time_ns
    cpu, i, k = [], 0, 0
    while k < 5000:
        t = float(tr.t[0]) + k * 0.01
        c0 = clock()
        while i < hand.t.size and arrived[i] <= t:       # the frames that arrived: part of the cycle
            v.hand(hand.t[i], hand.p[i])
            i += 1
        d = v.step(t)
        cpu.append(clock() - c0)
        if d.mode == "done":
            break
        k += 1
    return np.asarray(cpu) * 1e-3


@pytest.mark.parametrize("tracking", [True, False], ids=["tracking", "no_tracking"])
@pytest.mark.parametrize("limit_speed", [True, False], ids=["limit_speed", "check"])
def test_step(benchmark, limit_speed, tracking):
    out = {}

    def go():
        out["c"] = _steps(limit_speed, tracking)
    benchmark.pedantic(go, rounds=1, iterations=1)
    c = out["c"]
    benchmark.extra_info["steps"] = int(c.size)
    benchmark.extra_info["step_cpu_median_us"] = float(np.median(c))
    benchmark.extra_info["step_cpu_p99_us"] = float(np.percentile(c, 99))
