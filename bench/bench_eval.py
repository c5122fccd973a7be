"""Evaluator throughput: episodes/s and env steps/s of evaluate_routes against the physics ceiling.

    python bench/bench_eval.py [--routes N --evals 4]

Routes are taken from results/plan_ant_trap.json, all of them by default: the table's workload, where the
batch of 256 sims stays full, rather than a few hundred episodes whose last partial batch leaves most sims
idle (200 routes x 2 measured 0.56-0.60 where all 987 x 4 measured 0.71). The ceiling is measured in the same run
(`mujoco.rollout.Rollout`, 256 sims, 2 threads, random controls), just before and just after the
evaluation, and the fraction is taken of their mean (`bench_planner.between_ceilings`). Writes bench/results/bench_eval.json.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from bench import ROOT
from bench.bench_planner import CEILING, between_ceilings
from eval_corrected import open_plan
from route_following import evaluate_routes, routes_from_plan
from policy import atomic_write


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default=str(ROOT / "results" / "plan_ant_trap.json"), help="the plan whose routes are walked")
    ap.add_argument("--routes", type=int, default=None, help="the plan's first N routes (default: all)")
    ap.add_argument("--evals", type=int, default=4, help="walks of each route")
    ap.add_argument("--seconds", type=float, default=3.0, help="duration of each ceiling measurement (s)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "bench_eval.json"), help="JSON file to write")
    a = ap.parse_args()
    torch.set_num_threads(1)
    opened = open_plan(a.plan)
    layout = opened.layout
    routes = routes_from_plan(opened.plan)[: a.routes]
    res, wall, ceil = between_ceilings(layout, a.seconds, lambda: evaluate_routes(
        opened.agent, layout, routes, a.evals, success_radius=opened.success_radius, progress=False))
    episodes = len(routes) * a.evals
    rate = res["env_steps"] / wall
    out = {"layout": layout.name, "episodes": episodes, "wall_s": wall, "episodes_per_s": episodes / wall,
           "env_steps": res["env_steps"], "env_steps_per_s": rate, **ceil,
           "fraction_of_ceiling": rate / ceil[CEILING]}
    print(json.dumps(out, indent=2))
    atomic_write(Path(a.out),
                 lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))


if __name__ == "__main__":
    main()
