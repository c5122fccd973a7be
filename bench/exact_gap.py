"""How far the parallel planner's distances are from exact Dijkstra's, and the probes behind them.

    python bench/exact_gap.py [--layout ant_trap] [--modes async exact]

Maps the layout in each mode with the planner's defaults (`dijkstra_planner.Args`, the shipped
policy, the same start state) and journals every probe. An edge's cost is a random draw (its
probe's three trials, from the state its source cell was reached in, with their slowness and wall
contacts), and a cell's distance is the least over the probes that came into it. Per cell reached by
every mode: its distance, the probes that came into it and those that succeeded, compared with the
exact mode's. Prints the cells binned by how much shorter the mode's distance is, with the probes
each mode spent on them, and writes bench/results/exact_gap_<layout>.json: whether the async mode's
distances are shorter than exact ones, and whether its extra probes explain it.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from bench import ROOT
import dijkstra_planner as dp
from envs import AntGoalSims, load_layout
from planner.edge_costs import EdgeCosts
from policy import atomic_write, load_policy


def incoming_probes(journal: Path, layout) -> tuple[np.ndarray, np.ndarray]:
    """Probes (nx, ny) that came into each archive cell, and those of them that succeeded."""
    nx, ny = layout.resolution
    tried, passed = np.zeros((nx, ny), dtype=int), np.zeros((nx, ny), dtype=int)
    for line in journal.read_text().splitlines():
        j = json.loads(line)
        i, k = j["dst"]
        if 0 <= i < nx and 0 <= k < ny:
            tried[i, k] += 1
            passed[i, k] += bool(j["success"])
    return tried, passed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", default="ant_trap")
    ap.add_argument("--ckpt", default=str(ROOT / "results" / "policy.safetensors"))
    ap.add_argument("--modes", nargs="+", default=["async", "exact"])
    ap.add_argument("--out", default=None, help="default bench/results/exact_gap_<layout>.json")
    a = ap.parse_args()
    if "exact" not in a.modes:
        ap.error("--modes must include exact, the reference")
    torch.set_num_threads(1)
    agent, _ = load_policy(a.ckpt)
    cfg = dp.Args()
    layout = load_layout(a.layout)
    sims = AntGoalSims(layout, 1)
    sims.seed([cfg.seed])
    sims.reset()
    start = sims.get_state()[0]
    dist, tried, passed = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in a.modes:
            runner = dp.ProbeRunner.from_args(agent, layout, cfg)
            journal = Path(tmp) / f"{mode}.jsonl"
            costs = EdgeCosts(layout, edge_speed=cfg.edge_speed, contact_cost=cfg.contact_cost, step_dt=runner.sims.dt)
            res = dp.plan(layout, runner, start, costs=costs, mode=mode, band=cfg.band, margin=cfg.margin,
                          journal_path=journal, label=f" {mode}")
            runner.close()
            dist[mode] = dp.archive_view(res, layout)[0]
            tried[mode], passed[mode] = incoming_probes(journal, layout)
    both = np.logical_and.reduce([np.isfinite(d) for d in dist.values()])
    both[tuple(layout.cell_of(layout.start))] = False          # distance 0 in every mode
    ref = dist["exact"][both]
    out = {"layout": a.layout, "ckpt": Path(a.ckpt).name, "cells_reached_by_all": int(both.sum()), "modes": {}}
    for mode in a.modes:
        rel = dist[mode][both] / ref - 1.0
        diff = dist[mode][both] - ref
        row = {"probes_into_archive_cells": int(tried[mode].sum()), "mean_rel_diff_vs_exact": float(rel.mean()),
               "mean_abs_diff_m": float(np.abs(diff).mean()), "max_abs_diff_m": float(np.abs(diff).max()),
               "probes_into_a_cell": float(tried[mode][both].mean()),
               "successful_probes_into_a_cell": float(passed[mode][both].mean())}
        if mode != "exact":
            # cells binned by how much shorter this mode found them, with both modes' incoming probes
            edges = [-np.inf, -0.2, -0.05, 0.05, np.inf]
            row["bins"] = []
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = (rel >= lo) & (rel < hi)
                row["bins"].append({"rel_diff": [lo, hi], "cells": int(sel.sum()),
                                    "probes_in": float(tried[mode][both][sel].mean()) if sel.any() else None,
                                    "probes_in_exact": float(tried["exact"][both][sel].mean()) if sel.any() else None,
                                    "passed_in": float(passed[mode][both][sel].mean()) if sel.any() else None,
                                    "passed_in_exact": float(passed["exact"][both][sel].mean()) if sel.any() else None})
            row["corr_log_probe_ratio_rel_diff"] = float(np.corrcoef(
                np.log(tried[mode][both] / np.maximum(tried["exact"][both], 1)), rel)[0, 1])
        out["modes"][mode] = row
        print(f"{mode}: {row['probes_into_archive_cells']} probes into archive cells, {row['probes_into_a_cell']:.2f} into a cell "
              f"({row['successful_probes_into_a_cell']:.2f} succeeded), distance {100 * row['mean_rel_diff_vs_exact']:+.1f}% "
              f"against exact (mean abs. {row['mean_abs_diff_m']:.2f} m, max {row['max_abs_diff_m']:.2f} m)")
        for b in row.get("bins", []):
            print(f"  rel. diff {b['rel_diff']}: {b['cells']} cells, probes in {b['probes_in']} (exact {b['probes_in_exact']}), "
                  f"succeeded {b['passed_in']} (exact {b['passed_in_exact']})")
    path = Path(a.out or ROOT / "bench" / "results" / f"exact_gap_{a.layout}.json")
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {path}")


if __name__ == "__main__":
    main()
