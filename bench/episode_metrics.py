"""Corrected metrics of saved evaluations, from their episodes alone (no simulation), optionally of their
first K evaluations per cell: a table run at 5 evaluations compared with a 2-evaluation screen on the same
seeds (environment k of a cell has the same reset noise whatever --num-evals was, `episode_seed`).

    python bench/episode_metrics.py --env ant_maze --first-evals 2 --episodes A.npz B.npz
    python bench/episode_metrics.py --env ant_maze --episodes A.npz --figure runs/evals.png   # against K

Per file: coverage (filled cells), DEM (m), upset episodes (fell or on its back) and the cells they are in,
the what-if of `bench/dem_frontier.py` (each cell scored without its upset episodes), the share of episodes
that came within the success radius of their target (arrival), the arrived cells' DEM and the median
arrival step of those that did. `--figure` draws each file's coverage and DEM against the number of
evaluations per cell, its first K for K = 1, 2, 3, 5, 10, 20, ... up to all, with the mean and the median
(`eval_corrected.py --aggregate`): how far a table at few evaluations is from one at many.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from bench.compare_episodes import KEYS, load_episodes
from bench.dem_frontier import without_upsets
from envs import Layout, UserError, load_layout, run_cli
from envs.validation import check_args
from eval_corrected import METHOD, PAPER_TABLE, corrected_metrics
from policy import atomic_write

PER_EPISODE = tuple(k for k in KEYS if k != "cells")  # the (U, N[, 2]) arrays, cut along N


@dataclass
class Args:
    episodes: tuple[str, ...]
    """`eval_corrected.py --episodes-out` files"""
    env: str = "ant_trap"
    """the layout they were evaluated on (name or JSON path)"""
    first_evals: int | None = None
    """only each cell's first K evaluations; default: all"""
    aggregate: Literal["mean", "median"] = "mean"
    """per cell, over its episodes: "mean" (the table's) or "median" (QDax's), as `eval_corrected.py --aggregate`"""
    figure: str | None = None
    """PNG of coverage and DEM against the evaluations per cell (first K), mean and median, one line per file"""


def first_evals_of(ep: dict[str, np.ndarray], first_evals: int | None = None) -> tuple[list[tuple[int, int]], dict]:
    """The cells of saved episodes and their per-episode arrays (each (U, K[, 2])) cut to the first
    `first_evals` evaluations of each cell (all of them: None)."""
    n = ep["fell"].shape[1]
    k = n if first_evals is None else int(first_evals)
    if not 1 <= k <= n:
        raise UserError(f"--first-evals must be within 1..{n} (the episodes per cell saved), got {k}")
    return [tuple(c) for c in ep["cells"].tolist()], {name: ep[name][:, :k] for name in PER_EPISODE}


def episode_metrics(ep: dict[str, np.ndarray], layout: Layout, first_evals: int | None = None,
                    aggregate: str = "mean") -> dict:
    """`corrected_metrics` of saved episodes (each array (U, N[, 2])), cut to their first `first_evals`
    evaluations, with the count of upset episodes and the median arrival step of those that arrived."""
    cells, res = first_evals_of(ep, first_evals)
    k = res["fell"].shape[1]
    metrics = corrected_metrics(layout, cells, res, aggregate)[0]
    arrival = res["arrival"][res["arrival"] >= 0]
    upset = res["fell"] | res["flipped"]
    return {**metrics, "evals": k, "upsets": int(upset.sum()), "upset_cells": int(upset.any(axis=1).sum()),
            "median_arrival_step": float(np.median(arrival)) if arrival.size else None}


def eval_counts(n: int) -> list[int]:
    """1, 2, 3, 5, 10, 20, 30, ... (steps of 10 from 10), then n itself: the K of the curve, all within 1..n."""
    return sorted({k for k in (1, 2, 3, 5, *range(10, n, 10)) if k < n} | {n})


def plot_curves(curves: dict[str, dict[str, list[dict]]], paper: tuple | None, title: str, path: Path) -> None:
    """Coverage (%) against K per file (colour) and aggregate (mean solid, median dashed), and DEM (m) per file."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (cov, dem) = plt.subplots(1, 2, figsize=(10, 4))
    for i, (name, by_agg) in enumerate(curves.items()):
        for agg, rows in by_agg.items():
            style = dict(color=f"C{i}", ls="-" if agg == "mean" else "--", marker="o", ms=3)
            ks = [r["evals"] for r in rows]
            cov.plot(ks, [100 * r["coverage"] for r in rows], label=f"{name}, {agg}", **style)
            if agg == "mean":       # the DEM is a mean of distances whichever aggregate places the cells
                dem.plot(ks, [r["dem"] for r in rows], label=name, **style)
    if paper:      # (QD-score, coverage %, best, DEM) of the paper's GCRL + Dijkstra row
        cov.axhline(paper[1], color="grey", ls=":", label="the paper (Brax)")
        dem.axhline(paper[3], color="grey", ls=":", label="the paper (Brax)")
    for ax, label in ((cov, "corrected coverage (%)"), (dem, "DEM (m)")):
        ax.set_xscale("log")
        ax.set_xlabel("evaluations per cell (each cell's first K)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    cov.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("episodes", "env"), outputs=("figure",))
    layout = load_layout(args.env)
    curves = {}
    for path in args.episodes:
        ep = load_episodes(path)
        m = episode_metrics(ep, layout, args.first_evals, args.aggregate)
        share = 100 * m["upsets"] / (m["evaluated_cells"] * m["evals"])
        if m["median_arrival_step"] is None:
            arrived = "none arrived"
        else:      # a cell is arrived at in at least half of its episodes: episodes may arrive where no cell does
            cells = "no arrived cells" if m["dem_arrived_cells"] is None else f"arrived cells' DEM {m['dem_arrived_cells']:.3f}"
            arrived = f"{cells}, median arrival step {m['median_arrival_step']:.0f}"
        what_if = without_upsets(layout, *first_evals_of(ep, args.first_evals), args.aggregate)
        print(f"{path} ({m['evals']} evals): coverage {100 * m['coverage']:.2f}% ({m['filled_cells']}), "
              f"DEM {m['dem']:.3f}, upsets {m['upsets']} ({share:.2f}%) in {m['upset_cells']} cells, "
              f"arrival {100 * m['arrival_rate']:.2f}%, {arrived}; what-if, each cell without its upset episodes: "
              f"coverage {100 * what_if['coverage']:.2f}% ({what_if['filled_cells']}), DEM {what_if['dem']:.3f}")
        if args.figure:
            ks = eval_counts(ep["fell"].shape[1])
            curve = curves[Path(path).stem] = {agg: [episode_metrics(ep, layout, k, agg) for k in ks]
                                               for agg in ("mean", "median")}
            for agg, rows in curve.items():
                print(f"  {agg:6s} " + ", ".join(f"{r['evals']}: {100 * r['coverage']:.2f}% / {r['dem']:.3f}" for r in rows))
    if args.figure:
        title = f"{layout.name}: corrected coverage and DEM against the evaluations per cell"
        plot_curves(curves, PAPER_TABLE.get(layout.name, {}).get(METHOD), title, Path(args.figure))
        print(f"-> {args.figure}")

if __name__ == "__main__":
    run_cli(main)
