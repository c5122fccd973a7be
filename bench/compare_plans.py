"""Two plans of one layout side by side: how long their routes are, and which cells each reaches.

    python bench/compare_plans.py --plans runs/cand/sf_plan_seed0.json runs/cand/sf_plan_seed1.json --evals 2
    python bench/compare_plans.py --plans P --radii 0 2.2        # also the ground truth's path lengths

For each plan: how many of its routes are at most L m long (from the start, as followed:
`route_following.route_legs`) and their mean number of waypoints. With two plans and `--evals N`,
every route of both is followed N times (`route_following.evaluate_routes`, the evaluator's rule),
and the cells one plan reaches in more of its N episodes than the other are counted, split by the
side of the layout's start they lie on (y below or above it: on AntTrap the two ways out of the U).
`--radii` counts the cells within L m of the start on the ground-truth graph (`envs.ground_truth.cell_graph`:
cell centres and straight edges keeping the ant's radius from every wall) when each cell is joined
to its 8 neighbours (0) or to the cells `neighbour_offsets` adds within R m.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import torch
import tyro

from envs import Layout, run_cli
from envs.ground_truth import cell_graph
from envs.validation import check_args
from eval_corrected import open_plan
from planner.probes import NEIGHBOURS
from route_following import evaluate_routes, route_legs, routes_from_plan


@dataclass
class Args:
    plans: tuple[str, ...] = ("results/plan_ant_trap.json",)
    evals: int = 0
    """episodes per route for the cell-by-cell comparison of two plans (0: no comparison)"""
    lengths: tuple[float, ...] = (14, 16, 18, 20, 22)
    """route lengths (m) to count up to"""
    radii: tuple[float, ...] = ()
    """neighbour radii (m) of the ground-truth counts (0: the 8 neighbours)"""
    ckpt: str | None = None


def neighbour_offsets(cell_size, radius: float = 0.0) -> list[tuple[int, int]]:
    """Grid offsets (di, dj) a cell is joined to: its 8 neighbours and, with `radius` > 0 (m), every
    cell whose centre lies within `radius` of its own with no other cell's centre between (di, dj
    coprime), cells of `cell_size` (2,) m."""
    out = list(NEIGHBOURS)
    sx, sy = (float(c) for c in cell_size)
    ki, kj = int(radius // sx), int(radius // sy)
    for di in range(-ki, ki + 1):
        for dj in range(-kj, kj + 1):
            if (max(abs(di), abs(dj)) > 1 and np.gcd(di, dj) == 1
                    and np.hypot(di * sx, dj * sy) <= radius + 1e-9):
                out.append((di, dj))
    return out


def ground_truth_lengths(layout: Layout, radius: float, margin: int = 2) -> np.ndarray:
    """Shortest path lengths (nx, ny), m, from the start to every archive cell on the ground-truth
    graph (`envs.ground_truth.cell_graph`) joined by `neighbour_offsets(radius)`, inf where
    unreachable; the start cell's edges are measured from the start itself, as the planner's are."""
    nx, ny = layout.resolution
    centers, edges = cell_graph(layout, margin=margin, offsets=neighbour_offsets(layout.cell_size, radius))
    start = tuple(int(c) + margin for c in layout.cell_of(layout.start))
    dist = np.full(centers.shape[:2], np.inf)
    if start in edges:
        dist[start] = 0.0
    heap = [(0.0, start)] if start in edges else []
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        src = np.asarray(layout.start, dtype=float) if u == start else centers[u]
        for v in edges[u]:
            w = d + float(np.linalg.norm(centers[v] - src))
            if w < dist[v]:
                dist[v] = w
                heapq.heappush(heap, (w, v))
    return dist[margin:margin + nx, margin:margin + ny]


def main() -> None:
    args = check_args(tyro.cli(Args))
    torch.set_num_threads(1)
    opened = [open_plan(p, args.ckpt) for p in args.plans]
    layout = opened[0].layout
    per_plan = []
    for path, op in zip(args.plans, opened):
        routes = routes_from_plan(op.plan)
        length = np.array([route_legs(layout.start, r.waypoints).sum() for r in routes])
        counts = ", ".join(f"<= {L:g} m: {int((length <= L).sum())}" for L in args.lengths)
        print(f"{path}: {len(routes)} routes; {counts}; "
              f"{np.mean([len(r.waypoints) for r in routes]):.1f} waypoints on average")
        per_plan.append(routes)
    for r in args.radii:
        d = ground_truth_lengths(layout, r)
        counts = ", ".join(f"<= {L:g} m: {int((d <= L).sum())}" for L in args.lengths)
        print(f"ground truth, neighbour radius {r:g} m: {counts}")
    if args.evals > 0 and len(opened) == 2:
        reached = []
        for op, routes in zip(opened, per_plan):
            res = evaluate_routes(op.agent, layout, routes, args.evals, success_radius=op.success_radius)
            reached.append({r.cell: int((res["arrival"][i] > 0).sum()) for i, r in enumerate(routes)})
        common = sorted(set(reached[0]) & set(reached[1]))
        start_row = int(layout.cell_of(layout.start)[1])
        for a, b in ((0, 1), (1, 0)):
            better = [c for c in common if reached[a][c] > reached[b][c]]
            below = sum(c[1] < start_row for c in better)
            print(f"better in {args.plans[a]}: {len(better)} cells ({below} below the start's row, "
                  f"{len(better) - below} at or above it)")


if __name__ == "__main__":
    run_cli(main)
