"""The heading observation frame (policy.heading_frame): a heading policy acts the same whichever way
the ant faces, a world-frame one does not, and the frame survives a checkpoint round trip."""
import numpy as np
import pytest
import torch

from envs import AntGoalSims, load_layout
from policy import Agent, average, heading_frame, load_policy, save_policy, widen

THETA = 1.1     # rad: an arbitrary turn of the whole scene about the vertical


def _turn(v: np.ndarray, theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)


def _turn_quat(q: np.ndarray, theta: float) -> np.ndarray:
    """q_theta * q, (w, x, y, z): the body turned by theta about the world's z axis."""
    c, s = np.cos(theta / 2), np.sin(theta / 2)
    w, x, y, z = q.T
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=1)


def _moving_ants(n: int = 16, steps: int = 30):
    """Sims on the open floor after `steps` random steps, and a copy of their scene turned by THETA
    about the origin (positions, quaternions, linear velocities and goals; the angular velocity of a
    free joint is in body coordinates, so it stays)."""
    layout = load_layout("ant_open")
    sims = AntGoalSims(layout, n)
    sims.seed(list(range(n)))
    sims.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        sims.step(rng.uniform(-1, 1, (n, 8)))
    turned = AntGoalSims(layout, n)
    turned.reset()
    qpos, qvel = sims.qpos().copy(), sims.qvel().copy()
    qpos[:, :2], qpos[:, 3:7], qvel[:, :2] = _turn(qpos[:, :2], THETA), _turn_quat(qpos[:, 3:7], THETA), \
        _turn(qvel[:, :2], THETA)
    turned.bind("qpos")[:], turned.bind("qvel")[:] = qpos, qvel
    turned.set_goal(_turn(sims.goals, THETA))
    for s in (sims, turned):
        s.bind("qacc_warmstart")[:] = 0.0     # the solver's guess is in world coordinates: start both from 0
        s.forward()
    return sims, turned


def test_heading_frame_is_the_same_for_a_turned_scene():
    sims, turned = _moving_ants()
    a, b = sims.observe(), turned.observe()
    assert np.abs(a[:, :2] - b[:, :2]).max() > 0.1, "the turn must move the world-frame goal vectors"
    ha, hb = heading_frame(torch.as_tensor(a)), heading_frame(torch.as_tensor(b))
    np.testing.assert_allclose(ha.numpy(), hb.numpy(), atol=1e-9)
    # the heading frame changes only the goal, quaternion and planar velocity columns
    same = np.r_[2, 7:15, 17:29]
    np.testing.assert_array_equal(ha.numpy()[:, same], a[:, same])
    # an upright ant facing +x is its own heading frame
    upright = np.zeros((1, 29))
    upright[0, 3], upright[0, :2], upright[0, 15:17] = 1.0, (2.0, -1.0), (0.5, 0.25)
    np.testing.assert_allclose(heading_frame(torch.as_tensor(upright)).numpy(), upright, atol=1e-12)


def test_a_heading_policy_acts_alike_and_the_physics_agrees():
    torch.manual_seed(0)
    heading, world = Agent(obs_frame="heading"), Agent(obs_frame="world")
    world.load_state_dict(heading.state_dict())
    for agent in (heading, world):      # weights that make actions depend on every input
        for p in agent.actor_mean.parameters():
            p.data.normal_(0, 0.5)
    sims, turned = _moving_ants()
    act_a, act_b = heading.act(sims.observe()), heading.act(turned.observe())
    np.testing.assert_allclose(act_a, act_b, atol=1e-5)
    assert np.abs(world.act(sims.observe()) - world.act(turned.observe())).max() > 1e-2
    # one step of both scenes with the heading policy: the turned ants are still the turned copy of the
    # others, so the turn above (angular velocity left in body coordinates) is the physics' own. Over
    # many steps they part: MuJoCo's pyramidal friction cones are not quite the same in every direction.
    obs_a, *_ = sims.step(heading.act(sims.observe()))
    obs_b, *_ = turned.step(heading.act(turned.observe()))
    np.testing.assert_allclose(_turn(sims.xy(), THETA), turned.xy(), atol=1e-4)
    np.testing.assert_allclose(heading_frame(torch.as_tensor(obs_a)).numpy(),
                               heading_frame(torch.as_tensor(obs_b)).numpy(), atol=2e-2)


def test_the_frame_is_kept_by_checkpoints_widening_and_averaging(tmp_path):
    agent = Agent(obs_frame="heading")
    save_policy(tmp_path / "p.safetensors", agent, {"env": "ant_open"})
    loaded, meta = load_policy(tmp_path / "p.safetensors")
    assert loaded.obs_frame == "heading" and meta["obs_frame"] == "heading"
    assert widen(agent, (96, 96)).obs_frame == "heading"
    assert average([agent, loaded]).obs_frame == "heading"
    with pytest.raises(Exception, match="one architecture"):
        average([agent, Agent()])
    # a checkpoint written before the frame was named is a world-frame policy
    assert load_policy("results/policy.safetensors")[0].obs_frame == "world"
