"""Speed through a straight chain of waypoints: the paper's rule of following a route, on open ground.

    python bench/waypoint_chain.py --ckpts results/policy.safetensors runs/policy_open/policy.safetensors

On the open floor, `--ants` ants each get a random heading and a chain of `--waypoints` points
`--spacing` m apart along it (0.9375 m: one AntTrap cell). The goal is the chain's next point; the ant
advances to the point after it once its torso is within the advance radius, as an evaluator that hands
the waypoints one by one does. Per policy and advance radius: the share of ants that reach the last
point within `--steps` (0.05 s each), their mean speed (chain length / time to its end, m/s), and the
share that fell or turned over. Writes bench/results/waypoint_chain.json.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from envs import AntGoalSims, load_layout, run_cli
from envs.reward import torso_up
from envs.validation import check_args
from policy import atomic_write, load_policy


@dataclass
class Args:
    ckpts: tuple[str, ...] = ("results/policy.safetensors",)
    """policy checkpoints to measure"""
    radii: tuple[float, ...] = (0.3, 0.5)
    """m: advance to the next waypoint within this distance of the current one"""
    spacing: float = 0.9375
    """m between waypoints"""
    waypoints: int = 12
    """waypoints in the chain (the first is `spacing` ahead of the start)"""
    ants: int = 32
    """ants, one chain each"""
    steps: int = 600
    """steps (0.05 s each) allowed for the chain"""
    seed: int = 0
    """seed of the headings and the reset noise"""
    out: str = "bench/results/waypoint_chain.json"
    """JSON file to write"""


def chain_run(agent, radius: float, spacing: float, waypoints: int, ants: int, steps: int, seed: int) -> dict:
    """Follow each ant's chain with advance radius `radius` (m). Returns the step each ant reached its
    last point (ants,), -1 if it did not, whether it fell or turned over (ants,) and the control step (s)."""
    sims = AntGoalSims(load_layout("ant_open"), ants, success_radius=radius, max_episode_steps=steps + 1,
                       flip_terminates=True, nthread=2)
    try:
        sims.seed(np.arange(ants) + seed * ants)
        sims.reset()
        angle = np.random.default_rng(seed).uniform(0, 2 * np.pi, ants)
        heading = np.stack([np.cos(angle), np.sin(angle)], 1)
        points = sims.xy()[:, None, :] + spacing * np.arange(1, waypoints + 1)[None, :, None] * heading[:, None, :]
        nxt = np.zeros(ants, dtype=int)
        done_at = np.full(ants, -1)
        upset = np.zeros(ants, dtype=bool)
        for t in range(steps):
            a = np.flatnonzero((done_at < 0) & ~upset)
            if not len(a):
                break
            sims.set_goal(points[a, nxt[a]], a)
            _, _, term, _, info = sims.step(agent.act(sims.observe(a)), a)
            upset[a[term]] = True
            near = info["distance"] < radius
            last = near & (nxt[a] == waypoints - 1)
            done_at[a[last & ~term]] = t + 1
            nxt[a[near & ~last]] += 1
        upset |= (done_at < 0) & (torso_up(sims.qpos()[:, 3:7]) <= 0)
    finally:
        sims.close()
    return {"done_at": done_at, "upset": upset, "dt": sims.dt}


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpts",), outputs=("out",))
    torch.set_num_threads(1)
    length = args.spacing * args.waypoints
    out = {"ants": args.ants, "steps": args.steps, "spacing_m": args.spacing, "waypoints": args.waypoints,
           "chain_m": length, "seed": args.seed, "policies": {}}
    for ckpt in args.ckpts:
        agent, _ = load_policy(ckpt)
        rows = {}
        for r in args.radii:
            res = chain_run(agent, r, args.spacing, args.waypoints, args.ants, args.steps, args.seed)
            done = res["done_at"] >= 0
            speed = length / (res["done_at"][done] * res["dt"]) if done.any() else np.array([np.nan])
            rows[f"{r:g}"] = {"finished": float(done.mean()), "mean_speed_mps": float(np.mean(speed)),
                              "upset": float(res["upset"].mean())}
            print(f"{ckpt}  advance within {r:g} m: {done.mean():.0%} finish {length:.2f} m in "
                  f"{args.steps * res['dt']:.0f} s, mean speed {np.mean(speed):.2f} m/s, upset {res['upset'].mean():.0%}")
        out["policies"][ckpt] = rows
    path = Path(args.out)
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
