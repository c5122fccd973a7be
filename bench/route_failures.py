"""Where routes fail: for sampled routes of a plan, where each failed episode ended and the waypoint
nearest to that point, with its clearance from the walls.

    python bench/route_failures.py --plan runs/generalization/plan_maze_3x2_s4.json

`--routes` routes drawn at random (seed 0), one evaluation each (seed 0) with the evaluator's rule
(`eval_corrected.evaluate_routes`); an episode counts as failed when it ends more than
`--tolerance` m from its final cell. Prints one line per failure and the most common end points
(rounded to 1 m); writes nothing.
"""
from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import run_cli  # noqa: E402
from envs.ground_truth import wall_clearance  # noqa: E402
from eval_corrected import evaluate_routes, open_plan, routes_from_plan, sample_routes  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_maze.json"
    ckpt: str = "results/policy.safetensors"
    routes: int = 24
    tolerance: float = 0.5
    independent: bool = False
    """every route its own reset noise (default: the same for all, so routes sharing a stretch
    fail there together and one event can fill the list)"""


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout = opened.layout
    chosen = sample_routes(routes_from_plan(opened.plan), args.routes)
    res = evaluate_routes(opened.agent, layout, chosen, 1, success_radius=opened.success_radius, shared_noise=not args.independent,
                          progress=False)
    ends = Counter()
    for r, end in zip(chosen, res["final_xy"][:, 0]):
        err = float(np.linalg.norm(end - r.waypoints[-1]))
        if err <= args.tolerance:
            continue
        k = int(np.argmin(np.linalg.norm(r.waypoints - end, axis=1)))
        ends[tuple(np.round(end).tolist())] += 1
        print(f"target {r.waypoints[-1]} ended {end.round(2)} ({err:.1f} m off), nearest waypoint {k}/"
              f"{len(r.waypoints) - 1} {r.waypoints[k]}, clearance {wall_clearance(layout, r.waypoints[k:k + 1])[0]:.2f} m")
    print(f"{sum(ends.values())} of {len(chosen)} routes failed; most common end points: {ends.most_common(5)}")


if __name__ == "__main__":
    run_cli(main)
