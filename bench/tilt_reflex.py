"""Replay an evaluation's upset episodes under a tilt reflex: how many of them stay upright.

    python bench/tilt_reflex.py --plan results/plan_ant_maze.json --stall-steps 40 \
        --episodes results/planner_study/ft_soup_axis1_turn1_stall40_plan_ant_maze_evals5_episodes.npz \
        --variants none negate:0.6 negate:0.7 negate:0.8 zero:0.6 stand:0.6

Every episode of the `--episodes` file (`eval_corrected.py --episodes-out`) that fell or was ever upside
down is run again from its own seed (`eval_corrected.episode_seed` of its cell and evaluation), so
with the mean action and the same controller options it replays exactly (variant `none` checks that:
every one upset again). A variant MODE:U acts differently while the torso's uprightness (`torso_up`:
1 upright, -1 on its back) is below U: `negate` the policy's action, `zero` no torque, `half` half the action, `sample` the policy's samples, `stand` the goal moved
under the torso. Only episodes that tilt below U can change, so the replay measures what a reflex
saves. What it costs elsewhere: the variants named in `--first-eval` also run every route's evaluation 0
(as long as 1/N of the evaluation), against the file's. Writes `--out` (JSON).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import eval_corrected as ec  # noqa: E402
from bench.compare_episodes import plan_episodes  # noqa: E402
from envs import ACT_DIM, UserError, run_cli  # noqa: E402
from envs.reward import torso_up  # noqa: E402
from policy import atomic_write  # noqa: E402

MODES = ("negate", "zero", "half", "sample", "stand")


@dataclass
class Args:
    plan: str = "results/plan_ant_maze.json"
    episodes: str = "results/planner_study/ft_soup_axis1_turn1_stall40_plan_ant_maze_evals5_episodes.npz"
    """the evaluation's episodes (.npz from eval_corrected.py --episodes-out) of this plan"""
    stall_steps: int = 40
    """the evaluation's --stall-steps (a replay needs the options the evaluation ran with)"""
    variants: tuple[str, ...] = ("none", "negate:0.6", "negate:0.7", "negate:0.8")
    """none, or MODE:U with MODE one of negate, zero, half, sample, stand"""
    first_eval: tuple[str, ...] = ()
    """variants that also run evaluation 0 of every route, against the file's: what the reflex
    changes in the episodes that would not have gone down"""
    seed: int = 0
    """the evaluation's --seed"""
    out: str = "bench/results/tilt_reflex.json"


class ReflexController(ec.RouteController):
    """The evaluator's controller; below uprightness `below` it acts by `mode` instead."""

    def __init__(self, *a, mode: str, below: float, **kw):
        super().__init__(*a, **kw)
        self.mode, self.below = mode, below

    def act(self, sims, a):
        self.tilted = torso_up(sims.qpos(a)[:, 3:7]) < self.below
        actions = super().act(sims, a)
        actions[self.tilted] *= {"negate": -1.0, "zero": 0.0, "half": 0.5}.get(self.mode, 1.0)
        return actions

    def goal_points(self, a, xy, goal_i):
        goals = super().goal_points(a, xy, goal_i).copy()
        if self.mode == "stand":
            goals[self.tilted] = xy[self.tilted]
        return goals

    def action_noise(self, sims, a, obs, goal_i):
        noise = super().action_noise(sims, a, obs, goal_i)
        if self.mode == "sample" and self.tilted.any():
            noise = np.zeros((len(a), ACT_DIM)) if noise is None else noise
            noise[self.tilted] = np.stack([sims.rngs[i].standard_normal(ACT_DIM) for i in a[self.tilted].tolist()])
        return noise


def went_down(res: dict) -> np.ndarray:
    """Episodes that fell or were upside down at any step (`evaluate_units` results)."""
    return res["fell"] | (res["flip_step"] >= 0)


def parse_variant(text: str) -> tuple[str, float]:
    if text == "none":
        return "none", -np.inf
    mode, _, below = text.partition(":")
    try:
        value = float(below)
    except ValueError:
        value = None
    if mode not in MODES or value is None:
        raise UserError(f"variant '{text}': give none or MODE:U with MODE one of {', '.join(MODES)} and U a number")
    return mode, value


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    variants = [(v, *parse_variant(v)) for v in dict.fromkeys(args.variants + args.first_eval)]
    plan = ec.open_plan(args.plan)
    routes = ec.routes_from_plan(plan.plan)
    ep = plan_episodes(args.episodes, [r.cell for r in routes], args.plan)
    upset = went_down(ep)
    units, evals = np.nonzero(upset)
    replayed = [routes[u] for u in units]
    targets = np.array([r.waypoints[-1] for r in replayed])
    seed_of = ec.episode_seed
    out = {"plan": args.plan, "episodes": args.episodes, "stall_steps": args.stall_steps,
           "evaluation_episodes": int(upset.size), "upset_episodes": len(units), "variants": {}}
    print(f"{len(units)} of {upset.size} episodes upset; replaying them")
    print("| variant | upset again | upright at the end | arrived | ended within 0.5 m | mean final error |")
    try:   # replay i is evaluation `evals[i]` of route `units[i]`
        ec.episode_seed = lambda seed, i, k, shared: seed_of(seed, int(units[i]), int(evals[i]), shared)
        for name, mode, below in variants:
            ctl = ReflexController(plan.agent, replayed, ec.PASS_RADIUS, ec.LOOKAHEAD, "mean",
                                   stall_steps=args.stall_steps, mode=mode, below=below)
            t0 = time.time()
            res = ec.evaluate_units(ctl, plan.layout, targets, 1, success_radius=plan.success_radius, seed=args.seed,
                                    batch=len(replayed), progress=False)
            err = np.linalg.norm(res["final_xy"][:, 0] - targets, axis=1)
            r = out["variants"][name] = {
                "upset_again": int(went_down(res).sum()),
                "upright_at_end": int((~res["fell"] & ~res["flipped"]).sum()),
                "arrived": int((res["arrival"] >= 0).sum()), "ended_within_0.5m": int((err < 0.5).sum()),
                "mean_final_error_m": float(err.mean()), "wall_s": round(time.time() - t0)}
            print(f"| {name} | {r['upset_again']} | {r['upright_at_end']} | {r['arrived']} | {r['ended_within_0.5m']} | "
                  f"{r['mean_final_error_m']:.2f} m |", flush=True)
    finally:
        ec.episode_seed = seed_of
    if args.first_eval:
        print("\nevaluation 0 of every route against the file's")
        print("| variant | upset | upset in the file | only here | only in the file | episodes changed | mean final error |")
        targets = np.array([r.waypoints[-1] for r in routes])
        before_upset, before_xy = upset[:, 0], ep["final_xy"][:, 0]
        for name, mode, below in (v for v in variants if v[0] in args.first_eval):
            ctl = ReflexController(plan.agent, routes, ec.PASS_RADIUS, ec.LOOKAHEAD, "mean",
                                   stall_steps=args.stall_steps, mode=mode, below=below)
            res = ec.evaluate_units(ctl, plan.layout, targets, 1, success_radius=plan.success_radius, seed=args.seed,
                                    progress=False)
            up = went_down(res)[:, 0]
            r = out["variants"].setdefault(name, {})["first_eval"] = {
                "upset": int(up.sum()), "upset_in_file": int(before_upset.sum()),
                "only_here": int((up & ~before_upset).sum()), "only_in_file": int((~up & before_upset).sum()),
                "changed": int((np.linalg.norm(res["final_xy"][:, 0] - before_xy, axis=1) > 1e-6).sum()),
                "mean_final_error_m": float(np.linalg.norm(res["final_xy"][:, 0] - targets, axis=1).mean())}
            print(f"| {name} | {r['upset']} | {r['upset_in_file']} | {r['only_here']} | {r['only_in_file']} | "
                  f"{r['changed']} | {r['mean_final_error_m']:.2f} m |", flush=True)
    atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
