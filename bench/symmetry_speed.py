"""Cruise speed per heading of a policy run through each of the ant's 8 symmetries (envs/symmetry.py).

    python bench/symmetry_speed.py --ckpt results/policy.safetensors

As bench/carrot_speed.py: on the open floor, each ant walks toward a goal kept D m ahead along its
own fixed heading, from the reset (torso facing +x). The headings are spread evenly over the circle,
the same ones for every frame, and binned by 45 degrees. Per frame and bin: the median cruise speed
over the episode's second half (m/s, ants still up) and the median step at which 4 m are behind.
A policy whose speed depended on the heading only through the body would give the 8 frames the same
rows shifted; the world-frame inputs need not. Writes bench/results/symmetry_speed.json.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from bench import ROOT
from bench.carrot_speed import carrot_run
from envs import run_cli
from envs.symmetry import FRAMES, FramedAgent
from envs.validation import check_args
from policy import atomic_write, load_policy


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    distance: float = 1.5
    """carrot distance D (m)"""
    ants: int = 256
    """ants per frame (headings spread evenly)"""
    steps: int = 200
    milestone: float = 4.0
    seed: int = 0
    out: str = "bench/results/symmetry_speed.json"


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpt",), outputs=("out",))
    torch.set_num_threads(1)
    agent, _ = load_policy(args.ckpt)
    headings = (np.arange(args.ants) + 0.5) * 2 * np.pi / args.ants
    bins = (np.degrees(headings) // 45).astype(int)
    half = args.steps // 2
    out = {"ckpt": args.ckpt, "distance_m": args.distance, "ants": args.ants, "steps": args.steps,
           "bins_deg": [[45 * b, 45 * (b + 1)] for b in range(8)], "frames": {}}
    print(f"{'frame':6s} " + " ".join(f"{45 * b:3d}-{45 * (b + 1):3d}" for b in range(8)) + "   all   4 m at step")
    for frame in FRAMES:
        p, dt = carrot_run(FramedAgent(agent, frame), args.distance, args.ants, args.steps, args.seed, headings)
        up = ~np.isnan(p[-1])
        cruise = np.where(up, (p[-1] - p[half - 1]) / ((args.steps - half) * dt), np.nan)
        passed = np.array([np.argmax(c > args.milestone) + 1 if (c > args.milestone).any() else -1 for c in p.T])
        row = [float(np.nanmedian(cruise[bins == b])) if up[bins == b].any() else None for b in range(8)]
        ok = passed > 0
        out["frames"][frame.name] = {"cruise_mps_per_bin": row, "cruise_mps": float(np.nanmedian(cruise)),
                                     "milestone_step": float(np.median(passed[ok])) if ok.any() else None,
                                     "fell": float(1 - up.mean())}
        r = out["frames"][frame.name]
        print(f"{frame.name:6s} " + " ".join(f"{v:7.2f}" if v is not None else "      -" for v in row)
              + f"  {r['cruise_mps']:5.2f}  {r['milestone_step'] or float('nan'):5.0f}")
    path = ROOT / args.out
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
