"""New mazes by re-planning only: the shipped policy, never trained on them, plans and is scored.

    python bench/generalization.py                          # novel maze + 5 generated ones
    python bench/generalization.py --num-evals 3 --sizes 2x2 2x3 3x3

For each maze: cells reachable by geometry (envs.ground_truth), cells the planner mapped, the
corrected coverage of the reachable cells, DEM and the planning time. Writes
results/generalization.{json,md} and results/plan_<maze>.png (`--figures`).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

from bench import ROOT
from envs import load_layout, run_cli
from envs.generate import generate_layout
from envs.ground_truth import ANT_BODY_RADIUS, SLIM_BODY_RADIUS, reachable_cells
from envs.validation import check_args
from policy import atomic_write, read_policy_meta


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    novel: tuple[str, ...] = ("ant_zigzag",)
    """hand-designed layouts shipped in envs/layouts/"""
    sizes: tuple[str, ...] = ("2x2", "2x3", "3x3", "2x4", "3x2")
    """generated mazes, rooms 'RxC' (seed = index)"""
    cell: float = 4.0
    num_evals: int = 4
    contact_cost: float | None = None
    """dijkstra_planner --contact-cost (default: the planner's)"""
    hazard_rounds: int = 0
    """dijkstra_planner --hazard-rounds: walk every route of a maze's plan once and make it again
    with the edges where walks went down priced up (0: the planner's default, off)"""
    off_axis_cost: float = 0.0
    """dijkstra_planner --off-axis-cost (0: the planner's default, off)"""
    turn_cost: float = 0.0
    """dijkstra_planner --turn-cost (0: the planner's default, off)"""
    out: str = "results/generalization.json"
    work: str = "runs/generalization"
    figures: str | None = None
    """folder for the plan_<maze>.png drawings; default: the folder of --out"""


def pct(a: int, b: int) -> str:
    return f"{100 * a / max(b, 1):.0f}%"


def sh(*cmd: str | Path) -> None:
    """Run a script of the repository; paths go relative to it, so no machine path lands in a plan."""
    args = [str(c.relative_to(ROOT)) if isinstance(c, Path) and c.is_relative_to(ROOT) else str(c) for c in cmd]
    r = subprocess.run([sys.executable, *args], cwd=ROOT)
    if r.returncode:
        sys.exit(r.returncode)


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("ckpt",), outputs=("out",))
    work = ROOT / args.work
    work.mkdir(parents=True, exist_ok=True)
    mazes = [(n, n) for n in args.novel]
    for seed, size in enumerate(args.sizes):
        r, c = (int(x) for x in size.split("x"))
        d = generate_layout(seed, r, c, args.cell)
        p = work / f"{d['name']}.json"
        p.write_text(json.dumps(d, indent=1))
        mazes.append((d["name"], p))
    planner_flags = [*(["--hazard-rounds", str(args.hazard_rounds)] if args.hazard_rounds else []),
                     *(["--off-axis-cost", f"{args.off_axis_cost:g}"] if args.off_axis_cost else []),
                     *(["--turn-cost", f"{args.turn_cost:g}"] if args.turn_cost else [])]
    rows = {}
    for name, env in mazes:
        layout = load_layout(str(env))
        plan = work / f"plan_{name}.json"
        t0 = time.time()
        sh("dijkstra_planner.py", "--ckpt", args.ckpt, "--env", env, "--out", plan,
           "--journal", work / f"plan_{name}.journal.jsonl",
           *([] if args.contact_cost is None else ["--contact-cost", str(args.contact_cost)]),
           *planner_flags)
        plan_time = time.time() - t0
        figures = ROOT / (args.figures or Path(args.out).parent)
        figures.mkdir(parents=True, exist_ok=True)
        (figures / f"plan_{name}.png").write_bytes(plan.with_suffix(".png").read_bytes())
        metrics = work / f"metrics_{name}.json"
        sh("eval_corrected.py", "--plan", plan, "--num-evals", str(args.num_evals), "--out", metrics,
           "--figures", work)
        row = json.loads(metrics.read_text())[layout.name]["GCRL + Dijkstra"]
        p = json.loads(plan.read_text())
        reach, slim = reachable_cells(layout), reachable_cells(layout, SLIM_BODY_RADIUS)
        mapped = sum(c["reached"] and reach[tuple(c["index"])] for c in p["cells"])
        mapped_slim = sum(c["reached"] and slim[tuple(c["index"])] for c in p["cells"])
        rows[name] = {"cells": int(reach.size), "reachable_cells": int(reach.sum()), "mapped_reachable": int(mapped),
                      "mapped_cells": int(p["reached_cells"]), "coverage_of_reachable": row["coverage_of_reachable"],
                      "reachable_cells_slim": int(slim.sum()), "mapped_reachable_slim": int(mapped_slim),
                      "coverage_of_reachable_slim": row["coverage_of_reachable_slim"],
                      "dem": row["dem"], "planning_time_s": plan_time, "probes": p["probes"],
                      "episode_length": layout.episode_length, "num_evals": args.num_evals,
                      "hazard_rounds": args.hazard_rounds, "off_axis_cost": args.off_axis_cost,
                      "turn_cost": args.turn_cost, "flip_rate": row["flip_rate"],
                      "reset_noise": row["reset_noise"],
                      "eval_time_s": row["wall_time_s"]}
        print(name, rows[name], flush=True)
    out = ROOT / args.out
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps({"ckpt": args.ckpt, "mazes": rows}, indent=2)))
    lines = ["# Generalization: new mazes by re-planning only", "",
             f"Policy `{args.ckpt}` (trained on `{read_policy_meta(ROOT / args.ckpt)['env']}`); "
             "`python bench/generalization.py"
             f"{''.join(' ' + f for f in planner_flags)}`. "
             f"Corrected coverage over {args.num_evals} evaluations per cell"
             ", each with its own reset noise. Reachable cells are judged from "
             f"the geometry for the ant's measured radius, {ANT_BODY_RADIUS} m with its legs "
             f"(`bench/wall_clearance.py`), and, in brackets, for a slim {SLIM_BODY_RADIUS} m body (torso and "
             "hips), which admits cells closer to walls than the ant reaches.", "",
             "| maze | cells | reachable | mapped (of reachable) | corrected coverage of reachable | DEM (m) | planning (s) |",
             "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['cells']} | {r['reachable_cells']} ({r['reachable_cells_slim']}) | "
                     f"{r['mapped_reachable']} ({r['mapped_reachable_slim']}): "
                     f"{pct(r['mapped_reachable'], r['reachable_cells'])} "
                     f"({pct(r['mapped_reachable_slim'], r['reachable_cells_slim'])}) | "
                     f"{100 * r['coverage_of_reachable']:.1f}% ({100 * r['coverage_of_reachable_slim']:.1f}%) | "
                     f"{r['dem']:.2f} | {r['planning_time_s']:.0f} |")
    atomic_write(out.with_suffix(".md"), lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    print(f"-> {out}, {out.with_suffix('.md')}")


if __name__ == "__main__":
    run_cli(main)
