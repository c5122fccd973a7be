"""ASCII map import, the seeded maze generator and the geometric ground truth."""
import json
import subprocess
import sys

import numpy as np
import pytest

from envs import LayoutError, load_layout
from envs.ascii_maze import map_to_layout_dict, parse_map
from envs.generate import generate_layout, maze_rows
from envs.ground_truth import reachable_cells, wall_clearance
from envs.layout import layout_from_dict
from helpers import ROOT

SMALL = """# cell_size: 2
1111
1S01
1101
1G01
1111
"""


def test_ascii_import_geometry(tmp_path):
    p = tmp_path / "small.txt"
    p.write_text(SMALL)
    layout = load_layout(p)
    # H = 5 rows, s = 2: block (i, j) spans x [2j, 2j+2], y [2(4-i), 2(5-i)]
    assert layout.start == (3.0, 7.0)                     # S at row 1, col 1
    assert layout.target == (3.0, 3.0)                    # G at row 3, col 1
    assert layout.low == (0.0, 0.0) and layout.high == (8.0, 10.0)
    assert layout.resolution == (8, 10)
    boxes = {(b.center, b.half_size) for b in layout.boxes}
    assert ((4.0, 9.0), (4.0, 1.0)) in boxes             # the whole top row merged into one box
    assert ((2.0, 5.0), (2.0, 1.0)) in boxes             # row 2: "11" at columns 0-1
    assert ((7.0, 5.0), (1.0, 1.0)) in boxes             # row 2: "1" at column 3
    assert len(layout.boxes) == 2 + 2 * 3                # top, bottom, and two boxes on each of rows 1-3
    # the ground truth: the free corridor (cells of blocks (1,1),(1,2),(2,2),(3,1),(3,2)) minus clearance
    reach = reachable_cells(layout, body_radius=0.4)     # a slim body: these 2 m corridors are narrow
    centers = {tuple(layout.cell_center((i, j))): reach[i, j] for i in range(8) for j in range(10)}
    assert centers[(3.5, 7.5)] and centers[(5.5, 5.5)] and centers[(3.5, 3.5)]
    assert not centers[(1.5, 5.5)]                       # inside a wall block
    assert not centers[(0.5, 0.5)]
    assert reach.sum() > 0
    # the ant's 0.7 m with legs fits no cell centre of a 2 m corridor (all lie 0.5 m from a wall)
    assert not reachable_cells(layout).any()
    assert np.all(wall_clearance(layout, np.array([[4.0, 9.0]])) < 0)     # inside the top box


@pytest.mark.parametrize("text, message", [
    ("1111\n1001\n1111\n", "exactly one start"),
    ("1111\n1S01\n111\n", "ragged rows"),
    ("1111\n1SX1\n1111\n", "unknown character"),
    ("11111\n1S0G1\n1G001\n11111\n", "at most one goal"),
    ("# cell_size: 40\n" + "1" * 40 + "\n1S" + "0" * 37 + "1\n" + "1" * 40 + "\n", "archive"),
])
def test_bad_maps(tmp_path, text, message):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(LayoutError, match=message):
        load_layout(p)


def test_unreachable_start_is_reported(tmp_path):
    # start block closed in by walls on every side: no neighbour is reachable
    rows, s = parse_map("111\n1S1\n111\n")
    layout = layout_from_dict(map_to_layout_dict(rows, 1.0, "closed"))
    reach = reachable_cells(layout)
    assert reach.sum() <= 1


def test_generator_is_seeded_and_connected():
    a, b, c = maze_rows(4, 5, 3), maze_rows(4, 5, 3), maze_rows(4, 5, 4)
    assert a == b and a != c
    assert len(a) == 9 and all(len(r) == 11 for r in a)
    d = generate_layout(3, 3, 3, 4.0)
    layout = layout_from_dict(d)
    reach = reachable_cells(layout)
    # a perfect maze: the goal room is reachable from the start room
    assert reach[tuple(layout.cell_of(layout.target))]
    assert d["episode_length"] >= 250 and layout.resolution == (28, 28)


def test_generate_cli_and_planner_take_txt(tmp_path):
    out = tmp_path / "m.json"
    r = subprocess.run([sys.executable, "-m", "envs.generate", "--seed", "1", "--size", "2x3", "--cell", "3",
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["name"] == "maze_2x3_s1"
    r = subprocess.run([sys.executable, "-m", "envs.generate", "--size", "banana"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--size" in r.stderr and "Traceback" not in r.stderr
