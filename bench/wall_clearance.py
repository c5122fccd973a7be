"""How close the ant's torso gets to a wall: the body radius behind envs.ground_truth.

    python bench/wall_clearance.py                     # shipped policy, 200 goals per offset

A straight wall (capsule, radius 0.5 m, face at x = 2.5) stands 2.5 m in front of the start. Goals
are set `offset` metres in front of the face (y uniform in [-1.5, 1.5]) and the policy (mean
action) is driven at them for `steps` steps, holding the goal after reaching it. Per offset: the
fraction of goals the torso came within the planner's probe radius of, falls, and the percentiles
of each episode's closest torso-to-face distance. Where the torso can no longer reach goals and
its closest approach levels off, the legs are against the wall: that distance is the ant's
radius for the ground truth (ANT_BODY_RADIUS). Writes bench/results/wall_clearance.json.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from bench import ROOT
from envs import AntGoalSims, run_cli
from envs.ground_truth import wall_clearance
from envs.layout import layout_from_dict
from envs.validation import check_args
from policy import atomic_write, load_policy


WALL_FACE_X = 2.5


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    offsets: tuple[float, ...] = (0.0, 0.3, 0.5, 0.8, 1.2)
    """goal distances (m) in front of the wall face"""
    goals: int = 200
    """goals per offset"""
    steps: int = 200
    """steps (0.05 s) per goal"""
    success_radius: float = 0.3
    """the planner's probe radius"""
    seed: int = 0
    out: str = "bench/results/wall_clearance.json"


def wall_layout():
    return layout_from_dict({
        "name": "wall_probe", "walls": [{"from": [WALL_FACE_X + 0.5, -10], "to": [WALL_FACE_X + 0.5, 10],
                                         "radius": 0.5}],
        "start": [0, 0], "bounds": {"low": [-5, -10], "high": [5, 10]}, "resolution": [10, 20],
        "episode_length": 1000, "healthy_z": [0.2, 1.0], "task_reward": {"kind": "forward_velocity"},
        "reward_offset": 0.0, "success_radius": 0.5})


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpt",), outputs=("out",))
    torch.set_num_threads(1)
    agent, _ = load_policy(args.ckpt)
    layout = wall_layout()
    rng = np.random.default_rng(args.seed)
    out = {"ckpt": args.ckpt, "goals": args.goals, "steps": args.steps, "success_radius": args.success_radius,
           "offsets": {}}
    for offset in args.offsets:
        sims = AntGoalSims(layout, args.goals, success_radius=args.success_radius,
                           max_episode_steps=args.steps + 1, nthread=2)
        sims.seed(rng.integers(0, 2**31, args.goals))
        sims.reset()
        sims.set_goal(np.stack([np.full(args.goals, WALL_FACE_X - offset), rng.uniform(-1.5, 1.5, args.goals)], 1))
        obs = sims.observe()
        reached = np.zeros(args.goals, dtype=bool)
        fell = np.zeros(args.goals, dtype=bool)
        closest = np.full(args.goals, np.inf)
        active = np.arange(args.goals)
        for _ in range(args.steps):
            o, _, term, _, info = sims.step(agent.act(obs[active]), active)
            obs[active] = o
            reached[active[info["success"]]] = True
            closest[active] = np.minimum(closest[active], wall_clearance(layout, info["xy"]))
            fell[active[term]] = True
            active = active[~term]
            if not len(active):
                break
        sims.close()
        p10, p50, p90 = np.percentile(closest, [10, 50, 90])
        out["offsets"][f"{offset:g}"] = {"reached": float(reached.mean()), "fell": float(fell.mean()),
                                         "closest_p10": p10, "closest_median": p50, "closest_p90": p90}
        print(f"goal {offset:g} m from the face: reached {reached.mean():.0%}, fell {fell.mean():.0%}, "
              f"closest torso-face distance p10/p50/p90 {p10:.2f}/{p50:.2f}/{p90:.2f} m")
    text = json.dumps(out, indent=2)
    atomic_write(ROOT / args.out, lambda tmp: Path(tmp).write_text(text + "\n"))


if __name__ == "__main__":
    run_cli(main)
