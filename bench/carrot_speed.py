"""Cruise speed against goal distance: the goal is kept D m ahead of the ant (a carrot on a stick).

    python bench/carrot_speed.py --ckpts results/policy.safetensors runs/<run>/policy.safetensors

On the open floor, `--ants` ants each get a fixed random heading; every step the goal is reset to
the torso's xy plus D m along that heading, so the goal never comes nearer and the ant walks as
fast as it will toward a goal D m away. Route following does the same with its look-ahead point
(`eval_corrected.py --lookahead`, 2 m): this measures which look-ahead the policy runs fastest at and
how fast that is. Per policy and D: the median speed over the last half of the episode (m/s, ants
still up), the median step at which 4 m are behind (the start from rest) and the fraction fallen.
Writes bench/results/carrot_speed.json.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from bench import ROOT
from envs import AntGoalSims, load_layout, run_cli
from envs.validation import check_args
from policy import atomic_write, load_policy


@dataclass
class Args:
    ckpts: tuple[str, ...] = ("results/policy.safetensors",)
    """policy checkpoints to measure"""
    distances: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
    """carrot distances D (m)"""
    ants: int = 128
    """ants, each with its own random heading"""
    steps: int = 200
    """episode length (0.05 s steps); the cruise speed is measured over its second half"""
    milestone: float = 4.0
    """m along the heading whose passing step is reported (the start from rest)"""
    seed: int = 0
    """seed of the headings and the reset noise"""
    out: str = "bench/results/carrot_speed.json"
    """JSON file to write"""


def carrot_run(agent, distance: float, ants: int, steps: int, seed: int,
               headings: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Progress (steps, ants) in m along each ant's heading with the goal kept `distance` m ahead,
    NaN from the step an ant falls; and the control step (s). The headings (ants,), radians, are
    drawn uniformly from `seed` unless given."""
    sims = AntGoalSims(load_layout("ant_open"), ants, success_radius=0.3, max_episode_steps=steps + 1, nthread=2)
    try:
        sims.seed(np.arange(ants) + seed * ants)
        sims.reset()
        angle = np.random.default_rng(seed).uniform(0, 2 * np.pi, ants) if headings is None else headings
        heading = np.stack([np.cos(angle), np.sin(angle)], 1)
        origin = sims.xy().copy()
        alive = np.ones(ants, dtype=bool)
        progress = np.full((steps, ants), np.nan)
        for t in range(steps):
            a = np.flatnonzero(alive)
            if not len(a):
                break
            sims.set_goal(sims.xy(a) + distance * heading[a], a)
            _, _, term, _, _ = sims.step(agent.act(sims.observe(a)), a)
            alive[a[term]] = False
            progress[t, alive] = ((sims.xy() - origin) * heading).sum(1)[alive]
    finally:
        sims.close()
    return progress, sims.dt


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpts",), outputs=("out",))
    torch.set_num_threads(1)
    half = args.steps // 2
    out = {"ants": args.ants, "steps": args.steps, "milestone_m": args.milestone, "policies": {}}
    for ckpt in args.ckpts:
        agent, _ = load_policy(ckpt)
        rows = {}
        for d in args.distances:
            p, dt = carrot_run(agent, d, args.ants, args.steps, args.seed)
            up = ~np.isnan(p[-1])
            cruise = (p[-1, up] - p[half - 1, up]) / ((args.steps - half) * dt)
            passed = np.array([np.argmax(col > args.milestone) + 1 if (col > args.milestone).any() else -1
                               for col in p.T])
            rows[f"{d:g}"] = {"cruise_speed_mps": float(np.median(cruise)) if up.any() else None,
                              "milestone_step": float(np.median(passed[passed > 0])) if (passed > 0).any() else None,
                              "passed_milestone": float((passed > 0).mean()), "fell": float(1 - up.mean())}
            r = rows[f"{d:g}"]
            print(f"{ckpt}  D {d:4.1f} m: cruise {r['cruise_speed_mps'] or 0:.2f} m/s, {args.milestone:g} m passed "
                  f"by {r['passed_milestone']:.0%} (median step {r['milestone_step'] or float('nan'):.0f}), "
                  f"fell {r['fell']:.1%}")
        out["policies"][ckpt] = rows
    path = ROOT / args.out
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
