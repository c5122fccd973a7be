"""Which route each archive cell keeps when the planner made several plans (symmetry frames, start
states, corner tolerances): the cheapest (`merge_frame_plans`), or the one that walks best
(`choose_routes`): every plan's route to the cell walked from the start as the evaluator walks it,
the best few walked again in a runoff, and the cell keeps the route whose walks ended inside it most
often, then arrived soonest. A route's edges are probed one at a time from states saved along the
way; a walk measures what the cell's score needs, the whole route within one episode.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from envs import Layout
from envs.routes import CORNER_TOLERANCE
from route_following import evaluate_routes, route_of_cell

WALK_STATS = ("in_cell", "arrival", "error", "upset", "walks")     # what `walk_frame_routes` measures per route
ROUTE_TRIAL_SEED = 1_000_003   # + the plan's seed: reset noise of the route trials (the evaluator's is its --seed, 0)
RUNOFF_SEED = 2_000_003        # + the plan's seed: that of the runoff's walks


def merge_frame_plans(plans: dict[str, list[dict]]) -> tuple[list[dict], dict]:
    """Per cell, the cheapest of the plans {label: plan_to_json cells, each with its `frame`} (one per
    frame and start state): its cell record. Ties go to the plan with the lower mean cost over the
    cells it reached. Returns the cells (`frame` None where no plan reached one) and, per plan, its
    reached cells, mean cost and the cells it gave the merge."""
    def mean_cost(cells):
        d = [c["dist"] for c in cells if c["reached"]]
        return float(np.mean(d)) if d else float("inf")
    order = sorted(plans, key=lambda f: mean_cost(plans[f]))
    merged, chosen = [], dict.fromkeys(plans, 0)
    for i in range(len(plans[order[0]])):
        best = None
        for f in order:
            c = plans[f][i]
            if c["reached"] and (best is None or c["dist"] < best[1]["dist"] - 1e-9):
                best = (f, c)
        if best is None:
            merged.append(dict(plans[order[0]][i], frame=None))
            continue
        merged.append(best[1])
        chosen[best[0]] += 1
    summary = {f: {"reached_cells": sum(c["reached"] for c in plans[f]), "mean_cost": mean_cost(plans[f]),
                   "chosen_cells": chosen[f]} for f in order}
    return merged, summary


def with_corner_tolerances(plans: dict[str, list[dict]], tolerances: list[float]) -> dict[str, list[dict]]:
    """The plans with each cell's `corner_tolerance` (m): unchanged for the default alone; every
    cell set to it for one other; for several, a copy of every plan per tolerance, `<label>~ct<t>`,
    for the walks to choose among."""
    if tolerances == [CORNER_TOLERANCE]:
        return plans
    if len(tolerances) == 1:
        return {label: [dict(c, corner_tolerance=tolerances[0]) for c in cells] for label, cells in plans.items()}
    return {f"{label}~ct{t:g}": [dict(c, corner_tolerance=t) for c in cells]
            for label, cells in plans.items() for t in tolerances}


def walk_frame_routes(agent, layout: Layout, plans: dict[str, list[dict]], trials: int, success_radius: float,
                      seed: int = ROUTE_TRIAL_SEED, progress: bool = True,
                      only: dict[str, list[int]] | None = None, journal: Path | None = None,
                      resume: bool = False, executor=None) -> tuple[dict[str, dict], int]:
    """Walk each plan's route to each cell it reached (or, with `only`, to the cells {label: [cell
    index]} given) `trials` times from the start, in the plan's frame, as the evaluator does (its
    look-ahead, the final cell held to the episode's end), with the reset noise of seed stream `seed`.
    Returns {label: {stat: array (n_cells,)}} over the plan's cell list, the `WALK_STATS`: walks that
    ended inside the cell, the mean first step within `success_radius` of its centre (a walk that
    never got there counts the episode length), the mean final distance (m) to the centre, walks that
    fell or ended on the ant's back, and the number of walks; NaN where the cell was not walked; and
    the walks' env steps. With a `journal` the walks are journaled, and with `resume` read back
    (`evaluate_units`, whose env steps count the replayed ones too); with an `executor`
    (`ray_executor.open_executor`) the walks run on its workers."""
    units = [(f, i) for f, cells in plans.items() for i, c in enumerate(cells)
             if c["reached"] and (only is None or i in only.get(f, ()))]
    routes = [route_of_cell(plans[f][i]) for f, i in units]
    res = evaluate_routes(agent, layout, routes, trials, success_radius=success_radius, seed=seed, progress=progress,
                          journal=journal, resume=resume, executor=executor)
    T = layout.episode_length
    out = {f: {k: np.full(len(cells), np.nan) for k in WALK_STATS} for f, cells in plans.items()}
    upset = res["fell"] | res["flipped"]
    for u, ((f, i), r) in enumerate(zip(units, routes)):
        xy, cell = res["final_xy"][u], np.array(r.cell)
        out[f]["in_cell"][i] = sum(np.array_equal(layout.cell_of(p), cell) for p in xy)
        out[f]["arrival"][i] = np.where(res["arrival"][u] >= 0, res["arrival"][u], T).mean()
        out[f]["error"][i] = np.linalg.norm(xy - layout.cell_center(r.cell), axis=1).mean()
        out[f]["upset"][i] = upset[u].sum()
        out[f]["walks"][i] = trials
    return out, int(res["env_steps"])


def pool_walks(a: dict[str, dict], b: dict[str, dict]) -> dict[str, dict]:
    """The walks of two `walk_frame_routes` calls over the same plans, as if walked in one: counts
    add, means are weighted by the walks behind them; a cell walked in one call only keeps its stats."""
    out = {}
    for f in a:
        wa, wb = np.nan_to_num(a[f]["walks"]), np.nan_to_num(b[f]["walks"])
        n = wa + wb
        with np.errstate(invalid="ignore"):
            pooled = {k: np.nan_to_num(a[f][k]) + np.nan_to_num(b[f][k]) for k in ("in_cell", "upset", "walks")}
            for k in ("arrival", "error"):
                pooled[k] = (np.nan_to_num(a[f][k]) * wa + np.nan_to_num(b[f][k]) * wb) / n
        out[f] = {k: np.where(n > 0, pooled[k], np.nan) for k in WALK_STATS}
    return out


def plan_upset_rates(walks: dict[str, dict]) -> dict[str, float]:
    """Per plan, the share of all its routes' walks that fell or ended on the ant's back."""
    return {f: float(np.nansum(w["upset"]) / max(np.nansum(w["walks"]), 1)) for f, w in walks.items()}


def route_scores(walks: dict[str, dict]) -> dict[str, np.ndarray]:
    """Per plan, each route's share (n_cells,) of walks that ended inside its cell (NaN where not walked)."""
    return {f: w["in_cell"] / w["walks"] for f, w in walks.items()}


def _walk_key(plans, walks, scores, f, i):
    """Order of a plan's route to cell i: the higher `route_scores` score, then the sooner mean
    arrival, then the smaller mean final distance, then the cheaper route."""
    w = walks[f]
    return (-scores[f][i], w["arrival"][i], w["error"][i], plans[f][i]["dist"])


def runoff_routes(plans: dict[str, list[dict]], walks: dict[str, dict], n: int) -> dict[str, list[int]]:
    """Per cell, the best `n` plans' routes by `_walk_key` among those whose walks ended inside the
    cell at least once, where there are two such or more: {label: [cell index]}, the routes that more
    walks should choose between. The best of many routes on two walks each is often a lucky one."""
    scores = route_scores(walks)
    out = {f: [] for f in plans}
    for i in range(len(next(iter(plans.values())))):
        options = [f for f in plans if plans[f][i]["reached"] and walks[f]["in_cell"][i] > 0]
        if len(options) >= 2:
            for f in sorted(options, key=lambda f: _walk_key(plans, walks, scores, f, i))[:n]:
                out[f].append(i)
    return out


def choose_by_route_trials(plans: dict[str, list[dict]], walks: dict[str, dict],
                           merged: list[dict]) -> tuple[list[dict], dict]:
    """Per cell, the route of the plan whose walks (`walk_frame_routes`, maybe pooled with a runoff's)
    rank first by `_walk_key`, among the routes walked most often for that
    cell (after a runoff, its finalists). The cell record (with its plan's `frame`) gets `route_trials`
    (that plan's `WALK_STATS`); cells no plan reached keep their record in `merged` (`merge_frame_plans`)."""
    scores = route_scores(walks)
    merged = list(merged)
    chosen = dict.fromkeys(plans, 0)
    for i, cell in enumerate(merged):
        options = [f for f in plans if plans[f][i]["reached"]]
        if not options:
            continue
        most = max(walks[f]["walks"][i] for f in options)
        best = min((f for f in options if walks[f]["walks"][i] == most),
                   key=lambda f: _walk_key(plans, walks, scores, f, i))
        merged[i] = dict(plans[best][i], route_trials={k: float(walks[best][k][i]) for k in WALK_STATS})
        chosen[best] += 1
    return merged, chosen


def choose_routes(agent, layout: Layout, plans: dict[str, list[dict]], cells: list[dict], summary: dict,
                  trials: int, runoff: int, runoff_trials: int, success_radius: float, seed: int, runoff_seed: int,
                  journal_stem: Path, resume: bool = False, executor=None) -> tuple[list[dict], dict]:
    """Per cell, the route among `plans` ({label: cell list, aligned}) that walks best: every route
    walked `trials` times (`walk_frame_routes`, reset noise of seed stream `seed`), then, with
    `runoff` > 0, each cell's best `runoff` routes `runoff_trials` times more (`runoff_seed`), and
    chosen by all their walks (`choose_by_route_trials`; cells no plan reached keep their record in
    `cells`). The walks are journaled at `<journal_stem>.walks.jsonl` and `.runoff.jsonl`. Returns the
    cells and a summary of the walks; `summary` ({label: dict}) gets each plan's chosen cells and upset
    rate."""
    t1 = time.time()
    walks, walk_steps = walk_frame_routes(agent, layout, plans, trials, success_radius, seed, resume=resume,
                                          journal=journal_stem.with_name(f"{journal_stem.name}.walks.jsonl"),
                                          executor=executor)
    walk_time, runoff_summary = time.time() - t1, None
    if runoff:
        t2 = time.time()
        finalists = runoff_routes(plans, walks, runoff)
        runoff_walks, runoff_steps = walk_frame_routes(
            agent, layout, plans, runoff_trials, success_radius, runoff_seed, only=finalists, resume=resume,
            journal=journal_stem.with_name(f"{journal_stem.name}.runoff.jsonl"), executor=executor)
        walks = pool_walks(walks, runoff_walks)
        runoff_summary = {"routes": runoff, "trials": runoff_trials, "seed": runoff_seed,
                          "cells": len(set().union(*finalists.values())),
                          "episodes": sum(map(len, finalists.values())) * runoff_trials, "env_steps": runoff_steps,
                          "wall_time_s": time.time() - t2}
    cells, chosen = choose_by_route_trials(plans, walks, cells)
    upset_rates = plan_upset_rates(walks)
    for f, n in chosen.items():
        summary.setdefault(f, {}).update(chosen_cells=n, walks_upset=upset_rates[f])
    walked = [c["route_trials"] for c in cells if c.get("route_trials")]
    return cells, {"trials": trials, "seed": seed,
                   "episodes": int(sum(np.isfinite(w["in_cell"]).sum() for w in walks.values())) * trials,
                   "env_steps": walk_steps,
                   "cells_ended_inside_every_walk": int(sum(w["in_cell"] == w["walks"] for w in walked)),
                   "wall_time_s": walk_time, **({"runoff": runoff_summary} if runoff_summary else {})}
