"""How a trap plan's routes round the U's walls' ends, and how their walks went.

    python bench/wall_end_routes.py --plans results/plan_ant_trap.json results/trap_study/mix50_plan_ant_trap.json

Every route out of AntTrap's U turns round the end of its top or bottom wall (x = 0, |y| = 3). A
route is "tight" when its path holds the grid step from (-1.40625, |y| 3.75) to (-0.46875, 4.25),
the diagonal nearest the wall's rounded end, and "wide" when it holds the step a row further out,
from (-1.40625, 4.25) to (-0.46875, 4.75) (BENCHMARKS.md, sessions 25 and 29).
Per plan, and per frame (and start) that gave the cells: the reached cells' routes tight / wide /
neither, and from the plan's per-cell `route_trials` records (plans made with --route-trials) the
cells whose walks ended inside in every walk and in at least half, and the share of walks that fell
or turned over, overall and on the tight routes. Prints a table; `--out` also writes it as JSON.
"""
from __future__ import annotations

import json
import math
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import UserError, run_cli  # noqa: E402
from eval_corrected import load_plan  # noqa: E402
from policy import atomic_write  # noqa: E402

TIGHT_STEP = ((-1.40625, 3.75), (-0.46875, 4.25))
WIDE_STEP = ((-1.40625, 4.25), (-0.46875, 4.75))


@dataclass
class Args:
    plans: tuple[str, ...] = ("results/plan_ant_trap.json",)
    by_frame: bool = False
    """also count per frame (and start) that gave the cells"""
    out: str | None = None


def holds_step(path: list[list[float]], step: tuple) -> bool:
    """Whether the path (waypoints, m) holds the step `step` ((x, |y|) to (x, |y|)) on either side of y = 0."""
    (x0, y0), (x1, y1) = step
    for (ax, ay), (bx, by) in zip(path, path[1:]):
        if (abs(ax - x0) < 1e-6 and abs(abs(ay) - y0) < 1e-6 and abs(bx - x1) < 1e-6
                and abs(abs(by) - y1) < 1e-6 and ay * by > 0):
            return True
    return False


def corner_kind(path: list[list[float]]) -> str:
    """"tight", "wide" or "neither": how a route rounds the U's wall's end (module docstring)."""
    return "tight" if holds_step(path, TIGHT_STEP) else "wide" if holds_step(path, WIDE_STEP) else "neither"


def summarise(cells: list[dict]) -> dict:
    """Counts over reached cell records of a plan (`dijkstra_planner.plan_to_json`, merged)."""
    kinds = [corner_kind(c["path"]) for c in cells]
    walked = [(c["route_trials"], k) for c, k in zip(cells, kinds) if c.get("route_trials")]
    counts = Counter(kinds)
    out = {"cells": len(cells), "tight": counts["tight"], "wide": counts["wide"], "neither": counts["neither"]}
    if walked:
        def upset_share(rows):
            walks = sum(t["walks"] for t, _ in rows)
            return sum(t["upset"] for t, _ in rows) / walks if walks else float("nan")
        out.update(inside_every_walk=sum(t["in_cell"] == t["walks"] for t, _ in walked),
                   inside_half=sum(t["in_cell"] >= t["walks"] / 2 for t, _ in walked),
                   walks_upset=upset_share(walked),
                   tight_walks_upset=upset_share([w for w in walked if w[1] == "tight"]))
    return out


def main() -> None:
    args = tyro.cli(Args)
    report = {}
    for name in args.plans:
        plan = load_plan(name)
        if plan["env"] != "ant_trap":
            raise UserError(f"{name} is a plan of {plan['env']}; the wall ends counted here are AntTrap's")
        cells = [c for c in plan["cells"] if c["reached"]]
        report[name] = {"all": summarise(cells)}
        if args.by_frame:
            groups = sorted({(c.get("frame"), c.get("start_seed")) for c in cells}, key=str)
            for g in groups:
                label = g[0] if g[1] is None else f"{g[0]}@seed{g[1]}"
                report[name][label] = summarise([c for c in cells if (c.get("frame"), c.get("start_seed")) == g])
    cols = ["cells", "tight", "wide", "neither", "inside_every_walk", "inside_half", "walks_upset", "tight_walks_upset"]
    print("| plan | group | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for name, groups in report.items():
        for g, row in groups.items():
            vals = [("-" if math.isnan(row[k]) else f"{row[k]:.1%}") if isinstance(row.get(k), float)
                    else str(row.get(k, "")) for k in cols]
            print(f"| {name} | {g} | " + " | ".join(vals) + " |")
    if args.out:
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(json.dumps(report, indent=1)))


if __name__ == "__main__":
    run_cli(main)
