"""ASCII / 0-1 maze maps (Gymnasium-Robotics' convention) to the project's layout format.

A map is a `.txt` file of equal-length rows of `1` (wall block), `0` (free), one `S` (start) and
optionally one `G` (target of the task reward), with an optional first line `# cell_size: 4`
(metres, default 4). With H rows and cell size s, block (row i, column j) occupies
x in [j*s, (j+1)*s], y in [(H-1-i)*s, (H-i)*s]: row 0 at the top, the map's lower-left corner at
the origin. The ant starts at the centre of the `S` block. Wall blocks become boxes 1 m high (as
high as QDax's capsule walls); runs of blocks along a row are merged into one box.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

from envs.layout import MAX_ARCHIVE_CELLS, Layout, LayoutError, layout_from_dict
from envs.validation import Range, read_text

WALL_HEIGHT = 1.0
MAX_MAP_BLOCKS = 200              # rows, and blocks per row
CELL_SIZES = Range(0.1, 100.0)    # m: a block's side


def parse_map(text: str, where: str = "map") -> tuple[list[str], float]:
    """Rows of the map and its cell size (m); every problem is a LayoutError naming the line."""
    cell_size = 4.0
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            # a header is a header whatever its value: "# cell_size: -4" is refused, not read as a comment
            m = re.match(r"#\s*cell_size\b\s*(.*)$", s, re.IGNORECASE)
            if m:
                value = re.sub(r"^[:=]\s*", "", m.group(1)).strip()
                try:
                    cell_size = float(value)
                except ValueError:
                    cell_size = math.nan
                if not CELL_SIZES.accepts(cell_size):
                    raise LayoutError(f"{where}: line {n}: cell_size must be a number of metres "
                                      f"{CELL_SIZES.describe()} (as in '# cell_size: 4'), got {value!r}")
            continue
        s = s.replace(" ", "").replace(",", "")
        bad = set(s) - set("01SG")
        if bad:
            raise LayoutError(f"{where}: line {n}: unknown character(s) {''.join(sorted(bad))!r}; "
                              "use 1 (wall), 0 (free), S (start), G (goal)")
        rows.append(s)
        if len(rows) > MAX_MAP_BLOCKS or len(s) > MAX_MAP_BLOCKS:
            raise LayoutError(f"{where}: line {n}: a map has at most {MAX_MAP_BLOCKS} rows of at most "
                              f"{MAX_MAP_BLOCKS} blocks")
    if not rows:
        raise LayoutError(f"{where}: the map has no rows")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise LayoutError(f"{where}: ragged rows: all rows must have the same length, found lengths {sorted(widths)}")
    starts = sum(r.count("S") for r in rows)
    if starts != 1:
        raise LayoutError(f"{where}: the map needs exactly one start 'S', found {starts}")
    if sum(r.count("G") for r in rows) > 1:
        raise LayoutError(f"{where}: at most one goal 'G' is allowed")
    return rows, cell_size


def map_to_layout_dict(rows: list[str], cell_size: float, name: str, archive_cell: float = 1.0,
                       episode_length: int | None = None) -> dict:
    H, W = len(rows), len(rows[0])
    s = cell_size

    def center(i, j):
        return [(j + 0.5) * s, (H - 1 - i + 0.5) * s]

    boxes = []
    for i, row in enumerate(rows):
        j = 0
        while j < W:
            if row[j] == "1":
                k = j
                while k + 1 < W and row[k + 1] == "1":
                    k += 1
                boxes.append({"center": [(j + k + 1) * s / 2, (H - 1 - i + 0.5) * s],
                              "half_size": [(k - j + 1) * s / 2, s / 2], "height": WALL_HEIGHT})
                j = k + 1
            else:
                j += 1
    start = next(center(i, r.index("S")) for i, r in enumerate(rows) if "S" in r)
    goal = next((center(i, r.index("G")) for i, r in enumerate(rows) if "G" in r), None)
    res = [max(1, round(W * s / archive_cell)), max(1, round(H * s / archive_cell))]
    if res[0] * res[1] > MAX_ARCHIVE_CELLS:
        raise LayoutError(f"{name}: a {W}x{H} map of {s:g} m blocks needs a {res[0]}x{res[1]} archive at "
                          f"{archive_cell:g} m cells, over the {MAX_ARCHIVE_CELLS} cells we plan in reasonable "
                          "time; use a smaller map or cell_size")
    diag = math.hypot(W * s, H * s)
    d = {
        "name": name, "description": f"imported {W}x{H} block map, {s:g} m blocks",
        "walls": [], "boxes": boxes, "start": start,
        "bounds": {"low": [0.0, 0.0], "high": [W * s, H * s]}, "resolution": res,
        # time to walk through every free block at 0.5 m/s: enough for the longest corridor
        "episode_length": episode_length or max(250, int(sum(len(r) - r.count("1")
                                                             for r in rows) * s / 0.5 / 0.05)),
        "healthy_z": [0.2, 5.0],
        "task_reward": {"kind": "distance_to_target", "target": goal} if goal else {"kind": "forward_velocity"},
        # distance tasks: the largest distance in the map, so objective + offset x length >= 0 (as QDax's 40.32)
        "reward_offset": round(diag, 2) if goal else 3.38,
        "success_radius": 0.5,
    }
    return d


def load_ascii_layout(path: str | Path) -> Layout:
    path = Path(path)
    rows, s = parse_map(read_text(path, "map file", LayoutError), path.name)
    return layout_from_dict(map_to_layout_dict(rows, s, path.stem), where=path.name)
