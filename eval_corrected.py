"""Corrected QD metrics: re-evaluate every way of reaching a cell over N environments.

    python eval_corrected.py --plan results/plan_ant_trap.json              # 50 evals per cell
    python eval_corrected.py --plan results/plan_ant_maze.json --num-evals 5
    python eval_corrected.py --plan P --recipe paper                        # the waypoints one by one

For each reached cell and each of N environments (seeds, reset noise) the policy starts from reset,
follows the planned waypoints (`route_following.RouteController`, by the plan's recipe's rule or
`--recipe`'s), then holds the final cell as the goal until the episode ends. Objective = sum of the
QDax task reward over the episode; descriptor = final torso xy clipped to the bounds. Per cell the N
results are aggregated (mean by default, as the paper's authors do; median as QDax does) and
inserted into a fresh pyribs GridArchive, so that routes landing in the same cell compete.

    python eval_corrected.py --archive runs/map_elites_ant_trap_0/archive.safetensors   # a baseline

`route_following.evaluate_units` runs "ways to reach a cell" through a controller: a
`RouteController` (a planned route followed by the goal-conditioned policy) or, for the MAP-Elites
baselines, an `EliteController` (baselines/elites.py: each elite runs its own policy). Both go through
the same episodes, seeds, objective, descriptor and archive code.
"""
from __future__ import annotations

import hashlib
import json
import re
import sys
import time
from collections import Counter
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from envs import Layout, UserError, load_layout, run_cli
from envs.ground_truth import ANT_BODY_RADIUS, SLIM_BODY_RADIUS, hold_point, reachable_cells
from envs.layout import layout_from_dict
from envs.plans import read_plan
from envs.validation import check_args, read_text, refuse_overwrite
from plotting import plot_heatmaps
from policy import atomic_write, load_policy
from ray_executor import RAY_OPTION_RANGES, open_executor
from route_following import (FOLLOW_RULES, HOLD_RADIUS, LOOKAHEAD, PASS_RADIUS, Route, RouteController, evaluate_units,
                             routes_from_plan)

METHOD = "GCRL + Dijkstra"
# The same episodes scored over the cells the planner's own walks got into (`dijkstra_planner.py
# --route-trials`): the archive the planner can vouch for within one episode.
WALKED_METHOD = "GCRL + Dijkstra, walked cells"
# The rows of plans made with the paper's rule, by recipe (planner/recipes.py), and the tag of their files;
# a plan of any other recipe is the full recipe's row, METHOD.
PAPER_RULE_METHODS = {"paper": ("GCRL + Dijkstra, paper's rule", "paper"),
                      "paper_episode": ("GCRL + Dijkstra, paper's rule, path within the episode", "paper_episode")}
PAPER_TABLE = {  # the paper's Table 1 (Brax), for reference: (QD 1e5, coverage %, best, DEM)
    "ant_trap": {"GCRL + Dijkstra": (4.48, 42.93, 1090, 0.39), "DCG-ME (Archive)": (3.43, 39.14, 1007, 3.54),
                 "DCG-ME (Policy)": (1.43, 20.41, 871, 16.57), "PGA-ME": (1.57, 22.11, 1007, 14.72),
                 "QDPG": (1.61, 24.41, 1007, 14.45)},
    "ant_maze": {"GCRL + Dijkstra": (29.11, 54.33, 12034, 0.52), "DCG-ME (Archive)": (33.91, 45.77, 12089, 5.98),
                 "DCG-ME (Policy)": (6.39, 10.38, 10876, 13.09), "PGA-ME": (24.78, 33.28, 12089, 7.52),
                 "QDPG": (28.97, 41.91, 12089, 6.37)},
}


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    """plan JSON written by dijkstra_planner.py"""
    archive: str | None = None
    """instead of a plan: a baseline's archive.safetensors, every elite re-evaluated toward its cell's centre"""
    ckpt: str | None = None
    """policy checkpoint; default: the one recorded in the plan"""
    env: str | None = None
    """layout; default: the plan's. Must match the plan's layout"""
    num_evals: int = 50
    """environments (seeds) per cell"""
    aggregate: Literal["mean", "median"] = "mean"
    """how a cell's episodes are combined: mean (the paper's authors) or median (QDax)"""
    out: str = "runs/corrected_metrics.json"
    """metrics JSON; rows are merged into an existing file, the .md table written beside it (the release's: results/)"""
    figures: str | None = None
    """folder for the heatmaps; default: the folder of --out"""
    recipe: Literal["default", "paper", "trap", "maze"] | None = None
    """how to follow the routes (`route_following.FOLLOW_RULES`); default: the plan's recipe's rule"""
    lookahead: float | None = LOOKAHEAD
    """m: steer toward the farthest waypoint this near that cuts no corner; None: the plan's success radius"""
    pass_radius: float | None = PASS_RADIUS
    """m: an intermediate waypoint counts as passed this near; None: the plan's success radius"""
    corner_tolerance: float | None = None
    """m: the look-ahead skips waypoints this far off its line on every route; default: each route's own"""
    route_actions: Literal["sample", "mean"] = "mean"
    """the policy's mean action throughout, or its samples until within --hold-radius of the final cell"""
    hold_radius: float = HOLD_RADIUS
    """m: with --route-actions sample, the mean action from this near the final cell on"""
    stall_steps: int = 0
    """steps an ant may stand still on its way before it acts with the policy's samples until it moves; 0: off"""
    hold_clearance: float | None = None
    """m: a final cell whose centre is nearer a wall than this is held at its point this far off it; default: off"""
    batch: int = 256
    """episodes stepped together"""
    nthread: int = 2
    """threads stepping the sims"""
    ray: str | None = None
    """run the episodes on Ray workers (`ray_executor`): local (a Ray instance started here), auto (this machine's cluster) or a head's HOST:PORT"""
    ray_workers: int | None = None
    """with --ray: workers, one CPU each; default every CPU of the instance or cluster"""
    seed: int = 0
    """seed of the episodes' reset noise"""
    resume: bool = False
    """read back the episodes a stopped run of the same evaluation journaled, and run the rest"""
    journal: str | None = None
    """episode journal, deleted once the outputs are written; default beside --out"""
    episodes_out: str | None = None
    """also write every episode's outcome here (.npz, `save_episodes`)"""



def subset_metrics(layout: Layout, cells: list[tuple[int, int]], res: dict, keep: np.ndarray,
                   aggregate: str = "mean") -> dict:
    """`corrected_metrics` of the units where `keep` (U,) is True: their cells and episodes alone."""
    sub = {k: v[keep] for k, v in res.items() if isinstance(v, np.ndarray)}
    return corrected_metrics(layout, [c for c, k in zip(cells, keep) if k], sub, aggregate)[0]


def save_episodes(path: str | Path, cells: list[tuple[int, int]], targets: np.ndarray, res: dict) -> None:
    """Write the per-episode results of `evaluate_units` as a compressed .npz (no pickled objects):
    cells (U, 2) int, targets (U, 2) m, and objective, final_xy, fell, flipped, arrival, flip_step,
    final_z, each (U, N[, 2]); read with `np.load(path)`."""
    arrays = {"cells": np.asarray(cells, dtype=np.int64).reshape(-1, 2), "targets": np.asarray(targets),
              **{k: v for k, v in res.items() if isinstance(v, np.ndarray)}}

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:     # a file object: given a name, numpy would append ".npz" to the temp name
            np.savez_compressed(f, **arrays)

    atomic_write(Path(path), write)


def filled_cells(layout: Layout, archive) -> np.ndarray:
    """Boolean (nx, ny): the cells of a GridArchive that hold an elite."""
    filled = np.zeros(layout.resolution, dtype=bool)
    if archive.stats.num_elites:
        filled[tuple(archive.int_to_grid_index(archive.data()["index"]).T)] = True
    return filled


def descriptor_errors(layout: Layout, cells: list[tuple[int, int]], final_xy: np.ndarray) -> np.ndarray:
    """Per unit (U,), m: the mean distance from its episodes' final xy (U, N, 2) to its cell's centre
    (NaN episodes left out)."""
    if not len(cells):
        return np.zeros(0)
    centers = np.array([layout.cell_center(c) for c in cells]).reshape(-1, 2)
    return np.nanmean(np.linalg.norm(final_xy - centers[:, None, :], axis=2), axis=1)


def arrived_units(arrival: np.ndarray) -> np.ndarray:
    """Per unit (U,) bool, from arrival steps (U, N) (-1: never): within the success radius at some
    step in at least half of its episodes."""
    return (arrival >= 0).mean(axis=1) >= 0.5


def corrected_metrics(layout: Layout, cells: list[tuple[int, int]], res: dict,
                      aggregate: str = "mean") -> tuple[dict, object, np.ndarray]:
    """QD-score, coverage, best (offset scale), DEM; the corrected archive and per-cell DEM (nx, ny).

    cells[u] is the cell unit u set out to reach (its centre is the DEM's target). An episode whose
    objective and final xy are NaN is left out of its cell's aggregate and DEM (a what-if of
    bench/dem_frontier.py; every cell needs one episode at least)."""
    from ribs.archives import GridArchive
    agg = np.nanmean if aggregate == "mean" else np.nanmedian
    offset = layout.reward_offset * layout.episode_length
    archive = GridArchive(solution_dim=1, dims=list(layout.resolution),
                          ranges=list(zip(layout.low, layout.high)), qd_score_offset=-offset)
    obj = agg(res["objective"], axis=1)
    meas = agg(res["final_xy"], axis=1)
    if len(cells):
        archive.add(solution=np.arange(len(cells))[:, None], objective=obj, measures=meas)
    err = descriptor_errors(layout, cells, res["final_xy"])
    dem_grid = np.full(layout.resolution, np.nan)
    for c, e in zip(cells, err):
        dem_grid[tuple(c)] = e
    stats = archive.stats
    reachable, slim = reachable_cells(layout), reachable_cells(layout, SLIM_BODY_RADIUS)
    filled = filled_cells(layout, archive)
    # The DEM of the cells the ant gets to: in at least half of their episodes it was within the
    # success radius of the target at some step (on AntTrap the rest are mostly routes too long for 250 steps).
    reached = res["arrival"] >= 0 if "arrival" in res else None
    arrived = arrived_units(res["arrival"]) if reached is not None else np.zeros(len(cells), dtype=bool)
    metrics = {
        "qd_score": float(stats.qd_score) if stats.num_elites else 0.0,
        "coverage": float(stats.coverage),
        "best": float(stats.obj_max + offset) if stats.num_elites else None,
        "dem": float(err.mean()) if len(err) else None,
        "filled_cells": int(stats.num_elites),
        "evaluated_cells": len(cells),
        "arrival_rate": float(reached.mean()) if reached is not None and len(cells) else None,
        "arrived_cells": int(arrived.sum()),
        "dem_arrived_cells": float(err[arrived].mean()) if arrived.any() else None,
        "fall_rate": float(res["fell"].mean()) if len(cells) else 0.0,
        "flip_rate": float(res["flipped"].mean()) if len(cells) else 0.0,
        # judged against the geometry (the planner never saw it): filled cells among the reachable ones
        "reachable_cells": int(reachable.sum()),
        "coverage_of_reachable": float((filled & reachable).sum() / max(reachable.sum(), 1)),
        "body_radius": ANT_BODY_RADIUS,
        # the same for a slim ant (torso and hips), whose ground truth admits cells closer to walls
        "reachable_cells_slim": int(slim.sum()),
        "coverage_of_reachable_slim": float((filled & slim).sum() / max(slim.sum(), 1)),
    }
    return metrics, archive, dem_grid


def load_plan(path: str) -> dict:
    """The plan at `path`, every field it is used by checked (`envs.plans.read_plan`)."""
    return read_plan(path)


@dataclass
class OpenedPlan:
    """A plan with what following its routes needs: its layout, the policy and the success radius (m)."""
    plan: dict
    layout: Layout
    agent: torch.nn.Module
    ckpt: str
    success_radius: float
    meta: dict
    """the checkpoint's metadata (`policy.load_policy`)"""


def open_plan(path: str, ckpt: str | None = None) -> OpenedPlan:
    """Load the plan at `path`, its layout and the policy `ckpt` (default: the plan's checkpoint). The
    success radius is the plan's, else the checkpoint's training radius, else the layout's."""
    plan = load_plan(path)
    layout = layout_from_dict(plan["layout"], f"plan {path}")
    ckpt = ckpt or plan["ckpt"]
    agent, meta = load_policy(ckpt)
    radius = float(plan.get("success_radius", meta.get("success_radius", layout.success_radius)))
    return OpenedPlan(plan, layout, agent, str(ckpt), radius, meta)


def write_table(metrics_json: dict, path: Path) -> None:
    """The paper's table layout: this project's rows beside the paper's (Brax) rows."""
    cols = ("ant_trap", "ant_maze")
    head = ("| method | Trap QD (1e5) | Trap Cov | Trap Best | Trap DEM | Maze QD (1e5) | Maze Cov | Maze Best "
            "| Maze DEM |\n|---|---|---|---|---|---|---|---|---|\n")

    def ours(m):
        if m is None:
            return ["-"] * 4
        return [f"{m['qd_score'] / 1e5:.2f}", f"{100 * m['coverage']:.2f}%",
                "-" if m["best"] is None else f"{m['best']:.0f}", "-" if m["dem"] is None else f"{m['dem']:.2f}"]

    lines = []
    methods = sorted({m for env in cols for m in metrics_json.get(env, {})},
                     key=lambda m: (m != METHOD, not m.startswith(METHOD), m))      # the GCRL rows first
    for method in methods:
        cells = sum((ours(metrics_json.get(env, {}).get(method)) for env in cols), [])
        lines.append(f"| {method} (ours, MuJoCo) | " + " | ".join(cells) + " |")
    for method in PAPER_TABLE["ant_trap"]:
        cells = []
        for env in cols:
            qd, cov, best, dem = PAPER_TABLE[env][method]
            cells += [f"{qd:.2f}", f"{cov:.2f}%", f"{best}", f"{dem:.2f}"]
        lines.append(f"| {method} (paper, Brax) | " + " | ".join(cells) + " |")
    notes = []
    for env in cols:
        for method, m in metrics_json.get(env, {}).items():
            source = (f"archive `{m['archive']}` ({m['train_env_steps']:,} env steps, "
                      f"{m['train_wall_time_s'] / 60:.0f} min of search)" if "archive" in m
                      else f"plan `{m['plan']}`, checkpoint `{m['ckpt']}`")
            notes.append(f"- {env}, {method}: {m['num_evals']} evaluations per cell ({m['aggregate']}), "
                         f"{m['evaluated_cells']} cells evaluated, episode length {m['episode_length']}, "
                         f"{source}, evaluator seed {m.get('seed', 0)}, "
                         + (f"{m['env_steps'] / 1e6:.1f}M env steps, " if "env_steps" in m else "")
                         + f"{m['wall_time_s']:.0f} s"
                         + (f" ({m['resumed_episodes']:,} episodes read back from a journal)"
                            if m.get("resumed_episodes") else "") + "."
                         + (f" An ant standing still on its way for {m['stall_steps']} steps acted with the policy's "
                            "samples until it moved (`--stall-steps`)." if m.get("stall_steps") else "")
                         + (f" {m['held_off_walls']} cells within {m['hold_clearance']:g} m of a wall were held at their "
                            "point that far from it (`--hold-clearance`)." if m.get("hold_clearance") is not None else "")
                         + (f" Reached in at least half of their episodes: {m['arrived_cells']} cells, DEM over "
                            f"them {m['dem_arrived_cells']:.2f}." if m.get("dem_arrived_cells") is not None else ""))
    text = ("# Corrected QD metrics\n\nQD-score = sum over filled cells of (objective + reward_offset x episode "
            "length); coverage = filled / all cells; best on the same offset scale; DEM = mean distance (m) "
            "between the final xy and the target cell's centre. Written by `eval_corrected.py`.\n\n"
            + head + "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n")
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def plan_units(args: Args):
    """(method, layout, controller, cells, targets, success radius, source, walked) of a
    dijkstra_planner.py plan; walked is `walked_routes` of it."""
    p = open_plan(args.plan, args.ckpt)
    trained = float(p.meta.get("goal_radius", np.inf))
    if args.lookahead is not None and args.lookahead > trained:
        print(f"warning: --lookahead {args.lookahead:g} m is beyond the policy's training goal radius ({trained:g} m): "
              "it has never seen goals that far and slows down toward them (bench/carrot_speed.py)", file=sys.stderr)
    lookahead, pass_radius = (p.success_radius if v is None else v for v in (args.lookahead, args.pass_radius))
    routes = routes_from_plan(p.plan)
    if args.corner_tolerance is not None:
        routes = [replace(r, corner_tolerance=args.corner_tolerance) for r in routes]
    targets = np.array([r.waypoints[-1] for r in routes]).reshape(-1, 2)
    if args.hold_clearance is not None:
        routes = held_off_walls(p.layout, routes, args.hold_clearance)
    controller = RouteController(p.agent, routes, pass_radius, lookahead, args.route_actions,
                                 args.hold_radius, args.stall_steps)
    tolerances = Counter(f"{r.corner_tolerance:g}" for r in routes)
    method = PAPER_RULE_METHODS.get(p.plan.get("recipe"), (METHOD,))[0]
    return (method, p.layout, controller, [r.cell for r in routes], targets, p.success_radius,
            {"plan": args.plan, "ckpt": p.ckpt, "follow": follow_rule_name(args, p.plan), "lookahead": lookahead,
             "pass_radius": pass_radius,
             "corner_tolerance": dict(sorted(tolerances.items())), "route_actions": args.route_actions,
             "hold_radius": args.hold_radius, "stall_steps": args.stall_steps,
             **({"hold_clearance": args.hold_clearance,
                 "held_off_walls": int(sum(not np.array_equal(r.waypoints[-1], t) for r, t in zip(routes, targets)))}
                if args.hold_clearance is not None else {})}, walked_routes(p.plan))


def held_off_walls(layout: Layout, routes: list[Route], clearance: float) -> list[Route]:
    """`routes` whose last waypoint (their cell's centre) lies within `clearance` m of a wall face
    ending at the cell's `hold_point` instead: the point of the cell the ant can stand on."""
    if not clearance > 0:
        raise UserError(f"--hold-clearance is a distance from the walls in m and must be above 0, got {clearance}")
    out = []
    for r in routes:
        end = hold_point(layout, r.cell, clearance)
        out.append(r if np.array_equal(end, r.waypoints[-1]) else replace(r, waypoints=np.vstack([r.waypoints[:-1], end])))
    return out


def walked_routes(plan: dict) -> np.ndarray | None:
    """(n_routes,) bool over `routes_from_plan(plan)`: the cells whose planner walks
    (`dijkstra_planner.py --route-trials`) ended inside them at least once; None for a plan without them."""
    reached = [c for c in plan["cells"] if c["reached"]]
    if not reached or not all("route_trials" in c for c in reached):
        return None
    return np.array([c["route_trials"]["in_cell"] > 0 for c in reached])


def archive_units(args: Args):
    """The same for a baseline's archive: every elite is one unit, its target the centre of its cell
    (no walked cells: None). The row records the file's SHA-256, which names the archive it scored
    where the file itself is not kept (results/baselines/ keeps archives up to 20 MB)."""
    from baselines.elites import EliteController, archive_policies, load_archive
    tensors, meta = load_archive(args.archive)
    layout = layout_from_dict(meta["layout"], f"archive {args.archive}")
    cells = [tuple(int(v) for v in c) for c in tensors["cells"]]
    targets = np.array([layout.cell_center(c) for c in cells]).reshape(-1, 2)
    controller = EliteController(archive_policies(meta), tensors["solutions"])
    return (meta["method"], layout, controller, cells, targets, layout.success_radius,
            {"archive": args.archive, "archive_sha256": hashlib.sha256(Path(args.archive).read_bytes()).hexdigest(),
             "train_env_steps": meta["env_steps"], "train_wall_time_s": meta["wall_time_s"],
             "train_iterations": meta["iteration"]}, None)


def read_metrics_table(path, flag: str = "--out") -> dict:
    """The metrics JSON at `path` (the file given to `flag`): {layout: {method: row}}, the table
    whose rows a run merges with its own."""
    try:
        table = json.loads(read_text(path, flag))
    except json.JSONDecodeError as e:
        raise UserError(f"{flag} {path} is not a metrics JSON ({e}); give another {flag}") from None
    if not isinstance(table, dict) or not all(isinstance(v, dict) for v in table.values()):
        raise UserError(f"{flag} {path} is not a metrics JSON (an object of layouts' rows); give another {flag}")
    return table


def option_value(argv: list[str], flag: str) -> str | None:
    """The value given to `flag` on the command line `argv` (as "--flag v" or "--flag=v"), None if none."""
    for k, a in enumerate(argv):
        if a == flag and k + 1 < len(argv):
            return argv[k + 1]
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
    return None


def follow_rule_name(args: Args, plan: dict | None) -> str:
    """The `FOLLOW_RULES` entry the evaluation follows: --recipe's, else the plan's, else "default"."""
    if args.recipe is not None:
        return args.recipe
    name = plan.get("follow") if isinstance(plan, dict) else None
    return name if name in FOLLOW_RULES else "default"


def parse_args(argv: list[str] | None = None) -> Args:
    """The command line, its following options' defaults those of `follow_rule_name`: --recipe's, or
    the recipe the plan was made with (read here only for its name; `open_plan` checks the plan)."""
    argv = sys.argv[1:] if argv is None else argv
    plan = None
    if option_value(argv, "--recipe") is None and option_value(argv, "--archive") is None:
        try:
            plan = json.loads(Path(option_value(argv, "--plan") or Args.plan).read_text())
        except (OSError, ValueError):
            plan = None      # reported by open_plan, with the reason
    rule = FOLLOW_RULES.get(option_value(argv, "--recipe") or follow_rule_name(Args(), plan), FOLLOW_RULES["default"])
    defaults = replace(Args(), **{f.name: getattr(rule, f.name) for f in fields(rule)})
    return tyro.cli(Args, args=argv, default=defaults)


def row_tag(layout: Layout, method: str) -> str:
    """The name of a row's journal and heatmaps: the layout's, then the row's unless it is METHOD's."""
    paper_rule = {m: tag for m, tag in PAPER_RULE_METHODS.values()}
    if method == METHOD:
        return layout.name
    return f"{layout.name}_{paper_rule.get(method) or re.sub(r'[^a-z0-9]+', '_', method.lower()).strip('_')}"


def main() -> None:
    args = check_args(parse_args(), ranges=RAY_OPTION_RANGES)
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    if args.num_evals < 1:
        raise UserError(f"--num-evals must be at least 1, got {args.num_evals}")
    method, layout, controller, cells, targets, success_radius, source, walked = (
        archive_units(args) if args.archive else plan_units(args))
    if args.env is not None and load_layout(args.env) != layout:
        raise UserError(f"'{args.archive or args.plan}' was made for layout '{layout.name}', not for --env {args.env}")
    tag = row_tag(layout, method)
    journal = Path(args.journal or Path(args.out).with_name(f"{Path(args.out).stem}.{tag}.journal.jsonl"))
    if args.resume and not journal.exists():
        raise UserError(f"--resume: no journal at {journal}")
    figures = Path(args.figures) if args.figures is not None else Path(args.out).parent
    refuse_overwrite({"--plan": None if args.archive else args.plan, "--archive": args.archive,
                      "the policy checkpoint": None if args.archive else source["ckpt"], "--env": args.env},
                     {"--out": args.out, "its table": Path(args.out).with_suffix(".md"), "--journal": journal,
                      "--episodes-out": args.episodes_out,
                      "a heatmap": [figures / f"corrected_{kind}_{tag}.png" for kind in ("archive", "dem")]})
    if Path(args.out).exists():      # its rows are merged with ours: refuse a file that is not a table now
        read_metrics_table(args.out)
    t0 = time.time()
    executor = open_executor(args.ray, args.ray_workers)
    try:
        res = evaluate_units(controller, layout, targets, args.num_evals, success_radius=success_radius,
                             seed=args.seed, batch=args.batch, nthread=args.nthread, journal=journal,
                             resume=args.resume, executor=executor)
    finally:
        if executor is not None:
            executor.close()
    wall = time.time() - t0
    metrics, archive, dem_grid = corrected_metrics(layout, cells, res, args.aggregate)
    common = {"num_evals": args.num_evals, "aggregate": args.aggregate, "episode_length": layout.episode_length,
              **source, "seed": args.seed, "env_steps": int(res["env_steps"]), "wall_time_s": wall,
              "reset_noise": "independent",
              **({"ray_workers": executor.workers} if executor is not None else {}),
              **({"resumed_episodes": res["replayed_episodes"]} if res["replayed_episodes"] else {})}
    row = {**metrics, **common}
    out = Path(args.out)
    table = read_metrics_table(out) if out.exists() else {}
    table.setdefault(layout.name, {})[method] = row
    if method == METHOD:
        table[layout.name].pop(WALKED_METHOD, None)      # a plan without walks leaves no stale row behind
    if walked is not None:
        table[layout.name][WALKED_METHOD] = {**subset_metrics(layout, cells, res, walked, args.aggregate), **common}
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(table, indent=2) + "\n"))
    write_table(table, out.with_suffix(".md"))
    written = plot_heatmaps(layout, archive, dem_grid, figures, tag)
    if args.episodes_out:
        save_episodes(args.episodes_out, cells, targets, res)
        written.append(Path(args.episodes_out))
    journal.unlink(missing_ok=True)        # everything it held is in the outputs now
    print(json.dumps({layout.name: {method: row}}, indent=2))
    print(f"-> {out}, {out.with_suffix('.md')}, " + ", ".join(map(str, written)))


if __name__ == "__main__":
    run_cli(main)
