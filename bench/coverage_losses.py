"""Where corrected coverage of the reachable cells is lost, cell by cell.

    python bench/coverage_losses.py --plan results/generalization_plans/plan_maze_3x2_s4.json --num-evals 2

Re-evaluates a plan with the evaluator's rule (`route_following.evaluate_routes`, independent reset
noise) and sorts every ground-truth reachable cell that the corrected archive leaves empty by the
first cause that fits its own route's episodes:
  - unmapped: the plan has no route to it;
  - flipped / fell: an episode ended on its back / fell (the mean end point is pulled away);
  - never arrived: no episode came within the success radius before the episode ended;
  - drifted: it arrived in every episode yet the mean end point lies in another cell.
Also prints the arrival step's quantiles against the episode length, so a time-bound maze shows.
With `--no-walls` the same routes run with the walls taken away, which isolates what the walls
cost. Writes a JSON with the counts (`--out`).
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from envs import run_cli
from envs.ground_truth import reachable_cells
from envs.layout import layout_from_dict
from envs.validation import check_args
from eval_corrected import corrected_metrics, filled_cells, open_plan
from route_following import LOOKAHEAD, evaluate_routes, routes_from_plan
from policy import atomic_write


@dataclass
class Args:
    plan: str = "results/generalization_plans/plan_maze_3x2_s4.json"
    ckpt: str | None = None
    """default: the plan's"""
    num_evals: int = 2
    seed: int = 0
    lookahead: float = LOOKAHEAD
    pass_radius: float = 0.5
    route_actions: str = "mean"
    no_walls: bool = False
    """run the same routes with every wall and box taken away (the archive and the ground truth
    stay the maze's): what the walls themselves cost"""
    out: str | None = None


def classify(cell_routes: dict, res: dict, filled: np.ndarray, reachable: np.ndarray) -> dict:
    """cause (str) of every reachable, unfilled cell (i, j); cell_routes maps a cell to its unit index."""
    causes = {}
    for c in zip(*np.nonzero(reachable & ~filled)):
        c = tuple(int(v) for v in c)
        u = cell_routes.get(c)
        if u is None:
            causes[c] = "unmapped"
        elif res["flipped"][u].any():
            causes[c] = "flipped"
        elif res["fell"][u].any():
            causes[c] = "fell"
        elif (res["arrival"][u] < 0).all():
            causes[c] = "never arrived"
        elif (res["arrival"][u] < 0).any():
            causes[c] = "arrived in some"
        else:
            causes[c] = "drifted"
    return causes


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("plan", "ckpt"), outputs=("out",))
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout = opened.layout
    world = layout_from_dict({**opened.plan["layout"], "walls": [], "boxes": []}) if args.no_walls else layout
    routes = routes_from_plan(opened.plan)
    res = evaluate_routes(opened.agent, world, routes, args.num_evals, success_radius=opened.success_radius, seed=args.seed,
                          lookahead=args.lookahead, pass_radius=args.pass_radius, route_actions=args.route_actions)
    cells = [r.cell for r in routes]
    metrics, archive, _ = corrected_metrics(layout, cells, res)
    filled = filled_cells(layout, archive)
    reachable = reachable_cells(layout)
    causes = classify({c: u for u, c in enumerate(cells)}, res, filled, reachable)
    counts = Counter(causes.values())
    arrived = res["arrival"][res["arrival"] >= 0]
    q = np.quantile(arrived, [0.5, 0.9, 0.99, 1.0]) if len(arrived) else [np.nan] * 4
    print(f"{layout.name}: {int(reachable.sum())} reachable, {int((filled & reachable).sum())} filled "
          f"({100 * metrics['coverage_of_reachable']:.1f}%), episode {layout.episode_length} steps")
    for k, v in counts.most_common():
        print(f"  {k:16s} {v:4d} cells ({100 * v / reachable.sum():.1f}% of reachable)")
    print(f"  arrival step quantiles 50/90/99/100%: {np.round(q).astype(int).tolist()}; "
          f"episodes never arriving {100 * (res['arrival'] < 0).mean():.1f}%, flipped "
          f"{100 * res['flipped'].mean():.1f}%, fell {100 * res['fell'].mean():.1f}%")
    flips = res["flip_step"] >= 0
    holding = flips & (res["arrival"] >= 0) & (res["arrival"] < res["flip_step"])
    print(f"  turned over in {100 * flips.mean():.1f}% of episodes: {int(holding.sum())} after arriving at the "
          f"final cell, {int((flips & ~holding).sum())} en route; flip step quantiles 10/50/90%: "
          f"{np.quantile(res['flip_step'][flips], [0.1, 0.5, 0.9]).round().astype(int).tolist() if flips.any() else []}")
    if args.out:
        row = {"plan": args.plan, "num_evals": args.num_evals, "no_walls": args.no_walls, "reachable": int(reachable.sum()),
               "filled_reachable": int((filled & reachable).sum()), "losses": dict(counts),
               "cells": {f"{i},{j}": v for (i, j), v in causes.items()},
               "arrival_quantiles": [float(v) for v in q], "episode_length": layout.episode_length,
               "flip_rate": float(flips.mean()), "flips_after_arrival": int(holding.sum()),
               "flips_en_route": int((flips & ~holding).sum())}
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(json.dumps(row, indent=2) + "\n"))


if __name__ == "__main__":
    run_cli(main)
