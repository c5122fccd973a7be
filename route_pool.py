"""Choose each cell's route among the routes of several plans of one layout, by walking them.

    python route_pool.py --plans results/plan_ant_trap.json results/trap_study/ft_soup_plan_ant_trap.json \\
        --out runs/pooled_plan_ant_trap.json

A plan (`dijkstra_planner.py`) is one draw: its probes' outcomes, hence its tree of routes, depend
on the start state's reset noise, the settings and the policy that probed, and on AntTrap one policy
walks the routes of different plans several points of coverage apart (BENCHMARKS.md, "Pooling the
routes of several plans"). A route is only waypoints, with the frame and corner tolerance to walk it in, so
any policy can walk any plan's route. This script walks every plan's route to every cell `--walks`
times from the start with the given policy, as the evaluator does, runs off each cell's best
`--runoff-routes` routes `--runoff-trials` times more, and writes a plan in which every cell keeps
the route that walked best (`dijkstra_planner.choose_routes`, the planner's own choice among its
frames). The walks' reset noise comes from seed streams of their own, never the evaluator's, so the
evaluation of the pooled plan stays out of sample.
On AntTrap, pooling `ft_soup`'s four plans covered less than the shipped one of them alone: with 12 walks
a route that goes down in 9% of walks looks as good as one that goes down in 5%, and the faster one wins
the tie (BENCHMARKS.md).

The output is a plan like any other: `python eval_corrected.py --plan <out>` evaluates it. The walks
are journaled (runs/pool_<out name>.walks.jsonl, .runoff.jsonl); `--resume` replays them and goes on.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro

from dijkstra_planner import choose_routes, plot_plan
from envs import UserError, run_cli
from envs.layout import layout_from_dict
from eval_corrected import load_plan
from policy import atomic_write, load_policy

POOL_SEED = 4_000_003          # + --seed: reset noise of the pool's walks (the evaluator's is its --seed, 0)
POOL_RUNOFF_SEED = 5_000_003   # + --seed: that of the runoff's walks


@dataclass
class Args:
    plans: tuple[str, ...]
    """two or more dijkstra_planner.py plans of the same layout"""
    out: str
    """the pooled plan JSON (a PNG is written beside it)"""
    ckpt: str | None = None
    """the policy that walks the routes and that the pooled plan records; default: the first plan's"""
    walks: int = 4
    """walks of every plan's route to every cell it reached"""
    runoff_routes: int = 3
    """per cell, walk the best this many routes --runoff-trials times more and choose by all their
    walks (`dijkstra_planner.runoff_routes`); 0: choose by the first walks alone"""
    runoff_trials: int = 8
    """walks per route in the runoff"""
    route_score: Literal["walks", "pooled-upsets"] = "walks"
    """what ranks a cell's routes: "walks" or "pooled-upsets" (`dijkstra_planner.route_scores`)"""
    seed: int = 0
    """added to the walks' seed streams"""
    resume: bool = False
    """replay the walks' journals of an interrupted run and continue it"""
    journal: str | None = None
    """stem of the walks' journals; default runs/pool_<out name>"""


def plan_labels(paths: list[str]) -> list[str]:
    """A unique label per plan path: its file name without .json, with its folder where two share a name."""
    stems = [Path(p).stem for p in paths]
    return [f"{Path(p).parent.name}/{s}" if stems.count(s) > 1 else s for p, s in zip(paths, stems)]


def aligned_cells(plans: dict[str, dict]) -> tuple[dict, dict[str, list[dict]]]:
    """The layout of the plans and their cell lists in one cell order (the first plan's), after checking
    that all are plans of the same layout over the same cells."""
    (first, p0), *rest = plans.items()
    for label, p in rest:
        if p["layout"] != p0["layout"]:
            names = p0["layout"].get("name"), p["layout"].get("name")
            raise UserError(f"plans '{first}' and '{label}' are of different layouts ({names[0]} and {names[1]}): "
                            "pool plans of one layout")
        if p.get("success_radius") != p0.get("success_radius"):
            raise UserError(f"plans '{first}' and '{label}' have different success radii "
                            f"({p0.get('success_radius')} and {p.get('success_radius')} m)")
    order = [tuple(c["index"]) for c in p0["cells"]]
    cells = {}
    for label, p in plans.items():
        by_index = {tuple(c["index"]): c for c in p["cells"]}
        if sorted(by_index) != sorted(order):
            raise UserError(f"plan '{label}' does not cover the same planning cells as '{first}' "
                            "(another --margin?): pool plans made over the same grid")
        cells[label] = [by_index[i] for i in order]
    return p0["layout"], cells


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)   # the sims' threads fill the cores
    if len(args.plans) < 2:
        raise UserError(f"--plans: pooling needs two plans or more, got {len(args.plans)}")
    if args.walks < 1 or args.runoff_routes < 0 or args.runoff_trials < 1:
        raise UserError(f"--walks and --runoff-trials must be at least 1 and --runoff-routes 0 or more, got "
                        f"{args.walks}, {args.runoff_trials} and {args.runoff_routes}")
    labels = plan_labels(list(args.plans))
    if len(set(labels)) < len(labels):
        raise UserError("--plans: a plan is given twice")
    loaded = {label: load_plan(path) for label, path in zip(labels, args.plans)}
    layout_dict, plans = aligned_cells(loaded)
    first = loaded[labels[0]]
    layout = layout_from_dict(layout_dict, f"plan {args.plans[0]}")
    ckpt = args.ckpt or first["ckpt"]
    agent, meta = load_policy(ckpt)
    success_radius = float(first.get("success_radius", meta.get("success_radius", layout.success_radius)))
    out = Path(args.out)
    stem = Path(args.journal or f"runs/pool_{out.stem}")
    stem.parent.mkdir(parents=True, exist_ok=True)
    if args.resume and not stem.with_name(f"{stem.name}.walks.jsonl").exists():
        raise UserError(f"--resume: no journal at {stem}.walks.jsonl")

    t0 = time.time()
    summary = {label: {"plan": path, "ckpt": loaded[label]["ckpt"], "reached_cells": sum(c["reached"] for c in plans[label])}
               for label, path in zip(labels, args.plans)}
    cells, walks = choose_routes(agent, layout, plans, plans[labels[0]], summary, args.walks, args.runoff_routes,
                                 args.runoff_trials, success_radius, POOL_SEED + args.seed,
                                 POOL_RUNOFF_SEED + args.seed, stem, args.route_score, args.resume)
    wall = time.time() - t0
    n_reached = sum(c["reached"] for c in cells)
    doc = {"env": layout.name, "layout": layout_dict, "ckpt": ckpt, "cells": cells, "reached_cells": n_reached,
           "success_radius": success_radius, "wall_time_s": wall, "pool": summary, "route_trials": walks,
           "args": asdict(args)}
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(doc)))
    png = out.with_suffix(".png")
    plot_plan(layout, cells, png, f"{layout.name}: {n_reached} cells, routes pooled from {len(plans)} plans "
                                  f"({walks['episodes']:,} walks, {wall:.0f} s)")
    print("routes chosen: " + ", ".join(f"{f} {v['chosen_cells']} cells (walks upset {v['walks_upset']:.1%})"
                                        for f, v in summary.items()))
    print(f"{walks['episodes']:,} walks" + (f" and a runoff of {walks['runoff']['episodes']:,}" if "runoff" in walks else "")
          + f" in {wall:.0f} s; {walks['cells_ended_inside_every_walk']} cells ended inside in all their walks "
          f"-> {out}, {png}")


if __name__ == "__main__":
    run_cli(main)
