"""How policies follow the same routes of a plan: arrival, final error, falls and flips.

    python bench/route_outcomes.py --plan results/generalization_plans/plan_ant_zigzag.json \
        --ckpts results/policy.safetensors results/study_ft_hold100.safetensors --independent

`--routes` routes drawn at random (seed 0, `eval_corrected.sample_routes`), `--evals` evaluations
each with the evaluator's rule (`eval_corrected.evaluate_routes`: look-ahead, pass radius, then the
final cell held to the end of the episode), once per `--route-actions` mode and `--lookaheads`
value, `--corner-tolerances` value (every route followed with that tolerance; default: each
route's own, as in the evaluator) and `--frames` entry (every route walked through that symmetry, or
with "safest" each through its safest by a `bench/turn_stability.py` table; default: each route's own). Per policy and variant, the fraction of episodes that came within 0.3 m of the final cell
(`arrived`), ended within 0.5 m of it, ended by a fall, or ended alive on the ant's back
(`flipped`); the mean final error (m); and the worst single evaluation's fraction of routes that
fell or flipped. Without `--independent` every route's evaluation k starts from the same reset
noise (`shared_noise=True`, the protocol of the route JSONs before session 7), so routes that share
a stretch fail together; with it each (route, evaluation) has its own noise and the fractions are
independent trials. Writes `--out` (JSON).
"""
from __future__ import annotations

import itertools
import json
import sys
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import UserError, run_cli  # noqa: E402
from envs.symmetry import frame_names  # noqa: E402
from envs.turns import load_turn_table, safest_frame  # noqa: E402
from envs.layout import layout_from_dict  # noqa: E402
from eval_corrected import LOOKAHEAD, evaluate_routes, load_plan, routes_from_plan, sample_routes  # noqa: E402
from policy import atomic_write, load_policy  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_maze.json"
    ckpts: tuple[str, ...] = ("results/policy.safetensors",)
    routes: int = 40
    evals: int = 4
    independent: bool = False
    """every (route, evaluation) its own reset noise: routes that share a stretch then fail
    independently (with shared noise one event fails a whole branch)"""
    route_actions: tuple[str, ...] = ("mean",)
    """controller modes to compare (eval_corrected.py --route-actions): mean, sample"""
    lookaheads: tuple[float, ...] = (LOOKAHEAD,)
    """look-aheads (m) to compare (eval_corrected.py --lookahead)"""
    frames: tuple[str, ...] = ()
    """walk every route through each of these symmetries in turn (envs/symmetry.py); "safest": each
    route through its safest frame by the --turn-table; none: each route's own"""
    turn_table: str | None = None
    """a bench/turn_stability.py table, for --frames safest"""
    corner_tolerances: tuple[float, ...] = ()
    """corner tolerances (m) to compare (eval_corrected.py --corner-tolerance); none: each route's own"""
    out: str = "bench/results/route_outcomes.json"


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    plan = load_plan(args.plan)
    layout = layout_from_dict(plan["layout"])
    chosen = sample_routes(routes_from_plan(plan), args.routes)
    targets = np.array([r.waypoints[-1] for r in chosen])
    named = [f for f in args.frames if f != "safest"]
    frames = {name: [name] * len(chosen) for name in (frame_names(named) if named else [])}
    if "safest" in args.frames:
        if not args.turn_table:
            raise UserError("--frames safest picks each route's frame by a --turn-table: give one")
        table = load_turn_table(args.turn_table)
        frames["safest"] = [safest_frame(np.vstack([layout.start, r.waypoints]), table) for r in chosen]
    out = {"plan": args.plan, "routes": len(chosen), "evals": args.evals, "independent": args.independent,
           "policies": {}}
    print("| policy | arrived | final error < 0.5 m | mean final error | fell | flipped | worst evaluation |")
    for ck in args.ckpts:
        agent, _ = load_policy(ck)
        for mode, lookahead, tolerance, frame in itertools.product(args.route_actions, args.lookaheads,
                                                                   args.corner_tolerances or (None,), list(frames) or (None,)):
            routes = chosen if tolerance is None else [replace(r, corner_tolerance=tolerance) for r in chosen]
            if frame is not None:
                routes = [replace(r, frame=frames[frame][i]) for i, r in enumerate(routes)]
            res = evaluate_routes(agent, layout, routes, args.evals, success_radius=0.3, route_actions=mode,
                                  lookahead=lookahead, shared_noise=not args.independent, progress=False)
            err = np.linalg.norm(res["final_xy"] - targets[:, None], axis=2)
            variant = ([mode] * (len(args.route_actions) > 1)
                       + [f"look-ahead {lookahead:g} m"] * (len(args.lookaheads) > 1)
                       + ([f"corner tolerance {tolerance:g} m"] if tolerance is not None else [])
                       + ([f"frame {frame}"] if frame is not None else []))
            key = f"{ck} ({', '.join(variant)})" if variant else ck
            r = out["policies"][key] = {
                "route_actions": mode, "lookahead": lookahead, "corner_tolerance": tolerance, "frame": frame,
                "frames": dict(Counter(r.frame for r in routes)), "arrived": float((res["arrival"] >= 0).mean()),
                "final_error_below_0.5m": float((err < 0.5).mean()), "mean_final_error_m": float(err.mean()),
                "fell": float(res["fell"].mean()), "flipped": float(res["flipped"].mean()),
                "worst_eval_fell_or_flipped": float((res["fell"] | res["flipped"]).mean(axis=0).max())}
            print(f"| {key} | {100 * r['arrived']:.1f}% | {100 * r['final_error_below_0.5m']:.1f}% | "
                  f"{r['mean_final_error_m']:.2f} m | {100 * r['fell']:.1f}% | {100 * r['flipped']:.1f}% | "
                  f"{100 * r['worst_eval_fell_or_flipped']:.0f}% |", flush=True)
    atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
