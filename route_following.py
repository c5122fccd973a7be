"""Following a planned route with the goal-conditioned policy, and running many such episodes in batches.

    res = evaluate_routes(agent, layout, routes, num_evals, success_radius=0.3)   # (U, N) arrays

A `Route` is a way to reach one archive cell: waypoints from the start to the cell's centre, the
ant's symmetry frame it is walked in and its corner tolerance. `RouteController` hands the policy
one waypoint after another (`envs.routes.follow_route`: advance within a pass radius, steer at a
look-ahead point that cuts no corner) and `evaluate_units` runs any controller's episodes in the
vector env, in blocks (`run_block`), seeded per (unit, episode) and journaled, here or on Ray workers
(`ray_executor`) with the same numbers. `FollowRule` names the following settings;
`FOLLOW_RULES["paper"]` is the paper's rule: the waypoints one by one, the mean action.

Both the planner (its route walks) and the evaluator (`eval_corrected.py`) import this module.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from envs import ACT_DIM, AntGoalSims, Layout, UserError
from envs.reward import torso_up
from envs.progress import progress_bar
from envs.routes import CORNER_TOLERANCE, LOOKAHEAD, follow_route, preview_points
from envs.symmetry import IDENTITY, in_frame
from episode_journal import EpisodeJournal, fingerprint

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
# The policy's float32 matmuls (torch 2.13, CPU, one thread) round every row of a batch alike from 4
# rows on, and otherwise for 1-3 rows (another kernel); on several threads the rows are split among
# them by the batch's size, and more sizes round otherwise. A block runs on one torch thread
# (`run_block`) and each forward pass gets at least this many rows (`act_padded`), so an episode's
# actions do not depend on which episodes share its block, and a block run on a Ray worker
# (`ray_executor`) gives what it gives here (tests/test_ray_executor.py).
MIN_FORWARD_ROWS = 4



@dataclass(frozen=True)
class FollowRule:
    """How the evaluator follows a plan's routes: the settings of `RouteController` and
    `eval_corrected.py` a recipe names (`FOLLOW_RULES`). `lookahead` and `pass_radius` None: the
    plan's success radius, so the ant is handed each waypoint in turn and passes it where a probe
    would have reached it."""
    lookahead: float | None = LOOKAHEAD
    """m: steer at the farthest waypoint this near that cuts no corner (`follow_route`)"""
    pass_radius: float | None = PASS_RADIUS
    """m: an intermediate waypoint is passed within this distance"""
    route_actions: str = "mean"
    """"mean": the policy's mean action throughout; "sample": its samples until near the final cell"""
    stall_steps: int = 0
    """steps an ant may stand still on its way before it acts with the policy's samples; 0: off"""
    hold_clearance: float | None = None
    """m: a final cell nearer a wall than this is held at its point this far off it; None: off"""


FOLLOW_RULES = {
    # today's evaluator: a 2 m look-ahead, intermediate waypoints passed within 0.5 m
    "default": FollowRule(),
    # the paper's rule: the waypoints one by one, each passed within the success radius, the mean action
    "paper": FollowRule(lookahead=None, pass_radius=None),
    "trap": FollowRule(),
    # the maze's 3000-step episodes: an ant stalled for 2 s samples until it moves. Nothing reads the
    # wall map: `hold_clearance` does (envs.ground_truth.hold_point), so no recipe sets it
    "maze": FollowRule(stall_steps=40),
}


class RouteController:
    """Drives evaluation episodes along planned routes with the goal-conditioned policy: episode e
    follows route `unit[e]` with `follow_route` (a look-ahead that does not cut corners).

    `route_actions="sample"` acts with samples of the policy's Gaussian (noise from each sim's own
    RNG, so an episode does not depend on its batch) until the final cell is the goal and within
    `hold_radius` m, and with the mean action from there on; "mean" uses the mean throughout. The
    mean action alone has fixed points: an ant that comes to rest in the open, 1-2 m short of its
    look-ahead goal, and stands there for the rest of the episode (README, "Corrected metrics").
    With `stall_steps`, "mean" acts with samples only where an ant has stood within STALL_RADIUS m of
    one point for that many steps, short of `hold_radius` of its final cell, until it leaves it."""

    def __init__(self, agent, routes: list[Route], pass_radius: float, lookahead: float,
                 route_actions: str = "mean", hold_radius: float = HOLD_RADIUS, stall_steps: int = 0):
        if route_actions not in ("mean", "sample"):
            raise UserError(f"route actions must be 'mean' or 'sample', got '{route_actions}'")
        if stall_steps < 0:
            raise UserError(f"--stall-steps must be 0 (off) or more, got {stall_steps}")
        self.agent, self.routes, self.pass_radius, self.lookahead = agent, routes, pass_radius, lookahead
        self.route_actions, self.hold_radius, self.stall_steps = route_actions, hold_radius, int(stall_steps)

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

    def act(self, sims: AntGoalSims, a: np.ndarray) -> np.ndarray:
        xy = sims.xy(a)
        moved = np.linalg.norm(xy - self.anchor[a], axis=1) > STALL_RADIUS
        self.anchor[a[moved]], self.still[a[moved]] = xy[moved], 0
        self.still[a[~moved]] += 1
        self.wp_i[a], goal_i = follow_route(self.wps[a], self.wp_i[a], self.last[a], xy,
                                            self.pass_radius, self.lookahead, self.tolerance[a])
        goals = self.goal_points(a, xy, goal_i)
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

    def goal_points(self, a: np.ndarray, xy: np.ndarray, goal_i: np.ndarray) -> np.ndarray:
        """The goals (n, 2), m, handed to envs `a` at torsos `xy`: their routes' waypoints `goal_i`."""
        return self.wps[a, goal_i]

    def journal_key(self) -> list:
        """What decides the actions: the policy's weights, the routes and the following rule."""
        return [self.agent.state_dict(), [(r.cell, r.waypoints, r.frame, r.corner_tolerance) for r in self.routes],
                self.pass_radius, self.lookahead, self.route_actions, self.hold_radius,
                *([self.stall_steps] if self.stall_steps else [])]   # journals written before the option still resume


def act_in_frames(agent, obs: np.ndarray, frames: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
    """The policy's actions (n, 8) for observations (n, d), each row through its symmetry `frames[i]`
    (a frame name); the mean action, or mean + std * `noise` (n, 8)."""
    out = np.empty((len(obs), ACT_DIM))
    for name in np.unique(frames):
        rows = frames == name
        out[rows] = act_padded(in_frame(agent, name), obs[rows], None if noise is None else noise[rows])
    return out


def act_padded(policy, obs: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
    """`policy.act(obs, noise=noise)` run on at least `MIN_FORWARD_ROWS` rows (padded with copies of
    the first, their noise zero, their actions dropped), so that a row's action is the same whatever
    rows share its forward pass."""
    n = len(obs)
    if n >= MIN_FORWARD_ROWS:
        return policy.act(obs, noise=noise)
    fill = MIN_FORWARD_ROWS - n
    obs = np.concatenate([obs, np.repeat(obs[:1], fill, axis=0)])
    if noise is not None:
        noise = np.concatenate([noise, np.zeros((fill, noise.shape[1]))])
    return policy.act(obs, noise=noise)[:n]


def episode_seed(seed: int, unit: int, k: int) -> int:
    """The reset-noise seed of unit `unit`'s episode `k`: every (unit, episode) its own stream."""
    return int(np.random.SeedSequence([seed, unit, k]).generate_state(1)[0])


@dataclass
class EpisodeJob:
    """What running a block of `evaluate_units` episodes needs, here or on a Ray worker
    (`ray_executor`): the controller, the layout, each unit's target point (U, 2), the success
    radius (m), the seed of the episodes' reset noise and the sims a block is stepped in."""
    controller: object
    layout: Layout
    targets: np.ndarray
    success_radius: float
    seed: int
    sims: int

    def make_sims(self, nthread: int) -> AntGoalSims:
        return AntGoalSims(self.layout, self.sims, success_radius=self.success_radius,
                           max_episode_steps=self.layout.episode_length, nthread=nthread)


def run_block(job: EpisodeJob, sims: AntGoalSims, chunk: list[tuple[int, int]]) -> dict:
    """The episodes `chunk` [(unit, evaluation)] run together in `sims` (`job.make_sims`), each from its
    own reset noise (`episode_seed`), on one torch thread (`MIN_FORWARD_ROWS`): the per-episode results
    of `evaluate_units` (arrays (n, ...), in the order of `chunk`) and env_steps, the steps taken."""
    with one_torch_thread():
        return _run_block(job, sims, chunk)


@contextmanager
def one_torch_thread():
    """torch on one intra-op thread inside the block, as it was outside after it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _run_block(job: EpisodeJob, sims: AntGoalSims, chunk: list[tuple[int, int]], parts: int = 2) -> dict:
    controller, layout, targets, radius = job.controller, job.layout, job.targets, job.success_radius
    units = np.array([u for u, _ in chunk])
    idx = np.arange(len(chunk))
    sims.seed([episode_seed(job.seed, u, k) for u, k in chunk], idx)
    sims.reset(idx, goals=targets[units])
    controller.begin(sims, units)
    ret = np.zeros(len(chunk))
    alive = np.ones(len(chunk), dtype=bool)
    arrived = np.full(len(chunk), -1)
    upturned = np.full(len(chunk), -1)
    env_steps = 0

    def receive(step) -> None:
        """The bookkeeping of one part's step `t` once its physics has run."""
        nonlocal env_steps
        t, a, future = step
        obs, _, term, _, info = future.result()
        env_steps += len(a)
        ret[a] += info["task_reward"]
        alive[a[term]] = False
        near = np.linalg.norm(info["xy"] - targets[units[a]], axis=1) < radius
        first = a[near & (arrived[a] < 0)]
        arrived[first] = t
        down = a[torso_up(obs[:, 3:7]) < 0.0]     # obs: goal offset (2), then qpos[2:]: z, quaternion
        upturned[down[upturned[down] < 0]] = t

    # The parts take turns: while one part's physics runs on the worker thread (MuJoCo releases the
    # GIL), the controller and the policy act for the other. Every episode's numbers are those of
    # stepping all of them at once: an episode's actions depend on its own state and RNG alone.
    rows = np.array_split(idx, parts if len(idx) >= parts * MIN_FORWARD_ROWS else 1)
    pending = [None] * len(rows)
    with ThreadPoolExecutor(max_workers=1) as physics:
        for t in range(1, layout.episode_length + 1):
            for p, part in enumerate(rows):
                if pending[p] is not None:
                    receive(pending[p])
                    pending[p] = None
                a = part[alive[part]]
                if len(a):
                    pending[p] = (t, a, physics.submit(sims.step, controller.act(sims, a), a))
            if all(step is None for step in pending):
                break
        for step in pending:
            if step is not None:
                receive(step)
    xy = layout.clip_to_bounds(sims.xy(idx))
    qpos = sims.qpos(idx)
    return {"objective": ret, "final_xy": xy, "fell": ~alive, "arrival": arrived,
            "flipped": alive & (torso_up(qpos[:, 3:7]) < 0.0), "flip_step": upturned,
            "final_z": qpos[:, 2].copy(), "env_steps": env_steps}


def evaluate_units(controller, layout: Layout, targets: np.ndarray, num_evals: int, *, success_radius: float,
                   seed: int = 0, batch: int = 256, nthread: int = 2,
                   progress: bool = True, journal: str | Path | None = None, resume: bool = False,
                   executor=None) -> dict:
    """Run each of U ways to reach a cell (targets (U, 2): the cell's point, m) in `num_evals` envs.

    `controller.begin(sims, units)` is told which unit runs in each env of a batch after the reset;
    `controller.act(sims, a)` returns the actions (n, 8) of the live envs `a`. Every episode starts
    from its own reset noise (`episode_seed`). Returns objective (U, N), final_xy (U, N, 2), fell (U, N),
    flipped (U, N): alive at the end but on its back (a torso height inside the healthy range does
    not end the episode, so a flipped ant lies there to the end), arrival (U, N): the first step
    with the torso within the success radius of the target (-1: never); flip_step (U, N): the first
    step with the torso upside down (-1: never; it may right itself again); final_z (U, N): the torso's
    height at the end (m; for a fall, where it left the healthy range); env_steps, the steps behind
    these results; replayed_episodes, how many of them were read back from the journal.

    The episodes run in blocks of `batch` (`run_block`): here, one after another, or with an
    `executor` (`ray_executor.RayExecutor`: its `run(job, blocks)` yields (first episode index,
    results) once per block, in any order) on other processes or machines, with the same numbers.
    With a `journal` path every finished block is appended to it (`episode_journal`), and with
    `resume` the blocks it holds are read back, not simulated again; the controller then needs a
    `journal_key()` (what decides its actions) for the journal's fingerprint.
    """
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    U, N = len(targets), num_evals
    episodes = [(u, k) for u in range(U) for k in range(N)]
    results = {"objective": np.zeros((U, N)), "final_xy": np.zeros((U, N, 2)), "fell": np.zeros((U, N), dtype=bool),
               "arrival": np.full((U, N), -1), "flipped": np.zeros((U, N), dtype=bool),
               "flip_step": np.full((U, N), -1), "final_z": np.zeros((U, N))}
    job = EpisodeJob(controller, layout, targets, success_radius, seed, min(batch, len(episodes)) or 1)
    blocks = [(lo, episodes[lo:lo + job.sims]) for lo in range(0, len(episodes), job.sims)]
    env_steps = 0
    log = None
    if journal is not None:
        # False stands where the reset noise could once be shared: journals written then still resume
        key = fingerprint(controller.journal_key(), layout.to_dict(), targets, N, seed, False, job.sims,
                          success_radius)
        log = EpisodeJournal(journal, key, len(episodes), resume)
    bar = progress_bar(total=len(episodes), unit="episode", desc=f"eval {layout.name}", disable=not progress)
    replayed = 0

    def store(chunk: list, block: dict) -> None:
        nonlocal env_steps
        units, evals = np.array(chunk).T
        for name, values in block.items():
            if name == "env_steps":
                env_steps += int(values)
            else:
                results[name][units, evals] = values
        bar.update(len(chunk))

    sims = None
    try:
        todo = []
        for lo, chunk in blocks:
            if log is not None and lo in log.done:
                store(chunk, log.done[lo])
                replayed += len(chunk)
            else:
                todo.append((lo, chunk))
        if executor is None:
            sims = job.make_sims(nthread) if todo else None
            finished = ((lo, run_block(job, sims, chunk)) for lo, chunk in todo)
        else:
            finished = executor.run(job, todo)
        chunks = dict(todo)
        for lo, block in finished:
            store(chunks[lo], block)
            if log is not None:
                log.record(lo, block)
    finally:
        bar.close()
        if sims is not None:
            sims.close()
        if log is not None:
            log.close()
    return {**results, "env_steps": env_steps, "replayed_episodes": replayed}


def evaluate_routes(agent, layout: Layout, routes: list[Route], num_evals: int, *, success_radius: float,
                    lookahead: float = LOOKAHEAD, pass_radius: float = PASS_RADIUS, route_actions: str = "mean",
                    seed: int = 0, batch: int = 256, nthread: int = 2,
                    progress: bool = True, journal: str | Path | None = None, resume: bool = False,
                    executor=None) -> dict:
    """`evaluate_units` of planned routes followed by the goal-conditioned policy (`RouteController`);
    `lookahead = pass_radius = success_radius` gives the plain rule (steer at the next cell centre)."""
    targets = np.array([r.waypoints[-1] for r in routes]).reshape(-1, 2)
    controller = RouteController(agent, routes, pass_radius, lookahead, route_actions)
    return evaluate_units(controller, layout, targets, num_evals,
                          success_radius=success_radius, seed=seed, batch=batch, nthread=nthread,
                          progress=progress, journal=journal, resume=resume, executor=executor)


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

