"""A dijkstra_planner.py plan read back from disk, checked field by field before any tool uses it.

A plan is a JSON object (`dijkstra_planner.py`, `plan_to_json`):

    env             str                      the layout's name, as the planner was given it
    layout          object                   the layout planned on (envs/layout.py's format)
    ckpt            str                      the policy checkpoint that walked the probes
    cells           list of objects, one per archive cell:
        index       [i, j]                   the cell, 0 <= i < nx, 0 <= j < ny
        center      [x, y]                   its centre (m), optional
        reached     bool
        path        list of [x, y]           waypoints (m) from the start to the cell; empty if not reached
        dist        number or null           the path's cost (m), optional
        frame       str or null              the ant's symmetry the route is walked in (envs/symmetry.py)
        corner_tolerance   number >= 0       m, optional
        route_trials       object            the planner's walks of the route, optional
    success_radius  number > 0               m, optional
"""
from __future__ import annotations

import json
from pathlib import Path

from envs.errors import UserError
from envs.layout import Layout, MAX_COORD, layout_from_dict
from envs.symmetry import FRAMES
from envs.validation import Range, is_pair, read_text

FRAME_NAMES = tuple(f.name for f in FRAMES)
COORD = Range(-MAX_COORD, MAX_COORD)
MAX_PATH_POINTS = 100_000


class PlanError(UserError):
    pass


def check_plan(plan, where: str) -> Layout:
    """The layout of the parsed plan `plan` after checking the schema and type of each field it is
    used by; a PlanError naming `where`, the field and what it accepts otherwise."""
    if not isinstance(plan, dict):
        raise PlanError(f"{where}: the top level must be a JSON object, got {type(plan).__name__}")
    for key in ("env", "layout", "ckpt", "cells"):
        if key not in plan:
            raise PlanError(f"{where} is corrupt or not a dijkstra_planner.py plan: missing field '{key}'")
    for key in ("env", "ckpt"):
        if not isinstance(plan[key], str) or not plan[key]:
            raise PlanError(f"{where}: '{key}' must be a non-empty string, got {plan[key]!r}")
    layout = layout_from_dict(plan["layout"], f"{where}: layout")
    if "success_radius" in plan and not Range(0, 1000, low_open=True).accepts(plan["success_radius"]):
        raise PlanError(f"{where}: 'success_radius' must be a number of metres above 0, got {plan['success_radius']!r}")
    cells = plan["cells"]
    if not isinstance(cells, list):
        raise PlanError(f"{where}: 'cells' must be a list of cell objects, got {type(cells).__name__}")
    nx, ny = layout.resolution
    if len(cells) > nx * ny:
        raise PlanError(f"{where}: {len(cells)} cells for a {nx}x{ny} archive")
    seen = set()
    for k, c in enumerate(cells):
        ck = f"{where}: cells[{k}]"
        if not isinstance(c, dict):
            raise PlanError(f"{ck} must be an object with 'index', 'reached' and 'path'")
        for key in ("index", "reached", "path"):
            if key not in c:
                raise PlanError(f"{ck}: missing field '{key}'")
        index = c["index"]
        if not (is_pair(index, Range(integer=True)) and 0 <= index[0] < nx and 0 <= index[1] < ny):
            raise PlanError(f"{ck}: 'index' must be two whole numbers [i, j] with 0 <= i < {nx} and "
                            f"0 <= j < {ny}, got {index!r}")
        if tuple(index) in seen:
            raise PlanError(f"{ck}: cell {list(index)} is listed twice")
        seen.add(tuple(index))
        if not isinstance(c["reached"], bool):
            raise PlanError(f"{ck}: 'reached' must be true or false, got {c['reached']!r}")
        if "center" in c and not is_pair(c["center"], COORD):
            raise PlanError(f"{ck}: 'center' must be two finite numbers [x, y] (m), got {c['center']!r}")
        path = c["path"]
        if not isinstance(path, list) or len(path) > MAX_PATH_POINTS:
            raise PlanError(f"{ck}: 'path' must be a list of [x, y] waypoints, got {type(path).__name__}")
        for n, point in enumerate(path):
            if not is_pair(point, COORD):
                raise PlanError(f"{ck}: path[{n}] must be two finite numbers [x, y] (m), got {point!r}")
        if c["reached"] and not path:
            raise PlanError(f"{ck}: a reached cell needs a 'path' of one waypoint or more")
        dist = c.get("dist")
        if dist is not None and (isinstance(dist, bool) or not isinstance(dist, (int, float))):
            raise PlanError(f"{ck}: 'dist' must be a number of metres or null, got {dist!r}")
        frame = c.get("frame")
        if (frame is not None or (c["reached"] and "frame" in c)) and frame not in FRAME_NAMES:
            raise PlanError(f"{ck}: 'frame' must be one of {', '.join(FRAME_NAMES)} (or null), got {frame!r}")
        if c["reached"] and "corner_tolerance" in c and not Range(0, 1000).accepts(c["corner_tolerance"]):
            raise PlanError(f"{ck}: 'corner_tolerance' must be a number of metres, 0 or more, "
                            f"got {c['corner_tolerance']!r}")
        trials = c.get("route_trials")
        if trials is not None and not (isinstance(trials, dict) and Range(0).accepts(trials.get("in_cell"))):
            raise PlanError(f"{ck}: 'route_trials' must be an object with 'in_cell' (walks ended inside, 0 or "
                            f"more), got {trials!r}")
    return layout


def read_plan(path: str) -> dict:
    """The plan at `path`, checked (`check_plan`); a PlanError naming the file for anything else."""
    if not Path(path).exists():
        raise PlanError(f"plan '{path}' does not exist (make one with `python dijkstra_planner.py`)")
    text = read_text(path, "plan", PlanError)
    try:
        plan = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise PlanError(f"plan '{path}' is corrupt or not a dijkstra_planner.py plan ({type(e).__name__}: {e})") from None
    check_plan(plan, f"plan '{path}'")
    return plan
