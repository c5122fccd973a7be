"""The ant's symmetries (envs/symmetry.py) map trajectories onto trajectories."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from envs import load_layout
from envs.model import FRAME_SKIP, build_model
from envs.symmetry import FRAMES, Frame, FramedAgent, frame_named


def _state_obs(d: mujoco.MjData, goal: np.ndarray) -> np.ndarray:
    return np.concatenate([goal - d.qpos[:2], d.qpos[2:], d.qvel])[None]


def _moving_ant(model, rng) -> mujoco.MjData:
    d = mujoco.MjData(model)
    mujoco.mj_resetData(model, d)
    d.qpos[7:] += rng.uniform(-0.1, 0.1, 8)
    for _ in range(30):        # walk it into a tilted, spinning state with random torques
        d.ctrl[:] = rng.uniform(-1, 1, 8)
        mujoco.mj_step(model, d, nstep=FRAME_SKIP)
    return d


def _transformed(model, d: mujoco.MjData, frame: Frame) -> mujoco.MjData:
    """The same state seen through `frame` (position about the origin), as MjData."""
    e = mujoco.MjData(model)
    obs = frame.obs(_state_obs(d, np.zeros(2)))[0]     # goal at the origin: obs[:2] = -xy'
    e.qpos[:2] = -obs[:2]
    e.qpos[2:] = obs[2:15]
    e.qvel[:] = obs[15:29]
    mujoco.mj_forward(model, e)
    return e


@pytest.mark.parametrize("frame", FRAMES, ids=lambda f: f.name)
def test_a_symmetry_maps_the_physics_onto_itself(frame):
    """Stepping the transformed ant with the transformed actions gives the transformed next state."""
    model = build_model(load_layout("ant_open"))
    rng = np.random.default_rng(3)
    d = _moving_ant(model, rng)
    e = _transformed(model, d, frame)
    goal = np.array([1.5, -0.7])
    for _ in range(3):
        a_frame = rng.uniform(-1, 1, (1, 8))
        d.ctrl[:] = frame.action_back(a_frame)[0]
        e.ctrl[:] = a_frame[0]
        mujoco.mj_step(model, d, nstep=FRAME_SKIP)
        mujoco.mj_step(model, e, nstep=FRAME_SKIP)
        seen = frame.obs(_state_obs(d, goal))
        goal_frame = -frame.obs(_state_obs(d, np.zeros(2)))[0, :2] + seen[0, :2]
        np.testing.assert_allclose(seen, _state_obs(e, goal_frame), atol=1e-6)


def test_frames_compose_to_the_identity_and_act_through_the_policy():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, 29))
    obs[:, 3:7] /= np.linalg.norm(obs[:, 3:7], axis=1, keepdims=True)
    a = rng.uniform(-1, 1, (5, 8))
    quarter = Frame(1)
    x, b = obs, a
    for _ in range(4):
        x, b = quarter.obs(x), quarter.action_back(b)
    np.testing.assert_allclose(x, obs, atol=1e-12)
    np.testing.assert_allclose(b, a, atol=1e-12)
    mirror = Frame(0, True)
    np.testing.assert_allclose(mirror.obs(mirror.obs(obs)), obs, atol=1e-12)
    assert len({f.name for f in FRAMES}) == 8

    class Echo:            # a stand-in policy: the action is the observation's joint angles
        preview = False

        def act(self, o, deterministic=True, noise=None):
            return o[:, 7:15].copy()

    framed = FramedAgent(Echo(), Frame(0))
    np.testing.assert_allclose(framed.act(obs), obs[:, 7:15])


def test_frame_names_expand_all_anywhere_and_keep_each_frame_once():
    from envs import UserError
    from envs.symmetry import FRAMES, frame_names
    assert frame_names(["all"]) == frame_names(["r0", "all"]) == [f.name for f in FRAMES]
    assert frame_names(["mr90", "r0", "mr90"]) == ["mr90", "r0"]
    with pytest.raises(UserError, match="unknown frame 'r45'"):
        frame_names(["r0", "r45"])


def test_a_routes_turns_are_found_by_heading_and_side():
    from envs.turns import route_turns
    # east 2 m, north 1 m (a left turn from E), east 1 m (a right turn from N), with a zero-length leg
    poly = np.array([[0, 0], [1, 0], [2, 0], [2, 0], [2, 1], [3, 1]], dtype=float)
    r = route_turns(poly)
    np.testing.assert_allclose(r["at"], [2.0, 3.0])
    assert r["heading"].tolist() == [0, 1] and r["side"].tolist() == [0, 1]
    assert r["leg_heading"].tolist() == [0, 0, 1, 0]
    np.testing.assert_allclose(r["leg_length"].sum(), 4.0)
    assert len(route_turns(np.array([[0, 0], [1, 1], [2, 1]], dtype=float))["at"]) == 0   # a 45-degree cut


@pytest.mark.parametrize("frame", FRAMES, ids=lambda f: f.name)
def test_a_frame_walks_each_heading_as_the_policy_walks_the_heading_its_observation_shows(frame):
    from envs.turns import seen_heading
    for h in range(4):
        goal_ahead = np.zeros((1, 29))
        goal_ahead[0, :2] = [np.cos(np.pi / 2 * h), np.sin(np.pi / 2 * h)]
        seen = frame.obs(goal_ahead)[0, :2]        # the goal offset the policy is handed
        assert int(np.round(np.arctan2(seen[1], seen[0]) / (np.pi / 2))) % 4 == seen_heading(frame, h)


def test_route_risk_reads_the_policys_rates_at_the_headings_and_sides_a_frame_shows_it():
    from envs.turns import route_risk
    per_turn = np.arange(8, dtype=float).reshape(4, 2) / 100     # [heading, side]: E l, E r, N l, N r, ...
    per_km = np.array([1.0, 2.0, 3.0, 4.0])
    poly = np.array([[0, 0], [4, 0], [4, 4]], dtype=float)     # east 4 m, then left, north 4 m
    straight = 2 * (4 - 2 * 1.0) / 1000                          # each leg less the turn's 1 m window on both
    assert route_risk(poly, per_turn, per_km, FRAMES[0], 1.0) == pytest.approx(0.00 + straight / 2 * (1 + 2))
    # r90 shows E as N and N as W; mr0 keeps E, shows N as S and the left turn as a right one
    assert route_risk(poly, per_turn, per_km, frame_named("r90"), 1.0) == pytest.approx(0.02 + straight / 2 * (2 + 3))
    assert route_risk(poly, per_turn, per_km, frame_named("mr0"), 1.0) == pytest.approx(0.01 + straight / 2 * (1 + 4))
