"""How far the ant walks before it turns over: flips per kilometre on the open floor.

    python bench/walk_stability.py --ckpts results/policy.safetensors results/ft_progress5_policy.safetensors

Each of `--envs` episodes walks a chain of goals on `ant_open` (a new goal drawn in a disc of
`--goal-radius` m around the torso each time one is reached, the policy's mean action) for
`--steps` steps (0.05 s each) or until the torso first turns upside down. A planned route is such a
chain, and a flip anywhere on it loses the cell, so the flip hazard per metre walked is what a
long route multiplies. Same seeds for every checkpoint. Prints per checkpoint: episodes flipped,
fallen, distance walked, flips per km, goals reached; writes a JSON with `--out`.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import tyro
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import AntGoalSims, load_layout, run_cli  # noqa: E402
from envs.reward import torso_up  # noqa: E402
from policy import atomic_write, load_policy  # noqa: E402


@dataclass
class Args:
    ckpts: list[str] = field(default_factory=lambda: ["results/policy.safetensors"])
    envs: int = 256
    steps: int = 1000
    goal_radius: float = 3.0
    seed: int = 0
    nthread: int = 2
    out: str | None = None


def walk(ckpt: str, args: Args) -> dict:
    agent, _ = load_policy(ckpt)
    sims = AntGoalSims(load_layout("ant_open"), args.envs, goal_radius=args.goal_radius,
                       resample_goal_on_success=True, max_episode_steps=args.steps + 1, nthread=args.nthread)
    try:
        idx = np.arange(args.envs)
        sims.seed([args.seed * 100_003 + i for i in idx], idx)
        sims.reset(idx)
        obs = sims.observe(idx)
        alive = np.ones(args.envs, dtype=bool)
        flip_step = np.full(args.envs, -1)
        end_step = np.full(args.envs, args.steps)     # the step a walk ended: a flip, a fall, or the last
        walked = np.zeros(args.envs)
        goals = np.zeros(args.envs, dtype=int)
        for t in tqdm(range(1, args.steps + 1), desc=Path(ckpt).stem, unit="step", dynamic_ncols=True):
            a = np.flatnonzero(alive)
            if not len(a):
                break
            before = sims.xy(a)
            obs[a], _, term, _, info = sims.step(agent.act(obs[a]), a)
            walked[a] += np.linalg.norm(info["xy"] - before, axis=1)
            goals[a] += info["goal_reached"]
            down = torso_up(sims.qpos(a)[:, 3:7]) < 0.0
            flip_step[a[down]] = t
            end_step[a[down | term]] = t
            alive[a[down | term]] = False
        fell = ~alive & (flip_step < 0)
    finally:
        sims.close()
    km = walked.sum() / 1000.0
    return {"ckpt": ckpt, "episodes": args.envs, "steps": args.steps, "flipped": float((flip_step >= 0).mean()),
            "fell": float(fell.mean()), "km_walked": float(km), "flips_per_km": float((flip_step >= 0).sum() / km),
            "mean_speed_m_s": float(walked.sum() / (end_step.sum() * sims.dt)),
            "goals_reached": int(goals.sum()), "median_flip_step": float(np.median(flip_step[flip_step >= 0]))
            if (flip_step >= 0).any() else None}


def main() -> None:
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    rows = [walk(c, args) for c in args.ckpts]
    for r in rows:
        print(f"{r['ckpt']}: flipped {100 * r['flipped']:.1f}%, fell {100 * r['fell']:.1f}% of {r['episodes']} "
              f"walks of {r['steps']} steps; {r['km_walked']:.1f} km at {r['mean_speed_m_s']:.2f} m/s, "
              f"{r['flips_per_km']:.2f} flips/km, {r['goals_reached']} goals")
    if args.out:
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(
            json.dumps({"args": vars(args), "rows": rows}, indent=2) + "\n"))


if __name__ == "__main__":
    run_cli(main)
