"""Task layouts as data: walls, start, archive grid, episode length and task reward.

A layout is one JSON file (see `envs/layouts/*.json` and the README, section "Layout format"):

    name            str
    walls           list of {"from": [x, y], "to": [x, y], "radius": r}   capsules at z = radius (m)
    boxes           optional list of {"center": [x, y], "half_size": [hx, hy], "height": h}   (m)
    start           [x, y]                   torso start position (m)
    bounds          {"low": [x, y], "high": [x, y]}   archive / descriptor bounds (m)
    resolution      [nx, ny]                 archive cells along x and y
    episode_length  int                      control steps (0.05 s each)
    healthy_z       [z_min, z_max]           torso height outside this range terminates (m)
    task_reward     {"kind": "forward_velocity"} or {"kind": "distance_to_target", "target": [x, y]}
    reward_offset   float                    QD-score offset per step (QDax convention)
    success_radius  float                    default goal-reaching radius (m)
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.errors import UserError
from envs.validation import Range, is_pair, read_text

LAYOUT_DIR = Path(__file__).parent / "layouts"
TASK_REWARD_KINDS = ("forward_velocity", "distance_to_target")


class LayoutError(UserError):
    pass


@dataclass(frozen=True)
class Wall:
    start: tuple[float, float]
    end: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Box:
    center: tuple[float, float]
    half_size: tuple[float, float]
    height: float


@dataclass(frozen=True)
class Layout:
    name: str
    walls: tuple[Wall, ...]
    start: tuple[float, float]
    low: tuple[float, float]
    high: tuple[float, float]
    resolution: tuple[int, int]
    episode_length: int
    healthy_z: tuple[float, float]
    task_reward: str
    target: tuple[float, float] | None
    reward_offset: float
    success_radius: float
    boxes: tuple[Box, ...] = ()
    description: str = ""
    source: str = field(default="", compare=False)

    # --- archive grid -------------------------------------------------------------------------
    @property
    def cell_size(self) -> np.ndarray:
        """(2,) cell width along x and y (m)."""
        return (np.asarray(self.high) - np.asarray(self.low)) / np.asarray(self.resolution)

    def cell_center(self, index) -> np.ndarray:
        """Centre (2,) in metres of cell `index` = (i, j), i along x, j along y."""
        return np.asarray(self.low) + (np.asarray(index, dtype=float) + 0.5) * self.cell_size

    def cell_of(self, xy, clip: bool = True) -> np.ndarray:
        """Cell index (..., 2) of positions `xy` (..., 2), clipped into the grid (`clip=False`: the
        planner's margin cells outside it keep their indices, below 0 or from the resolution on)."""
        idx = np.floor((np.asarray(xy, dtype=float) - np.asarray(self.low)) / self.cell_size)
        return (np.clip(idx, 0, np.asarray(self.resolution) - 1) if clip else idx).astype(int)

    def clip_to_bounds(self, xy) -> np.ndarray:
        return np.clip(np.asarray(xy, dtype=float), self.low, self.high)

    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "description": self.description,
            "walls": [{"from": list(w.start), "to": list(w.end), "radius": w.radius} for w in self.walls],
            "boxes": [{"center": list(b.center), "half_size": list(b.half_size), "height": b.height}
                      for b in self.boxes],
            "start": list(self.start),
            "bounds": {"low": list(self.low), "high": list(self.high)},
            "resolution": list(self.resolution),
            "episode_length": self.episode_length,
            "healthy_z": list(self.healthy_z),
            "task_reward": {"kind": self.task_reward},
            "reward_offset": self.reward_offset,
            "success_radius": self.success_radius,
        }
        if self.target is not None:
            d["task_reward"]["target"] = list(self.target)
        return d


def known_layouts() -> list[str]:
    return sorted(p.stem for p in [*LAYOUT_DIR.glob("*.json"), *LAYOUT_DIR.glob("*.txt")])


# Limits of a layout: far beyond any maze an ant walks, near enough that a mistyped number is
# refused here instead of making numpy allocate a grid of hundreds of GiB or MuJoCo build a world
# of millions of walls.
MAX_COORD = 10_000.0            # m: |x|, |y| of every point, bound and wall
MAX_ARCHIVE_CELLS = 100 * 100   # nx * ny; larger grids make Dijkstra's probes take hours on 2 cores
MAX_WALLS = 10_000              # walls and boxes, each
MAX_EPISODE_LENGTH = 1_000_000  # control steps (0.05 s each)
MAX_SIZE = 1_000.0              # m: a wall's radius, a box's half size or height, a success radius
MAX_REWARD_OFFSET = 1e6

COORD = Range(-MAX_COORD, MAX_COORD)


def _pair(d: dict, key: str, where: str, positive: bool = False) -> tuple[float, float]:
    v = d.get(key) if isinstance(d, dict) else None
    if not is_pair(v):
        raise LayoutError(f"{where}: '{key}' must be a list of two finite numbers, got {v!r}")
    if positive and not is_pair(v, Range(0, MAX_SIZE, low_open=True)):
        raise LayoutError(f"{where}: '{key}' must be positive, at most {MAX_SIZE:g} m, got {v!r}")
    if not positive and not is_pair(v, COORD):
        raise LayoutError(f"{where}: '{key}' must be within -{MAX_COORD:g}..{MAX_COORD:g} m, got {v!r}")
    return float(v[0]), float(v[1])


def _number(d: dict, key: str, where: str, positive: bool = True, limit: float = MAX_SIZE) -> float:
    v = d.get(key) if isinstance(d, dict) else None
    rule = Range(0, limit, low_open=True) if positive else Range(-limit, limit)
    if not rule.accepts(v):
        raise LayoutError(f"{where}: '{key}' must be a {'positive ' if positive else ''}number "
                          f"({rule.describe()}), got {v!r}")
    return float(v)


def _in_wall(layout: Layout, xy: tuple[float, float]) -> str | None:
    """The wall or box (as "walls[k]" / "boxes[k]") that the point `xy` lies inside or on, if any."""
    p = np.asarray(xy, dtype=float)
    for k, w in enumerate(layout.walls):
        a, b = np.asarray(w.start), np.asarray(w.end)
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
        if np.linalg.norm(p - (a + t * ab)) <= w.radius:
            return f"walls[{k}]"
    for k, box in enumerate(layout.boxes):
        if all(abs(p[i] - box.center[i]) <= box.half_size[i] for i in range(2)):
            return f"boxes[{k}]"
    return None


def layout_from_dict(d: dict, where: str = "layout") -> Layout:
    """Validate a parsed layout JSON; every problem names the field and what it accepts."""
    if not isinstance(d, dict):
        raise LayoutError(f"{where}: the top level must be a JSON object")
    for key in ("start", "bounds", "resolution", "episode_length", "task_reward", "reward_offset"):
        if key not in d:
            raise LayoutError(f"{where}: missing field '{key}'")
    for key in ("name", "description"):
        if key in d and not isinstance(d[key], str):
            raise LayoutError(f"{where}: '{key}' must be a string, got {d[key]!r}")
    walls = []
    if not isinstance(d.get("walls", []), list):
        raise LayoutError(f"{where}: 'walls' must be a list")
    if not isinstance(d.get("boxes", []) or [], list):
        raise LayoutError(f"{where}: 'boxes' must be a list")
    for key in ("walls", "boxes"):
        if len(d.get(key) or []) > MAX_WALLS:
            raise LayoutError(f"{where}: {len(d[key])} {key}; a layout has at most {MAX_WALLS}")
    for k, w in enumerate(d.get("walls", [])):
        wk = f"{where}: walls[{k}]"
        if not isinstance(w, dict):
            raise LayoutError(f"{wk} must be an object with 'from', 'to', 'radius'")
        walls.append(Wall(_pair(w, "from", wk), _pair(w, "to", wk), _number(w, "radius", wk)))
    boxes = []
    for k, b in enumerate(d.get("boxes", []) or []):
        bk = f"{where}: boxes[{k}]"
        if not isinstance(b, dict):
            raise LayoutError(f"{bk} must be an object with 'center', 'half_size', 'height'")
        boxes.append(Box(_pair(b, "center", bk), _pair(b, "half_size", bk, positive=True),
                         _number(b, "height", bk)))
    bounds = d["bounds"]
    if not isinstance(bounds, dict):
        raise LayoutError(f"{where}: 'bounds' must be {{\"low\": [x, y], \"high\": [x, y]}}")
    low, high = _pair(bounds, "low", f"{where}: bounds"), _pair(bounds, "high", f"{where}: bounds")
    if not (high[0] > low[0] and high[1] > low[1]):
        raise LayoutError(f"{where}: bounds 'high' {high} must exceed 'low' {low} on both axes")
    res = d["resolution"]
    if (not isinstance(res, list) or len(res) != 2
            or not all(isinstance(r, int) and not isinstance(r, bool) and r >= 1 for r in res)):
        raise LayoutError(f"{where}: 'resolution' must be two positive integers [nx, ny], got {res!r}")
    if res[0] * res[1] > MAX_ARCHIVE_CELLS:
        raise LayoutError(f"{where}: 'resolution' {res!r} makes {res[0] * res[1]:,} archive cells; at most "
                          f"{MAX_ARCHIVE_CELLS:,} (e.g. [100, 100]) are planned and evaluated in reasonable time")
    ep = d["episode_length"]
    if not isinstance(ep, int) or isinstance(ep, bool) or not 1 <= ep <= MAX_EPISODE_LENGTH:
        raise LayoutError(f"{where}: 'episode_length' must be a positive integer (at most "
                          f"{MAX_EPISODE_LENGTH:,} steps), got {ep!r}")
    tr = d["task_reward"]
    if not isinstance(tr, dict) or tr.get("kind") not in TASK_REWARD_KINDS:
        raise LayoutError(f"{where}: 'task_reward' must be {{\"kind\": one of {list(TASK_REWARD_KINDS)}}}, "
                          f"got {tr!r}")
    target = _pair(tr, "target", f"{where}: task_reward") if tr["kind"] == "distance_to_target" else None
    healthy = _pair(d, "healthy_z", where) if "healthy_z" in d else (0.2, 1.0)
    if not 0 <= healthy[0] < healthy[1] <= MAX_SIZE:
        raise LayoutError(f"{where}: 'healthy_z' must be [z_min, z_max] with 0 <= z_min < z_max <= {MAX_SIZE:g} m, "
                          f"got {list(healthy)}")
    start = _pair(d, "start", where)
    if not all(low[i] <= start[i] <= high[i] for i in range(2)):
        raise LayoutError(f"{where}: start {start} lies outside the archive bounds low={low} high={high}")
    if target is not None and not all(low[i] <= target[i] <= high[i] for i in range(2)):
        raise LayoutError(f"{where}: task_reward 'target' {target} lies outside the archive bounds "
                          f"low={low} high={high}")
    layout = Layout(
        name=str(d.get("name", where)), walls=tuple(walls), boxes=tuple(boxes), start=start,
        low=low, high=high, resolution=(res[0], res[1]), episode_length=ep, healthy_z=healthy,
        task_reward=tr["kind"], target=target,
        reward_offset=_number(d, "reward_offset", where, positive=False, limit=MAX_REWARD_OFFSET),
        success_radius=_number(d, "success_radius", where) if "success_radius" in d else 0.5,
        description=str(d.get("description", "")),
    )
    for what, point in (("start", start), ("task_reward 'target'", target)):
        hit = None if point is None else _in_wall(layout, point)
        if hit:
            raise LayoutError(f"{where}: {what} {point} lies inside {hit}; it must be on free floor")
    return layout


def load_layout(name_or_path: str | Path | Layout) -> Layout:
    """A built-in layout name (`ant_maze`, `ant_trap`, `ant_open`), a layout .json or an ASCII .txt map."""
    if isinstance(name_or_path, Layout):
        return name_or_path
    s = str(name_or_path)
    path = Path(s)
    if path.suffix == ".txt":
        from envs.ascii_maze import load_ascii_layout
        layout = load_ascii_layout(path)
        object.__setattr__(layout, "source", s)
        return layout
    if not (path.suffix == ".json" or path.exists()):
        if (LAYOUT_DIR / f"{s}.txt").exists():
            return load_layout(LAYOUT_DIR / f"{s}.txt")
        path = LAYOUT_DIR / f"{s}.json"
        if not path.exists():
            raise LayoutError(f"unknown env '{s}': known layouts are {', '.join(known_layouts())}, "
                              "or give a path to a layout .json or an ASCII .txt map")
    text = read_text(path, "layout file", LayoutError)
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise LayoutError(f"layout file '{s}' is not valid JSON: {e}") from None
    layout = layout_from_dict(d, where=path.name)
    object.__setattr__(layout, "source", s)
    return layout
