"""What each method spent to get its archive: env steps and wall time, baselines against GCRL.

    python bench/search_cost.py --runs results/baselines/*_0

For a baseline run (its metrics.mcap, topic "qd/iteration"): the search's final archive coverage
and the env steps and wall time at which it first reached 50%, 90% and 100% of it. For
GCRL + Dijkstra: the shipped policy's training (its config's init_from chain, from the MCAP logs in
results/training/, numbered in training order, and results/policy_metrics.mcap) plus the planning time of each results/plan_<env>.json; the policy is trained once for
every task. Writes results/search_cost.{json,md}.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import tyro

from baselines.elites import load_archive
from bench import ROOT
from envs import UserError, run_cli
from envs.validation import check_args
from mcap_log import read_messages
from policy import atomic_write


FRACTIONS = (0.5, 0.9, 1.0)


@dataclass
class Args:
    runs: tuple[str, ...] = ()
    """baseline run folders (runs/<method>_<env>_<seed>), each with metrics.mcap and archive.safetensors"""
    training_logs: tuple[str, ...] = (
        *(f"results/training/{n}.mcap" for n in (
            "01_base", "02_ft_progress5", "03_ft_explore", "04_ft_explore2", "05_ft_wallshy", "06_ft_fall",
            "07_ft_routes3", "08_ft_speed10", "09_ft_speedx", "10_ft_speedx_wide",
            *(f"11_soup_ft_{s}" for s in ("speedx_wide2", "speedy", "speedz", "free", "height", "ct")),
            "12_ft_soup")),
        "results/policy_metrics.mcap")
    """MCAP logs of the shipped policy's training, in order: pretraining, the fine-tunes of its init_from chain,
    the six fine-tunes averaged by policy_soup.py (11_soup_*), the fine-tune of that average, the last one"""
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
    """A plan's probes (env steps, wall time) and its walks: route trials, runoff and hazard rounds. A plan
    that records its walks' env steps gives them exactly (`walk_env_steps_exact`); for one that does not they
    are bounded by the walks' episodes times the episode length (a fall ends an episode early)."""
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
    args = check_args(tyro.cli(Args), inputs=("runs", "training_logs", "plans"), outputs=("out",))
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
             "\"<=\" where a plan does not record its walks' env steps: their episodes times the episode length). A plan "
             "resumed from its journals (`--resume`) reports the wall time of its last part only.", "",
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
