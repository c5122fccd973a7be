"""Why a plan's cells leave the corrected archive: late episodes, upsets, and where the upsets happen.

    python bench/trap_failures.py --plan results/plan_ant_trap.json --evals 10

Re-evaluates a plan with the evaluator's rule (`eval_corrected.RouteController`, independent reset
noise, seed 0) and bins its routes by path length (m). Per bin: routes, the share of episodes that
arrived (within the success radius of the final cell's centre) and that fell or turned over, and
how many cells the mean end point lands in (the corrected archive's rule, target cell only):
with every episode, without the upset ones, and over the arrived ones alone. What separates the
first count from the other two is what upsets and late episodes cost. Then the ground-truth
reachable cells (`envs.ground_truth.reachable_cells`) of the bin's routes that no walked route's mean end
lands in: with `--every 1`, the cells the archive lacks, by how far the plan's way to them is. It also counts the upsets
by where the ant ended: beside the U's open end (x < 0.5 m, |y| > 2.5 m: the way out), inside the U,
or in the field beyond, and the falls that left the healthy height range upward (hops).

`--on-stall` tries a controller change: an ant that moved less than `--stall-move` m in the last
`--stall-steps` steps while a waypoint other than the final cell is its next (and it is upright) is
run from then on through the next of the 8 frames (`next-frame`), or acts with samples of the
policy's Gaussian for `--stall-steps` steps (`noise`). Writes a JSON with `--out`.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import ACT_DIM, run_cli  # noqa: E402
from envs.ground_truth import reachable_cells  # noqa: E402
from envs.reward import torso_up  # noqa: E402
from envs.symmetry import FRAMES  # noqa: E402
from eval_corrected import (LOOKAHEAD, PASS_RADIUS, RouteController, evaluate_units, open_plan,  # noqa: E402
                            route_legs, routes_from_plan)
from policy import atomic_write  # noqa: E402

FRAME_NAMES = [f.name for f in FRAMES]


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    ckpt: str | None = None
    evals: int = 10
    every: int = 1
    """walk every k-th route of the plan (1: all)"""
    bins: tuple[float, ...] = (0, 8, 12, 14, 16, 18, 20, 22, 24, 100)
    """bin edges of the route length (m)"""
    on_stall: Literal["none", "next-frame", "noise"] = "none"
    stall_steps: int = 10
    stall_move: float = 0.03
    out: str | None = None


class StallController(RouteController):
    """`RouteController` that acts on an ant standing still on its way (see the module's docstring)."""

    def __init__(self, *a, on_stall: str, stall_steps: int, stall_move: float, **kw):
        super().__init__(*a, **kw)
        self.on_stall, self.stall_steps, self.stall_move = on_stall, stall_steps, stall_move
        self.stalls = 0

    def begin(self, sims, units):
        super().begin(sims, units)
        self.frame = self.frame.astype(object)
        self.seen = np.full((len(units), self.stall_steps, 2), np.nan)   # xy of the last stall_steps steps
        self.quiet = np.zeros(len(units), dtype=int)                        # steps before a stall counts again
        self.t = 0

    def act(self, sims, a):
        xy = sims.xy(a)
        slot = self.t % self.stall_steps
        moved = np.linalg.norm(xy - self.seen[a, slot], axis=1)   # NaN (not a stall) until the window fills
        self.seen[a, slot] = xy
        self.t += 1
        on_way = (self.wp_i[a] < self.last[a]) & (torso_up(sims.qpos(a)[:, 3:7]) > 0.0)
        stalled = a[(moved < self.stall_move) & on_way & (self.quiet[a] <= 0)]
        self.stalls += len(stalled)
        self.quiet[a] -= 1
        self.quiet[stalled] = self.stall_steps
        self.seen[stalled] = np.nan
        if self.on_stall == "next-frame":
            for e in stalled:
                self.frame[e] = FRAME_NAMES[(FRAME_NAMES.index(self.frame[e]) + 1) % len(FRAME_NAMES)]
        return super().act(sims, a)

    def action_noise(self, sims, a, obs, goal_i):
        noise = super().action_noise(sims, a, obs, goal_i)
        noisy = self.quiet[a] > 0
        if self.on_stall != "noise" or not noisy.any():
            return noise
        if noise is None:
            noise = np.zeros((len(a), ACT_DIM))
        noise[noisy] = np.stack([sims.rngs[i].standard_normal(ACT_DIM) for i in a[noisy].tolist()])
        return noise


def inside_target(final_xy: np.ndarray, keep: np.ndarray, cells: np.ndarray, layout) -> np.ndarray:
    """(U,) bool: the mean end point of unit u's kept episodes lies in its own cell (False if none kept)."""
    n = keep.sum(axis=1)
    mean = (final_xy * keep[..., None]).sum(axis=1) / np.maximum(n, 1)[:, None]
    return (layout.cell_of(mean) == cells).all(axis=1) & (n > 0)


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    p = open_plan(args.plan, args.ckpt)
    routes = routes_from_plan(p.plan)[::args.every]
    cells = np.array([r.cell for r in routes])
    length = np.array([route_legs(p.layout.start, r.waypoints).sum() for r in routes])
    if args.on_stall == "none":
        ctl = RouteController(p.agent, routes, PASS_RADIUS, LOOKAHEAD)
    else:
        ctl = StallController(p.agent, routes, PASS_RADIUS, LOOKAHEAD, on_stall=args.on_stall,
                              stall_steps=args.stall_steps, stall_move=args.stall_move)
    res = evaluate_units(ctl, p.layout, np.array([r.waypoints[-1] for r in routes]), args.evals,
                         success_radius=p.success_radius)
    arrived, upset = res["arrival"] >= 0, res["fell"] | res["flipped"]
    every = np.ones_like(arrived)
    inside = {"all episodes": inside_target(res["final_xy"], every, cells, p.layout),
              "without upsets": inside_target(res["final_xy"], ~upset, cells, p.layout),
              "arrived ones": inside_target(res["final_xy"], arrived, cells, p.layout)}
    filled = np.zeros(p.layout.resolution, dtype=bool)
    filled[tuple(p.layout.cell_of(res["final_xy"].mean(axis=1)).T)] = True
    empty = reachable_cells(p.layout)[tuple(cells.T)] & ~filled[tuple(cells.T)]    # (U,): reachable, left empty
    rows = []
    print(f"{len(routes)} routes x {args.evals} evaluations, on stall: {args.on_stall}"
          + (f" ({ctl.stalls} stalls)" if args.on_stall != "none" else ""))
    print("| route length (m) | routes | arrived | fell or flipped | mean end in its cell: all / without upsets / "
          "arrived ones | reachable cells left empty |")
    print("|---|---|---|---|---|---|")
    for lo, hi in zip(args.bins[:-1], args.bins[1:]):
        s = (length >= lo) & (length < hi)
        if not s.any():
            continue
        row = {"bin_m": [lo, hi], "routes": int(s.sum()), "arrived": float(arrived[s].mean()),
               "upset": float(upset[s].mean()), **{k: int(v[s].sum()) for k, v in inside.items()},
               "empty_reachable": int(empty[s].sum())}
        rows.append(row)
        print(f"| {lo:g}-{hi:g} | {row['routes']} | {row['arrived']:.1%} | {row['upset']:.1%} | "
              f"{row['all episodes']} / {row['without upsets']} / {row['arrived ones']} | {row['empty_reachable']} |")
    print("| all | " + f"{len(routes)} | {arrived.mean():.1%} | {upset.mean():.1%} | "
          + " / ".join(str(int(v.sum())) for v in inside.values()) + f" | {int(empty.sum())} |")
    x, y = res["final_xy"][..., 0], np.abs(res["final_xy"][..., 1])
    open_end, in_u = (x < 0.5) & (y > 2.5), (x < 5.5) & (y <= 2.5)
    regions = {"by the U's open end": open_end, "inside the U": in_u, "field": ~(open_end | in_u)}
    where = {kind: {name: int((res[kind] & m).sum()) for name, m in regions.items()} for kind in ("fell", "flipped")}
    for kind, counts in where.items():
        print(f"{kind}: {int(res[kind].sum())} episodes ({res[kind].mean():.1%}); ended "
              + ", ".join(f"{name} {n}" for name, n in counts.items()))
    z_max = p.layout.healthy_z[1]
    hops = int((res["fell"] & (res["final_z"] >= z_max)).sum())    # left the healthy range upward
    print(f"falls above the {z_max:g} m ceiling (hops): {hops} of {int(res['fell'].sum())}")
    out = Path(args.out or ROOT / "bench" / "results" / f"trap_failures_{args.on_stall}.json")
    doc = {"plan": args.plan, "ckpt": p.ckpt, "evals": args.evals, "every": args.every, "on_stall": args.on_stall,
           "stalls": getattr(ctl, "stalls", None), "bins": rows, "upsets_where": where, "hops": hops,
           "arrival_rate": float(arrived.mean()), "fall_rate": float(res["fell"].mean()),
           "flip_rate": float(res["flipped"].mean())}
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(doc, indent=2) + "\n"))
    print(f"-> {out}")


if __name__ == "__main__":
    run_cli(main)
