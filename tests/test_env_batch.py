"""The batched env core (`mujoco.batch`) against the loop it replaced: one MjData per sim, `mj_step` in
Python, contacts read from `MjData.contact`.

`LoopSims` below is that loop, kept as the oracle: it overrides every method of `AntGoalSims` that
touches simulator state, and shares the rest (rewards, goals, observations), which did not change.
The two are stepped side by side from the same seeds with the same actions, through resets (falls
from hard actions and truncations), wall contacts (ants placed against walls), jitter and state
round trips, and must agree bit for bit in observations, rewards, terminations and every info key.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from envs import AntGoalSims, AntGoalVectorEnv, RewardConfig, load_layout
from envs.ant_goal import RESET_NOISE, STATE_SPEC
from envs.model import FRAME_SKIP


class LoopSims(AntGoalSims):
    """`AntGoalSims` stepped as one MjData per sim in a Python loop (the env before `mujoco.batch`)."""

    def __init__(self, layout, num, **kw):
        super().__init__(layout, num, **kw)
        self.datas = [mujoco.MjData(self.model) for _ in range(num)]
        self._is_wall_geom = np.array([(self.model.geom(g).name or "").startswith(("wall_", "box_"))
                                       for g in range(self.model.ngeom)])

    def qpos(self, idx=None):
        return np.stack([self.datas[i].qpos.copy() for i in self._idx(idx)])

    def qvel(self, idx=None):
        return np.stack([self.datas[i].qvel.copy() for i in self._idx(idx)])

    def xy(self, idx=None):
        return self.qpos(idx)[:, :2]

    def observe(self, idx=None):
        idx = self._idx(idx)
        qpos, qvel = self.qpos(idx), self.qvel(idx)
        return np.concatenate([self.goals[idx] - qpos[:, :2], qpos[:, 2:], qvel], axis=1)

    def get_state(self, idx=None):
        out = np.empty((len(self._idx(idx)), self.state_size))
        for row, i in enumerate(self._idx(idx)):
            mujoco.mj_getState(self.model, self.datas[i], out[row], STATE_SPEC)
        return out

    def set_state(self, states, idx=None, elapsed_steps=0):
        idx = self._idx(idx)
        for row, i in enumerate(idx):
            mujoco.mj_setState(self.model, self.datas[i], np.asarray(states)[row], STATE_SPEC)
            mujoco.mj_forward(self.model, self.datas[i])
        self.elapsed[idx] = elapsed_steps

    def touches(self, d):
        return bool(d.ncon) and bool(self._is_wall_geom[d.contact.geom].any())

    def touching_walls(self, idx=None):
        return np.array([self.touches(self.datas[i]) for i in self._idx(idx)])

    def jitter(self, idx, scale, rng, shift=0.0):
        m = self.model
        for i in self._idx(idx).tolist():
            d = self.datas[i]
            d.qpos[7:] += rng.uniform(-scale, scale, m.nq - 7)
            d.qvel[:] += rng.uniform(-scale, scale, m.nv)
            r, a = shift * np.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * np.pi)
            xy = d.qpos[:2].copy()
            for _ in range(4):
                d.qpos[:2] = xy + r * np.array([np.cos(a), np.sin(a)])
                mujoco.mj_forward(m, d)
                if r == 0.0 or not self.touches(d):
                    break
                r = r / 2 if r > shift / 8 else 0.0

    def reset(self, idx=None, goals=None):
        m = self.model
        for k, i in enumerate(self._idx(idx)):
            d, rng = self.datas[i], self.rngs[i]
            mujoco.mj_resetData(m, d)
            if self.random_starts:
                d.qpos[:2] = self._random_start(i)
            d.qpos[7:] += rng.uniform(-RESET_NOISE, RESET_NOISE, m.nq - 7)
            d.qvel[6:] += rng.uniform(-RESET_NOISE, RESET_NOISE, m.nv - 6)
            mujoco.mj_forward(m, d)
            self.goals[i] = self._disc_goal(i, d.qpos[:2]) if goals is None else np.asarray(goals)[k]
        self.elapsed[self._idx(idx)] = 0
        self.hold_left[self._idx(idx)] = -1

    def _physics(self, idx, action):
        xy_before = self.xy(idx)
        for r, i in enumerate(idx.tolist()):
            self.datas[i].ctrl[:] = action[r]
            mujoco.mj_step(self.model, self.datas[i], nstep=FRAME_SKIP)
        wants = bool(self.reward_config.wall_contact) or self.track_wall_contact
        touch = self.touching_walls(idx) if wants and self._is_wall_geom.any() else None
        return xy_before, self.qpos(idx), self.qvel(idx), touch


def env_pair(layout: str, n: int, **kw) -> tuple[AntGoalVectorEnv, AntGoalVectorEnv]:
    """The batched vector env and the same env on `LoopSims`."""
    batched, looped = AntGoalVectorEnv(n, layout, **kw), AntGoalVectorEnv(n, layout, **kw)
    s = batched.sims
    looped.sims = LoopSims(s.layout, n, goal_radius=s.goal_radius, resample_goal_on_success=s.resample_goal_on_success,
                           goal_hold_steps=s.goal_hold_steps, max_episode_steps=s.max_episode_steps,
                           reward_config=s.reward_config, flip_terminates=s.flip_terminates,
                           random_starts=s.random_starts, goals_in_sight=s.goals_in_sight)
    return batched, looped


def assert_same_steps(a: AntGoalVectorEnv, b: AntGoalVectorEnv, actions: np.ndarray) -> dict:
    """Step both envs through `actions` (T, n, 8); every output equal bit for bit. Returns event counts."""
    counts = {"resets": 0, "falls": 0, "wall_contacts": 0}
    for t, act in enumerate(actions):
        out_a, out_b = a.step(act), b.step(act)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), out_a[:4], out_b[:4]):
            np.testing.assert_array_equal(x, y, err_msg=f"{name} differs at step {t}")
        assert out_a[4].keys() == out_b[4].keys()
        for key in out_a[4]:
            np.testing.assert_array_equal(out_a[4][key], out_b[4][key], err_msg=f"info[{key!r}] differs at step {t}")
        counts["resets"] += int(out_a[4]["autoreset"].sum())
        counts["falls"] += int(out_a[2].sum())
        counts["wall_contacts"] += int(out_a[4]["wall_contact"].sum())
    np.testing.assert_array_equal(a.get_state(), b.get_state())
    return counts


@pytest.mark.parametrize("layout", ["ant_trap", "ant_maze", "ant_open", "ant_walls"])
def test_batched_sims_equal_the_mjdata_loop_through_resets_and_falls(layout):
    """300 steps of 12 ants: bursts of actions 3x too large (clipped to +-1, they still throw ants over)
    between calm ones, short episodes so that truncations autoreset too, goals resampled on arrival,
    random starts and goals in sight where the layout has walls."""
    kw = dict(nthread=2, max_episode_steps=60, resample_goal_on_success=True, flip_terminates=True,
              random_starts=layout == "ant_walls", goals_in_sight=True, reward_config=RewardConfig(wall_contact=-0.5))
    a, b = env_pair(layout, 12, **kw)
    np.testing.assert_array_equal(a.reset(seed=7)[0], b.reset(seed=7)[0])
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (300, 12, 8)) * np.where(np.arange(300) % 50 < 15, 3.0, 1.0)[:, None, None]
    counts = assert_same_steps(a, b, actions)
    assert counts["resets"] >= 12 * 4        # every ant autoreset at least on its truncations
    assert counts["falls"] > 0 or layout == "ant_maze"   # the maze's ceiling is 5 m: its ants do not fall


@pytest.mark.parametrize("layout, spots", [
    ("ant_trap", [(2.5, 2.2), (2.5, -2.2), (4.3, 0.0), (1.0, 2.0)]),
    ("ant_maze", [(19.3, 5.0), (15.0, 7.0), (-4.3, 10.0), (10.6, 30.0)]),
])
def test_batched_sims_equal_the_mjdata_loop_against_walls(layout, spots):
    """Ants set against walls (set_state), pushed on by random actions, then jittered into the walls:
    wall contacts, their charge and the jitter's wall test agree bit for bit."""
    a, b = env_pair(layout, 8, nthread=2, reward_config=RewardConfig(wall_contact=-0.5))
    a.reset(seed=5)
    b.reset(seed=5)
    states = a.get_state()
    states[:, 1:3] = np.resize(np.asarray(spots, dtype=float), (8, 2))   # a state row is [time, qpos, ...]
    a.set_state(states)
    b.set_state(states)
    counts = assert_same_steps(a, b, np.random.default_rng(1).uniform(-1, 1, (200, 8, 8)))
    assert counts["wall_contacts"] > 0
    a.sims.jitter(np.arange(8), 0.1, np.random.default_rng(2), shift=1.0)
    b.sims.jitter(np.arange(8), 0.1, np.random.default_rng(2), shift=1.0)
    np.testing.assert_array_equal(a.get_state(), b.get_state())
    np.testing.assert_array_equal(a.sims.touching_walls(), b.sims.touching_walls())


def test_batched_sims_step_any_subset_in_any_order_like_the_loop():
    """`AntGoalSims.step(action, idx)` with an unsorted subset: rows follow `idx`, as in the loop."""
    layout = load_layout("ant_trap")
    a, b = AntGoalSims(layout, 6, nthread=2), LoopSims(layout, 6)
    for s in (a, b):
        s.seed(range(6))
        s.reset()
    rng = np.random.default_rng(3)
    for idx in ([4, 1, 3], [0, 1, 2, 3, 4, 5], [5], [2, 0]):
        act = rng.uniform(-1, 1, (len(idx), 8))
        for x, y in zip(a.step(act, idx)[:4], b.step(act, idx)[:4]):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.get_state(), b.get_state())
    with pytest.raises(ValueError, match="unique"):
        a.step(np.zeros((2, 8)), [1, 1])


def test_stepping_parts_asynchronously_equals_stepping_the_whole_env():
    """`step_async` on two halves in turn (as a trainer overlapping its policy with the physics does)
    gives every env the numbers `step` gives it, through autoresets."""
    whole, parts = (AntGoalVectorEnv(10, "ant_trap", max_episode_steps=30) for _ in range(2))
    whole.reset(seed=1)
    parts.reset(seed=1)
    halves = np.array_split(np.arange(10), 2)
    rng = np.random.default_rng(0)
    resets = 0
    for t in range(120):
        act = rng.uniform(-1, 1, (10, 8)) * 3
        expected = whole.step(act)
        got = [f.result() for f in [parts.step_async(act[h], h) for h in halves]]
        for k in range(4):
            np.testing.assert_array_equal(expected[k], np.concatenate([g[k] for g in got]), err_msg=f"step {t}")
        for key in expected[4]:
            np.testing.assert_array_equal(expected[4][key], np.concatenate([g[4][key] for g in got]), err_msg=key)
        resets += int(expected[4]["autoreset"].sum())
    assert resets >= 30
    parts.close()
