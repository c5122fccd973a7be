"""Ray workers against the local path on the same episodes, and what that gives on 16-256 cores.

    python bench/bench_ray.py [--routes 256 --evals 4 --rounds 2]       # about 3 minutes on 2 cores

The work is the evaluator's (`route_following.evaluate_routes`, the shipped trap plan's first
`--routes` routes x `--evals`, in blocks of `--batch`), run alternately here (one process, the sims
on 2 threads, as `eval_corrected.py` runs) and on a local Ray instance of 2 workers
(`ray_executor.RayExecutor`, one core each), `--rounds` times each, so that a machine shared with
another job loads both alike. Each Ray run's episodes are checked equal to the local run's. Then
once more on Ray in blocks of `--small-batch`, for the cost model: per-core env steps/s at both block
sizes, the driver's CPU time per block and the Ray start, and from them the wall time of AntMaze's
table (69,000 episodes of 3000 steps) and the trap recipe's route walks (136,050 of 250) on 16, 64
and 256 cores. Writes bench/results/bench_ray.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench import ROOT
from eval_corrected import open_plan
from policy import atomic_write
from route_following import evaluate_routes, routes_from_plan

RESULTS = ("objective", "final_xy", "fell", "flipped", "arrival", "flip_step", "final_z")
WORKLOADS = {"ant_maze table": (69_000, 3000), "ant_trap route walks": (136_050, 250)}   # episodes, steps each
CORES = (16, 64, 256)


def timed(run) -> tuple[dict, float, float]:
    """run()'s result, its wall time (s) and this process's CPU time in it (s)."""
    w0, c0 = time.perf_counter(), time.process_time()
    res = run()
    return res, time.perf_counter() - w0, time.process_time() - c0


def cost_model(per_core: dict[int, float], driver_s: float, start_s: float) -> list[dict]:
    """Predicted wall time of each workload on each core count and block size: blocks of B episodes go
    out in waves of one per core, each taking B x steps / (env steps/s of one core at that block size);
    the driver spends `driver_s` of CPU per block (its load: the share of one core that takes; above 1
    the driver sets the pace, and the wall time is its blocks x `driver_s`)."""
    rows = []
    for name, (episodes, steps) in WORKLOADS.items():
        for batch, rate in per_core.items():
            blocks = math.ceil(episodes / batch)
            block_s = batch * steps / rate
            for cores in CORES:
                waves = math.ceil(blocks / cores)
                rows.append({"workload": name, "cores": cores, "batch": batch, "blocks": blocks, "waves": waves,
                             "wall_min": (start_s + max(waves * block_s, blocks * driver_s)) / 60,
                             "core_use": blocks / (waves * cores),
                             "driver_load": driver_s * cores / block_s})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default=str(ROOT / "results" / "plan_ant_trap.json"))
    ap.add_argument("--routes", type=int, default=256, help="the plan's first N routes")
    ap.add_argument("--evals", type=int, default=4)
    ap.add_argument("--batch", type=int, default=256, help="episodes per block (the evaluator's --batch)")
    ap.add_argument("--small-batch", type=int, default=64, help="the second block size of the cost model (0: none)")
    ap.add_argument("--rounds", type=int, default=2, help="local and Ray runs, alternately, of each")
    a = ap.parse_args()
    for flag in ("routes", "evals", "batch", "small_batch", "rounds"):
        if getattr(a, flag) < (0 if flag == "small_batch" else 1):
            ap.error(f"--{flag.replace('_', '-')} must be at least 1")
    import ray
    from ray_executor import RayExecutor
    torch.set_num_threads(1)
    opened = open_plan(a.plan)
    layout = opened.layout
    routes = routes_from_plan(opened.plan)[: a.routes]
    load_before = os.getloadavg()[0]

    scratch = Path(tempfile.mkdtemp(prefix="bench_ray_"))

    def evaluate(batch: int, executor=None) -> dict:
        """The episodes, journaled as `eval_corrected.py` journals them (each block written and synced)."""
        journal = scratch / "bench.journal.jsonl"
        res = evaluate_routes(opened.agent, layout, routes, a.evals, success_radius=opened.success_radius,
                              batch=batch, progress=False, executor=executor, journal=journal)
        journal.unlink()
        return res

    t0 = time.perf_counter()
    executor = RayExecutor("local", 2)
    init_s = time.perf_counter() - t0
    warm = evaluate_routes(opened.agent, layout, routes[:2], 1, success_radius=opened.success_radius, batch=1,
                           progress=False, executor=executor)        # two blocks: starts both workers
    start_s = time.perf_counter() - t0
    print(f"Ray started in {start_s:.1f} s", flush=True)
    rounds = []
    for _ in range(a.rounds):
        local, local_s, _ = timed(lambda: evaluate(a.batch))
        on_ray, ray_s, driver_cpu = timed(lambda: evaluate(a.batch, executor))
        for k in RESULTS:
            np.testing.assert_array_equal(local[k], on_ray[k], err_msg=k)
        rounds.append({"local_s": local_s, "ray_s": ray_s, "ratio": local_s / ray_s,
                       "driver_cpu_s": driver_cpu})
        print(f"round {len(rounds)}: local {local_s:.1f} s, Ray {ray_s:.1f} s, ratio {local_s / ray_s:.3f}", flush=True)
    steps = local["env_steps"]
    episodes = len(routes) * a.evals
    blocks = math.ceil(episodes / a.batch)
    per_core = {a.batch: steps / np.mean([r["ray_s"] for r in rounds]) / 2}
    driver_s = np.mean([r["driver_cpu_s"] for r in rounds]) / blocks
    small_blocks, small_s = 0, None
    if a.small_batch:
        small, small_s, small_cpu = timed(lambda: evaluate(a.small_batch, executor))
        small_blocks = math.ceil(episodes / a.small_batch)
        per_core[a.small_batch] = small["env_steps"] / small_s / 2
        driver_s = max(driver_s, small_cpu / small_blocks)
        print(f"blocks of {a.small_batch}: Ray {small_s:.1f} s", flush=True)
    executor.close()
    ray.shutdown()
    scratch.rmdir()
    out = {"layout": layout.name, "episodes": episodes, "env_steps": steps, "episode_length": layout.episode_length,
           "batch": a.batch, "blocks": blocks, "workers": 2, "load_average_before": load_before,
           "load_average_after": os.getloadavg()[0], "cpu_count": os.cpu_count(), "rounds": rounds,
           "local_episodes_per_s": episodes / np.mean([r["local_s"] for r in rounds]),
           "ray_episodes_per_s": episodes / np.mean([r["ray_s"] for r in rounds]),
           "throughput_ratio": float(np.mean([r["local_s"] for r in rounds]) / np.mean([r["ray_s"] for r in rounds])),
           "small_batch": a.small_batch, "small_blocks": small_blocks, "small_ray_s": small_s,
           "env_steps_per_s_per_core": {str(b): r for b, r in per_core.items()},
           "driver_cpu_s_per_block": driver_s, "ray_init_s": init_s, "ray_start_s": start_s,
           "warm_up_episodes": int(warm["objective"].size),
           "cost_model": cost_model(per_core, driver_s, start_s)}
    print(json.dumps({k: v for k, v in out.items() if k != "cost_model"}, indent=2))
    for row in out["cost_model"]:
        print(f"{row['workload']:22s} {row['cores']:4d} cores, blocks of {row['batch']:3d}: {row['wall_min']:6.1f} min "
              f"({row['waves']} waves, cores used {100 * row['core_use']:.0f}%, driver {100 * row['driver_load']:.1f}% of a core)")
    atomic_write(ROOT / "bench" / "results" / "bench_ray.json",
                 lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))


if __name__ == "__main__":
    main()
