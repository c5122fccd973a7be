"""What the route follower's settings, and a faster ant, would buy: one plan re-scored at each.

    python bench/follow_sweep.py --plan results/plan_ant_trap.json --num-evals 10 --corner-tolerances 0.25 0.4
    python bench/follow_sweep.py --episode-lengths 250 263 275 --out bench/results/follow_sweep_horizon.json

Re-evaluates the plan's routes (the evaluator's rule, `route_following.evaluate_units`, independent
reset noise, seed 0) once per setting, changing one thing at a time from the evaluator's defaults:
  - `--episode-lengths`: the episode runs this many steps instead of the task's. A walk of
    T * (1 + x) steps is what an ant x faster along the same routes would get done in T, so this
    row prices speed in coverage without training a faster policy;
  - `--lookaheads`: the look-ahead (m; the evaluator's --lookahead);
  - `--corner-tolerances`: how far off its line the look-ahead may skip a waypoint (m), on every
    route (the evaluator's --corner-tolerance).
The routes (and their frames) are the plan's, chosen by its walks with the default settings, so a
setting that differs from them is scored on routes not chosen for it. Per setting: corrected
coverage and DEM (the task's archive), arrival, fall and flip rates. Writes a JSON with `--out`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro

from envs import run_cli
from envs.validation import check_args
from eval_corrected import corrected_metrics, open_plan
from route_following import LOOKAHEAD, PASS_RADIUS, RouteController, evaluate_units, routes_from_plan
from policy import atomic_write

KEYS = ("coverage", "dem", "arrival_rate", "fall_rate", "flip_rate")


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    ckpt: str | None = None
    num_evals: int = 10
    episode_lengths: tuple[int, ...] = ()
    lookaheads: tuple[float, ...] = ()
    corner_tolerances: tuple[float, ...] = ()
    out: str | None = None


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("plan", "ckpt"), outputs=("out",))
    torch.set_num_threads(1)
    p = open_plan(args.plan, args.ckpt)
    routes = routes_from_plan(p.plan)
    targets = np.array([r.waypoints[-1] for r in routes])
    settings = ([("episode_length", T) for T in args.episode_lengths] + [("lookahead", L) for L in args.lookaheads]
                + [("corner_tolerance", c) for c in args.corner_tolerances])
    rows = []
    for name, value in settings:
        layout = replace(p.layout, episode_length=value) if name == "episode_length" else p.layout
        walked = [replace(r, corner_tolerance=value) for r in routes] if name == "corner_tolerance" else routes
        controller = RouteController(p.agent, walked, PASS_RADIUS, value if name == "lookahead" else LOOKAHEAD)
        res = evaluate_units(controller, layout, targets, args.num_evals, success_radius=p.success_radius,
                             progress=False)
        metrics, _, _ = corrected_metrics(p.layout, [r.cell for r in routes], res, "mean")
        rows.append({"setting": name, "value": value, **{k: metrics[k] for k in KEYS}})
        print(f"{name} {value:g}: coverage {metrics['coverage']:.2%}, DEM {metrics['dem']:.2f} m, arrived "
              f"{metrics['arrival_rate']:.1%}, falls {metrics['fall_rate']:.1%}, flips {metrics['flip_rate']:.1%}",
              flush=True)
    if args.out:
        doc = {"plan": args.plan, "ckpt": p.ckpt, "num_evals": args.num_evals, "routes": len(routes), "rows": rows}
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(json.dumps(doc, indent=1) + "\n"))


if __name__ == "__main__":
    run_cli(main)
