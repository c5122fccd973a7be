"""Route following of several policies on the same plan: arrival and final error along long routes.

    python bench/route_arrival.py --plan results/study_ft_progress10_maze/plan_ant_maze.json \
        --ckpts results/policy.safetensors results/study_ft_progress5_cont.safetensors \
                results/study_ft_progress10.safetensors

`--routes` routes drawn at random (seed 0) from the plan, `--evals` evaluations each with the
evaluator's rule (`eval_corrected.evaluate_routes`: look-ahead, pass radius, then the final cell
held to the end of the episode), once per `--route-actions` mode. Per policy and mode: the fraction
of episodes whose torso came within the success radius (0.3 m) of the final cell, the fraction
ending within 0.5 m of it, the mean final error (m) and the fall rate. Writes
bench/results/route_arrival.json.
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

from envs import run_cli  # noqa: E402
from envs.layout import layout_from_dict  # noqa: E402
from eval_corrected import evaluate_routes, load_plan, routes_from_plan, sample_routes  # noqa: E402
from policy import atomic_write, load_policy  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_maze.json"
    ckpts: tuple[str, ...] = ("results/policy.safetensors",)
    routes: int = 150
    evals: int = 1
    route_actions: tuple[str, ...] = ("mean",)
    """controller modes to compare (eval_corrected.py --route-actions): mean, sample"""
    out: str = "bench/results/route_arrival.json"


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    plan = load_plan(args.plan)
    layout = layout_from_dict(plan["layout"])
    chosen = sample_routes(routes_from_plan(plan), args.routes)
    targets = np.array([r.waypoints[-1] for r in chosen])
    out = {"plan": args.plan, "routes": len(chosen), "policies": {}}
    for ck in args.ckpts:
        agent, _ = load_policy(ck)
        for mode in args.route_actions:
            res = evaluate_routes(agent, layout, chosen, args.evals, success_radius=0.3, route_actions=mode,
                                  progress=False)
            err = np.linalg.norm(res["final_xy"] - targets[:, None], axis=2)
            key = ck if len(args.route_actions) == 1 else f"{ck} ({mode})"
            r = out["policies"][key] = {"route_actions": mode, "evals": args.evals,
                                        "arrived": float((res["arrival"] >= 0).mean()),
                                        "final_error_below_0.5m": float((err < 0.5).mean()),
                                        "mean_final_error_m": float(err.mean()), "fall_rate": float(res["fell"].mean())}
            print(f"| {key} | {100 * r['arrived']:.1f}% | {100 * r['final_error_below_0.5m']:.1f}% | "
                  f"{r['mean_final_error_m']:.2f} | {100 * r['fall_rate']:.1f}% |", flush=True)
    atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
