"""A route's legs and turns by compass heading, and what they risk in each of the ant's symmetries.

The policy is not symmetric: it turns over more often on some headings, and turning from some
headings, than on others (`bench/turn_stability.py` measures a table of both). Walked through a
symmetry g (`envs/symmetry.py`), world heading h is walked as the policy walks g(h), and a mirror
turns a left turn into a right one, so the table of one frame gives every frame's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from envs.errors import UserError
from envs.symmetry import FRAMES, IDENTITY, Frame
from envs.validation import read_text

HEADINGS = ("E", "N", "W", "S")   # index h: the heading h quarter turns counter-clockwise from +x
SIDES = ("left", "right")
TURN_DEGREES = 60.0               # a smaller change of heading (a diagonal's cut) is no turn


def route_turns(poly: np.ndarray) -> dict[str, np.ndarray]:
    """The legs and turns of a polyline (k, 2), m (zero-length legs dropped): each leg's start along
    it (m) and nearest compass heading (index into HEADINGS); each turn (a change of heading of
    TURN_DEGREES or more) at its distance along it (m), with the heading it turns from and its side
    (0 left, 1 right)."""
    seg = np.diff(np.asarray(poly, dtype=float), axis=0)
    length = np.linalg.norm(seg, axis=1)
    seg, length = seg[length > 1e-9], length[length > 1e-9]
    angle = np.arctan2(seg[:, 1], seg[:, 0])
    heading = np.round(angle / (np.pi / 2)).astype(int) % 4
    change = (np.diff(angle) + np.pi) % (2 * np.pi) - np.pi
    t = np.flatnonzero(np.abs(np.degrees(change)) >= TURN_DEGREES)
    start = np.concatenate([[0.0], np.cumsum(length)])
    return {"leg_start": start[:-1], "leg_length": length, "leg_heading": heading,
            "at": start[t + 1], "heading": heading[t], "side": (change[t] < 0).astype(int)}


def seen_heading(frame: Frame, heading: np.ndarray) -> np.ndarray:
    """The headings (indices) the policy walks when `frame` walks world `heading`: mirror y -> -y, then turn."""
    h = np.asarray(heading)
    return ((-h if frame.mirror else h) + frame.turns) % 4


def route_risk(poly: np.ndarray, per_turn: np.ndarray, per_km: np.ndarray, frame: Frame,
               turn_window: float) -> float:
    """Expected upsets of a walk of the polyline (k, 2) through `frame`, from the policy's own upsets per
    turn (4, 2: heading, side) and per km along each heading (4,), measured outside `turn_window` m
    of the turns (`bench/turn_stability.py`)."""
    r = route_turns(poly)
    side = r["side"] ^ int(frame.mirror)
    turns = per_turn[seen_heading(frame, r["heading"]), side].sum()
    straight = np.maximum(r["leg_length"] - 2 * turn_window, 0.0)   # a turn's window takes a bit of both its legs
    return float(turns + (straight / 1000.0 * per_km[seen_heading(frame, r["leg_heading"])]).sum())


def load_turn_table(path: str) -> dict:
    """A `bench/turn_stability.py --out` table of the policy as it is (frame r0): per_turn (4, 2),
    per_km (4,), turn_window (m); a `UserError` naming the file if it is not one."""
    import json

    if not Path(path).is_file():
        raise UserError(f"turn table {path} not found: write one with bench/turn_stability.py --out {path}")
    try:
        t = json.loads(read_text(path, "turn table"))
        table = {"per_turn": np.array([[t["turns"][f"{h} {s}"]["per_turn"] for s in SIDES] for h in HEADINGS], dtype=float),
                 "per_km": np.array([t["legs"][h]["per_km"] for h in HEADINGS], dtype=float),
                 "turn_window": float(t["turn_window"])}
        frame = t["frame"]
    except FileNotFoundError:
        raise UserError(f"turn table {path} not found: write one with bench/turn_stability.py --out {path}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise UserError(f"{path} is not a bench/turn_stability.py table ({type(e).__name__}: {e})") from None
    if not (np.isfinite(table["per_turn"]).all() and np.isfinite(table["per_km"]).all()):
        raise UserError(f"{path}: its rates must be finite numbers")
    if frame != IDENTITY:
        raise UserError(f"{path} was measured through the frame {frame}: measure the policy as it is "
                        f"(bench/turn_stability.py --frame {IDENTITY})")
    return table


def safest_frame(poly: np.ndarray, table: dict) -> str:
    """The name of the frame in which a walk of the polyline (k, 2) risks the fewest upsets by `table`
    (`load_turn_table`); the first of FRAMES (r0, the policy as it is) among equals."""
    risks = [route_risk(poly, table["per_turn"], table["per_km"], f, table["turn_window"]) for f in FRAMES]
    return FRAMES[int(np.argmin(risks))].name
