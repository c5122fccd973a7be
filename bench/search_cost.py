"""What each method spent to get its archive: env steps and wall time, baselines against GCRL.

    python bench/search_cost.py --runs results/baselines/*_0

For a baseline run (its metrics.mcap, topic "qd/iteration"): the search's final archive coverage
and the env steps and wall time at which it first reached 50%, 90% and 100% of it. For
GCRL + Dijkstra: the shipped policy's training (its config's init_from chain, from the MCAP logs in
results/) plus the planning time of each results/plan_<env>.json; the policy is trained once for
every task. Writes results/search_cost.{json,md}.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import tyro

from baselines.elites import load_archive
from envs import UserError, run_cli
from mcap_log import read_messages
from policy import atomic_write

ROOT = Path(__file__).resolve().parents[1]

FRACTIONS = (0.5, 0.9, 1.0)


@dataclass
class Args:
    runs: tuple[str, ...] = ()
    """baseline run folders (runs/<method>_<env>_<seed>), each with metrics.mcap and archive.safetensors"""
    training_logs: tuple[str, ...] = (
        "results/base_policy_metrics.mcap", "results/ft_progress5_policy_metrics.mcap",
        "results/ft_explore_policy_metrics.mcap", "results/study_ft_explore2_metrics.mcap",
        "results/study_ft_wallshy_metrics.mcap", "results/ft_fall_policy_metrics.mcap",
        "results/ft_routes3_policy_metrics.mcap", "results/study_ft_speed10_metrics.mcap",
        "results/study_ft_speedx_metrics.mcap", "results/ft_speedx_wide_policy_metrics.mcap",
        *(f"results/study_ft_{n}_metrics.mcap" for n in ("speedx_wide2", "speedy", "speedz", "free", "height", "ct")),
        "results/ft_soup_policy_metrics.mcap", "results/policy_metrics.mcap")
    """the shipped policy's training: the pretraining, each fine-tune of its config's init_from chain
    (ft_progress5 ... ft_speedx_wide), the six fine-tunes of ft_speedx_wide whose weight average
    (policy_soup.py) ft_soup was fine-tuned from, ft_soup, and the last fine-tune (ft_axis)"""
    plans: tuple[str, ...] = ("results/plan_ant_trap.json", "results/plan_ant_maze.json")
    out: str = "results/search_cost.json"


def baseline_cost(run: Path) -> dict:
    rows = [m for t, _, m in read_messages(run / "metrics.mcap") if t == "qd/iteration"]
    if not rows:
        raise UserError(f"{run / 'metrics.mcap'} holds no qd/iteration records (is it a baseline run folder?)")
    _, meta = load_archive(run / "archive.safetensors")
    final = rows[-1]["coverage"]
    reach = {}
    for f in FRACTIONS:
        r = next(r for r in rows if r["coverage"] >= f * final - 1e-12)
        reach[f"{f:g}"] = {"env_steps": r["env_steps"], "wall_time_s": r["wall_time_s"], "iteration": r["iteration"]}
    last = rows[-1]
    return {"run": run.relative_to(ROOT).as_posix(), "method": meta["method"], "env": meta["env"],
            "iterations": last["iteration"], "env_steps": last["env_steps"], "wall_time_s": last["wall_time_s"],
            "search_coverage": final, "reached": reach}


def planning_cost(plan: dict, path: str) -> dict:
    """A plan's probes (env steps, wall time) and its walks: route trials, runoff and hazard rounds. Plans
    made since session 40 record the walks' env steps (`walk_env_steps_exact`); for older ones they are
    bounded by the walks' episodes times the episode length (a fall ends an episode early)."""
    trials = plan.get("route_trials") or {}
    parts = [part for part in (trials, trials.get("runoff"), plan.get("hazard")) if part]
    walks = sum(part["episodes"] for part in parts)
    exact = all("env_steps" in part for part in parts)
    return {"plan": path, "env_steps": plan["env_steps"], "wall_time_s": plan["wall_time_s"], "walks": walks,
            "walk_env_steps": sum(part["env_steps"] for part in parts) if exact
            else walks * plan["layout"]["episode_length"], "walk_env_steps_exact": exact,
            "resumed": bool(plan["args"].get("resume")), "reached_cells": plan["reached_cells"],
            "cells": len(plan["cells"])}


def training_cost(logs: tuple[str, ...]) -> dict:
    steps = wall = 0.0
    for log in logs:
        msgs = [(ns, m) for t, ns, m in read_messages(ROOT / log) if t == "train/update"]
        if not msgs:
            raise UserError(f"{log} holds no train/update records")
        steps += msgs[-1][1]["global_step"]
        wall += (msgs[-1][0] - msgs[0][0]) / 1e9      # log times: first to last update
    return {"logs": list(logs), "env_steps": int(steps), "wall_time_s": wall}


def main() -> None:
    args = tyro.cli(Args)
    out = {"gcrl": {"training": training_cost(args.training_logs), "planning": {}}, "baselines": {}}
    for p in args.plans:
        plan = json.loads((ROOT / p).read_text())
        out["gcrl"]["planning"][plan["env"]] = planning_cost(plan, p)
    for r in args.runs:
        out["baselines"][r] = baseline_cost(ROOT / r)
    tr = out["gcrl"]["training"]
    lines = ["# What each method spent on its archive", "",
             "Written by `python bench/search_cost.py`. Baselines: coverage of the search's own archive (before "
             "re-evaluation) and the env steps / wall time at which it first reached 50%, 90% and 100% of its final "
             "value. GCRL + Dijkstra: the policy is trained once for every task (its training chain, on the open "
             "floor and then among walls, none of them the tasks' own); each task then costs one plan. All on the "
             "same 2-core CPU. A plan's env steps are its probes' and its walks' (route trials, runoff, hazard rounds; "
             "for plans made before session 40, \"<=\": their episodes times the episode length). A plan resumed from its journals (`--resume`) "
             "reports the wall time of its last part only, and, if made before session 40, the env steps of the "
             "probes that part ran.", "",
             "| method | env | env steps | wall | search coverage | 50% of it at | 90% at | 100% at |",
             "|---|---|---|---|---|---|---|---|"]
    for env, p in out["gcrl"]["planning"].items():
        lines.append(f"| GCRL + Dijkstra | {env} | {tr['env_steps'] / 1e6:.1f}M training + {p['env_steps'] / 1e6:.2f}M "
                     f"probes + {p['walks']:,} walks ({'' if p['walk_env_steps_exact'] else '<= '}{p['walk_env_steps'] / 1e6:.1f}M) | "
                     f"{tr['wall_time_s'] / 60:.0f} min + {p['wall_time_s']:.0f} s{' (resumed: last part)' if p['resumed'] else ''} | "
                     f"{p['reached_cells']} of {p['cells']} cells mapped | - | - | - |")
    for c in out["baselines"].values():
        at = [f"{c['reached'][f'{f:g}']['env_steps'] / 1e6:.1f}M ({c['reached'][f'{f:g}']['wall_time_s'] / 60:.0f} min)"
              for f in FRACTIONS]
        lines.append(f"| {c['method']} | {c['env']} | {c['env_steps'] / 1e6:.1f}M | "
                     f"{c['wall_time_s'] / 60:.0f} min | {100 * c['search_coverage']:.1f}% | " + " | ".join(at) + " |")
    dst = ROOT / args.out
    atomic_write(dst, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2) + "\n"))
    atomic_write(dst.with_suffix(".md"), lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    print("\n".join(lines))


if __name__ == "__main__":
    run_cli(main)
