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


def reachable_cells(layout: Layout, body_radius: float = ANT_BODY_RADIUS, margin: int = 2,
                    step: float = 0.1) -> np.ndarray:
    """Boolean (nx, ny): archive cells the ant could reach from the start cell.

    Paths may pass through `margin` rings of cells outside the archive bounds, as the planner's
    may (the world does not end at the bounds; AntTrap's only exit lies at x < 0).
    """
    nx, ny = layout.resolution
    m = int(margin)
    idx = np.stack(np.meshgrid(np.arange(-m, nx + m), np.arange(-m, ny + m), indexing="ij"), -1)
    centers = layout.cell_center(idx)                                  # (nx + 2m, ny + 2m, 2)
    free = (wall_clearance(layout, centers.reshape(-1, 2)) > body_radius).reshape(centers.shape[:2])
    start = tuple(int(c) + m for c in layout.cell_of(layout.start))
    seen = np.zeros(free.shape, dtype=bool)
    if free[start]:
        seen[start] = True
        todo = deque([start])
        while todo:
            u = todo.popleft()
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    v = (u[0] + di, u[1] + dj)
                    if ((di, dj) == (0, 0) or not (0 <= v[0] < free.shape[0] and 0 <= v[1] < free.shape[1])
                            or seen[v] or not free[v]):
                        continue
                    a, b = centers[u], centers[v]
                    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
                    seg = a + np.linspace(0, 1, n)[:, None] * (b - a)
                    if (wall_clearance(layout, seg) > body_radius).all():
                        seen[v] = True
                        todo.append(v)
    return seen[m:m + nx, m:m + ny]
