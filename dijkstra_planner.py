"""Map an archive with Dijkstra's algorithm, probing edges with batched rollouts of one policy.

    python dijkstra_planner.py --env ant_trap --recipe paper     # the paper's rule
    python dijkstra_planner.py --env ant_trap --recipe trap      # the trap's shipped plan
    python dijkstra_planner.py --env my_maze.json                # the default recipe, for a new maze

The graph is the layout's archive grid, each cell joined to its 8 neighbours; the source is the
start cell. No walls are given: an edge exists only if a probe succeeds (`plan`, the paper's
algorithm). A recipe (planner/recipes.py) names a set of the options below; a flag given beside it
overrides the recipe's value. The departures from the paper's rule that the recipes use, and what
each does to the table, are in docs/method.md.

With several plans (`--frames`, `--start-seeds`, `--corner-tolerances`) every cell keeps the
cheapest route among them, or with `--route-trials` the one that walks best (planner/route_choice.py).
`--hazard-rounds` walks every route of a plan and makes the plan again with the edges where walks
went down charged (planner/edge_costs.py). Probes are journaled (runs/plan_<env>.journal.jsonl), and
so are the walks (.walks.jsonl, .runoff.jsonl); `--resume` replays them and goes on.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from envs import AntGoalSims, Layout, UserError, load_layout, run_cli
from envs.progress import progress_bar
from envs.routes import corner_tolerances
from envs.symmetry import frame_names, in_frame
from envs.validation import check_args, refuse_overwrite
from planner.edge_costs import EdgeCosts, hazard_penalty, tally_upsets
from planner.probes import NEIGHBOURS, Frontier, Probe, ProbeJournal, ProbeRunner
from planner.recipes import DEFAULT, RECIPES
from planner.route_choice import ROUTE_TRIAL_SEED, RUNOFF_SEED, choose_routes, merge_frame_plans, with_corner_tolerances
from plotting import plot_plan
from policy import atomic_write, load_policy
from ray_executor import RAY_OPTION_RANGES, open_executor
from route_following import evaluate_routes, route_of_cell

HAZARD_SEED = 3_000_003        # + the plan's seed + the round: reset noise of the walks of --hazard-rounds
NO_PARENT = -(10**6)           # parent of the start cell and of unreached cells


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    """policy checkpoint written by ppo_goal.py"""
    env: str = "ant_trap"
    """layout name (ant_trap, ant_maze, ...) or a layout .json path"""
    out: str | None = None
    """plan JSON; default runs/plan_<env>.json (a PNG is written beside it; the release's are in results/)"""
    recipe: Literal["default", "paper", "paper_episode", "trap", "maze"] = "default"
    """named settings (planner/recipes.py); the flags below override them"""
    mode: Literal["async", "frontier", "exact"] = DEFAULT.mode
    """when nodes are settled: exact pops one at a time, frontier and async all within --band"""
    band: float = 1.0
    """m: async and frontier modes settle nodes this far beyond the smallest distance still possible"""
    edge_speed: float = DEFAULT.edge_speed
    """m/s: an edge walked slower costs edge_speed x its time, not its length; 0: off"""
    contact_cost: float = DEFAULT.contact_cost
    """m added to an edge for the share of its probe's trials that touched a wall; 0: off"""
    off_axis_cost: float = DEFAULT.off_axis_cost
    """an edge costs 1 + off_axis_cost * |sin 2a| times more at heading a; 0: off"""
    turn_cost: float = DEFAULT.turn_cost
    """m added to an edge per 90 degrees it turns from the edge into its source; 0: off"""
    frames: tuple[str, ...] = DEFAULT.frames
    """the ant's symmetries to plan in (envs/symmetry.py): "r0" the policy as it is, "all" the 8"""
    route_trials: int = DEFAULT.route_trials
    """walks of every plan's route per cell, which choose each cell's route; 0: the cheapest route"""
    runoff_routes: int = DEFAULT.runoff_routes
    """with --route-trials: each cell's best this many routes are walked again; 0: off"""
    runoff_trials: int = 6
    """walks per route in the runoff"""
    hazard_rounds: int = DEFAULT.hazard_rounds
    """make each plan again this many times, the edges where its walks went down charged; 0: off"""
    hazard_walks: int = 1
    """walks per route and hazard round"""
    hazard_cost: float = 10.0
    """m: an edge costs -hazard_cost * ln(1 - its share of walks that went down on it) more"""
    corner_tolerances: tuple[float, ...] = DEFAULT.corner_tolerances
    """m: how far off its line the walks' look-ahead may skip a waypoint; several are chosen among by walks"""
    start_seeds: int = DEFAULT.start_seeds
    """plan from this many start states (reset noise of seeds --seed, --seed + 1, ...)"""
    margin: int = 2
    """planning cells added outside the archive bounds on every side"""
    probe_steps: int = 100
    """T: steps (0.05 s each) a probe may take"""
    within_episode: bool = DEFAULT.within_episode
    """keep only the cells whose path's probes took no more steps in all than the task's episode"""
    success_radius: float = 0.3
    """epsilon (m): a probe succeeds when the torso comes this near the neighbour's centre"""
    trials: int = DEFAULT.trials
    """rollouts per probe: the saved state and trials - 1 jittered copies of it"""
    min_successes: int = DEFAULT.min_successes
    """trials that must reach the neighbour for the edge to exist"""
    trial_noise: float = 0.1
    """jitter of the extra trials: uniform in +-trial_noise on hinge angles (rad) and joint velocities"""
    trial_shift: float = 0.3
    """m: the extra trials also start with the torso moved by up to this much in xy"""
    batch: int = 256
    """sims stepped together (each trial takes one)"""
    nthread: int = 2
    """threads stepping the sims"""
    ray: str | None = None
    """run the route walks (--route-trials, --hazard-rounds) on Ray workers: local, auto or a head's HOST:PORT (`ray_executor`)"""
    ray_workers: int | None = None
    """with --ray: workers, one CPU each; default every CPU of the instance or cluster"""
    seed: int = 0
    """seed of the start state's reset noise"""
    resume: bool = False
    """replay the journals of an interrupted run (probes, walks, runoff) and continue it"""
    journal: str | None = None
    """probe journal; default runs/plan_<env>.journal.jsonl (the walks' journals go beside it)"""


def plan(layout: Layout, runner: ProbeRunner, start_state: np.ndarray, *, costs: EdgeCosts | None = None,
         mode: str = "exact", band: float = 0.0, margin: int = 0, journal_path: Path | None = None,
         resume: bool = False, progress: bool = True, label: str = "") -> dict:
    """Dijkstra's single-source shortest paths over the archive grid, whose edges are found by rolling
    out the goal-conditioned policy (the paper, Section 2.1 "Planner": "when visiting neighboring
    cells, the algorithm rolls out the goal-conditioned policy from the current cell to each
    neighboring cell, and only adds [it] to the shortest paths set if the agent reaches within
    epsilon of [it] before the episode timeout limit T").

    The nodes are the archive's cells (nx, ny) grown by `margin` cells on every side, each joined to
    its 8 neighbours along the axes and the diagonals (`NEIGHBOURS`); the source is the start cell.
    Until no unsettled node has a finite distance:

    1. Pop: settle the node u nearest the start (`Frontier.pop`).
    2. Probe: for every neighbour v of u not yet settled, restore the simulator state saved when u
       was reached, hand the policy v's centre as its goal and roll it out for at most T steps
       (`runner`, a `ProbeRunner`); the edge (u, v) exists if the torso came within epsilon of it.
    3. Relax: for every edge that exists, if dist[u] + cost(u, v) < dist[v], set dist[v] to it and
       parent[v] = u, and keep the probe's end state as v's saved state.

    The cost of an edge is its length (m), the distance between the cells' centres (`costs`).

    Args:
        layout: the layout; its start gives the source cell.
        runner: runs the probes in batch slots (T, epsilon and trials are its settings).
        start_state: simulator state (state_size,) the start cell's probes begin from.
        costs: the edge-cost rules (planner/edge_costs.py); default the length alone.
        mode, band: when nodes are settled (`planner.probes.Frontier`); default exact.
        margin: planning cells added outside the archive bounds on every side.
        journal_path, resume: probe journal, and whether to replay it (`ProbeJournal`).
    Returns:
        dist (nx + 2m, ny + 2m): path cost (m) of every node indexed by (i + m, j + m), inf where not
        reached; steps (nx + 2m, ny + 2m): the steps its path's probes took (`edge_steps`); parent (nx + 2m, ny + 2m, 2): the previous cell of its path (`NO_PARENT` for the
        start and unreached nodes); margin m; start; probes, probes_run, probes_replayed.

    Note:
        Departures from the paper's rule, all off at the defaults here (docs/method.md measures each):
        - Settling early (`mode`): "frontier" pops every node within `band` m of the nearest once all
          probes have ended; "async" pops while probes still run, whenever a node is within `band` of
          the smallest distance any pending probe could still give, so the batch stays full. Async
          with band 0 gives exact Dijkstra's distances in parallel.
        - Reliable edges: the runner may run each probe several times from jittered copies of the
          saved state and require `min_successes` of them (`ProbeRunner`).
        - Edge costs beyond the length (`EdgeCosts`): slow edges priced by their time, wall contact,
          headings off the axes, turns, and the hazard charge of walks that went down.
        - A probe that could not improve v even if it succeeded is not run; edges out of the start
          cell are measured from the start itself, where its probes begin.
        - Cells are archive indices (i, j); margin cells have indices below 0 or from nx / ny on.
    """
    costs = costs or EdgeCosts(layout)
    nx, ny = layout.resolution
    m = int(margin)
    dist = np.full((nx + 2 * m, ny + 2 * m), np.inf)
    steps = np.full((nx + 2 * m, ny + 2 * m), np.inf)
    parent = np.full((nx + 2 * m, ny + 2 * m, 2), NO_PARENT, dtype=int)
    settled = np.zeros((nx + 2 * m, ny + 2 * m), dtype=bool)

    def at(c):
        return c[0] + m, c[1] + m

    def in_graph(c) -> bool:
        return -m <= c[0] < nx + m and -m <= c[1] < ny + m

    def came_from(c):
        return tuple(parent[at(c)])

    start = costs.start
    states = {start: start_state}                # simulator state saved when each node was reached
    dist[at(start)] = steps[at(start)] = 0.0
    frontier = Frontier(dist, settled, at, mode, band)
    frontier.push(start, 0.0)
    journal = ProbeJournal(journal_path, resume)
    known = journal.read(runner.trials)          # probes of an interrupted run, replayed in order
    submitted = probes_run = probes_replayed = 0
    t0 = time.time()
    bar = progress_bar(total=nx * ny, unit="cell", desc=f"plan {layout.name}{label}", disable=not progress)
    with journal:
        try:
            while True:
                # 1. Pop the nodes that may be settled now.
                popped = frontier.pop(runner.busy)
                bar.update(sum(0 <= u[0] < nx and 0 <= u[1] < ny for u in popped))

                # 2. Probe their unsettled neighbours.
                probes = []
                for u in popped:
                    for di, dj in NEIGHBOURS:
                        v = (u[0] + di, u[1] + dj)
                        if not in_graph(v) or settled[at(v)]:
                            continue
                        bound = dist[at(u)] + costs.bound(u, v, came_from(u))
                        if bound >= dist[at(v)] - 1e-12:
                            continue     # could not improve v even if it succeeded: not worth a rollout
                        p = known.get((u, v)) or Probe(u, v)
                        p.seq = submitted = submitted + 1
                        frontier.probing(bound, p.seq)
                        probes.append(p)
                runner.submit(probes, states)
                if not runner.busy:
                    if np.isfinite(frontier.nearest()):
                        continue
                    break
                ended = runner.step()
                journal.write([p for p in ended if not p.known])
                probes_replayed += sum(p.known for p in ended)
                probes_run += sum(not p.known for p in ended)

                # 3. Relax the edges whose probes succeeded (slot order: a replay yields the same plan).
                for p in ended:
                    frontier.ended(p.seq)
                    if not p.success or settled[at(p.dst)]:
                        continue
                    d = dist[at(p.src)] + costs.cost(p, came_from(p.src))
                    if d < dist[at(p.dst)] - 1e-12:
                        dist[at(p.dst)], parent[at(p.dst)] = d, p.src
                        steps[at(p.dst)] = steps[at(p.src)] + edge_steps(p)
                        states[p.dst] = p.end_state
                        frontier.push(p.dst, d)
                if ended:
                    bar.set_postfix(probes=probes_run, probes_s=f"{probes_run / max(time.time() - t0, 1e-9):.0f}")
        finally:
            bar.close()
    return {"dist": dist, "steps": steps, "parent": parent, "margin": m, "start": start,
            "probes": probes_run + probes_replayed,
            "probes_run": probes_run, "probes_replayed": probes_replayed}


def edge_steps(probe) -> float:
    """Steps (0.05 s each) an edge takes: the mean over its probe's trials that reached the neighbour."""
    return float(np.mean([n for n, ok in zip(probe.trial_steps, probe.trial_success) if ok]))


def archive_view(result: dict, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """dist (nx, ny) and parent (nx, ny, 2) of the archive cells alone."""
    m, (nx, ny) = result["margin"], layout.resolution
    return result["dist"][m:m + nx, m:m + ny], result["parent"][m:m + nx, m:m + ny]


def tree_path(layout: Layout, result: dict, cell) -> list[list[float]]:
    """Cell centres (m) from the start cell to `cell` along the shortest-path tree."""
    m, path, c = result["margin"], [], tuple(cell)
    while c[0] > NO_PARENT:
        path.append(layout.cell_center(c).tolist())
        c = tuple(result["parent"][c[0] + m, c[1] + m])
    return path[::-1]


def plan_to_json(layout: Layout, result: dict, max_steps: int | None = None) -> list[dict]:
    """One record per archive cell: index, center (m), reached, dist (m), path_steps (the steps its path's
    probes took), parent and path (m) from the start. With `max_steps`, a cell whose path took more
    steps is not reached (the paper's "before the episode timeout limit T" read as the whole path)."""
    nx, ny = layout.resolution
    dist, parent = archive_view(result, layout)
    m = result["margin"]
    steps = result["steps"][m:m + nx, m:m + ny]
    if max_steps is not None:
        dist = np.where(steps <= max_steps, dist, np.inf)
    cells = []
    for i in range(nx):
        for j in range(ny):
            reached = bool(np.isfinite(dist[i, j]))
            par = parent[i, j]
            cells.append({"index": [i, j], "center": layout.cell_center((i, j)).tolist(), "reached": reached,
                          "dist": float(dist[i, j]) if reached else None,
                          "path_steps": float(steps[i, j]) if reached else None,
                          "parent": [int(par[0]), int(par[1])] if reached and par[0] > NO_PARENT else None,
                          "path": tree_path(layout, result, (i, j)) if reached else []})
    return cells


def plan_with_hazard_rounds(agent, layout: Layout, args: Args, start_state: np.ndarray, frame: str, journal: Path,
                            label: str, success_radius: float, hazard: dict,
                            executor=None) -> tuple[list[dict], int, int]:
    """One plan in symmetry `frame` from `start_state`, made again `args.hazard_rounds` times: after each
    round every route is walked `args.hazard_walks` times (`route_following.evaluate_routes`), each walk
    that went down is blamed on the edge of its route nearest to where it did (`tally_upsets`), and the
    next round's edges are charged for their upsets, pooled over the rounds (`hazard_penalty`).
    Returns the last round's cell records, its probes and env steps over all rounds; `hazard` gets the
    walks' counts."""
    tally, penalty, probes, env_steps = {}, {}, 0, 0
    base = journal.name.replace(".journal.jsonl", "")
    several = len(frame_names(args.frames)) * args.start_seeds > 1
    for r in range(args.hazard_rounds + 1):
        path = journal.with_name(f"{base}.hazard{r}.journal.jsonl") if r else journal
        runner = ProbeRunner.from_args(in_frame(agent, frame), layout, args)
        costs = EdgeCosts(layout, edge_speed=args.edge_speed, contact_cost=args.contact_cost,
                          off_axis_cost=args.off_axis_cost, turn_cost=args.turn_cost, step_dt=runner.sims.dt,
                          penalty=penalty)
        try:
            result = plan(layout, runner, start_state, costs=costs, mode=args.mode, band=args.band, margin=args.margin,
                          journal_path=path, resume=args.resume,
                          label=(f" {label}" if several else "") + (f" hazard round {r}" if r else ""))
        finally:
            runner.close()
        limit = layout.episode_length if args.within_episode else None
        cells = [dict(c, frame=frame) for c in plan_to_json(layout, result, limit)]
        probes, env_steps = probes + result["probes"], env_steps + runner.env_steps
        reached = [c for c in cells if c["reached"]]
        if r == args.hazard_rounds or not reached:
            return cells, probes, env_steps
        t1 = time.time()
        routes = [route_of_cell(dict(c, corner_tolerance=hazard["corner_tolerance"])) for c in reached]
        res = evaluate_routes(agent, layout, routes, args.hazard_walks, success_radius=success_radius,
                              seed=HAZARD_SEED + args.seed + r, resume=args.resume, executor=executor,
                              journal=journal.with_name(f"{base}.hazard{r}.walks.jsonl"))
        tally_upsets(layout, reached, res, tally)
        penalty = hazard_penalty(tally, args.hazard_cost)
        hazard["walks_upset"].setdefault(label, []).append(float((res["fell"] | res["flipped"]).mean()))
        hazard["episodes"] += len(reached) * args.hazard_walks
        hazard["env_steps"] += int(res["env_steps"])
        hazard["wall_time_s"] += time.time() - t1
    raise AssertionError("unreachable")


def recipe_named(argv: list[str]) -> str:
    """The `--recipe` given on the command line `argv`, "default" if none (tyro refuses a wrong one)."""
    for k, a in enumerate(argv):
        if a == "--recipe" and k + 1 < len(argv):
            return argv[k + 1]
        if a.startswith("--recipe="):
            return a.split("=", 1)[1]
    return "default"


def parse_args(argv: list[str] | None = None) -> Args:
    """The command line, its defaults those of the `--recipe` it names."""
    argv = sys.argv[1:] if argv is None else argv
    recipe = RECIPES.get(recipe_named(argv), DEFAULT)
    return tyro.cli(Args, args=argv, default=recipe.apply(Args()))


def main() -> None:
    args = check_args(parse_args(), ranges=RAY_OPTION_RANGES)
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    layout = load_layout(args.env)
    if args.runoff_routes and not args.route_trials:
        raise UserError("--runoff-routes walks the best routes of --route-trials again: give --route-trials too")
    tolerances = corner_tolerances(args.corner_tolerances, "--corner-tolerances")
    if len(tolerances) > 1 and not args.route_trials:
        raise UserError("several --corner-tolerances are chosen among by walking: give --route-trials too")
    frames = frame_names(args.frames)
    if args.route_trials and len(frames) * args.start_seeds * len(tolerances) < 2:
        raise UserError("--route-trials chooses among several plans' routes: give two frames or more (--frames all), "
                        "--start-seeds 2 or more, or two --corner-tolerances")
    if not 1 <= args.min_successes <= args.trials:
        raise UserError(f"--min-successes must be within 1..--trials ({args.trials}), got {args.min_successes}")
    agent, _ = load_policy(args.ckpt)
    success_radius = float(args.success_radius)
    out = Path(args.out or f"runs/plan_{layout.name}.json")
    journal = Path(args.journal or f"runs/plan_{layout.name}.journal.jsonl")
    refuse_overwrite({"--ckpt": args.ckpt, "--env": args.env},
                     {"--out": out, "its drawing": out.with_suffix(".png"), "--journal": journal})
    journal.parent.mkdir(parents=True, exist_ok=True)

    seeds = [args.seed + k for k in range(args.start_seeds)]
    # one plan per (start state, frame); the first start's keep the names of a one-start plan
    plan_keys = [(s, name, name if s == args.seed else f"{name}@seed{s}") for s in seeds for name in frames]
    several = len(plan_keys) > 1
    stem = journal.name.replace(".journal.jsonl", "")
    journals = {label: journal if not several else
                journal.with_name(stem + ("" if s == args.seed else f".seed{s}") + f".{name}.journal.jsonl")
                for s, name, label in plan_keys}
    # a resumed run may have stopped before some plans began: those start afresh, but with no
    # journal at all the paths are wrong
    if args.resume and not any(path.exists() for path in journals.values()):
        raise UserError(f"--resume: no journal at {', '.join(map(str, journals.values()))}")
    start_sims = AntGoalSims(layout, len(seeds))     # every frame of a start plans from the same state
    start_sims.seed(seeds)
    start_sims.reset()
    start_states = dict(zip(seeds, start_sims.get_state()))
    start_sims.close()
    t0 = time.time()
    executor = open_executor(args.ray, args.ray_workers)     # None without --ray; its workers end with this process
    plans, probes, env_steps = {}, 0, 0
    hazard = {"rounds": args.hazard_rounds, "walks": args.hazard_walks, "cost": args.hazard_cost,
              "seed": HAZARD_SEED + args.seed, "corner_tolerance": tolerances[0], "episodes": 0, "env_steps": 0,
              "wall_time_s": 0.0, "walks_upset": {}}
    for s, name, label in plan_keys:
        cells, n_probes, n_steps = plan_with_hazard_rounds(agent, layout, args, start_states[s], name, journals[label],
                                                           label, success_radius, hazard, executor)
        plans[label] = [dict(c, **({"start_seed": s} if args.start_seeds > 1 else {})) for c in cells]
        probes, env_steps = probes + n_probes, env_steps + n_steps
    plans = with_corner_tolerances(plans, tolerances)
    cells, frame_summary = merge_frame_plans(plans)
    route_trials = None
    if args.route_trials:
        cells, route_trials = choose_routes(agent, layout, plans, cells, frame_summary, args.route_trials,
                                            args.runoff_routes, args.runoff_trials, success_radius,
                                            ROUTE_TRIAL_SEED + args.seed, RUNOFF_SEED + args.seed,
                                            journal.with_name(stem), args.resume, executor)
    if executor is not None:
        executor.close()
    wall = time.time() - t0
    n_reached = sum(c["reached"] for c in cells)
    doc = {"env": layout.name, "layout": layout.to_dict(), "ckpt": args.ckpt, "recipe": args.recipe,
           "follow": RECIPES[args.recipe].follow, "cells": cells,
           "probes": probes, "env_steps": env_steps, "wall_time_s": wall,
           "reached_cells": n_reached, "success_radius": success_radius, "frames": frame_summary,
           **({"route_trials": route_trials} if route_trials else {}),
           **({"hazard": hazard} if args.hazard_rounds else {}),
           "args": asdict(args)}
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(doc)))
    png = out.with_suffix(".png")
    plot_plan(layout, cells, png, f"{layout.name}: {n_reached}/{len(cells)} cells reached ({args.recipe} recipe, "
                                  f"{args.mode}, {len(frames)} frame(s) x {args.start_seeds} start(s), {probes} probes, "
                                  f"{wall:.0f} s)")
    if several:
        print("plans: " + ", ".join(f"{f} {v['chosen_cells']} cells (mean cost {v['mean_cost']:.2f} m)"
                                     for f, v in frame_summary.items()))
    if route_trials:
        print(f"route trials: {route_trials['episodes']:,} walks in {route_trials['wall_time_s']:.0f} s; "
              f"{route_trials['cells_ended_inside_every_walk']} cells ended inside in all their walks; "
              "walks that fell or turned over: " + ", ".join(f"{f} {v['walks_upset']:.1%}" for f, v in frame_summary.items()))
    if args.hazard_rounds:
        print(f"hazard rounds: {hazard['episodes']:,} walks in {hazard['wall_time_s']:.0f} s; walks that fell or turned "
              "over, by round: " + ", ".join(f"{f} " + "/".join(f"{u:.1%}" for u in v) for f, v in hazard["walks_upset"].items()))
    if route_trials and "runoff" in route_trials:
        r = route_trials["runoff"]
        print(f"runoff: {r['episodes']:,} more walks of up to {r['routes']} routes in each of {r['cells']} cells "
              f"in {r['wall_time_s']:.0f} s")
    print(f"{layout.name}: reached {n_reached}/{len(cells)} cells with {probes} probes "
          f"({env_steps:,} env steps) in {wall:.0f} s -> {out}, {png}")


if __name__ == "__main__":
    run_cli(main)
