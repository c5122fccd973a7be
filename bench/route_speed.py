"""Speed along planned routes against straight-line speed to a single goal (issue: fast routes).

    python bench/route_speed.py --plan results/plan_ant_maze.json --lookahead 0.5 1 2

Routes of 5+ cells from a plan are followed from the start (eval_corrected.evaluate_routes, the
same rule as the evaluator); route speed = path length / time to reach the last waypoint. The
straight-line reference is goal_reaching at the same success radius, goals `--straight` m away.
Writes bench/results/route_speed.json.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eval_corrected import evaluate_routes, open_plan, route_legs, route_of_cell, sample_routes  # noqa: E402
from goal_reaching import evaluate_goal_reaching  # noqa: E402
from policy import atomic_write  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_maze.json"
    ckpt: str | None = None
    lookahead: tuple[float, ...] = (0.5, 1.0, 2.0)
    min_cells: int = 5
    routes: int = 60
    """routes sampled among those of min_cells or more cells (and at most 12 m long)"""
    evals: int = 2
    straight: float = 3.0
    out: str = "bench/results/route_speed.json"


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout, agent, radius = opened.layout, opened.agent, opened.success_radius
    cands = [route_of_cell(c) for c in opened.plan["cells"]
             if c["reached"] and len(c["path"]) >= args.min_cells and c["dist"] <= 12.0]
    routes = sample_routes(cands, args.routes)
    length = np.array([route_legs(layout.start, r.waypoints).sum() for r in routes])
    straight = evaluate_goal_reaching(agent, layout, [args.straight], 100, success_radius=radius,
                                      max_steps=200)[f"{args.straight:g}"]
    out = {"plan": args.plan, "ckpt": opened.ckpt, "routes": len(routes),
           "mean_route_length_m": float(length.mean()), "straight_line": straight, "lookahead": {}}
    for la in args.lookahead:
        res = evaluate_routes(agent, layout, routes, args.evals, success_radius=radius, lookahead=la, progress=False)
        ok = res["arrival"] > 0
        speed = (length[:, None] - radius) / np.maximum(res["arrival"], 1) / 0.05
        out["lookahead"][f"{la:g}"] = {
            "arrived": float(ok.mean()), "mean_speed_mps": float(speed[ok].mean()) if ok.any() else None,
            "ratio_to_straight": float(speed[ok].mean() / straight["mean_speed_mps"])
            if ok.any() and straight["mean_speed_mps"] else None}
        print(f"lookahead {la:g} m: arrived {ok.mean():.0%}, {out['lookahead'][f'{la:g}']['mean_speed_mps'] or 0:.2f} m/s"
              f" along routes vs {straight['mean_speed_mps'] or 0:.2f} m/s straight ({args.straight:g} m goals)")
    atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))


if __name__ == "__main__":
    main()
