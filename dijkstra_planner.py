"""Map an archive with Dijkstra's algorithm, probing edges with batched rollouts of one policy.

    python dijkstra_planner.py --ckpt results/policy.safetensors --env ant_trap
    python dijkstra_planner.py --env ant_maze --mode exact        # one node popped at a time

The graph is the layout's archive grid, each cell joined to its 8 neighbours with the Euclidean
distance between cell centres as edge weight; the source is the start cell. No walls are given:
an edge exists only if a probe succeeds. A probe restores the simulator state saved when the
current cell was reached, sets the goal to the neighbour's centre and rolls the policy out for at
most `probe_steps`; it succeeds if the torso comes within `success_radius` of the centre. A probe
that improves the neighbour's distance stores its end state as the neighbour's saved state.

Frontier mode (default) pops every node within `band` metres of the minimum distance at once, so
that hundreds of probes run together in the vector env; `--mode exact` pops one node at a time.
Probe results are journaled (runs/plan_<env>.journal.jsonl); `--resume` replays them and goes on.
"""
from __future__ import annotations

import base64
import heapq
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro
from tqdm import tqdm

from envs import AntGoalSims, Layout, UserError, load_layout, run_cli
from policy import atomic_write, load_policy

NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    """policy checkpoint written by ppo_goal.py"""
    env: str = "ant_trap"
    """layout name (ant_trap, ant_maze, ...) or a layout .json path"""
    out: str | None = None
    """plan JSON; default results/plan_<env>.json (a PNG is written beside it)"""
    mode: Literal["frontier", "exact"] = "frontier"
    band: float = 1.0
    """frontier mode: pop every node within this many metres of the smallest tentative distance"""
    margin: int = 2
    """planning cells added outside the archive bounds on every side: the world goes on past the
    bounds (descriptors are clipped), and the trap's only exit lies at x < 0"""
    probe_steps: int = 100
    """T: steps (0.05 s each) a probe may take"""
    success_radius: float = 0.3
    """epsilon (m). 0.3 rather than the policy's training radius 0.5: with 0.5 a cell whose centre lies
    inside a wall still counts as reached from beside it, and plans hug walls (measured on AntTrap:
    48% of evaluation episodes ended stuck on a wall at 0.5, 4% at 0.3)"""
    batch: int = 256
    """sims stepped together"""
    nthread: int = 2
    seed: int = 0
    """seed of the start state's reset noise"""
    resume: bool = False
    """replay the journal of an interrupted run and continue it"""
    journal: str | None = None
    """probe journal; default runs/plan_<env>.journal.jsonl"""


@dataclass
class Probe:
    src: tuple[int, int]
    dst: tuple[int, int]
    success: bool = False
    steps: int = 0
    end_state: np.ndarray | None = None


def _encode(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.float64).tobytes()).decode()


def _decode(s: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=np.float64).copy()


class ProbeRunner:
    """Runs probes in `batch` sims; a slot whose probe ends takes the next probe at once."""

    def __init__(self, agent, layout: Layout, probe_steps: int, success_radius: float, batch: int, nthread: int):
        self.agent, self.layout, self.probe_steps = agent, layout, probe_steps
        self.sims = AntGoalSims(layout, batch, success_radius=success_radius,
                                max_episode_steps=10**9, nthread=nthread)
        self.env_steps = 0

    def run(self, probes: list[Probe], states: dict) -> None:
        """Fill in success, steps and end_state of each probe; `states[cell]` is the saved state (state_size,)."""
        sims, queue = self.sims, list(range(len(probes)))[::-1]
        slot_probe = np.full(sims.num, -1)
        slot_t = np.zeros(sims.num, dtype=int)

        def load(slot):
            k = queue.pop()
            p = probes[k]
            sims.set_state(states[p.src], [slot])
            sims.set_goal(self.layout.cell_center(p.dst), [slot])
            slot_probe[slot], slot_t[slot] = k, 0

        for slot in range(min(sims.num, len(queue))):
            load(slot)
        while (slot_probe >= 0).any():
            active = np.flatnonzero(slot_probe >= 0)
            _, _, term, _, info = sims.step(self.agent.act(sims.observe(active)), active)
            self.env_steps += len(active)
            slot_t[active] += 1
            ended = info["success"] | term | (slot_t[active] >= self.probe_steps)
            for r in np.flatnonzero(ended):
                slot = active[r]
                p = probes[slot_probe[slot]]
                p.success, p.steps = bool(info["success"][r]), int(slot_t[slot])
                if p.success:
                    p.end_state = sims.get_state([slot])[0]
                slot_probe[slot] = -1
                if queue:
                    load(slot)

    def close(self):
        self.sims.close()


def plan(layout: Layout, runner: ProbeRunner, start_state: np.ndarray, *, mode: str = "frontier",
         band: float = 1.0, margin: int = 0, journal_path: Path | None = None, resume: bool = False,
         progress: bool = True) -> dict:
    """Dijkstra from the start cell over the archive grid grown by `margin` cells on every side.

    Cells are archive indices (i, j); margin cells have indices below 0 or from nx on. Returns
    `dist` (nx + 2m, ny + 2m) and `parent` (nx + 2m, ny + 2m, 2) indexed by (i + m, j + m),
    the margin m, and probe counts.
    """
    nx, ny = layout.resolution
    m = int(margin)
    start = tuple(int(c) for c in layout.cell_of(layout.start))
    dist = np.full((nx + 2 * m, ny + 2 * m), np.inf)
    parent = np.full((nx + 2 * m, ny + 2 * m, 2), -(10**6), dtype=int)
    settled = np.zeros((nx + 2 * m, ny + 2 * m), dtype=bool)

    def at(c):
        return c[0] + m, c[1] + m

    states = {start: start_state}
    dist[at(start)] = 0.0
    heap = [(0.0, start)]

    known: dict[tuple, Probe] = {}
    if resume and journal_path is not None and journal_path.exists():
        for line in journal_path.read_text().splitlines():
            try:
                j = json.loads(line)
            except json.JSONDecodeError:     # a line cut short by the kill
                continue
            p = Probe(tuple(j["src"]), tuple(j["dst"]), j["success"], j["steps"],
                      _decode(j["state"]) if j["success"] else None)
            known[(p.src, p.dst)] = p
    journal = open(journal_path, "a" if resume else "w") if journal_path is not None else None

    probes_run = probes_replayed = 0
    t0 = time.time()
    bar = tqdm(total=nx * ny, unit="cell", desc=f"plan {layout.name}", disable=not progress, dynamic_ncols=True)
    try:
        while heap:
            d_min = heap[0][0]
            popped = []
            while heap and (not popped or (mode == "frontier" and heap[0][0] <= d_min + band)):
                d, u = heapq.heappop(heap)
                if settled[at(u)] or d > dist[at(u)]:
                    continue
                settled[at(u)] = True
                popped.append(u)
            if not popped:
                continue
            todo, fresh = [], []
            for u in popped:
                for di, dj in NEIGHBOURS:
                    v = (u[0] + di, u[1] + dj)
                    if -m <= v[0] < nx + m and -m <= v[1] < ny + m and not settled[at(v)]:
                        p = known.get((u, v))
                        if p is None:
                            p = Probe(u, v)
                            fresh.append(p)
                        todo.append(p)
            runner.run(fresh, states)
            probes_run += len(fresh)
            probes_replayed += len(todo) - len(fresh)
            if journal is not None and fresh:
                for p in fresh:
                    journal.write(json.dumps({"src": p.src, "dst": p.dst, "success": p.success, "steps": p.steps,
                                              "state": _encode(p.end_state) if p.success else None}) + "\n")
                journal.flush()
            for p in todo:     # relax in a fixed order so that a replay yields the same plan
                if not p.success:
                    continue
                w = float(np.linalg.norm(layout.cell_center(p.dst) - layout.cell_center(p.src)))
                nd = dist[at(p.src)] + w
                if nd < dist[at(p.dst)] - 1e-12:
                    dist[at(p.dst)], parent[at(p.dst)] = nd, p.src
                    states[p.dst] = p.end_state
                    heapq.heappush(heap, (nd, p.dst))
            bar.update(sum(0 <= u[0] < nx and 0 <= u[1] < ny for u in popped))
            bar.set_postfix(probes=probes_run, probes_s=f"{probes_run / max(time.time() - t0, 1e-9):.0f}")
    finally:
        bar.close()
        if journal is not None:
            journal.close()
    return {"dist": dist, "parent": parent, "margin": m, "start": start, "probes": probes_run + probes_replayed,
            "probes_run": probes_run, "probes_replayed": probes_replayed}


def archive_view(result: dict, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """dist (nx, ny) and parent (nx, ny, 2) of the archive cells alone."""
    m, (nx, ny) = result["margin"], layout.resolution
    return result["dist"][m:m + nx, m:m + ny], result["parent"][m:m + nx, m:m + ny]


def tree_path(layout: Layout, result: dict, cell) -> list[list[float]]:
    """Cell centres (m) from the start cell to `cell` along the shortest-path tree."""
    m, path, c = result["margin"], [], tuple(cell)
    while c[0] > -(10**6):
        path.append(layout.cell_center(c).tolist())
        c = tuple(result["parent"][c[0] + m, c[1] + m])
    return path[::-1]


def plan_to_json(layout: Layout, result: dict) -> list[dict]:
    nx, ny = layout.resolution
    dist, parent = archive_view(result, layout)
    cells = []
    for i in range(nx):
        for j in range(ny):
            reached = bool(np.isfinite(dist[i, j]))
            par = parent[i, j]
            cells.append({"index": [i, j], "center": layout.cell_center((i, j)).tolist(), "reached": reached,
                          "dist": float(dist[i, j]) if reached else None,
                          "parent": [int(par[0]), int(par[1])] if reached and par[0] > -(10**6) else None,
                          "path": tree_path(layout, result, (i, j)) if reached else []})
    return cells


def draw_layout(ax, layout: Layout) -> None:
    """Walls (capsules as thick segments, boxes as rectangles) and the archive bounds, in metres."""
    import matplotlib.patches as mpatches
    lo, hi = np.asarray(layout.low), np.asarray(layout.high)
    ax.add_patch(mpatches.Rectangle(lo, *(hi - lo), fill=False, ls="--", lw=0.8, ec="grey"))
    for w in layout.walls:
        a, b = np.asarray(w.start), np.asarray(w.end)
        v = b - a
        n = np.array([-v[1], v[0]]) / (np.linalg.norm(v) + 1e-12) * w.radius
        corners = np.array([a + n, b + n, b - n, a - n])
        ax.fill(corners[:, 0], corners[:, 1], color="dimgray", zorder=3)
        for c in (a, b):
            ax.add_patch(mpatches.Circle(c, w.radius, color="dimgray", zorder=3))
    for b in layout.boxes:
        ax.add_patch(mpatches.Rectangle(np.asarray(b.center) - b.half_size, 2 * b.half_size[0],
                                        2 * b.half_size[1], color="dimgray", zorder=3))
    ax.set_xlim(lo[0] - 1, hi[0] + 1)
    ax.set_ylim(lo[1] - 1, hi[1] + 1)
    ax.set_aspect("equal")


def plot_plan(layout: Layout, cells: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    nx, ny = layout.resolution
    grid = np.full((ny, nx), np.nan)
    for c in cells:
        if c["reached"]:
            grid[c["index"][1], c["index"][0]] = c["dist"]
    fig, ax = plt.subplots(figsize=(7, 7 * (layout.high[1] - layout.low[1] + 2) / (layout.high[0] - layout.low[0] + 2)
                                    + 0.8))
    im = ax.imshow(grid, origin="lower", extent=(layout.low[0], layout.high[0], layout.low[1], layout.high[1]),
                   cmap="viridis", alpha=0.8, zorder=1)
    for c in cells:
        if c["reached"] and c["parent"] is not None:
            a, b = layout.cell_center(c["parent"]), np.asarray(c["center"])
            ax.plot([a[0], b[0]], [a[1], b[1]], color="white", lw=0.6, zorder=2)
    draw_layout(ax, layout)
    ax.plot(*layout.start, marker="*", color="red", ms=12, zorder=4)
    fig.colorbar(im, ax=ax, fraction=0.04, label="shortest-path distance (m)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    layout = load_layout(args.env)
    if args.probe_steps < 1 or args.batch < 1 or args.band < 0:
        raise UserError("--probe-steps and --batch must be positive and --band non-negative")
    agent, _ = load_policy(args.ckpt)
    if args.success_radius <= 0:
        raise UserError("--success-radius must be positive")
    success_radius = float(args.success_radius)
    out = Path(args.out or f"results/plan_{layout.name}.json")
    journal = Path(args.journal or f"runs/plan_{layout.name}.journal.jsonl")
    journal.parent.mkdir(parents=True, exist_ok=True)
    if args.resume and not journal.exists():
        raise UserError(f"--resume: no journal at {journal}")

    start_sims = AntGoalSims(layout, 1)
    start_sims.seed([args.seed])
    start_sims.reset()
    start_state = start_sims.get_state()[0]

    runner = ProbeRunner(agent, layout, args.probe_steps, success_radius, args.batch, args.nthread)
    t0 = time.time()
    try:
        result = plan(layout, runner, start_state, mode=args.mode, band=args.band, margin=args.margin,
                      journal_path=journal,
                      resume=args.resume)
    finally:
        runner.close()
    wall = time.time() - t0
    cells = plan_to_json(layout, result)
    n_reached = sum(c["reached"] for c in cells)
    doc = {"env": layout.name, "layout": layout.to_dict(), "ckpt": args.ckpt, "cells": cells,
           "probes": result["probes"], "env_steps": runner.env_steps, "wall_time_s": wall,
           "reached_cells": n_reached, "success_radius": success_radius, "args": asdict(args)}
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(doc)))
    png = out.with_suffix(".png")
    plot_plan(layout, cells, png, f"{layout.name}: {n_reached}/{len(cells)} cells reached "
                                  f"({args.mode}, {result['probes']} probes, {wall:.0f} s)")
    print(f"{layout.name}: reached {n_reached}/{len(cells)} cells with {result['probes']} probes "
          f"({runner.env_steps:,} env steps) in {wall:.0f} s -> {out}, {png}")


if __name__ == "__main__":
    run_cli(main)
