"""Corrected metrics of saved evaluations, from their episodes alone (no simulation), optionally of their
first K evaluations per cell: a table run at 5 evaluations compared with a 2-evaluation screen on the same
seeds (environment k of a cell has the same reset noise whatever --num-evals was, `episode_seed`).

    python bench/episode_metrics.py --env ant_maze --first-evals 2 --episodes A.npz B.npz

Per file: coverage (filled cells), DEM (m), upset episodes (fell or on its back), the share of episodes
that came within the success radius of their target (arrival), the arrived cells' DEM and the median
arrival step of those that did.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.compare_episodes import KEYS, load_episodes  # noqa: E402
from envs import Layout, UserError, load_layout, run_cli  # noqa: E402
from eval_corrected import corrected_metrics  # noqa: E402

PER_EPISODE = tuple(k for k in KEYS if k != "cells")  # the (U, N[, 2]) arrays, cut along N


@dataclass
class Args:
    episodes: tuple[str, ...]
    """`eval_corrected.py --episodes-out` files"""
    env: str = "ant_trap"
    """the layout they were evaluated on (name or JSON path)"""
    first_evals: int | None = None
    """only each cell's first K evaluations; default: all"""


def episode_metrics(ep: dict[str, np.ndarray], layout: Layout, first_evals: int | None = None) -> dict:
    """`corrected_metrics` of saved episodes (each array (U, N[, 2])), cut to their first `first_evals`
    evaluations, with the count of upset episodes and the median arrival step of those that arrived."""
    n = ep["fell"].shape[1]
    k = n if first_evals is None else int(first_evals)
    if not 1 <= k <= n:
        raise UserError(f"--first-evals must be within 1..{n} (the episodes per cell saved), got {k}")
    res = {name: ep[name][:, :k] for name in PER_EPISODE}
    metrics = corrected_metrics(layout, [tuple(c) for c in ep["cells"].tolist()], res)[0]
    arrival = res["arrival"][res["arrival"] >= 0]
    return {**metrics, "evals": k, "upsets": int((res["fell"] | res["flipped"]).sum()),
            "median_arrival_step": float(np.median(arrival)) if arrival.size else None}


def main() -> None:
    args = tyro.cli(Args)
    layout = load_layout(args.env)
    for path in args.episodes:
        m = episode_metrics(load_episodes(path), layout, args.first_evals)
        share = 100 * m["upsets"] / (m["evaluated_cells"] * m["evals"])
        arrived = "none arrived" if m["median_arrival_step"] is None else (
            f"arrived cells' DEM {m['dem_arrived_cells']:.3f}, median arrival step {m['median_arrival_step']:.0f}")
        print(f"{path} ({m['evals']} evals): coverage {100 * m['coverage']:.2f}% ({m['filled_cells']}), "
              f"DEM {m['dem']:.3f}, upsets {m['upsets']} ({share:.2f}%), arrival {100 * m['arrival_rate']:.2f}%, {arrived}")


if __name__ == "__main__":
    run_cli(main)
