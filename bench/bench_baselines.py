"""Baselines' rollout throughput: evaluations/s of the batched multi-policy rollout against the ceiling.

    python bench/bench_baselines.py [--layouts ant_trap --batch 256 --slots 128 --rounds 3]

In one run per layout: the 2-thread ceiling (`mujoco.rollout.Rollout`, 256 sims, random controls,
from bench_env.py), then `evaluate_policies` of `batch` different 128-128 MLP policies (one episode
each, one batched matrix product per layer per step) in `slots` sims, `rounds` times, twice: as
the baselines run it (2 lanes of slots / 2 sims, one thread each, `make_lanes`) and as one set of
sims stepped in lock-step by a 2-thread pool. A fallen ant's episode ends and its slot starts the
next policy's; `--slots` equal to `--batch` runs all at once, so the batch thins out as ants fall.
The fraction compares env steps per second. Writes bench/results/bench_baselines.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from baselines.elites import MLPPolicies, evaluate_policies, make_lanes
from bench import ROOT
from bench.bench_planner import CEILING, ceilings
from envs import AntGoalSims, load_layout
from policy import atomic_write


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", nargs="+", default=["ant_trap"])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--slots", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    policies, rng = MLPPolicies(), np.random.default_rng(0)
    out = {}
    for name in a.layouts:
        layout = load_layout(name)
        ceil = ceilings(layout, a.seconds)
        slots = min(a.slots, a.batch)
        out[name] = {"ceiling": ceil}
        for mode, sims in (("lanes", make_lanes(layout, slots, 2)), ("pool", [AntGoalSims(layout, slots, nthread=2)])):
            steps, t0 = 0, time.perf_counter()
            for r in range(a.rounds):
                res = evaluate_policies(sims, policies, policies.init(a.batch, rng),
                                        seeds=range(r * a.batch, (r + 1) * a.batch))
                steps += res["env_steps"]
            wall = time.perf_counter() - t0
            for s in sims:
                s.close()
            evals = a.batch * a.rounds
            r = out[name][mode] = {
                "policies_per_batch": a.batch, "slots": slots, "evaluations": evals, "wall_s": wall,
                "evaluations_per_s": evals / wall, "env_steps": steps, "env_steps_per_s": steps / wall,
                "mean_episode_steps": steps / evals, "fraction_of_ceiling": steps / wall / ceil[CEILING]}
            print(f"| {name} | {mode} | {a.batch} | {slots} | {r['evaluations_per_s']:.1f} | "
                  f"{r['mean_episode_steps']:.0f} | {r['env_steps_per_s']:,.0f} | {ceil[CEILING]:,.0f} | "
                  f"{r['fraction_of_ceiling']:.2f} |", flush=True)
    atomic_write(ROOT / "bench" / "results" / "bench_baselines.json",
                 lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))


if __name__ == "__main__":
    main()
