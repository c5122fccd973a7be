"""Corrected QD metrics: re-evaluate every way of reaching a cell over N environments.

    python eval_corrected.py --plan results/plan_ant_trap.json              # 50 evals per cell
    python eval_corrected.py --plan results/plan_ant_maze.json --num-evals 5

For each reached cell and each of N environments (seeds, reset noise) the policy starts from reset,
follows the planned waypoints (steering toward a look-ahead point on the path, see
`evaluate_routes`), then holds the final cell as the goal until the episode ends. Objective = sum of the QDax task reward over the episode;
descriptor = final torso xy clipped to the bounds. Per cell the N results are aggregated (mean by
default, as the paper's authors do; median as QDax does) and inserted into a fresh pyribs
GridArchive, so that routes landing in the same cell compete (README, "Corrected metrics").

    python eval_corrected.py --archive runs/map_elites_ant_trap_0/archive.safetensors   # a baseline

`evaluate_units` runs "ways to reach a cell" through a controller: a `RouteController` (a planned
route followed by the goal-conditioned policy) or, for the MAP-Elites baselines, an
`EliteController` (baselines/elites.py: each elite runs its own policy). Both go through the same
episodes, seeds, objective, descriptor and archive code.
"""
from __future__ import annotations

import json
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from envs import ACT_DIM, AntGoalSims, Layout, UserError, load_layout, run_cli
from envs.ground_truth import ANT_BODY_RADIUS, SLIM_BODY_RADIUS, hold_point, reachable_cells
from envs.layout import layout_from_dict
from envs.plans import read_plan
from envs.progress import progress_bar
from envs.routes import CORNER_TOLERANCE, LOOKAHEAD, follow_route, preview_points
from envs.symmetry import IDENTITY, in_frame
from envs.validation import check_args, read_text, refuse_overwrite
from envs.reward import torso_up
from episode_journal import EpisodeJournal, fingerprint
from policy import atomic_write, load_policy

METHOD = "GCRL + Dijkstra"
# The same episodes scored over the cells the planner's own walks got into (`dijkstra_planner.py
# --route-trials`): the archive the planner can vouch for within one episode.
WALKED_METHOD = "GCRL + Dijkstra, walked cells"
PAPER_TABLE = {  # the paper's Table 1 (Brax), for reference: (QD 1e5, coverage %, best, DEM)
    "ant_trap": {"GCRL + Dijkstra": (4.48, 42.93, 1090, 0.39), "DCG-ME (Archive)": (3.43, 39.14, 1007, 3.54),
                 "DCG-ME (Policy)": (1.43, 20.41, 871, 16.57), "PGA-ME": (1.57, 22.11, 1007, 14.72),
                 "QDPG": (1.61, 24.41, 1007, 14.45)},
    "ant_maze": {"GCRL + Dijkstra": (29.11, 54.33, 12034, 0.52), "DCG-ME (Archive)": (33.91, 45.77, 12089, 5.98),
                 "DCG-ME (Policy)": (6.39, 10.38, 10876, 13.09), "PGA-ME": (24.78, 33.28, 12089, 7.52),
                 "QDPG": (28.97, 41.91, 12089, 6.37)},
}


@dataclass
class Route:
    """A way to reach `cell`: waypoints (k, 2) in metres, the last one the cell's centre, walked by
    the policy through the ant's symmetry `frame` (envs/symmetry.py; "r0": the policy as it is),
    its look-ahead skipping waypoints up to `corner_tolerance` m off its line (`follow_route`)."""
    cell: tuple[int, int]
    waypoints: np.ndarray
    frame: str = IDENTITY
    corner_tolerance: float = CORNER_TOLERANCE


# Intermediate waypoints are passed within 0.5 m rather than the planner's 0.3: a waypoint beside a
# wall that one probe reached from its saved state is often out of the torso's reach from another
# (the legs hit the wall first), and the ant stalls there. On AntTrap routes of at most 9 m (those
# walkable in one episode), 4 evaluations each: arrived 62% / 77% / 76% at 0.3 / 0.5 / 0.75 m.
PASS_RADIUS = 0.5
# Within this distance (m) of the final cell's centre the route controller acts with the mean action
# (`route_actions="sample"`): sampled actions while holding a cell would jitter the final xy.
HOLD_RADIUS = 2.0
# m (`RouteController`, stall_steps): an ant that keeps within this distance of one point is standing still;
# a walking ant covers it in 3-4 steps.
STALL_RADIUS = 0.25


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    """plan JSON written by dijkstra_planner.py"""
    archive: str | None = None
    """instead of a plan: a baseline's archive.safetensors (baselines/map_elites.py, pga_me.py);
    every elite is re-evaluated, its target the centre of the cell it was stored in"""
    ckpt: str | None = None
    """policy checkpoint; default: the one recorded in the plan"""
    env: str | None = None
    """layout; default: the plan's. Must match the plan's layout"""
    num_evals: int = 50
    """environments (seeds) per cell"""
    aggregate: Literal["mean", "median"] = "mean"
    out: str = "results/corrected_metrics.json"
    """metrics JSON; rows are merged into an existing file. The .md table is written beside it"""
    figures: str | None = None
    """folder for the heatmaps; default: the folder of --out"""
    lookahead: float = LOOKAHEAD
    """steer toward the farthest waypoint within this distance (m) that cuts no corner. Keep it within
    the policy's training goal radius (3 m): the shipped policy walks fastest toward goals 1.5-2 m
    away and stands still before goals 4 m away (bench/carrot_speed.py)"""
    pass_radius: float = PASS_RADIUS
    """an intermediate waypoint counts as passed within this distance (m); the plan's success
    radius (0.3) with lookahead 0.3 is the plain rule"""
    corner_tolerance: float | None = None
    """m: the look-ahead skips waypoints up to this far off its straight line (`follow_route`), on
    every route. Default: each route's own, as the planner's walks chose it
    (`dijkstra_planner.py --corner-tolerances`), else 0.25"""
    route_actions: Literal["sample", "mean"] = "mean"
    """actions while following a route: the policy's samples until within --hold-radius of the
    final cell, then its mean ("sample"), or its mean throughout ("mean")"""
    hold_radius: float = HOLD_RADIUS
    stall_steps: int = 0
    """with --route-actions mean: an ant that has stayed within STALL_RADIUS (m) of one point for this
    many steps (0.05 s each), short of --hold-radius of its final cell, acts with the policy's samples
    until it leaves that point; the mean action has fixed points where an ant stands in the open, 1-2 m
    short of its goal (`RouteController`). 0: off"""
    hold_clearance: float | None = None
    """m: a final cell whose centre lies nearer a wall face than this is held at its point nearest the
    centre that is this far from the walls (`envs.ground_truth.hold_point`), as the ant cannot stand at
    the centre; the DEM is still measured from the centre. Default: the centre of every cell"""
    turn_rate: float | None = None
    """degrees per second: the direction from the ant to its goal turns at most this fast on the way
    (not while holding the final cell), so a corner is handed over as a sweep, not as a jump of the
    goal (`RouteController`). Default: off"""
    shared_noise: bool = False
    """environment k starts with the same reset noise for every cell (common random numbers; the
    protocol of the tables before session 6). Default: every (cell, environment) its own noise:
    with shared noise, routes that share a stretch fail there together, so few environments give
    the same expected metrics with a much larger spread between runs (BENCHMARKS.md)"""
    batch: int = 256
    nthread: int = 2
    seed: int = 0
    resume: bool = False
    """read back the episodes a stopped run of the same evaluation journaled, and run the rest"""
    journal: str | None = None
    """episode journal (`episode_journal`), deleted once the outputs are written; default beside --out,
    <its name>.<env>[_<method>].journal.jsonl"""
    episodes_out: str | None = None
    """also write every episode's outcome here (.npz, `save_episodes`), for per-cell analysis: which
    cells a plan or policy loses, and how"""



class RouteController:
    """Drives evaluation episodes along planned routes with the goal-conditioned policy: episode e
    follows route `unit[e]` with `follow_route` (a look-ahead that does not cut corners).

    `route_actions="sample"` acts with samples of the policy's Gaussian (noise from each sim's own
    RNG, so an episode does not depend on its batch) until the final cell is the goal and within
    `hold_radius` m, and with the mean action from there on; "mean" uses the mean throughout. The
    mean action alone has fixed points: an ant that comes to rest in the open, 1-2 m short of its
    look-ahead goal, and stands there for the rest of the episode (README, "Corrected metrics").
    With `stall_steps`, "mean" acts with samples only where an ant has stood within STALL_RADIUS m of
    one point for that many steps, short of `hold_radius` of its final cell, until it leaves it.
    With `turn_rate` (degrees/s) the goal handed on the way is the route's goal turned about the ant
    toward it from the direction handed the step before by at most that rate: at a corner the ant
    is steered round an arc instead of being handed the next leg at once."""

    def __init__(self, agent, routes: list[Route], pass_radius: float, lookahead: float,
                 route_actions: str = "mean", hold_radius: float = HOLD_RADIUS, stall_steps: int = 0,
                 turn_rate: float | None = None):
        if route_actions not in ("mean", "sample"):
            raise UserError(f"route actions must be 'mean' or 'sample', got '{route_actions}'")
        if stall_steps < 0:
            raise UserError(f"--stall-steps must be 0 (off) or more, got {stall_steps}")
        if turn_rate is not None and not turn_rate > 0:
            raise UserError(f"--turn-rate is in degrees per second and must be above 0, got {turn_rate}")
        self.agent, self.routes, self.pass_radius, self.lookahead = agent, routes, pass_radius, lookahead
        self.route_actions, self.hold_radius, self.stall_steps = route_actions, hold_radius, int(stall_steps)
        self.turn_rate = turn_rate

    def begin(self, sims: AntGoalSims, units: np.ndarray) -> None:
        kmax = max(len(self.routes[u].waypoints) for u in units)
        self.wps = np.stack([np.concatenate([w, np.repeat(w[-1:], kmax - len(w), 0)])
                             for w in (self.routes[u].waypoints for u in units)])
        self.last = np.array([len(self.routes[u].waypoints) - 1 for u in units])
        self.wp_i = np.zeros(len(units), dtype=int)
        self.frame = np.array([self.routes[u].frame for u in units])
        self.tolerance = np.array([self.routes[u].corner_tolerance for u in units])
        self.anchor = sims.xy(np.arange(len(units)))       # where each ant last stood still, and since when
        self.still = np.zeros(len(units), dtype=int)
        self.heading = np.full(len(units), np.nan)     # direction (rad) of the goal handed last, from the ant
        self.max_turn = None if self.turn_rate is None else np.radians(self.turn_rate) * sims.dt

    def act(self, sims: AntGoalSims, a: np.ndarray) -> np.ndarray:
        xy = sims.xy(a)
        moved = np.linalg.norm(xy - self.anchor[a], axis=1) > STALL_RADIUS
        self.anchor[a[moved]], self.still[a[moved]] = xy[moved], 0
        self.still[a[~moved]] += 1
        self.wp_i[a], goal_i = follow_route(self.wps[a], self.wp_i[a], self.last[a], xy,
                                            self.pass_radius, self.lookahead, self.tolerance[a])
        goals = self.goal_points(a, xy, goal_i)
        if self.max_turn is not None:
            goals = self.turned_goals(a, xy, goals, goal_i)
        sims.set_goal(goals, a)
        obs = sims.observe(a)
        if self.agent.preview:
            obs = np.concatenate([obs, preview_points(self.wps[a], goal_i, self.last[a]) - xy], axis=1)
        return act_in_frames(self.agent, obs, self.frame[a], self.action_noise(sims, a, obs, goal_i))

    def action_noise(self, sims: AntGoalSims, a: np.ndarray, obs: np.ndarray, goal_i: np.ndarray) -> np.ndarray | None:
        """Standard-normal noise (n, 8) for the actions of envs `a` (a zero row: the mean action), or
        None for the mean action throughout; `obs` (n, d) are their observations, `goal_i` (n,) the
        waypoints they are handed."""
        holding = self.holding(a, goal_i, obs[:, :2])
        if self.route_actions == "sample":
            noise = np.stack([sims.rngs[i].standard_normal(ACT_DIM) for i in a.tolist()])
            noise[holding] = 0.0
            return noise
        stalled = ~holding & (self.still[a] >= self.stall_steps) if self.stall_steps else np.zeros(len(a), dtype=bool)
        if not stalled.any():
            return None
        noise = np.zeros((len(a), ACT_DIM))
        noise[stalled] = np.stack([sims.rngs[i].standard_normal(ACT_DIM) for i in a[stalled].tolist()])
        return noise

    def holding(self, a: np.ndarray, goal_i: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """(n,) bool: envs `a` handed their final cell (`goal_i`) as the goal, within `hold_radius`
        of it (`offset` (n, 2): goal minus torso, m)."""
        return (goal_i == self.last[a]) & (np.linalg.norm(offset, axis=1) < self.hold_radius)

    def turned_goals(self, a: np.ndarray, xy: np.ndarray, goals: np.ndarray, goal_i: np.ndarray) -> np.ndarray:
        """`goals` (n, 2) of envs `a` with torsos `xy`, each turned about its ant toward the direction
        handed the step before, to within `max_turn` rad of it (its distance kept); the final cell's
        goal within `hold_radius` is handed as it is."""
        offset = goals - xy
        want = np.arctan2(offset[:, 1], offset[:, 0])
        last = self.heading[a]
        step = np.angle(np.exp(1j * (want - last)))               # wrapped to (-pi, pi]
        turned = np.where(np.isnan(last), want, last + np.clip(step, -self.max_turn, self.max_turn))
        holding = self.holding(a, goal_i, offset)
        turned[holding] = want[holding]
        self.heading[a] = turned
        return xy + np.linalg.norm(offset, axis=1)[:, None] * np.stack([np.cos(turned), np.sin(turned)], axis=1)

    def goal_points(self, a: np.ndarray, xy: np.ndarray, goal_i: np.ndarray) -> np.ndarray:
        """The goals (n, 2), m, handed to envs `a` at torsos `xy`: their routes' waypoints `goal_i`."""
        return self.wps[a, goal_i]

    def journal_key(self) -> list:
        """What decides the actions: the policy's weights, the routes and the following rule."""
        return [self.agent.state_dict(), [(r.cell, r.waypoints, r.frame, r.corner_tolerance) for r in self.routes],
                self.pass_radius, self.lookahead, self.route_actions, self.hold_radius,
                *([self.stall_steps] if self.stall_steps else []),   # journals written before the options still resume
                *([("turn_rate", self.turn_rate)] if self.turn_rate is not None else [])]


def act_in_frames(agent, obs: np.ndarray, frames: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
    """The policy's actions (n, 8) for observations (n, d), each row through its symmetry `frames[i]`
    (a frame name); the mean action, or mean + std * `noise` (n, 8)."""
    out = np.empty((len(obs), ACT_DIM))
    for name in np.unique(frames):
        rows = frames == name
        out[rows] = in_frame(agent, name).act(obs[rows], noise=None if noise is None else noise[rows])
    return out


def episode_seed(seed: int, unit: int, k: int, shared_noise: bool) -> int:
    """The reset-noise seed of unit `unit`'s episode `k`: with `shared_noise` every unit's episode k
    starts alike (common random numbers), otherwise each (unit, k) has its own stream."""
    if shared_noise:
        return seed * 1_000_003 + k
    return int(np.random.SeedSequence([seed, unit, k]).generate_state(1)[0])


def evaluate_units(controller, layout: Layout, targets: np.ndarray, num_evals: int, *, success_radius: float,
                   seed: int = 0, shared_noise: bool = False, batch: int = 256, nthread: int = 2,
                   progress: bool = True, journal: str | Path | None = None, resume: bool = False) -> dict:
    """Run each of U ways to reach a cell (targets (U, 2): the cell's point, m) in `num_evals` envs.

    `controller.begin(sims, units)` is told which unit runs in each env of a batch after the reset;
    `controller.act(sims, a)` returns the actions (n, 8) of the live envs `a`. With `shared_noise`
    env k starts with the same reset noise for every unit, so routes that share a stretch share its
    trajectory there and fail together; without, every episode is an independent draw (the same
    expected metrics, less spread between runs). Returns objective (U, N), final_xy (U, N, 2), fell (U, N),
    flipped (U, N): alive at the end but on its back (a torso height inside the healthy range does
    not end the episode, so a flipped ant lies there to the end), arrival (U, N): the first step
    with the torso within the success radius of the target (-1: never); flip_step (U, N): the first
    step with the torso upside down (-1: never; it may right itself again); final_z (U, N): the torso's
    height at the end (m; for a fall, where it left the healthy range); env_steps, the steps behind
    these results; replayed_episodes, how many of them were read back from the journal.

    With a `journal` path every finished batch is appended to it (`episode_journal`), and with
    `resume` the batches it holds are read back, not simulated again; the controller then needs a
    `journal_key()` (what decides its actions) for the journal's fingerprint.
    """
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    U, N, T = len(targets), num_evals, layout.episode_length
    episodes = [(u, k) for u in range(U) for k in range(N)]
    results = {"objective": np.zeros((U, N)), "final_xy": np.zeros((U, N, 2)), "fell": np.zeros((U, N), dtype=bool),
               "arrival": np.full((U, N), -1), "flipped": np.zeros((U, N), dtype=bool),
               "flip_step": np.full((U, N), -1), "final_z": np.zeros((U, N))}
    env_steps = 0
    sims = AntGoalSims(layout, min(batch, len(episodes)) or 1, success_radius=success_radius,
                       max_episode_steps=T, nthread=nthread)
    log = None
    if journal is not None:
        key = fingerprint(controller.journal_key(), layout.to_dict(), targets, N, seed, shared_noise, sims.num,
                          success_radius)
        log = EpisodeJournal(journal, key, len(episodes), resume)
    bar = progress_bar(total=len(episodes), unit="episode", desc=f"eval {layout.name}", disable=not progress)
    replayed = 0
    try:
        for lo in range(0, len(episodes), sims.num):
            chunk = episodes[lo:lo + sims.num]
            units, evals = np.array(chunk).T
            if log is not None and lo in log.done:
                for name, values in log.done[lo].items():
                    if name == "env_steps":
                        env_steps += int(values)
                    else:
                        results[name][units, evals] = values
                replayed += len(chunk)
                bar.update(len(chunk))
                continue
            steps_before = env_steps
            idx = np.arange(len(chunk))
            sims.seed([episode_seed(seed, u, k, shared_noise) for u, k in chunk], idx)
            sims.reset(idx, goals=targets[units])
            controller.begin(sims, units)
            ret = np.zeros(len(chunk))
            alive = np.ones(len(chunk), dtype=bool)
            arrived = np.full(len(chunk), -1)
            upturned = np.full(len(chunk), -1)
            for t in range(1, T + 1):
                a = np.flatnonzero(alive)
                if not len(a):
                    break
                obs, _, term, _, info = sims.step(controller.act(sims, a), a)
                env_steps += len(a)
                ret[a] += info["task_reward"]
                alive[a[term]] = False
                near = np.linalg.norm(info["xy"] - targets[units[a]], axis=1) < success_radius
                first = a[near & (arrived[a] < 0)]
                arrived[first] = t
                down = a[torso_up(obs[:, 3:7]) < 0.0]     # obs: goal offset (2), then qpos[2:]: z, quaternion
                upturned[down[upturned[down] < 0]] = t
            xy = layout.clip_to_bounds(sims.xy(idx))
            qpos = sims.qpos(idx)
            batch_results = {"objective": ret, "final_xy": xy, "fell": ~alive, "arrival": arrived,
                             "flipped": alive & (torso_up(qpos[:, 3:7]) < 0.0), "flip_step": upturned,
                             "final_z": qpos[:, 2]}
            for name, values in batch_results.items():
                results[name][units, evals] = values
            if log is not None:
                log.record(lo, {**batch_results, "env_steps": env_steps - steps_before})
            bar.update(len(chunk))
    finally:
        bar.close()
        sims.close()
        if log is not None:
            log.close()
    return {**results, "env_steps": env_steps, "replayed_episodes": replayed}


def evaluate_routes(agent, layout: Layout, routes: list[Route], num_evals: int, *, success_radius: float,
                    lookahead: float = LOOKAHEAD, pass_radius: float = PASS_RADIUS, route_actions: str = "mean",
                    turn_rate: float | None = None, seed: int = 0, shared_noise: bool = False, batch: int = 256, nthread: int = 2,
                    progress: bool = True, journal: str | Path | None = None, resume: bool = False) -> dict:
    """`evaluate_units` of planned routes followed by the goal-conditioned policy (`RouteController`);
    `lookahead = pass_radius = success_radius` gives the plain rule (steer at the next cell centre)."""
    targets = np.array([r.waypoints[-1] for r in routes]).reshape(-1, 2)
    controller = RouteController(agent, routes, pass_radius, lookahead, route_actions, turn_rate=turn_rate)
    return evaluate_units(controller, layout, targets, num_evals,
                          success_radius=success_radius, seed=seed, shared_noise=shared_noise, batch=batch,
                          nthread=nthread, progress=progress, journal=journal, resume=resume)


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


def route_waypoints(path: list) -> np.ndarray:
    """A plan cell's path (k, 2) as the waypoints to follow. A path starts at the start cell's
    centre, but the planner probed the start's edges from the reset state itself (on AntTrap 0.53 m
    from that centre, deeper into the U), so the route leaves that waypoint out: steering at it
    first sent the ant the wrong way before it turned back to leave the trap. A route to the start cell
    keeps it."""
    return np.asarray(path[1:] if len(path) > 1 else path, dtype=float).reshape(-1, 2)


def route_legs(start, waypoints: np.ndarray) -> np.ndarray:
    """Lengths (k,) in metres of a route's legs as followed: from `start` (2,) to the first of its
    waypoints (k, 2), then from each to the next; their sum is the route's length."""
    return np.linalg.norm(np.diff(np.vstack([start, waypoints]), axis=0), axis=1)


def route_of_cell(cell: dict) -> Route:
    """The route to a reached cell of a plan (`dijkstra_planner.plan_to_json`), in its frame."""
    return Route(tuple(cell["index"]), route_waypoints(cell["path"]), cell.get("frame", IDENTITY),
                 float(cell.get("corner_tolerance", CORNER_TOLERANCE)))


def routes_from_plan(plan: dict) -> list[Route]:
    return [route_of_cell(c) for c in plan["cells"] if c["reached"]]


def sample_routes(routes: list[Route], n: int, seed: int = 0) -> list[Route]:
    """`n` of the routes (all if fewer), drawn without replacement: the same ones for a seed."""
    rng = np.random.default_rng(seed)
    return [routes[i] for i in rng.choice(len(routes), min(n, len(routes)), replace=False)]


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
    methods = sorted({m for env in cols for m in metrics_json.get(env, {})}, key=lambda m: (m != METHOD, m))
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
                         f"{source}, {m['wall_time_s']:.0f} s"
                         + (f" ({m['resumed_episodes']:,} episodes read back from a journal)"
                            if m.get("resumed_episodes") else "") + "."
                         + (f" An ant standing still on its way for {m['stall_steps']} steps acted with the policy's "
                            "samples until it moved (`--stall-steps`)." if m.get("stall_steps") else "")
                         + (f" {m['held_off_walls']} cells within {m['hold_clearance']:g} m of a wall were held at their "
                            "point that far from it (`--hold-clearance`)." if m.get("hold_clearance") is not None else "")
                         + (f" The direction to the goal on the way turned at most {m['turn_rate']:g} degrees "
                            "per second (`--turn-rate`)." if m.get("turn_rate") is not None else "")
                         + (f" Reached in at least half of their episodes: {m['arrived_cells']} cells, DEM over "
                            f"them {m['dem_arrived_cells']:.2f}." if m.get("dem_arrived_cells") is not None else ""))
    text = ("# Corrected QD metrics\n\nQD-score = sum over filled cells of (objective + reward_offset x episode "
            "length); coverage = filled / all cells; best on the same offset scale; DEM = mean distance (m) "
            "between the final xy and the target cell's centre. Written by `eval_corrected.py`.\n\n"
            + head + "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n")
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def plot_heatmaps(layout: Layout, archive, dem_grid: np.ndarray, folder: Path, tag: str) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ribs.visualize import grid_archive_heatmap
    from dijkstra_planner import draw_layout
    paths = []
    for kind in ("archive", "dem"):
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        if kind == "archive":
            grid_archive_heatmap(archive, ax=ax, cmap="viridis")
            ax.set_title(f"{layout.name}: corrected archive (objective)", fontsize=9)
        else:
            im = ax.imshow(dem_grid.T, origin="lower", cmap="magma",
                           extent=(layout.low[0], layout.high[0], layout.low[1], layout.high[1]))
            fig.colorbar(im, ax=ax, label="descriptor error (m)")
            ax.set_title(f"{layout.name}: per-cell descriptor error", fontsize=9)
        draw_layout(ax, layout)
        ax.set_xlim(layout.low[0], layout.high[0])
        ax.set_ylim(layout.low[1], layout.high[1])
        ax.set_aspect("auto")
        p = folder / f"corrected_{kind}_{tag}.png"
        atomic_write(p, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        paths.append(p)
    return paths


def plan_units(args: Args):
    """(method, layout, controller, cells, targets, success radius, source, walked) of a
    dijkstra_planner.py plan; walked is `walked_routes` of it."""
    p = open_plan(args.plan, args.ckpt)
    trained = float(p.meta.get("goal_radius", np.inf))
    if args.lookahead > trained:
        print(f"warning: --lookahead {args.lookahead:g} m is beyond the policy's training goal radius ({trained:g} m): "
              "it has never seen goals that far and slows down toward them (bench/carrot_speed.py)", file=sys.stderr)
    routes = routes_from_plan(p.plan)
    if args.corner_tolerance is not None:
        routes = [replace(r, corner_tolerance=args.corner_tolerance) for r in routes]
    targets = np.array([r.waypoints[-1] for r in routes]).reshape(-1, 2)
    if args.hold_clearance is not None:
        routes = held_off_walls(p.layout, routes, args.hold_clearance)
    controller = RouteController(p.agent, routes, args.pass_radius, args.lookahead, args.route_actions,
                                 args.hold_radius, args.stall_steps, args.turn_rate)
    tolerances = Counter(f"{r.corner_tolerance:g}" for r in routes)
    return (METHOD, p.layout, controller, [r.cell for r in routes], targets, p.success_radius,
            {"plan": args.plan, "ckpt": p.ckpt, "lookahead": args.lookahead, "pass_radius": args.pass_radius,
             "corner_tolerance": dict(sorted(tolerances.items())), "route_actions": args.route_actions,
             "hold_radius": args.hold_radius, "stall_steps": args.stall_steps,
             **({"turn_rate": args.turn_rate} if args.turn_rate is not None else {}),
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
    (no walked cells: None)."""
    from baselines.elites import EliteController, archive_policies, load_archive
    tensors, meta = load_archive(args.archive)
    layout = layout_from_dict(meta["layout"], f"archive {args.archive}")
    cells = [tuple(int(v) for v in c) for c in tensors["cells"]]
    targets = np.array([layout.cell_center(c) for c in cells]).reshape(-1, 2)
    controller = EliteController(archive_policies(meta), tensors["solutions"])
    return (meta["method"], layout, controller, cells, targets, layout.success_radius,
            {"archive": args.archive, "train_env_steps": meta["env_steps"], "train_wall_time_s": meta["wall_time_s"],
             "train_iterations": meta["iteration"]}, None)


def read_metrics_table(path) -> dict:
    """The metrics JSON at `path` (`--out`), whose rows a run merges with its own."""
    try:
        table = json.loads(read_text(path, "--out"))
    except json.JSONDecodeError as e:
        raise UserError(f"--out {path} exists and is not a metrics JSON ({e}); give another --out") from None
    if not isinstance(table, dict) or not all(isinstance(v, dict) for v in table.values()):
        raise UserError(f"--out {path} exists and is not a metrics JSON (an object of layouts' rows); give another --out")
    return table


def main() -> None:
    args = check_args(tyro.cli(Args))
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    if args.num_evals < 1:
        raise UserError(f"--num-evals must be at least 1, got {args.num_evals}")
    method, layout, controller, cells, targets, success_radius, source, walked = (
        archive_units(args) if args.archive else plan_units(args))
    if args.env is not None and load_layout(args.env) != layout:
        raise UserError(f"'{args.archive or args.plan}' was made for layout '{layout.name}', not for --env {args.env}")
    tag = layout.name if method == METHOD else f"{layout.name}_{method.lower().replace('-', '_')}"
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
    res = evaluate_units(controller, layout, targets, args.num_evals, success_radius=success_radius,
                         seed=args.seed, shared_noise=args.shared_noise, batch=args.batch,
                         nthread=args.nthread, journal=journal, resume=args.resume)
    wall = time.time() - t0
    metrics, archive, dem_grid = corrected_metrics(layout, cells, res, args.aggregate)
    common = {"num_evals": args.num_evals, "aggregate": args.aggregate, "episode_length": layout.episode_length,
              **source, "wall_time_s": wall, "reset_noise": "shared" if args.shared_noise else "independent",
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
