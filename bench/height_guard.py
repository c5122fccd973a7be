"""Does cutting the policy's drive while the torso rises high stop the trap's falls?

    python bench/height_guard.py [--plan results/plan_ant_trap.json] [--every 3] [--evals 6]

Most AntTrap falls are the torso rising past the 1 m ceiling of the healthy range (BENCHMARKS.md,
"Plans from several starts"). This follows every `--every`-th route of the plan with the evaluator's
rule (`eval_corrected.RouteController`, seed 0) as it is, and with a guard that multiplies the
policy's actions by `scale` while the torso is above `z` m and rising, for each (z, scale) of
`--guards`. Per controller: arrivals, falls, flips and the routes whose mean end lies in their own
cell (the corrected archive's rule, target cell only). Writes bench/results/height_guard.json.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.trap_failures import inside_target  # noqa: E402
from eval_corrected import LOOKAHEAD, PASS_RADIUS, RouteController, evaluate_units, open_plan, routes_from_plan  # noqa: E402
from policy import atomic_write  # noqa: E402


class HeightGuard(RouteController):
    """`RouteController` whose actions are scaled by `scale` while the torso is above `z_max` m and rising."""

    def __init__(self, *a, z_max: float, scale: float, **kw):
        super().__init__(*a, **kw)
        self.z_max, self.scale = z_max, scale

    def act(self, sims, a):
        actions = super().act(sims, a)
        high = (sims.qpos(a)[:, 2] > self.z_max) & (sims.qvel(a)[:, 2] > 0.0)
        actions[high] *= self.scale
        return actions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="results/plan_ant_trap.json")
    ap.add_argument("--every", type=int, default=3, help="follow every k-th route of the plan")
    ap.add_argument("--evals", type=int, default=6)
    ap.add_argument("--guards", nargs="+", default=["0.85:0", "0.9:0", "0.85:0.5"],
                    help="z:scale pairs (m, factor on the actions)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "height_guard.json"))
    a = ap.parse_args()
    torch.set_num_threads(1)
    p = open_plan(a.plan)
    routes = routes_from_plan(p.plan)[::a.every]
    targets = np.array([r.waypoints[-1] for r in routes])
    cells = np.array([r.cell for r in routes])
    controllers = {"none": RouteController(p.agent, routes, PASS_RADIUS, LOOKAHEAD)}
    for g in a.guards:
        z, scale = (float(x) for x in g.split(":"))
        controllers[f"z > {z} m: x {scale}"] = HeightGuard(p.agent, routes, PASS_RADIUS, LOOKAHEAD, z_max=z, scale=scale)
    out = {"plan": a.plan, "routes": len(routes), "every": a.every, "evals": a.evals, "controllers": {}}
    for name, ctl in controllers.items():
        r = evaluate_units(ctl, p.layout, targets, a.evals, success_radius=p.success_radius)
        inside = int(inside_target(r["final_xy"], np.ones(r["fell"].shape, dtype=bool), cells, p.layout).sum())
        row = out["controllers"][name] = {"arrived": float((r["arrival"] >= 0).mean()), "fell": float(r["fell"].mean()),
                                          "flipped": float(r["flipped"].mean()), "mean_end_in_cell": inside}
        print(f"{name}: arrived {row['arrived']:.3f}, fell {row['fell']:.4f}, flipped {row['flipped']:.4f}, "
              f"mean end in its cell {inside} of {len(routes)}", flush=True)
    atomic_write(Path(a.out), lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
