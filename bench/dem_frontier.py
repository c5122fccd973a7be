"""Coverage against DEM: the corrected metrics of a plan's cells kept by how well the planner's walks did.

    python bench/dem_frontier.py --plan results/plan_ant_trap.json --num-evals 50

The table's main row scores every cell the planner mapped. On AntTrap most of the DEM comes from
cells whose routes are too long for the 250-step episode: the ant is still on its way when the
episode ends. Leaving such cells out lowers the DEM and loses the cells that their routes' episodes
filled on the way. This runs the table's episodes once (`route_following.evaluate_routes`, the
evaluator's rule and seeds, so the first row equals the table's), then scores subsets of the cells chosen by
the planner's own walks (`route_trials` in the plan, walked from reset noise the evaluator never
uses): the share of walks that ended inside the cell, and their mean arrival step (a walk that never
arrived counts the episode length). A last row, a what-if and not a score, leaves out the episodes
that fell or ended on the ant's back (each cell's mean over its other episodes): what a policy that
never turned over would give with the same routes. Writes a JSON of the rows and a PNG of coverage
against DEM with the paper's point (`--out`, `--png`). The episodes are journaled (`--journal`; `--resume`),
or read from a saved evaluation of the same plan (`--episodes`, an `eval_corrected.py --episodes-out` file):

    python bench/dem_frontier.py --episodes results/corrected_episodes_ant_trap.npz
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from bench.compare_episodes import plan_episodes
from envs import UserError, run_cli
from envs.validation import check_args
from eval_corrected import METHOD, PAPER_TABLE, corrected_metrics, open_plan, subset_metrics, walked_routes
from route_following import evaluate_routes, routes_from_plan
from policy import atomic_write


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    ckpt: str | None = None
    """default: the plan's"""
    num_evals: int = 50
    seed: int = 0
    inside_shares: tuple[float, ...] = (0.5, 0.75, 1.0)
    """keep the cells whose planner walks ended inside them in at least this share of the walks"""
    arrival_steps: tuple[int, ...] = (200, 150, 100)
    """keep the cells whose planner walks arrived within this many steps on average"""
    aggregate: Literal["mean", "median"] = "mean"
    """per cell, over its episodes: "mean" (the table's) or "median" (QDax's), as `eval_corrected.py --aggregate`"""
    journal: str | None = None
    """default runs/dem_frontier_<env>.journal.jsonl"""
    resume: bool = False
    episodes: str | None = None
    """score the episodes of this `eval_corrected.py --episodes-out` file of the plan instead of running them
    (seconds, not minutes); --num-evals and --seed are then the file's"""
    out: str = "bench/results/dem_frontier.json"
    png: str | None = None
    """default: --out with .png"""


ROW_KEYS = ("coverage", "dem", "filled_cells", "evaluated_cells", "arrived_cells", "dem_arrived_cells", "qd_score")


def subsets(plan: dict, inside_shares, arrival_steps) -> dict[str, np.ndarray]:
    """{label: bool mask over the plan's reached cells} from each cell's planner walks (`route_trials`)."""
    walks = [c["route_trials"] for c in plan["cells"] if c["reached"]]
    share = np.array([w["in_cell"] / w["walks"] for w in walks])
    arrival = np.array([w["arrival"] for w in walks])
    out = {"every mapped cell (the table's row)": np.ones(len(walks), dtype=bool),
           "walks ended inside at least once (walked cells)": walked_routes(plan)}
    for q in inside_shares:
        out[f"walks ended inside >= {q:.0%}"] = share >= q - 1e-9
    for a in arrival_steps:
        out[f"walks arrived by step {a} on average"] = arrival <= a
    return out


def without_upsets(layout, cells: list, res: dict, aggregate: str) -> dict:
    """The what-if metrics: every cell scored on its episodes that neither fell nor ended on the ant's
    back (given to `corrected_metrics` as NaN; a cell with no other episode is left out)."""
    upset = res["fell"] | res["flipped"]
    units = np.flatnonzero(~upset.all(axis=1))
    sub = {k: v[units] for k, v in res.items() if isinstance(v, np.ndarray)}
    sub["objective"] = np.where(upset[units], np.nan, sub["objective"])
    sub["final_xy"] = np.where(upset[units][..., None], np.nan, sub["final_xy"])
    return corrected_metrics(layout, [cells[u] for u in units], sub, aggregate)[0]


def plot(rows: list[dict], paper: tuple, title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in rows:
        ax.plot(r["dem"], 100 * r["coverage"], "o", color="tab:blue")
        ax.annotate(f"{r['subset']} ({r['evaluated_cells']})", (r["dem"], 100 * r["coverage"]), fontsize=7,
                    xytext=(4, 3), textcoords="offset points")
    ax.plot(paper[3], paper[1], "*", color="tab:red", ms=12, label="the paper (Brax), GCRL + Dijkstra")
    ax.set_xlabel("DEM (m)")
    ax.set_ylabel("corrected coverage (%)")
    ax.set_xlim(0, 1.5 * max(max(r["dem"] for r in rows), paper[3]))     # room for the labels
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("plan", "ckpt", "episodes"), outputs=("out", "png", "journal"))
    torch.set_num_threads(1)
    p = open_plan(args.plan, args.ckpt)
    if walked_routes(p.plan) is None:
        raise UserError(f"'{args.plan}' has no planner walks: make it with dijkstra_planner.py --route-trials")
    routes = routes_from_plan(p.plan)
    cells = [r.cell for r in routes]
    if args.episodes:
        res = plan_episodes(args.episodes, cells, args.plan)
        num_evals, seed = res["fell"].shape[1], None     # the file's; it does not record its seed
    else:
        journal = Path(args.journal or f"runs/dem_frontier_{p.layout.name}.journal.jsonl")
        res = evaluate_routes(p.agent, p.layout, routes, args.num_evals, success_radius=p.success_radius,
                              seed=args.seed, journal=journal, resume=args.resume)
        num_evals, seed = args.num_evals, args.seed
    scored = {label: subset_metrics(p.layout, cells, res, keep, args.aggregate)
              for label, keep in subsets(p.plan, args.inside_shares, args.arrival_steps).items()}
    scored["what-if: episodes that fell or turned over left out"] = without_upsets(p.layout, cells, res, args.aggregate)
    rows = [{"subset": label, **{k: m[k] for k in ROW_KEYS}} for label, m in scored.items()]
    for r in rows:
        print(f"{r['subset']:50s} {r['evaluated_cells']:5d} cells  coverage {r['coverage']:.2%}  DEM {r['dem']:.2f}")
    paper = PAPER_TABLE.get(p.layout.name, {}).get(METHOD)
    out = Path(args.out)
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(
        {"plan": args.plan, "ckpt": p.ckpt, "env": p.layout.name, "num_evals": num_evals, "seed": seed,
         "episodes": args.episodes,
         "aggregate": args.aggregate,
         "paper": {"coverage": paper[1] / 100, "dem": paper[3]} if paper else None, "rows": rows}, indent=2) + "\n"))
    png = Path(args.png or out.with_suffix(".png"))
    if paper:
        plot(rows, paper, f"{p.layout.name}: {args.plan}, {num_evals} evaluations per cell, {args.aggregate}", png)
    print(f"-> {out}" + (f", {png}" if paper else ""))


if __name__ == "__main__":
    run_cli(main)
