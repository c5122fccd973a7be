"""Planner throughput: full-map wall time, probes/s and env steps/s against the physics ceiling.

    python bench/bench_planner.py [--layouts ant_trap ant_maze]

In one run per layout: a full plan with the shipped policy in each of `--modes` (async, the
default, and frontier, which waits for each round's probes; add `exact` to compare every mode's
distances with one-node-at-a-time Dijkstra), each timed between two measurements of the 2-thread
ceiling (`mujoco.rollout.Rollout`, 256 sims, 2 threads, random controls, from bench_env.py; the
fraction is of their mean), with the planner's default settings (`--plain`: one trial per
probe, edge cost = length, no contact cost). Writes bench/results/bench_planner.json (`_plain.json`).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from bench import ROOT
from bench.bench_env import native_stepper, raw_stepper, rollout_stepper, timed
import dijkstra_planner as dp
from envs import AntGoalSims, load_layout
from planner.edge_costs import EdgeCosts
from planner.recipes import RECIPES
from policy import atomic_write, load_policy


CEILING = "rollout_2threads"   # the denominator of every fraction: MuJoCo's rollout of 256 sims on 2 threads


def ceilings(layout, seconds: float) -> dict:
    """The physics ceilings on `layout`, env steps/s: one thread's raw loop, MuJoCo's rollout of 256 sims
    on 2 threads (the ceiling), and the vector env at the same batch and threads."""
    rng = np.random.default_rng(0)
    return {"raw_1thread": timed(*raw_stepper(layout, rng), seconds)[0],
            CEILING: timed(*rollout_stepper(layout, rng, 256, 2), seconds)[0],
            "vector_env_2threads": timed(*native_stepper(layout, rng, 256, 2), seconds)[0]}


def between_ceilings(layout, seconds: float, run):
    """Time `run()` between two ceiling measurements, just before and just after it: on a shared
    machine the ceiling alone moved by up to a third between the two (BENCHMARKS.md). Returns run's result, its
    wall time (s) and the ceilings: the mean of both (the fractions' denominator) and the 2-thread
    ceiling before and after."""
    before = ceilings(layout, seconds)
    t0 = time.perf_counter()
    result = run()
    wall = time.perf_counter() - t0
    after = ceilings(layout, seconds)
    ceil = {k: (before[k] + after[k]) / 2 for k in before}
    ceil.update(ceiling_before=before[CEILING], ceiling_after=after[CEILING])
    return result, wall, ceil


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", nargs="+", default=["ant_trap", "ant_maze"])
    ap.add_argument("--ckpt", default=str(ROOT / "results" / "policy.safetensors"))
    ap.add_argument("--modes", nargs="+", default=["async", "frontier"])
    ap.add_argument("--band", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--plain", action="store_true",
                    help="one trial per probe and edge cost = length, no contact cost (the paper's rule) instead of the planner's defaults")
    a = ap.parse_args()
    torch.set_num_threads(1)
    agent, _ = load_policy(a.ckpt)
    cfg = dp.Args()      # the planner's defaults (the CLI's), as the shipped plans were made
    if a.plain:
        cfg = RECIPES["paper"].apply(cfg)
    out = {"planner": "plain" if a.plain else "default"}
    for name in a.layouts:
        dists = {}
        layout = load_layout(name)
        sims = AntGoalSims(layout, 1)
        sims.seed([0])
        sims.reset()
        for mode in a.modes:
            runner = dp.ProbeRunner.from_args(agent, layout, cfg)
            res, wall, ceil = between_ceilings(layout, a.seconds, lambda: dp.plan(
                layout, runner, sims.get_state()[0], mode=mode, band=a.band, margin=cfg.margin,
                costs=EdgeCosts(layout, edge_speed=cfg.edge_speed, contact_cost=cfg.contact_cost, step_dt=runner.sims.dt),
                progress=False))
            runner.close()
            rate = runner.env_steps / wall
            dists[mode] = dp.archive_view(res, layout)[0]
            r = out.setdefault(name, {})[mode] = {**ceil,
                "wall_s": wall, "probes": res["probes"], "probes_per_s": res["probes"] / wall,
                "env_steps": runner.env_steps, "env_steps_per_s": rate,
                "mean_busy_slots": runner.env_steps / runner.step_calls,
                "reached": int(np.isfinite(dists[mode]).sum()),
                "fraction_of_ceiling": rate / ceil[CEILING]}
            print(f"| {name} | {mode} | {wall:.1f} s | {r['probes']} ({r['probes_per_s']:.0f}/s) | "
                  f"{r['mean_busy_slots']:.0f} | {rate:,.0f} | {ceil[CEILING]:,.0f} | "
                  f"{r['fraction_of_ceiling']:.2f} |", flush=True)
        if "exact" in dists:
            for mode, d in dists.items():
                both = np.isfinite(d) & np.isfinite(dists["exact"])
                diff = d[both] - dists["exact"][both]
                out[name][mode]["vs_exact"] = {"reached_by_both": int(both.sum()),
                                               "mean_abs_diff_m": float(np.abs(diff).mean()),
                                               "max_abs_diff_m": float(np.abs(diff).max()),
                                               "mean_rel_diff": float((diff / np.maximum(dists["exact"][both], 1e-9)).mean())}
                print(f"{name} {mode} vs exact: {out[name][mode]['vs_exact']}")
    atomic_write(ROOT / "bench" / "results" / ("bench_planner_plain.json" if a.plain else "bench_planner.json"),
                 lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))


if __name__ == "__main__":
    main()
