"""Which turns and headings turn the ant over: upsets per turn, by the heading the ant turns from and
the side it turns to, and per km along each heading, on the open floor.

    python bench/turn_stability.py --evals 512 --out bench/results/turn_stability.json

The routes are staircases on `ant_open`: `--legs` legs of `--leg` m, alternating between two
perpendicular headings (E and N, N and W, W and S, S and E, each pair started either way: 8 routes),
with waypoints every `--spacing` m (the maze's cell), each walked `--evals` times with the evaluator's
rule (`eval_corrected.evaluate_routes`: look-ahead, pass radius, the policy's mean action) through
the symmetry `--frame`. Each of the 8 turn types (heading E, N, W or S; turning left or right) is
turned in 2 of the routes, 3-4 times each. An upset (a fall, or ending on the back) before arrival
is placed at the projection of its final xy on the route, as in `bench/upset_places.py`: within
`--turn-window` m of a turn it is that turn's, else the leg's. A turn counts as passed once the walk
is `--turn-window` m past it; a leg's metres count outside the turn windows.

A frame g walks heading h as the policy walks g(h) (`envs/symmetry.py`), so one frame's table gives
every frame's by relabelling (`frame_table`), and the risk of a route in each frame follows from it
(`route_risk`): this is how `dijkstra_planner.py --frame-risk` picks a route's frame.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import load_layout, run_cli  # noqa: E402
from envs.symmetry import IDENTITY  # noqa: E402
from eval_corrected import Route, evaluate_routes  # noqa: E402
from envs.turns import HEADINGS, SIDES, route_turns  # noqa: E402
from policy import atomic_write, load_policy  # noqa: E402

STEP = 0.05  # m of route each sampled point stands for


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
    `first` and `second` (indices into HEADINGS), one every `spacing` m."""
    unit = {i: np.array([np.cos(np.pi / 2 * i), np.sin(np.pi / 2 * i)]) for i in range(4)}
    per_leg = max(int(round(leg / spacing)), 1)
    pts, at = [], np.zeros(2)
    for j in range(legs):
        step = unit[first if j % 2 == 0 else second] * (leg / per_leg)
        for _ in range(per_leg):
            at = at + step
            pts.append(at)
    return np.array(pts)


def sample_polyline(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The middles (n, 2) of STEP m pieces of the polyline (k, 2) and their distance along it (n,)."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    s = np.arange(STEP / 2, max(cum[-1], STEP), STEP)
    return np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=1), s


def tally(start, waypoints: np.ndarray, arrived: np.ndarray, upset: np.ndarray, final_xy: np.ndarray,
          window: float, passes: np.ndarray, turn_upsets: np.ndarray, metres: np.ndarray,
          leg_upsets: np.ndarray) -> None:
    """Add one route's walks (arrived, upset (N,), final_xy (N, 2)) to the counts: passes and upsets
    per turn type (4, 2: heading, left/right), metres and upsets per heading (4,)."""
    poly = np.vstack([start, waypoints])
    pts, s = sample_polyline(poly)
    turns = route_turns(poly)
    heading = turns["leg_heading"][np.clip(np.searchsorted(turns["leg_start"], s, side="right") - 1, 0,
                                            len(turns["leg_heading"]) - 1)]
    at = turns["at"]
    near = np.abs(s[:, None] - at[None, :]).min(axis=1) <= window if len(at) else np.zeros(len(s), dtype=bool)
    for k in range(len(arrived)):
        reach = s[-1] if arrived[k] else float(s[np.argmin(np.linalg.norm(pts - final_xy[k], axis=1))])
        walked = s <= reach
        np.add.at(metres, heading[walked & ~near], STEP)
        for t, (h, side) in enumerate(zip(turns["heading"], turns["side"])):
            if reach >= at[t] + window:
                passes[h, side] += 1
        if upset[k] and not arrived[k]:
            j = int(np.argmin(np.abs(at - reach))) if len(at) else -1
            if j >= 0 and abs(at[j] - reach) <= window:
                passes[turns["heading"][j], turns["side"][j]] += reach < at[j] + window
                turn_upsets[turns["heading"][j], turns["side"][j]] += 1
            else:
                leg_upsets[heading[min(np.searchsorted(s, reach), len(s) - 1)]] += 1


def turn_table(start, waypoints: list[np.ndarray], arrived: np.ndarray, upset: np.ndarray, final_xy: np.ndarray,
               window: float) -> dict:
    """`tally` over routes (each's waypoints (k, 2) from `start`) walked N times each (arrived, upset
    (U, N), final_xy (U, N, 2)): {"turns": {"<heading> <side>": passes, upsets, per_turn}, "legs":
    {"<heading>": km, upsets, per_km}}."""
    passes, turn_upsets = np.zeros((4, 2)), np.zeros((4, 2))
    metres, leg_upsets = np.zeros(4), np.zeros(4)
    for u, w in enumerate(waypoints):
        tally(start, w, arrived[u], upset[u], final_xy[u], window, passes, turn_upsets, metres, leg_upsets)
    return {"turns": {f"{HEADINGS[h]} {side}": {"passes": int(passes[h, j]), "upsets": int(turn_upsets[h, j]),
                                                 "per_turn": turn_upsets[h, j] / max(passes[h, j], 1)}
                      for h in range(4) for j, side in enumerate(SIDES)},
            "legs": {HEADINGS[h]: {"km": metres[h] / 1000, "upsets": int(leg_upsets[h]),
                                   "per_km": leg_upsets[h] / max(metres[h] / 1000, 1e-9)} for h in range(4)}}


def print_turn_table(table: dict, window: float) -> None:
    print("| turning from | to the | passes | upsets | per 100 turns |\n|---|---|---|---|---|")
    for name, t in table["turns"].items():
        h, side = name.split()
        print(f"| {h} | {side} | {t['passes']} | {t['upsets']} | {100 * t['per_turn']:.2f} |")
    print(f"\n| heading, {window:g} m or more from a turn | km | upsets | per km |\n|---|---|---|---|")
    for name, t in table["legs"].items():
        print(f"| {name} | {t['km']:.1f} | {t['upsets']} | {t['per_km']:.2f} |")


def main() -> None:
    args = tyro.cli(Args)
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
    print(f"{upset.size} walks of {len(routes)} staircases ({args.legs} legs of {args.leg:g} m), frame {args.frame}: "
          f"arrived {100 * (res['arrival'] >= 0).mean():.1f}%, upset {100 * upset.mean():.1f}%\n")
    print_turn_table(table, args.turn_window)
    if args.out:
        out = {"ckpt": args.ckpt, "frame": args.frame, "evals": args.evals, "leg": args.leg, "legs_per_route": args.legs,
               "spacing": args.spacing, "turn_window": args.turn_window, "walks": int(upset.size),
               "arrived": float((res["arrival"] >= 0).mean()), "upset": float(upset.mean()), **table}
        atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
        print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
