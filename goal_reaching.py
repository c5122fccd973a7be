"""Goal-reaching evaluation of a policy: success rate, steps and speed per goal distance.

From random start states (reset noise), goals are placed at fixed distances in random directions
around the start; the policy (mean action) runs until the torso is within the success radius or
`max_steps` pass. Speed is the distance gained toward the goal per second until success (m/s).

    python goal_reaching.py --ckpt results/policy.safetensors --env ant_open --num-goals 500
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from envs import AntGoalSims, load_layout, run_cli
from envs.errors import UserError
from envs.validation import check_args, refuse_overwrite
from policy import Agent, atomic_write, load_policy


def evaluate_goal_reaching(agent: Agent, layout, distances, goals_per_distance: int, *, max_steps: int = 200,
                           success_radius: float = 0.5, hold_steps: int = 0, seed: int = 0, batch: int = 256,
                           nthread: int = 2, sims_class=AntGoalSims) -> dict:
    """Per distance (m): success rate, mean steps to success, mean speed toward the goal (m/s), fall rate.

    `distances` may hold numbers or a (low, high) pair meaning distances uniform in that range.
    Speed of a success after k steps from d0 metres: (d0 - success_radius) / (k * 0.05 s), the
    distance it had to cover over the time it took. With `hold_steps` > 0, each ant that arrives
    keeps the same goal for that many more steps (as the evaluation's final cell does), adding the
    fraction of those steps spent within the success radius (`hold_inside_rate`) and the mean
    distance to the goal (m) after them (`hold_final_distance_m`; an ant that falls meanwhile
    counts with its distance when it fell). `sims_class` lets tests drive a stand-in.
    """
    layout = load_layout(layout)
    rng = np.random.default_rng(seed)
    results = {}
    for spec in distances:
        n = goals_per_distance
        d0 = rng.uniform(*spec, n) if isinstance(spec, (tuple, list)) else np.full(n, float(spec))
        angle = rng.uniform(0, 2 * np.pi, n)
        steps = np.full(n, -1)
        fell = np.zeros(n, dtype=bool)
        inside = np.zeros(n)
        final_distance = np.full(n, np.nan)
        for lo in range(0, n, batch):
            hi = min(n, lo + batch)
            sims = sims_class(layout, hi - lo, success_radius=success_radius,
                              max_episode_steps=max_steps + hold_steps + 1, nthread=nthread)
            sims.seed(rng.integers(0, 2**31, hi - lo))
            sims.reset()
            origin = sims.xy()
            sims.set_goal(origin + d0[lo:hi, None] * np.stack([np.cos(angle[lo:hi]), np.sin(angle[lo:hi])], 1))
            active = np.arange(hi - lo)
            obs = sims.observe()
            for t in range(1, max_steps + hold_steps + 1):
                o, _, term, _, info = sims.step(agent.act(obs[active]), active)
                obs[active] = o
                g = lo + active
                arrived_before = steps[g] > 0
                steps[g[info["success"] & ~arrived_before]] = t
                inside[g[arrived_before]] += info["success"][arrived_before]
                arrived = steps[g] > 0
                fell[g[term & ~arrived]] = True
                held_out = arrived & (t - steps[g] >= hold_steps)
                hold_ended = held_out | (arrived & term)
                final_distance[g[hold_ended]] = info["distance"][hold_ended]
                done = term | held_out | (~arrived & (t >= max_steps))
                active = active[~done]
                if not len(active):
                    break
            sims.close()
        ok = steps > 0
        speed = (d0[ok] - success_radius) / (steps[ok] * sims.dt)
        key = f"{spec[0]:g}-{spec[1]:g}" if isinstance(spec, (tuple, list)) else f"{float(spec):g}"
        results[key] = {
            "goals": int(n), "success_rate": float(ok.mean()), "fall_rate": float(fell.mean()),
            "mean_steps": float(steps[ok].mean()) if ok.any() else None,
            "mean_speed_mps": float(speed.mean()) if ok.any() else None,
        }
        if hold_steps:
            results[key]["hold_inside_rate"] = float(inside[ok].mean() / hold_steps) if ok.any() else None
            results[key]["hold_final_distance_m"] = float(final_distance[ok].mean()) if ok.any() else None
    return results


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    """policy checkpoint (.safetensors written by ppo_goal.py)"""
    env: str = "ant_open"
    """layout name or path; goals are placed around the start"""
    num_goals: int = 500
    """goals per distance"""
    distances: tuple[float, ...] = (0.75, 1.5, 2.5)
    """fixed goal distances (m); the uniform range [0.5, goal_radius] is always added"""
    max_steps: int = 200
    """steps (0.05 s each) allowed per goal"""
    hold_steps: int = 0
    """after arriving, keep the goal this many more steps and report how well the ant stays on it"""
    seed: int = 0
    out: str | None = None
    """write the JSON here as well as printing it"""


def main() -> None:
    args = check_args(tyro.cli(Args))
    refuse_overwrite({"--ckpt": args.ckpt, "--env": args.env}, {"--out": args.out})
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    if args.num_goals < 1:
        raise UserError("--num-goals must be at least 1")
    if args.hold_steps < 0:
        raise UserError("--hold-steps must be 0 or more")
    agent, meta = load_policy(args.ckpt)
    r = float(meta.get("goal_radius", 3.0))
    res = evaluate_goal_reaching(agent, args.env, [*args.distances, r, (0.5, r)], args.num_goals,
                                 max_steps=args.max_steps, hold_steps=args.hold_steps,
                                 success_radius=float(meta.get("success_radius", 0.5)),
                                 seed=args.seed)
    out = {"ckpt": args.ckpt, "env": args.env, "max_steps": args.max_steps, "hold_steps": args.hold_steps,
           "results": res}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(text + "\n"))


if __name__ == "__main__":
    run_cli(main)
