"""``nmrf simulate --kind closed-loop``: Monte Carlo of the verified controller with a person beside the arm."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from nmrf.errors import InputError

from .options import atomic_directory, check_output_dir
from .output import current

OUR_FILES = {"episodes.csv", "collisions.csv", "summary.json", "recordings", "plots"}


def closed_loop(*, episodes: int | None, seed: int, out: Path, robot: str | None, tip_link: str | None,
                model: str | None, tissue: Path | None, no_tracking: bool, workers: int | None,
                scheduler: str | None, hand_impact_speed: float | None = None, v_hand_max: float | None = None) -> None:
    from ..pipeline.simulation.closed_loop import Setup, check_setup, model_source, resolve_arm, setup_key, shared
    from ..pipeline.simulation.montecarlo import connect, run_dask, run_local, summary, write_outputs
    from ..pipeline.simulation.person import V_HAND_LIMIT_MPS, load_tissue

    if episodes is None:
        raise InputError("--episodes: required for --kind closed-loop")
    if workers is not None and scheduler is not None:
        raise InputError("--workers, --scheduler: give one of them (a local cluster of K workers, or a running scheduler)")
    if scheduler is not None and not scheduler.strip():
        raise InputError("--scheduler: empty address (expected tcp://HOST:PORT)")
    truth = load_tissue(tissue)
    setup = Setup(robot=robot or "lwa4p", tip_link=tip_link, model=model or "default", tissue=truth if tissue else None,
                  tracking=not no_tracking, v_hand_impact=hand_impact_speed,
                  v_hand_max=V_HAND_LIMIT_MPS if v_hand_max is None else v_hand_max)
    check_setup(setup)
    resolve_arm(setup.robot, setup.tip_link)          # unknown robot / bad URDF: refused before any work
    model_source(setup.model)
    check_output_dir(out, OUR_FILES, "simulate --kind closed-loop", inputs=[p for p in (tissue,) if p is not None])
    # one worker and no scheduler: the episodes run in this process, in order, which gives the same
    # results as any cluster (each episode has its own seed) without starting one (several seconds)
    in_process = scheduler is None and (workers or 1) == 1
    where = ("this process" if in_process else
             f"Dask scheduler {scheduler}" if scheduler else f"local Dask cluster, {workers} worker(s)")
    client = cluster = None
    if not in_process:
        with current().progress(f"starting the {where}"):
            client, cluster = connect(workers, scheduler)
    try:
        with current().progress("preparing the path and the force tables"):
            shared(setup_key(setup))
        t0 = time.perf_counter()
        with current().progress(f"closed-loop episodes ({where})", total=episodes, unit="episodes") as update:
            results = (run_local(setup, episodes, seed, progress=update) if in_process else
                       run_dask(setup, episodes, seed, progress=update, client=client))
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - t0
    summ = summary(results, setup, seed, where, wall)
    with current().progress(f"writing {out}"), atomic_directory(out) as tmp:
        write_outputs(tmp, results, setup, summ)
    ratio = summ["ratio_completion_vs_nominal"]
    current().line(f"wrote {out}: {episodes} closed-loop episodes ({'with' if setup.tracking else 'without'} hand "
                   f"tracking, model {setup.model}, hands at most {setup.v_hand_max:g} m/s), {summ['completed']} completed"
                   + (f" in {ratio:.2f} x nominal on average" if ratio is not None else "")
                   + f"; {summ['collisions']} collisions, {summ['above_bound_in_verified_cycles']} above the bound "
                   f"of a verified cycle, {summ['above_limit']} above {setup.f_tra_lim:g} N; {wall:.1f} s on {where}")
    over = summ["episodes_tracking_error_exceeded"]
    if over:
        e_pos, e_vel = summ["tracking_error_bound_m_mps"]
        print(f"warning: {out}: the simulated arm's tracking error exceeded the {e_pos * 1e3:.1f} mm / {e_vel:.3f} m/s "
              f"the controller assumes in {len(over)} episode(s) ({', '.join(map(str, over[:10]))}"
              f"{', ...' if len(over) > 10 else ''}): their verdicts rest on a violated assumption (episodes.csv)",
              file=sys.stderr, flush=True)
    current().result({"command": "simulate", "kind": "closed-loop", "out": out, "seed": seed, **summ})
