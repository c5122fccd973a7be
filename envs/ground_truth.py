"""Ground truth for judging a plan, from the geometry alone (the planner never sees it).

A cell is free when its centre keeps `body_radius` clearance from every wall; two 8-neighbouring
free cells are joined when the straight segment between their centres keeps that clearance too.
Reachable = free and connected to the start cell.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from envs.layout import Layout

# The ant's radius, legs included: how close its torso centre gets to a wall face. Measured with
# bench/wall_clearance.py: driven at goals on the face, the shipped policy's torso gets no closer
# than 0.62 / 0.74 m (10th percentile / median of the closest approach), the legs against the
# wall; goals 0.8 m from the face are reached 96% of the time, 0.5 m only 37%, 0.3 m 1%.
# (The torso sphere alone is 0.25 m.)
ANT_BODY_RADIUS = 0.7
# Torso and hips only, the legs folded: the optimistic bound, reported beside the measured one.
SLIM_BODY_RADIUS = 0.4


def wall_clearance(layout: Layout, pts: np.ndarray) -> np.ndarray:
    """Distance (m) from points (n, 2) to the nearest wall surface (negative inside); inf without walls."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    out = np.full(len(pts), np.inf)
    for w in layout.walls:
        a, b = np.asarray(w.start), np.asarray(w.end)
        ab = b - a
        t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(pts - (a + t[:, None] * ab), axis=1) - w.radius)
    for bx in layout.boxes:
        q = np.abs(pts - np.asarray(bx.center)) - np.asarray(bx.half_size)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        out = np.minimum(out, outside + np.minimum(q.max(axis=1), 0.0))
    return out


def hold_point(layout: Layout, cell, clearance: float, margin: float = 0.1, step: float = 0.025) -> np.ndarray:
    """The point (2,) of `cell` nearest its centre that lies at least `clearance` m from every wall
    face and `margin` m inside the cell's edges (searched on a grid of `step` m); the one farthest
    from the walls where no point has that clearance. The centre itself when it is clear."""
    centre = layout.cell_center(cell)
    if wall_clearance(layout, centre)[0] >= clearance:
        return centre
    half = layout.cell_size / 2 - margin
    ahead = [np.arange(0.0, h + 1e-9, step) for h in half]           # the centre's row and column included
    gx, gy = (np.concatenate([-a[:0:-1], a]) for a in ahead)
    pts = centre + np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    clear = wall_clearance(layout, pts)
    ok = clear >= clearance
    if not ok.any():
        return pts[np.argmax(clear)]
    return pts[ok][np.argmin(np.linalg.norm(pts[ok] - centre, axis=1))]


EIGHT_NEIGHBOURS = ((1, 0), (0, 1), (1, 1), (1, -1))


def cell_graph(layout: Layout, body_radius: float = ANT_BODY_RADIUS, margin: int = 2,
               step: float = 0.1, offsets=EIGHT_NEIGHBOURS) -> tuple[np.ndarray, dict]:
    """The walkable graph of archive cells, from the geometry alone.

    Grid = the archive's cells plus `margin` rings outside the bounds (the world does not end at
    the bounds; AntTrap's only exit lies at x < 0; grid position (a, b) is archive cell
    (a - m, b - m)). Returns the grid's cell centres (nx + 2m, ny + 2m, 2), m, and the edges: grid
    position (a, b) -> list of 8-neighbouring grid positions whose centres keep `body_radius` from
    every wall along the straight segment between them, for every free cell (a cell whose centre
    keeps that clearance). `offsets`: the grid offsets (di, dj) that join cells instead of the 8
    neighbours' (each edge is undirected: an offset and its negation are one).
    """
    nx, ny = layout.resolution
    m = int(margin)
    idx = np.stack(np.meshgrid(np.arange(-m, nx + m), np.arange(-m, ny + m), indexing="ij"), -1)
    centers = layout.cell_center(idx)                                  # (nx + 2m, ny + 2m, 2)
    free = (wall_clearance(layout, centers.reshape(-1, 2)) > body_radius).reshape(centers.shape[:2])
    edges: dict = {(int(a), int(b)): [] for a, b in zip(*np.nonzero(free))}
    cells = np.argwhere(free)
    halves = list(dict.fromkeys(max(tuple(d), (-d[0], -d[1])) for d in offsets))   # in the given order
    for d in halves:                                      # each undirected edge once, all cells at a time
        nb = cells + d
        inside = (nb >= 0).all(1) & (nb < free.shape).all(1)
        u, v = cells[inside], nb[inside]
        keep = free[v[:, 0], v[:, 1]]
        u, v = u[keep], v[keep]
        if not len(u):
            continue
        a, b = centers[u[:, 0], u[:, 1]], centers[v[:, 0], v[:, 1]]
        n = max(2, int(np.ceil(np.linalg.norm(b[0] - a[0]) / step)) + 1)
        seg = a[:, None] + np.linspace(0, 1, n)[None, :, None] * (b - a)[:, None]      # (E, n, 2)
        clear = (wall_clearance(layout, seg.reshape(-1, 2)).reshape(len(u), n) > body_radius).all(1)
        for (ua, ub), (va, vb) in zip(u[clear].tolist(), v[clear].tolist()):
            edges[(ua, ub)].append((va, vb))
            edges[(va, vb)].append((ua, ub))
    return centers, edges


def reachable_cells(layout: Layout, body_radius: float = ANT_BODY_RADIUS, margin: int = 2,
                    step: float = 0.1) -> np.ndarray:
    """Boolean (nx, ny): archive cells the ant could reach from the start cell (`cell_graph`; paths
    may pass through the rings outside the bounds, as the planner's may)."""
    nx, ny = layout.resolution
    m = int(margin)
    centers, edges = cell_graph(layout, body_radius, margin, step)
    start = tuple(int(c) + m for c in layout.cell_of(layout.start))
    seen = np.zeros(centers.shape[:2], dtype=bool)
    if start in edges:
        seen[start] = True
        todo = deque([start])
        while todo:
            for v in edges[todo.popleft()]:
                if not seen[v]:
                    seen[v] = True
                    todo.append(v)
    return seen[m:m + nx, m:m + ny]
