"""The evaluator with a sliding goal: `eval_corrected.py` whose route follower slides the goal past
the look-ahead waypoint along the next leg, as far as the look-ahead and the corner rule allow.

    python bench/sliding_goal.py --plan results/plan_ant_trap.json --num-evals 10 --out J --figures D

Every flag is `eval_corrected.py`'s. `envs.routes.follow_route` hands the policy a waypoint: on the
trap's 8-connected routes that goal jumps between cell centres, and it comes closer than 1 m in a
fifth of the steps on the way (`bench/route_lengths.py`), where the ant walks slower. Here the goal
is the point on the leg after that waypoint, at the largest of `STEPS` even fractions of the leg
that is within the look-ahead and keeps every waypoint still ahead within the corner tolerance of
the straight line from the torso. Measured in session 14 (BENCHMARKS.md): no better than the
waypoints, so the evaluator keeps them.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import eval_corrected as ec  # noqa: E402
from envs import run_cli  # noqa: E402

STEPS = 8
CORNER_TOLERANCE = 0.25   # m, follow_route's default


def slide_goal(wps: np.ndarray, wp_i: np.ndarray, goal_i: np.ndarray, last: np.ndarray, xy: np.ndarray,
               lookahead: float) -> np.ndarray:
    """Goals (E, 2), m: from waypoint `goal_i` as far toward the next one as the rules allow."""
    rows, k = np.arange(len(goal_i)), np.arange(wps.shape[1])[None, :]
    a, nxt = wps[rows, goal_i], np.minimum(goal_i + 1, last)
    b, out = wps[rows, nxt], wps[rows, goal_i].copy()
    todo = nxt > goal_i
    ahead = (k >= wp_i[:, None]) & (k <= goal_i[:, None])       # the waypoints the line must hug
    rel = wps - xy[:, None, :]
    for f in np.linspace(1.0, 1.0 / STEPS, STEPS):
        p = a + f * (b - a)
        ok = todo & (np.linalg.norm(p - xy, axis=1) <= lookahead)
        seg = p - xy
        t = np.clip((rel * seg[:, None, :]).sum(2) / np.maximum((seg ** 2).sum(1), 1e-12)[:, None], 0.0, 1.0)
        off = np.linalg.norm(rel - t[..., None] * seg[:, None, :], axis=2)
        ok &= np.all((off <= CORNER_TOLERANCE) | ~ahead, axis=1)
        out[ok], todo = p[ok], todo & ~ok
    return out


class SlidingController(ec.RouteController):
    def goal_points(self, a, xy, goal_i):
        return slide_goal(self.wps[a], self.wp_i[a], goal_i, self.last[a], xy, self.lookahead)


if __name__ == "__main__":
    ec.RouteController = SlidingController     # eval_corrected.main builds its controller by this name
    run_cli(ec.main)
