"""A route's legs and turns by compass heading, and what they risk in each of the ant's symmetries.

The policy is not symmetric: it turns over more often on some headings, and turning from some
headings, than on others (`bench/turn_stability.py` measures a table of both). Walked through a
symmetry g (`envs/symmetry.py`), world heading h is walked as the policy walks g(h), and a mirror
turns a left turn into a right one, so the table of one frame gives every frame's.
"""
from __future__ import annotations

import numpy as np

from envs.symmetry import Frame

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
