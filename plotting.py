"""Pictures of layouts, plans and corrected archives (matplotlib, written atomically as PNG).

    draw_layout(ax, layout)                               # walls and archive bounds, in metres
    plot_plan(layout, cells, "plan.png", "title")         # a plan's distances and tree
    plot_heatmaps(layout, archive, dem_grid, folder, tag)  # the corrected archive and its DEM
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from envs import Layout
from policy import atomic_write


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
    """The plan's cells (`dijkstra_planner.plan_to_json`) coloured by their distance (m), its tree in white."""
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


def plot_heatmaps(layout: Layout, archive, dem_grid: np.ndarray, folder: Path, tag: str) -> list[Path]:
    """`folder`/corrected_archive_<tag>.png and corrected_dem_<tag>.png: the archive's objectives and the
    per-cell descriptor error (nx, ny) in m; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ribs.visualize import grid_archive_heatmap
    paths = []
    for kind in ("archive", "dem"):
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        if kind == "archive":
            grid_archive_heatmap(archive, ax=ax, cmap="viridis")
            ax.set_title(f"{layout.name}: corrected archive (objective)", fontsize=9)
        else:
            im = ax.imshow(dem_grid.T, origin="lower", cmap="magma",
                           extent=(layout.low[0], layout.high[0], layout.low[1], layout.high[1]))
            fig.colorbar(im, ax=ax, label="descriptor error (m)")
            ax.set_title(f"{layout.name}: per-cell descriptor error", fontsize=9)
        draw_layout(ax, layout)
        ax.set_xlim(layout.low[0], layout.high[0])
        ax.set_ylim(layout.low[1], layout.high[1])
        ax.set_aspect("auto")
        p = folder / f"corrected_{kind}_{tag}.png"
        atomic_write(p, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        paths.append(p)
    return paths
