"""Which routes fit in an episode: arrival against route length, and how long the first metres take.

    python bench/route_lengths.py --plan results/plan_ant_trap.json --evals 2

Every route of the plan is followed from the start with the evaluator's rule
(`eval_corrected.evaluate_units` with its `RouteController`) for the task's episode length. Routes
are binned by path length (from the start, m); per bin: routes, the fraction of episodes that
arrived (torso within the success radius of the final cell's centre), the median arrival step and
the mean speed of the arrived ones (path length / arrival time). `--milestone M` also reports the
median step at which the ant first passed the route's first waypoint M or more metres along it
(on AntTrap the first 4 m are the way out of the U). It also bins the steps on the way (before
arrival, ant up) by how far the goal handed to the policy was (`--goal-bins`, m): the share of those
steps and the ant's mean speed in each; a goal closer than the look-ahead is a corner the look-ahead
may not cut, or the final approach. Writes bench/results/route_lengths_<env>.json.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eval_corrected import (LOOKAHEAD, PASS_RADIUS, RouteController, evaluate_units, open_plan, route_legs,  # noqa: E402
                            routes_from_plan)
from policy import atomic_write  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    ckpt: str | None = None
    evals: int = 2
    bins: tuple[float, ...] = (0, 4, 8, 12, 16, 20, 30, 50, 100)
    """bin edges of the route length (m)"""
    milestone: float = 4.0
    goal_bins: tuple[float, ...] = (0, 1, 1.5, 2.01)
    """bin edges of the handed goal's distance (m) for the speed on the way"""
    lookahead: float = LOOKAHEAD
    out: str | None = None
    """default bench/results/route_lengths_<env>.json"""


class TracingController(RouteController):
    """`RouteController` that also keeps every live env's torso xy (E, T, 2) of the current batch and
    the distance (E, T) from it to the goal it handed the policy."""

    def begin(self, sims, units):
        super().begin(sims, units)
        self.trace = np.full((len(units), sims.max_episode_steps + 1, 2), np.nan)
        self.goal_dist = np.full((len(units), sims.max_episode_steps + 1), np.nan)
        self.t, self.dt = 0, sims.dt

    def act(self, sims, a):
        xy = sims.xy(a)
        self.trace[a, self.t] = xy
        actions = super().act(sims, a)
        self.goal_dist[a, self.t] = np.linalg.norm(sims.goals[a] - xy, axis=1)
        self.t += 1
        return actions


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout, agent, radius = opened.layout, opened.agent, opened.success_radius
    routes = routes_from_plan(opened.plan)
    legs = [route_legs(layout.start, r.waypoints) for r in routes]
    length = np.array([leg.sum() for leg in legs])
    # the milestone waypoint of each route: the first at least `milestone` m along it (None if shorter)
    mile = [int(np.argmax(np.cumsum(leg) >= args.milestone)) if leg.sum() >= args.milestone else None for leg in legs]
    controller = TracingController(agent, routes, PASS_RADIUS, args.lookahead)
    targets = np.array([r.waypoints[-1] for r in routes])
    passed = np.full((len(routes), args.evals), -1)
    arrival = np.full((len(routes), args.evals), -1)
    way_dist, way_speed = [], []     # per step on the way: the handed goal's distance, the torso's speed
    for k in range(args.evals):   # one batch of all routes per evaluation, so the traces stay aligned
        res = evaluate_units(controller, layout, targets, 1, success_radius=radius, seed=k, batch=len(routes),
                             progress=False)
        arrival[:, k] = res["arrival"][:, 0]
        speed = np.linalg.norm(np.diff(controller.trace, axis=1), axis=2) / controller.dt   # (E, T): step t to t+1
        steps = np.arange(speed.shape[1])[None, :]
        end = np.where(arrival[:, k] > 0, arrival[:, k], speed.shape[1])[:, None]
        on_way = (steps < end) & np.isfinite(speed)
        way_dist.append(controller.goal_dist[:, :-1][on_way])
        way_speed.append(speed[on_way])
        for u, w in enumerate(mile):
            if w is not None:
                near = np.linalg.norm(controller.trace[u] - routes[u].waypoints[w], axis=1) < PASS_RADIUS
                passed[u, k] = int(np.argmax(near)) if near.any() else -1
    rows = []
    for lo, hi in zip(args.bins[:-1], args.bins[1:]):
        m = (length >= lo) & (length < hi)
        if not m.any():
            continue
        a = arrival[m]
        ok = a > 0
        speed = (np.repeat(length[m][:, None], args.evals, 1)[ok] / (a[ok] * controller.dt)) if ok.any() else np.array([])
        p = passed[m]
        rows.append({"length_m": [lo, hi], "routes": int(m.sum()), "arrived": float(ok.mean()),
                     "median_arrival_step": float(np.median(a[ok])) if ok.any() else None,
                     "mean_speed_mps": float(speed.mean()) if speed.size else None,
                     "median_milestone_step": float(np.median(p[p >= 0])) if (p >= 0).any() else None})
        r = rows[-1]
        print(f"{lo:5.0f}-{hi:3.0f} m: {r['routes']:4d} routes, arrived {r['arrived']:5.1%}, "
              f"median arrival step {r['median_arrival_step'] or float('nan'):5.0f}, "
              f"{r['mean_speed_mps'] or float('nan'):.2f} m/s, passed {args.milestone:g} m at step "
              f"{r['median_milestone_step'] or float('nan'):.0f}")
    way_dist, way_speed = np.concatenate(way_dist), np.concatenate(way_speed)
    by_goal = []
    for lo, hi in zip(args.goal_bins[:-1], args.goal_bins[1:]):
        m = (way_dist >= lo) & (way_dist < hi)
        by_goal.append({"goal_m": [lo, hi], "share": float(m.mean()),
                        "mean_speed_mps": float(way_speed[m].mean()) if m.any() else None})
        print(f"goal {lo:g}-{hi:g} m away: {m.mean():5.1%} of the steps on the way, "
              f"{by_goal[-1]['mean_speed_mps'] or float('nan'):.2f} m/s")
    out = {"plan": args.plan, "ckpt": opened.ckpt, "evals": args.evals, "lookahead": args.lookahead,
           "episode_length": layout.episode_length, "milestone_m": args.milestone, "bins": rows,
           "speed_on_the_way": {"mean_speed_mps": float(way_speed.mean()), "by_goal_distance": by_goal}}
    path = ROOT / (args.out or f"bench/results/route_lengths_{layout.name}.json")
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")


if __name__ == "__main__":
    main()
