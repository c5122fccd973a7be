"""Goal-conditioned ant on a layout: the single env (`AntGoalEnv`) and the native vector env
(`AntGoalVectorEnv`). Both run the same batched core (`AntGoalSims`), so N single envs and one
vector env of N produce identical numbers for the same seeds and actions.

Observation (29,): p_goal - p_torso (2, m) + qpos[2:] (13: z, quaternion, 8 hinge angles)
+ qvel (14). Brax's ant observation also carried contact forces in the installed QDax; we leave
them out (they need mj_rnePostConstraint). Action (8,): motor commands in [-1, 1].
"""
from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import gymnasium
import mujoco
import mujoco.batch
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.errors import UserError, interrupts_deferred
from envs.ground_truth import ANT_BODY_RADIUS, wall_clearance
from envs.layout import Layout, load_layout
from envs.model import FRAME_SKIP, WALL_SENSOR_PREFIX, build_model
from envs.reward import RewardConfig, goal_reward_terms, task_reward, torso_up

OBS_DIM = 29
ACT_DIM = 8
RESET_NOISE = 0.1                       # U(-0.1, 0.1) on hinge angles and velocities (Brax v1 ant)
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION   # everything mj_step reads, warmstart included
START_CLEARANCE = 0.8                   # random starts keep the ant's legs off every wall (m)
SIGHT_CLEARANCE = 0.5                   # goals in sight: the torso's straight path to the goal keeps this (m)
CANDIDATES = 64                         # draws per random start or goal in sight, tested at once
CLEARANCE_STEP = 0.1                    # raster spacing (m) of the wall clearance those draws look up
REWARD_TERMS = ("reward_goal", "reward_ctrl", "reward_orientation", "reward_angvel", "reward_alive",
                "reward_progress", "reward_success", "reward_wall_contact", "reward_fall")


def _observation_space() -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)


def _action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)


class AntGoalSims:
    """N ant simulations of one layout, stepped together by `mujoco.batch.Batch` on `nthread` threads.

    State: one mjSTATE_INTEGRATION row per simulation (`state`, (num, state_size), warmstart
    included), with live views `_qpos` (num, 15), `_qvel` (num, 14) and `_ctrl` (num, 8) into it.
    A step is one call into MuJoCo for the whole batch: no per-simulation Python, and the GIL is
    released while the threads step. The batch is bit-identical to one MjData per simulation
    stepped with `mj_step` (tests/test_envs.py checks it against that loop). Wall contacts come
    from the model's contact sensors (`envs.model.WALL_SENSOR_PREFIX`), read from `sensordata`.

    Goals: at reset drawn uniformly in a disc of radius `goal_radius` (m) around the start (or set
    through `set_goal`); with `resample_goal_on_success`, a new goal is drawn around the torso
    each time one is reached, or, with `goal_hold_steps` = K > 0, K steps after it was first
    reached: the goal stays put meanwhile, so that a policy learns to stop on it and stay (the
    evaluation holds the final cell as the goal for the rest of the episode). With resampling,
    `info["goal_reached"]` marks the first arrival at a goal (without, it equals `success`);
    `info["success"]` marks every step within the success radius. `info["wall_contact"]` marks the
    steps that end with the torso or a shin on a wall; it is reported only when the reward charges
    wall contacts or with `track_wall_contact` (all False otherwise).
    With `flip_terminates`, an ant whose torso turns upside down (up axis below the horizon) is
    unhealthy too: the layouts' height range alone lets an ant on its back live, and earn the alive
    bonus, to the end of the episode.
    With `random_starts`, each reset puts the torso at a uniform point of the layout's bounds that
    keeps `START_CLEARANCE` from every wall, instead of the layout's start. With `goals_in_sight`,
    a drawn goal is kept only if it keeps the ant's body radius from every wall and the straight
    segment from the torso keeps `SIGHT_CLEARANCE`: what a planned route's next waypoint looks like
    (the first of `CANDIDATES` draws that passes; the last draw if none does; without walls, the
    plain disc draw). Together they train a policy among walls (`envs/layouts/ant_walls.json`).
    """

    def __init__(self, layout: Layout, num: int, *, goal_radius: float = 3.0, success_radius: float | None = None,
                 resample_goal_on_success: bool = False, goal_hold_steps: int = 0,
                 max_episode_steps: int | None = None, reward_config: RewardConfig | None = None,
                 integrator: str = "euler", nthread: int = 1, flip_terminates: bool = False,
                 random_starts: bool = False, goals_in_sight: bool = False, track_wall_contact: bool = False):
        self.layout = layout
        self.num = num
        self.model = build_model(layout, integrator)
        self.nthread = max(1, int(nthread))
        self.batch = mujoco.batch.Batch(self.model, num, nthread=self.nthread)
        self.state_size = mujoco.mj_stateSize(self.model, STATE_SPEC)
        assert self.batch.nstate == self.state_size, "mujoco.batch rows must be mjSTATE_INTEGRATION"
        self.state = self.batch.state
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._ctrl = self.batch.bind("ctrl")
        self._wall_sensors = np.array([self.model.sensor_adr[s] for s in range(self.model.nsensor)
                                       if self.model.sensor(s).name.startswith(WALL_SENSOR_PREFIX)], dtype=np.int64)
        self._sensordata = self.batch.bind("sensordata") if len(self._wall_sensors) else None
        self.frame_skip = FRAME_SKIP
        self.dt = self.model.opt.timestep * FRAME_SKIP
        self.goal_radius = float(goal_radius)
        self.success_radius = float(layout.success_radius if success_radius is None else success_radius)
        self.resample_goal_on_success = resample_goal_on_success
        self.goal_hold_steps = int(goal_hold_steps)
        self.flip_terminates = flip_terminates
        self.random_starts = random_starts
        self.goals_in_sight = goals_in_sight and bool(layout.walls or layout.boxes)
        self._clearance_raster = None
        self.max_episode_steps = int(layout.episode_length if max_episode_steps is None else max_episode_steps)
        self.reward_config = reward_config or RewardConfig()
        self.goals = np.zeros((num, 2))
        self.elapsed = np.zeros(num, dtype=np.int64)
        self.hold_left = np.full(num, -1, dtype=np.int64)   # steps until a reached goal is resampled; -1: not reached
        self.rngs = [np.random.default_rng() for _ in range(num)]
        self.track_wall_contact = track_wall_contact
        self.batch.reset()
        # mj_resetData's state, the same for every sim: a reset writes it into the rows directly, with
        # no call into the batch (whose thread hand-off costs more than a few resets themselves).
        self._reset_state = self.state[0].copy()

    # --- state ---------------------------------------------------------------------------------
    def qpos(self, idx=None) -> np.ndarray:
        """Joint positions (n, 15): torso xyz (m), torso quaternion (w, x, y, z), 8 hinge angles (rad)."""
        return self._qpos[self._idx(idx)]

    def qvel(self, idx=None) -> np.ndarray:
        """Joint velocities (n, 14): torso linear (m/s) and angular (rad/s) velocity, 8 hinge rates."""
        return self._qvel[self._idx(idx)]

    def xy(self, idx=None) -> np.ndarray:
        """Torso xy (n, 2) in metres."""
        return self._qpos[self._idx(idx), :2]

    def observe(self, idx=None) -> np.ndarray:
        idx = self._idx(idx)
        qpos, qvel = self._qpos[idx], self._qvel[idx]
        return np.concatenate([self.goals[idx] - qpos[:, :2], qpos[:, 2:], qvel], axis=1)

    def get_state(self, idx=None) -> np.ndarray:
        """Full simulator state (n, state_size): mjSTATE_INTEGRATION, warmstart included."""
        return self.state[self._idx(idx)]

    def set_state(self, states: np.ndarray, idx=None, elapsed_steps: int = 0) -> None:
        """Write full simulator states (n, state_size) into sims `idx`. The next step starts from them;
        contacts and sensors describe them only after `forward` (a step recomputes everything)."""
        idx = self._idx(idx)
        self.state[idx] = np.asarray(states, dtype=np.float64).reshape(len(idx), self.state_size)
        self.elapsed[idx] = elapsed_steps

    def bind(self, name: str) -> np.ndarray:
        """A live (num, ...) view of an MjData state field (qpos, qvel, ctrl, xfrc_applied, ...): writes
        are the sims' state; after writing positions, call `forward` to update contacts and sensors."""
        return self.batch.bind(name)

    def forward(self, idx=None) -> None:
        """Recompute the derived quantities (contacts, sensors) of sims `idx` after their state was written."""
        self.batch.forward(self._batch_ids(idx))

    def data(self, i: int) -> mujoco.MjData:
        """A copy of sim `i` as an MjData, forwarded (to render it or pass it to MuJoCo functions)."""
        d = self.batch.get_data(int(i))
        mujoco.mj_forward(self.model, d)
        return d

    def touching_walls(self, idx=None) -> np.ndarray:
        """(n,) bool: the ant touches a wall or box geom (the floor excluded), as of the last step or forward."""
        idx = self._idx(idx)
        if self._sensordata is None:
            return np.zeros(len(idx), dtype=bool)
        return (self._sensordata[idx][:, self._wall_sensors] > 0).any(1)

    def jitter(self, idx, scale: float, rng: np.random.Generator, shift: float = 0.0) -> None:
        """Perturb sims `idx`: uniform noise in [-scale, scale] on the hinge angles (rad) and all joint
        velocities, as the reset noise does at the start, and the torso moved by up to `shift` m in xy
        (uniform in the disc). A shift that puts a geom against a wall is tried again halved (and
        dropped once it is below shift / 8), four tries at most, so that the perturbed state is one
        the ant could be in; a state that touches a wall already keeps at most shift / 8."""
        idx = self._idx(idx)
        m, qpos, qvel = self.model, self._qpos, self._qvel
        r, a = np.empty(len(idx)), np.empty(len(idx))
        for k, i in enumerate(idx.tolist()):
            qpos[i, 7:] += rng.uniform(-scale, scale, m.nq - 7)
            qvel[i] += rng.uniform(-scale, scale, m.nv)
            r[k], a[k] = shift * np.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * np.pi)
        xy, heading = qpos[idx, :2], np.stack([np.cos(a), np.sin(a)], 1)
        trying = np.arange(len(idx))
        for _ in range(4):
            sims = idx[trying]
            qpos[sims, :2] = xy[trying] + r[trying, None] * heading[trying]
            self.forward(sims)
            again = (r[trying] != 0.0) & self.touching_walls(sims)
            trying = trying[again]
            if not len(trying):
                break
            r[trying] = np.where(r[trying] > shift / 8, r[trying] / 2, 0.0)

    def set_goal(self, goals, idx=None) -> None:
        idx = self._idx(idx)
        self.goals[idx] = np.broadcast_to(np.asarray(goals, dtype=float), (len(idx), 2))
        self.hold_left[idx] = -1

    def seed(self, seeds, idx=None) -> None:
        for i, s in zip(self._idx(idx), seeds):
            self.rngs[i] = np.random.default_rng(s)

    def _idx(self, idx) -> np.ndarray:
        return np.arange(self.num) if idx is None else np.atleast_1d(np.asarray(idx, dtype=np.int64))

    def _batch_ids(self, idx) -> np.ndarray | None:
        """Sims `idx` as `mujoco.batch` takes them: sorted and unique, None for all."""
        if idx is None:
            return None
        ids = np.unique(self._idx(idx))
        if len(ids) != np.size(idx):
            raise ValueError(f"sim indices must be unique, got {np.asarray(idx).tolist()}")
        return None if len(ids) == self.num else ids

    def _disc_goal(self, i: int, center) -> np.ndarray:
        n = CANDIDATES if self.goals_in_sight else 1
        r = self.goal_radius * np.sqrt(self.rngs[i].uniform(size=n))
        a = self.rngs[i].uniform(0.0, 2.0 * np.pi, size=n)
        goals = np.asarray(center, dtype=float) + r[:, None] * np.stack([np.cos(a), np.sin(a)], 1)
        if n == 1:
            return goals[0]
        t = np.linspace(0.0, 1.0, 16)
        seg = center + t[None, :, None] * (goals - center)[:, None, :]          # (n, 16, 2)
        sight = self._clearance(seg.reshape(-1, 2)).reshape(n, len(t))
        ok = (sight.min(1) > SIGHT_CLEARANCE) & (sight[:, -1] > ANT_BODY_RADIUS)
        return goals[np.argmax(ok)] if ok.any() else goals[-1]

    def _clearance(self, pts: np.ndarray) -> np.ndarray:
        """Wall clearance (n,) of points (n, 2), from a raster over the bounds plus the goal radius
        (exact `wall_clearance` is ~1 ms per 1000 points on a 30-wall layout; goals are drawn
        every few steps per env). Points off the raster get the exact value."""
        if self._clearance_raster is None:
            pad = self.goal_radius + 1.0
            lo = np.asarray(self.layout.low) - pad
            shape = np.ceil((np.asarray(self.layout.high) + pad - lo) / CLEARANCE_STEP).astype(int) + 1
            grid = lo + CLEARANCE_STEP * np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), -1)
            self._clearance_raster = lo, wall_clearance(self.layout, grid.reshape(-1, 2)).reshape(shape)
        lo, raster = self._clearance_raster
        ij = np.rint((pts - lo) / CLEARANCE_STEP).astype(int)
        inside = ((ij >= 0) & (ij < raster.shape)).all(1)
        out = np.empty(len(pts))
        out[inside] = raster[ij[inside, 0], ij[inside, 1]]
        if not inside.all():
            out[~inside] = wall_clearance(self.layout, pts[~inside])
        return out

    def _random_start(self, i: int) -> np.ndarray:
        low, high = np.asarray(self.layout.low), np.asarray(self.layout.high)
        for _ in range(100):
            xy = self.rngs[i].uniform(low, high, size=(CANDIDATES, 2))
            ok = self._clearance(xy) > START_CLEARANCE
            if ok.any():
                return xy[np.argmax(ok)]
        raise UserError(f"random starts: hardly any point of layout '{self.layout.name}' keeps "
                        f"{START_CLEARANCE} m from its walls; widen its bounds or drop --random-starts")

    # --- reset and step ------------------------------------------------------------------------
    def reset(self, idx=None, goals=None) -> None:
        """Reset sims `idx` to the start with reset noise from their own RNGs; new goals. As with
        `set_state`, contacts and sensors describe the new state after the next step or `forward`."""
        idx = self._idx(idx)
        m, qpos, qvel = self.model, self._qpos, self._qvel
        self._batch_ids(idx)          # refuses repeated indices, as every batch call does
        self.state[idx] = self._reset_state
        for k, i in enumerate(idx.tolist()):
            rng = self.rngs[i]
            if self.random_starts:
                qpos[i, :2] = self._random_start(i)
            qpos[i, 7:] += rng.uniform(-RESET_NOISE, RESET_NOISE, m.nq - 7)
            qvel[i, 6:] += rng.uniform(-RESET_NOISE, RESET_NOISE, m.nv - 6)
            self.goals[i] = self._disc_goal(i, qpos[i, :2].copy()) if goals is None else np.asarray(goals)[k]
        self.elapsed[idx] = 0
        self.hold_left[idx] = -1

    def _physics(self, idx: np.ndarray, action: np.ndarray):
        """Step sims `idx` by one control step with `action` (n, 8).

        Returns xy before (n, 2), qpos (n, 15) and qvel (n, 14) after, and whether each ant touches a
        wall after it (n,) bool, only when the reward charges wall contacts or `track_wall_contact` is
        set (else None).
        """
        xy_before = self._qpos[idx, :2]
        self._ctrl[idx] = action
        with interrupts_deferred():   # a stop between the threads' steps and the bookkeeping would lose a step
            self.batch.step(self._batch_ids(idx), nstep=FRAME_SKIP)
        wants_touch = bool(self.reward_config.wall_contact) or self.track_wall_contact
        touch = self.touching_walls(idx) if wants_touch and self._sensordata is not None else None
        return xy_before, self._qpos[idx], self._qvel[idx], touch

    def step(self, action: np.ndarray, idx=None):
        """Step sims `idx` with `action` (n, 8). Returns obs (n, 29), reward, terminated, truncated, info."""
        idx = self._idx(idx)
        action = check_action(action, (len(idx), ACT_DIM))
        xy_before, qpos, qvel, touch = self._physics(idx, action)
        dist_before = np.linalg.norm(self.goals[idx] - xy_before, axis=1)
        xy = qpos[:, :2]
        finite = np.isfinite(qpos).all(1) & np.isfinite(qvel).all(1)
        z_lo, z_hi = self.layout.healthy_z
        healthy = finite & (qpos[:, 2] >= z_lo) & (qpos[:, 2] <= z_hi)
        if self.flip_terminates:   # on its back the torso height stays in range, and the ant never gets up
            healthy &= torso_up(qpos[:, 3:7]) > 0.0
        dist = np.linalg.norm(self.goals[idx] - xy, axis=1)
        success = dist < self.success_radius
        terms = goal_reward_terms(self.reward_config, dist, dist_before, action, qpos[:, 3:7], qvel[:, 3:6],
                                  healthy, success, self.dt, touch)
        reward = sum(terms.values())   # term by term: the same rounding for one env as for N (np.sum pairs 8 rows)
        self.elapsed[idx] += 1
        terminated = ~healthy
        truncated = (self.elapsed[idx] >= self.max_episode_steps) & ~terminated
        info = dict(terms)
        info.update(
            task_reward=task_reward(self.layout.task_reward, self.layout.target, xy_before, xy, action,
                                    healthy, self.dt),
            descriptor=self.layout.clip_to_bounds(xy), distance=dist, success=success,
            goal=self.goals[idx].copy(), xy=xy.copy(), goal_reached=success & (self.hold_left[idx] < 0),
            wall_contact=np.zeros(len(idx), dtype=bool) if touch is None else touch,
        )
        if self.resample_goal_on_success:
            left = self.hold_left[idx]
            left[left >= 0] -= 1
            left[info["goal_reached"]] = self.goal_hold_steps
            for r in np.flatnonzero(left == 0):
                self.goals[idx[r]] = self._disc_goal(idx[r], xy[r])
                left[r] = -1
            self.hold_left[idx] = left
        obs = np.concatenate([self.goals[idx] - xy, qpos[:, 2:], qvel], axis=1)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Nothing to release early: the batch's idle threads sleep, and end with the sims."""


def check_action(action, shape) -> np.ndarray:
    """Refuse wrong shapes and non-finite actions with a clear message; clip to [-1, 1].

    The shape must match exactly: reshaping anything of the right size would silently accept a
    transposed (8, n) batch and scramble the motor commands across envs.
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape} (8 motor commands per env), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("action contains NaN or inf: every motor command must be a finite number in [-1, 1]")
    return np.clip(a, -1.0, 1.0)


class AntGoalEnv(gymnasium.Env):
    """One goal-conditioned ant (`AntTrap-v0`, `AntMaze-v0`, `AntOpen-v0`).

    `reset(options={"goal": [x, y]})` or `set_goal` sets the goal; otherwise it is drawn in a disc of
    `goal_radius` around the start. `info` carries each reward term, `task_reward` (the QDax task's),
    `descriptor` (torso xy clipped to the archive bounds), `distance` and `success`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, layout: str | Layout = "ant_open", *, goal_radius: float = 3.0,
                 success_radius: float | None = None, resample_goal_on_success: bool = False,
                 max_episode_steps: int | None = None, reward_config: RewardConfig | None = None,
                 integrator: str = "euler", render_mode: str | None = None, width: int = 320, height: int = 240):
        self.layout = load_layout(layout)
        self.sims = AntGoalSims(self.layout, 1, goal_radius=goal_radius, success_radius=success_radius,
                                resample_goal_on_success=resample_goal_on_success,
                                max_episode_steps=max_episode_steps, reward_config=reward_config,
                                integrator=integrator)
        self.model, self.frame_skip = self.sims.model, FRAME_SKIP
        self.observation_space = _observation_space()
        self.action_space = _action_space()
        self.render_mode = render_mode
        self._render_size = (height, width)
        self._renderer = None

    @property
    def goal(self) -> np.ndarray:
        return self.sims.goals[0].copy()


    def set_goal(self, goal) -> None:
        self.sims.set_goal(goal, [0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.sims.seed([seed], [0])
        goal = None if not options or options.get("goal") is None else np.asarray(options["goal"], float)[None]
        self.sims.reset([0], goals=goal)
        return self.sims.observe([0])[0], {"goal": self.goal, "descriptor": self.layout.clip_to_bounds(
            self.sims.xy([0])[0])}

    def step(self, action):
        action = check_action(action, (ACT_DIM,))
        obs, rew, term, trunc, info = self.sims.step(action[None], [0])
        return obs[0], float(rew[0]), bool(term[0]), bool(trunc[0]), {k: v[0] for k, v in info.items()}

    def get_state(self) -> np.ndarray:
        return self.sims.get_state([0])[0]

    def set_state(self, state) -> None:
        self.sims.set_state(state, [0])

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._render_size)
        self._renderer.update_scene(self.sims.data(0), camera="track")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class AntGoalVectorEnv(VectorEnv):
    """`num_envs` goal-conditioned ants stepped together in C across `nthread` threads.

    Autoreset is NEXT_STEP (Gymnasium's default): the step after a terminated or truncated one
    resets that env, ignores its action and returns the first observation with reward 0.
    `reset(seed=s)` seeds env i with s + i, as `SyncVectorEnv` does, so env i equals a single
    env reset with seed s + i. Goals and full simulator states are set and read per env.
    `info` has the same keys on every step; for a resetting env they describe its fresh start
    (xy, descriptor, goal, distance), with reward terms and task_reward 0 and success False.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 64, layout: str | Layout = "ant_open", *, nthread: int = 2,
                 goal_radius: float = 3.0, success_radius: float | None = None,
                 resample_goal_on_success: bool = False, goal_hold_steps: int = 0,
                 max_episode_steps: int | None = None, reward_config: RewardConfig | None = None,
                 integrator: str = "euler", flip_terminates: bool = False, random_starts: bool = False,
                 goals_in_sight: bool = False, **_ignored):
        self.layout = load_layout(layout)
        self.sims = AntGoalSims(self.layout, num_envs, goal_radius=goal_radius, success_radius=success_radius,
                                resample_goal_on_success=resample_goal_on_success, goal_hold_steps=goal_hold_steps,
                                flip_terminates=flip_terminates, random_starts=random_starts,
                                goals_in_sight=goals_in_sight, max_episode_steps=max_episode_steps,
                                reward_config=reward_config, integrator=integrator, nthread=nthread)
        self.num_envs = num_envs
        self.model, self.frame_skip = self.sims.model, FRAME_SKIP
        self.single_observation_space = _observation_space()
        self.single_action_space = _action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._worker = None      # the thread of step_async, made on first use

    @property
    def goals(self) -> np.ndarray:
        return self.sims.goals.copy()

    def set_goal(self, goals, env_idx=None) -> None:
        self.sims.set_goal(goals, env_idx)

    def get_state(self, env_idx=None) -> np.ndarray:
        return self.sims.get_state(env_idx)

    def set_state(self, states, env_idx=None, elapsed_steps: int = 0) -> None:
        """Restore full simulator states (n, state_size); the episode clock restarts at `elapsed_steps`."""
        self.sims.set_state(states, env_idx, elapsed_steps)
        self._autoreset[self.sims._idx(env_idx)] = False

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            self.sims.seed(seeds)
        goals = None if not options or options.get("goal") is None else np.broadcast_to(
            np.asarray(options["goal"], float), (self.num_envs, 2))
        self.sims.reset(goals=goals)
        self._autoreset[:] = False
        return self.sims.observe(), {"goal": self.goals}

    def step(self, actions):
        return self._step(check_action(actions, (self.num_envs, ACT_DIM)), np.arange(self.num_envs))

    def step_async(self, actions, env_idx) -> Future:
        """Start stepping only envs `env_idx` (sorted, unique) with `actions` (len(env_idx), 8) on the
        env's worker thread; `.result()` of the returned future is what `step` returns, for those envs.

        While the physics runs (MuJoCo releases the GIL), the caller can compute the actions of
        another part of the envs: a trainer that steps two halves in turn overlaps its policy's
        forward pass with the physics. Calls run one at a time, in the order they were made; each
        env's numbers are those of `step`, whatever the parts.
        """
        idx = np.asarray(env_idx, dtype=np.int64)
        return self.submit(self._step, check_action(actions, (len(idx), ACT_DIM)), idx)

    def submit(self, fn, *args) -> Future:
        """Run `fn(*args)` on the env's worker thread, after the calls submitted before it (the
        thread of `step_async`; wrappers that step parts of the envs run their own steps on it)."""
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="AntGoalVectorEnv")
        return self._worker.submit(fn, *args)

    def _step(self, actions: np.ndarray, envs: np.ndarray):
        """Step envs `envs` (sorted index array) with `actions` (n, 8): NEXT_STEP autoreset for those
        whose last step ended. Returns obs, reward, terminated, truncated, info for those envs."""
        n = len(envs)
        autoreset = self._autoreset[envs]
        if not autoreset.any():   # the common step: every env steps, nothing to scatter
            obs, reward, terminated, truncated, info = self.sims.step(actions, envs)
            info["autoreset"] = autoreset
            self._autoreset[envs] = terminated | truncated
            return obs, reward, terminated, truncated, info
        obs = np.empty((n, OBS_DIM))
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        resetting = np.flatnonzero(autoreset)
        stepping = np.flatnonzero(~autoreset)
        # Every key on every step, even one where all envs reset (as all do after a common
        # truncation): reward terms and task_reward are 0 and success False for resetting envs.
        info: dict[str, np.ndarray] = {k: np.zeros(n) for k in REWARD_TERMS + ("task_reward", "distance")}
        info.update({k: np.zeros(n, dtype=bool) for k in ("success", "goal_reached", "wall_contact")})
        info.update({k: np.zeros((n, 2)) for k in ("descriptor", "goal", "xy")})
        if len(stepping):
            o, r, te, tr, inf = self.sims.step(actions[stepping], envs[stepping])
            obs[stepping], reward[stepping], terminated[stepping], truncated[stepping] = o, r, te, tr
            for k, v in inf.items():
                info.setdefault(k, np.zeros((n,) + v.shape[1:], dtype=v.dtype))[stepping] = v
        if len(resetting):
            # Resetting envs report their fresh state: start xy, new goal and its distance.
            sims = envs[resetting]
            self.sims.reset(sims)
            obs[resetting] = self.sims.observe(sims)
            xy, goal = self.sims.xy(sims), self.sims.goals[sims]
            info["descriptor"][resetting] = self.layout.clip_to_bounds(xy)
            info["xy"][resetting], info["goal"][resetting] = xy, goal
            info["distance"][resetting] = np.linalg.norm(goal - xy, axis=1)
        info["autoreset"] = autoreset
        self._autoreset[envs] = terminated | truncated
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs):
        if self._worker is not None:
            self._worker.shutdown()
            self._worker = None
        self.sims.close()
