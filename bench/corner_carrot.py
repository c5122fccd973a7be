"""The evaluator with a corner carrot: `eval_corrected.py` whose route follower never hands the
policy an intermediate goal closer than `MIN_GOAL` m: a waypoint nearer than that is replaced by the
point `MIN_GOAL` m from the torso in its direction.

    MIN_GOAL=1.5 python bench/corner_carrot.py --plan results/plan_ant_trap.json --num-evals 10 --out J --figures D

Every flag is `eval_corrected.py`'s. At a corner `envs.routes.follow_route` keeps the goal on the
corner waypoint, so the goal comes closer than 1 m in a fifth of the steps on the way, and there the
ant slows as if arriving (`bench/route_lengths.py`). The route's last waypoint is handed as it is.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import eval_corrected as ec  # noqa: E402
from envs import run_cli  # noqa: E402

MIN_GOAL = float(os.environ.get("MIN_GOAL", "1.5"))   # m


def corner_carrot(goals: np.ndarray, xy: np.ndarray, final: np.ndarray, min_goal: float) -> np.ndarray:
    """Goals (E, 2), m: each intermediate goal (`final` False) closer than `min_goal` to its torso `xy`
    moved along the torso-goal direction to `min_goal` m away."""
    rel = goals - xy
    d = np.linalg.norm(rel, axis=1, keepdims=True)
    far = xy + rel / np.maximum(d, 1e-9) * min_goal
    return np.where(((d[:, 0] < min_goal) & ~final)[:, None], far, goals)


class CornerCarrotController(ec.RouteController):
    def goal_points(self, a, xy, goal_i):
        return corner_carrot(self.wps[a, goal_i], xy, goal_i == self.last[a], MIN_GOAL)


if __name__ == "__main__":
    ec.RouteController = CornerCarrotController     # eval_corrected.main builds its controller by this name
    run_cli(ec.main)
