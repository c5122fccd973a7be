"""Which turns and headings turn the ant over: upsets per turn, by the heading the ant turns from and
the side it turns to, and per km along each heading, on the open floor.

    python bench/turn_stability.py --evals 512 --out bench/results/turn_stability.json

The routes are staircases on `ant_open`: `--legs` legs of `--leg` m, alternating between two
perpendicular headings (E and N, N and W, W and S, S and E, each pair started either way: 8 routes),
with waypoints every `--spacing` m (the maze's cell), each walked `--evals` times with the evaluator's
rule (`route_following.evaluate_routes`: look-ahead, pass radius, the policy's mean action) through
the symmetry `--frame`. Each of the 8 turn types (heading E, N, W or S; turning left or right) is
turned in 2 of the routes, 3-4 times each. An upset (a fall, or ending on the back) before arrival
is placed at the projection of its final xy on the route and counted as `bench/upset_places.py`
counts a plan's (`tally`): within `--turn-window` m of a turn it is that turn's, else the leg's.

A frame g walks heading h as the policy walks g(h) (`envs.turns.seen_heading`), so the table of the
policy as it is gives every frame's risk for a route (`envs.turns.route_risk`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro

from bench import ROOT
from envs import load_layout, run_cli
from bench.upset_places import print_turn_table, turn_table
from envs.symmetry import IDENTITY
from envs.validation import check_args
from route_following import Route, evaluate_routes
from policy import atomic_write, load_policy


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    evals: int = 512
    """walks of each of the 8 staircases"""
    leg: float = 4.5
    """m per leg (4 maze cells)"""
    legs: int = 8
    spacing: float = 1.125
    """m between waypoints along a leg (the maze's cell width)"""
    turn_window: float = 1.0
    """m on either side of a turn whose upsets are the turn's"""
    frame: str = IDENTITY
    """walk the routes through this symmetry (envs/symmetry.py)"""
    seed: int = 0
    nthread: int = 2
    out: str | None = None
    """JSON of the table"""


def staircase(first: int, second: int, leg: float, legs: int, spacing: float) -> np.ndarray:
    """Waypoints (k, 2), m, from the origin: `legs` legs of `leg` m alternating between headings
    `first` and `second` (indices into `envs.turns.HEADINGS`), one every `spacing` m."""
    unit = {i: np.array([np.cos(np.pi / 2 * i), np.sin(np.pi / 2 * i)]) for i in range(4)}
    per_leg = max(int(round(leg / spacing)), 1)
    pts, at = [], np.zeros(2)
    for j in range(legs):
        step = unit[first if j % 2 == 0 else second] * (leg / per_leg)
        for _ in range(per_leg):
            at = at + step
            pts.append(at)
    return np.array(pts)


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpt",), outputs=("out",))
    torch.set_num_threads(1)
    agent, _ = load_policy(args.ckpt)
    pairs = [(a, (a + d) % 4) for a in range(4) for d in (1, 3)]   # every perpendicular pair, either way first
    routes = [Route((i, 0), staircase(a, b, args.leg, args.legs, args.spacing), args.frame)
              for i, (a, b) in enumerate(pairs)]
    steps = int(args.leg * args.legs / 0.05) + 100     # time for a 1 m/s walk (the ant walks these at 1.5-2)
    layout = replace(load_layout("ant_open"), episode_length=steps)
    res = evaluate_routes(agent, layout, routes, args.evals, success_radius=0.3, seed=args.seed,
                          nthread=args.nthread)
    upset = res["fell"] | res["flipped"]
    table = turn_table(layout.start, [r.waypoints for r in routes], res["arrival"] >= 0, upset, res["final_xy"],
                       args.turn_window)
    arrived = res["arrival"] >= 0
    median_arrival = float(np.median(res["arrival"][arrived])) if arrived.any() else None
    print(f"{upset.size} walks of {len(routes)} staircases ({args.legs} legs of {args.leg:g} m), frame {args.frame}"
          + f": arrived {100 * arrived.mean():.1f}% (median step {median_arrival}), upset {100 * upset.mean():.1f}%\n")
    print_turn_table(table, args.turn_window)
    if args.out:
        out = {"ckpt": args.ckpt, "frame": args.frame, "evals": args.evals, "leg": args.leg, "legs_per_route": args.legs,
               "spacing": args.spacing, "turn_window": args.turn_window, "walks": int(upset.size),
               "arrived": float(arrived.mean()), "median_arrival_step": median_arrival, "upset": float(upset.mean()),
               **table}
        atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
        print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
