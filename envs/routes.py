"""Routes along the archive's cells: the evaluator's route follower, and routes to train on.

`follow_route` hands the goal-conditioned policy its next goal along a planned path (the
evaluator, `route_following.RouteController`, and `render.py` use it). `RouteGoals` wraps a training
vector env so that the policy learns on what the evaluation asks of it: every episode is a chain of
routes, each a shortest path of the layout's cell graph (`envs.ground_truth.cell_graph`, from the
geometry: the trainer may see the walls, the planner never does) to a random cell at most
`max_route_cells` steps away, its goal handed on by `follow_route` as in the evaluation, so that the
ant meets walls at corners and at speed.
"""
from __future__ import annotations

import heapq
from collections import deque
from concurrent.futures import Future

import numpy as np

from envs.ant_goal import ACT_DIM, check_action
from envs.errors import UserError
from envs.ground_truth import cell_graph

PREVIEW_AHEAD = 1.0   # m: the preview is the first waypoint at least this far past the goal
# m: how far a skipped waypoint may lie off the straight line to the look-ahead goal. The trap's cells
# are 0.94 x 0.5 m, so a path heading between a row and a diagonal zigzags by up to about 0.3 m, and at
# 0.25 the goal stays at each zigzag's corner, where the ant slows. `dijkstra_planner.py
# --corner-tolerances` lets the walks choose a looser one per cell (README, "The planner").
CORNER_TOLERANCE = 0.25
# m: how far ahead along a route the goal is handed on, in training and evaluation alike. The shipped
# policy walks fastest toward goals 1.5-2 m away (bench/carrot_speed.py), and on the trap's plan 2 m
# beats 1.5-2.5 m (BENCHMARKS.md, "Corner tolerances").
LOOKAHEAD = 2.0


def corner_tolerances(values, flag: str) -> list[float]:
    """The distinct corner tolerances (m) among `values`, in their order; a `UserError` naming the
    command-line `flag` unless there are one or more, none below 0."""
    tolerances = list(dict.fromkeys(float(t) for t in values))
    if not tolerances or min(tolerances) < 0:
        raise UserError(f"{flag} must be one or more distances of 0 m or more, got {list(values)}")
    return tolerances


def heading_charge(length: float, heading: np.ndarray, came: np.ndarray | None, off_axis_cost: float,
                   turn_cost: float) -> float:
    """An edge's cost (m), `length` (m) charged for its heading and its turn, as the planner prices
    its edges (`dijkstra_planner.py --off-axis-cost --turn-cost`): times 1 + off_axis_cost * |sin 2a|,
    a the heading's angle (2,), plus turn_cost per 90 degrees between `came` (2,), the edge the
    source was reached by, and `heading` (no turn charged without `came`)."""
    c = length * (1.0 + off_axis_cost * abs(np.sin(2.0 * np.arctan2(heading[1], heading[0]))))
    if turn_cost > 0 and came is not None:
        cos = heading @ came / max(np.linalg.norm(heading) * np.linalg.norm(came), 1e-12)
        c += turn_cost * np.arccos(np.clip(cos, -1.0, 1.0)) / (np.pi / 2)
    return c


def follow_route(wps: np.ndarray, wp_i: np.ndarray, last: np.ndarray, xy: np.ndarray, pass_radius: float,
                 lookahead: float, corner_tolerance: float | np.ndarray = CORNER_TOLERANCE
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Route following with a look-ahead that never cuts a corner of the path.

    wps (E, K, 2) padded waypoints, wp_i (E,) index of the next waypoint to reach, last (E,) the
    final index, xy (E, 2) torso positions. Returns the new wp_i (advanced past waypoints within
    `pass_radius`; the last one stays the goal) and the index of the goal to hand the policy: the
    farthest waypoint within `lookahead` metres such that every waypoint before it lies within
    `corner_tolerance` metres (a float, or one per env (E,)) of the straight line from the torso.
    On a straight stretch the ant steers at a point ahead and keeps its speed; at a turn the goal
    stays at the corner, so the ant does not clip the wall the path bends around (the planner knows
    no walls, only that the path's edges were walkable).
    """
    rows = np.arange(len(wp_i))
    wp_i = wp_i.copy()
    for _ in range(wps.shape[1]):
        adv = (wp_i < last) & (np.linalg.norm(wps[rows, wp_i] - xy, axis=1) < pass_radius)
        if not adv.any():
            break
        wp_i[adv] += 1
    goal = wp_i.copy()
    growing = np.ones(len(wp_i), dtype=bool)
    for _ in range(wps.shape[1]):
        cand = np.minimum(goal + 1, last)
        end = wps[rows, cand]
        ok = growing & (cand > goal) & (np.linalg.norm(end - xy, axis=1) <= lookahead)
        if not ok.any():
            break
        seg = end - xy
        seg_len2 = np.maximum((seg ** 2).sum(1), 1e-12)
        for k in range(wps.shape[1]):   # every waypoint from wp_i up to cand must hug the segment
            inside = ok & (k >= wp_i) & (k < cand)
            if not inside.any():
                continue
            p = wps[:, min(k, wps.shape[1] - 1)] - xy
            t = np.clip((p * seg).sum(1) / seg_len2, 0.0, 1.0)
            off = np.linalg.norm(p - t[:, None] * seg, axis=1)
            ok &= ~inside | (off <= corner_tolerance)
        goal = np.where(ok, cand, goal)
        growing = ok
    return wp_i, goal


def preview_points(wps: np.ndarray, goal_i: np.ndarray, last: np.ndarray, ahead: float = PREVIEW_AHEAD) -> np.ndarray:
    """The route's point after the goal (E, 2), m: the first waypoint past `goal_i` at least `ahead`
    m from it, else the final one; the goal itself once it is the final waypoint.

    A policy trained to see it (a checkpoint with the route preview inputs; `route_following.RouteController`
    feeds them) can tell a corner it should round at speed from the end of the route, where it stops."""
    rows = np.arange(len(goal_i))
    goal = wps[rows, goal_i]
    k = np.arange(wps.shape[1])[None, :]
    far = ((np.linalg.norm(wps - goal[:, None, :], axis=2) >= ahead) & (k > goal_i[:, None]) & (k <= last[:, None]))
    return wps[rows, np.where(far.any(1), far.argmax(1), last)]


def segment_projection(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where points `xy` (..., 2) project onto the segments a -> b (..., 2; broadcast): the fraction (...)
    of the way along each, clipped to [0, 1], and the distance (...) in m from the point to the segment."""
    seg = b - a
    t = np.clip(((xy - a) * seg).sum(-1) / np.maximum((seg ** 2).sum(-1), 1e-12), 0.0, 1.0)
    return t, np.linalg.norm(xy - (a + t[..., None] * seg), axis=-1)


class RouteGoals:
    """A training vector env (`AntGoalVectorEnv`, built without goal resampling) whose goals follow
    routes; the same reset/step interface and spaces.

    On reset, and whenever an env's route ends or the env resets, it starts a new route from the
    free cell nearest to the torso to a cell drawn uniformly among those 1 to `max_route_cells`
    graph steps away. A route ends `hold_steps` steps after its final cell was first reached
    within the success radius (`info["goal_reached"]` marks that step): the evaluation holds the
    final cell to the end of the episode, and an ant that never trained to stand still beside a
    wall turns over there. After every step the goals are moved on by `follow_route` and the
    observations recomputed, so that reward (computed inside the step, toward the goal of that
    step) and observation stay consistent. Each route is followed with a corner tolerance (m) drawn from
    `corner_tolerances` and a look-ahead (m) drawn from `lookaheads` (`follow_route`); a route's
    intermediate waypoints are passed within `pass_radius` or its look-ahead, the smaller, so that a
    look-ahead of the plan's success radius (0.3 m) hands the waypoints one by one as the paper's rule
    does (`route_following.FOLLOW_RULES["paper"]`). With
    `off_axis_cost` or `turn_cost` above 0, a share `charged_fraction` of the routes is instead the
    cheapest path under the planner's heading charges (`heading_charge`; at most `max_route_cells`
    cells too): the long straight legs along rows and columns, joined by right-angle turns, that the
    shipped maze plan walks (`dijkstra_planner.py --off-axis-cost 1 --turn-cost 1`), where the
    shortest paths of the cell graph run mostly diagonally.
    """

    def __init__(self, vec, max_route_cells: int = 12, lookaheads: tuple[float, ...] = (LOOKAHEAD,),
                 pass_radius: float = 0.5, hold_steps: int = 0, seed: int = 0,
                 corner_tolerances: tuple[float, ...] = (CORNER_TOLERANCE,), off_axis_cost: float = 0.0,
                 turn_cost: float = 0.0, charged_fraction: float = 1.0):
        if vec.sims.resample_goal_on_success:
            raise ValueError("RouteGoals moves the goals itself: build the env without resample_goal_on_success")
        self.vec, self.sims = vec, vec.sims
        self.num_envs = vec.num_envs
        self.single_observation_space, self.single_action_space = vec.single_observation_space, vec.single_action_space
        self.observation_space, self.action_space = vec.observation_space, vec.action_space
        self.max_route_cells, self.pass_radius = int(max_route_cells), pass_radius
        self.hold_steps = int(hold_steps)
        self.corner_tolerances = tuple(float(t) for t in corner_tolerances)
        self.tolerance = np.full(self.num_envs, self.corner_tolerances[0])   # each env's route's own
        self.lookaheads = tuple(float(d) for d in lookaheads)
        self.lookahead = np.full(self.num_envs, self.lookaheads[0])          # each env's route's own
        self.centers, self.edges = cell_graph(vec.layout)
        self.cells = [u for u, vs in self.edges.items() if vs]          # free cells with a way out
        if not self.cells:
            raise UserError(f"--route-goals: layout '{vec.layout.name}' has no two joined free cells to route between")
        self.cell_xy = np.array([self.centers[u] for u in self.cells])
        self.rng = np.random.default_rng(seed)
        self.off_axis_cost, self.turn_cost = float(off_axis_cost), float(turn_cost)
        self.charged_fraction = float(charged_fraction) if self.off_axis_cost > 0 or self.turn_cost > 0 else 0.0
        self.charged_trees: dict = {}      # start cell -> its cheapest-path tree (the graph never changes)
        K = self.max_route_cells + 1
        self.wps = np.zeros((self.num_envs, K, 2))
        self.last = np.zeros(self.num_envs, dtype=int)
        self.wp_i = np.zeros(self.num_envs, dtype=int)
        self.hold_left = np.full(self.num_envs, -1)    # steps until the route ends; -1: final cell not reached

    def route_from(self, xy: np.ndarray) -> np.ndarray:
        """Waypoints (k, 2), m: a shortest (or with the heading charges, cheapest) path from the free
        cell nearest to `xy` to a random cell."""
        start = self.cells[int(np.argmin(np.linalg.norm(self.cell_xy - xy, axis=1)))]
        if self.charged_fraction and self.rng.random() < self.charged_fraction:
            if start not in self.charged_trees:
                self.charged_trees[start] = self.charged_tree(start)
            parent = self.charged_trees[start]
        else:
            parent = self.shortest_tree(start)
        ends = [v for v in parent if v != start]
        v = ends[self.rng.integers(len(ends))]
        path = []
        while v is not None:
            path.append(self.centers[v])
            v = parent[v]
        return np.array(path[::-1])

    def shortest_tree(self, start) -> dict:
        """cell -> its parent on a fewest-steps path from `start` (breadth first, `max_route_cells` deep)."""
        parent, depth, todo = {start: None}, {start: 0}, deque([start])
        while todo:
            u = todo.popleft()
            if depth[u] == self.max_route_cells:
                continue
            for v in self.edges[u]:
                if v not in parent:
                    parent[v], depth[v] = u, depth[u] + 1
                    todo.append(v)
        return parent

    def charged_tree(self, start) -> dict:
        """cell -> its parent on the cheapest path from `start` under `heading_charge`, the turn charged
        against the edge the source was settled by, as the planner does; no path longer than
        `max_route_cells` steps."""
        parent, depth, cost, settled = {start: None}, {start: 0}, {start: 0.0}, set()
        todo = [(0.0, start)]
        while todo:
            c, u = heapq.heappop(todo)
            if u in settled:
                continue
            settled.add(u)
            if depth[u] == self.max_route_cells:
                continue
            came = None if parent[u] is None else self.centers[u] - self.centers[parent[u]]
            for v in self.edges[u]:
                step = self.centers[v] - self.centers[u]
                cv = c + heading_charge(float(np.linalg.norm(step)), step, came, self.off_axis_cost, self.turn_cost)
                if v not in settled and cv < cost.get(v, np.inf):
                    parent[v], depth[v], cost[v] = u, depth[u] + 1, cv
                    heapq.heappush(todo, (cv, v))
        return parent

    def _start_routes(self, envs: np.ndarray) -> None:
        xy = self.sims.xy(envs) if len(envs) else np.zeros((0, 2))
        for e, p in zip(envs.tolist(), xy):
            w = self.route_from(p)
            self.wps[e, :len(w)], self.wps[e, len(w):] = w, w[-1]
            self.last[e], self.wp_i[e], self.hold_left[e] = len(w) - 1, 0, -1
            # one value draws nothing: the routes of a run with one tolerance and one look-ahead stay as they were
            if len(self.corner_tolerances) > 1:
                self.tolerance[e] = self.corner_tolerances[self.rng.integers(len(self.corner_tolerances))]
            if len(self.lookaheads) > 1:
                self.lookahead[e] = self.lookaheads[self.rng.integers(len(self.lookaheads))]

    def _hand_on_goals(self, envs: np.ndarray) -> None:
        lookahead = self.lookahead[envs]
        self.wp_i[envs], goal_i = follow_route(self.wps[envs], self.wp_i[envs], self.last[envs], self.sims.xy(envs),
                                               np.minimum(self.pass_radius, lookahead), lookahead, self.tolerance[envs])
        self.sims.set_goal(self.wps[envs, goal_i], envs)

    def reset(self, *, seed=None, options=None):
        _, info = self.vec.reset(seed=seed, options=options)
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._start_routes(np.arange(self.num_envs))
        self._hand_on_goals(np.arange(self.num_envs))
        return self.sims.observe(), {**info, "goal": self.sims.goals.copy()}

    def step(self, actions):
        return self._step(check_action(actions, (self.num_envs, ACT_DIM)), np.arange(self.num_envs))

    def step_async(self, actions, env_idx) -> Future:
        """`AntGoalVectorEnv.step_async` with the routes: step envs `env_idx` on the env's worker."""
        idx = np.asarray(env_idx, dtype=np.int64)
        return self.vec.submit(self._step, check_action(actions, (len(idx), ACT_DIM)), idx)

    def _step(self, actions: np.ndarray, envs: np.ndarray):
        """Step envs `envs` (sorted indices), then move their routes on; returns what `step` does for them."""
        obs, reward, terminated, truncated, info = self.vec._step(actions, envs)
        xy, hold = self.sims.xy(envs), self.hold_left[envs]
        last = self.last[envs]
        arrived = ((hold < 0) & (self.wp_i[envs] == last) & ~info["autoreset"]
                   & (np.linalg.norm(xy - self.wps[envs, last], axis=1) < self.sims.success_radius))
        info["goal_reached"] = arrived
        hold[arrived] = self.hold_steps
        ended = hold == 0
        hold[hold > 0] -= 1
        self.hold_left[envs] = hold
        self._start_routes(envs[ended | info["autoreset"]])
        self._hand_on_goals(envs)
        live = np.flatnonzero(~(terminated | truncated))   # the others reset on the next step anyway
        obs[live] = self.sims.observe(envs[live])
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.vec.close()
