"""Seeded random mazes (recursive backtracker) written as layout JSON.

    python -m envs.generate --seed 3 --size 6x6 --cell 4          # envs/layouts/generated/maze_6x6_s3.json

A maze of R x C rooms becomes a (2R+1) x (2C+1) block map (rooms and the openings between them
free, the rest wall), start in the lower-left room and goal in the upper-right one; archive
bounds, resolution (about 1 m cells) and episode length follow from the maze size.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from envs.ascii_maze import map_to_layout_dict
from envs.errors import UserError, run_cli
from envs.layout import LAYOUT_DIR, layout_from_dict
from envs.validation import check_args


def maze_rows(rooms_y: int, rooms_x: int, seed: int) -> list[str]:
    """Block map rows (top row first) of a perfect maze of rooms_y x rooms_x rooms."""
    rng = np.random.default_rng(seed)
    H, W = 2 * rooms_y + 1, 2 * rooms_x + 1
    grid = np.ones((H, W), dtype=int)
    seen = np.zeros((rooms_y, rooms_x), dtype=bool)
    stack = [(rooms_y - 1, 0)]            # lower-left room (row index counts from the top)
    seen[stack[0]] = True
    grid[2 * stack[0][0] + 1, 1] = 0
    while stack:
        r, c = stack[-1]
        nbrs = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= r + dr < rooms_y and 0 <= c + dc < rooms_x and not seen[r + dr, c + dc]]
        if not nbrs:
            stack.pop()
            continue
        nr, nc = nbrs[rng.integers(len(nbrs))]
        grid[2 * nr + 1, 2 * nc + 1] = 0
        grid[r + nr + 1, c + nc + 1] = 0          # the opening between the two rooms
        seen[nr, nc] = True
        stack.append((nr, nc))
    rows = ["".join(map(str, row)) for row in grid]
    s = list(rows[H - 2]); s[1] = "S"; rows[H - 2] = "".join(s)
    g = list(rows[1]); g[W - 2] = "G"; rows[1] = "".join(g)
    return rows


def generate_layout(seed: int, rooms_y: int, rooms_x: int, cell: float) -> dict:
    name = f"maze_{rooms_y}x{rooms_x}_s{seed}"
    d = map_to_layout_dict(maze_rows(rooms_y, rooms_x, seed), cell, name)
    d["description"] = f"random {rooms_y}x{rooms_x}-room maze (recursive backtracker, seed {seed}), {cell:g} m blocks"
    layout_from_dict(d, where=name)     # validate
    return d


@dataclass
class Args:
    seed: int = 0
    size: str = "6x6"
    """rooms along y and x, 'RxC'"""
    cell: float = 4.0
    """block size (m); corridors are one block wide"""
    out: str | None = None
    """default envs/layouts/generated/maze_<size>_s<seed>.json"""


def main() -> None:
    args = check_args(tyro.cli(Args))
    m = re.fullmatch(r"(\d+)x(\d+)", args.size)
    if not m or min(int(m.group(1)), int(m.group(2))) < 1:
        raise UserError(f"--size must look like 6x6 (rooms along y and x), got {args.size!r}")
    if args.cell < 1.5:
        raise UserError(f"--cell {args.cell} m is narrower than the ant (about 1.5 m across with legs)")
    d = generate_layout(args.seed, int(m.group(1)), int(m.group(2)), args.cell)
    out = Path(args.out or LAYOUT_DIR / "generated" / f"{d['name']}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(d, indent=1) + "\n")
    tmp.replace(out)
    print(f"{out}: {d['resolution'][0]}x{d['resolution'][1]} archive, episode length {d['episode_length']}")


if __name__ == "__main__":
    run_cli(main)
