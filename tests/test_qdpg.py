"""QDPG (baselines/qdpg.py) and the TD3 pieces it shares with PGA-ME: the novelty reward, the novelty
archive's update rule, the critic target, the policy-gradient variation, and a tiny run end to end."""
import json

import numpy as np
import pytest
import torch

from baselines.elites import MLPPolicies, load_archive
from baselines.pga_me import TD3, Args, ReplayBuffer
from baselines.qdpg import NoveltyArchive, state_descriptors
from envs import load_layout
from mcap_log import read_messages
from helpers import TINY_OPEN, run_script


def _buffer(n: int = 1000, seed: int = 1) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(n)
    buf.add({"obs": rng.uniform(-1, 1, (n, 29)), "action": rng.uniform(-1, 1, (n, 8)), "reward": rng.normal(size=n),
             "next_obs": rng.uniform(-1, 1, (n, 29)), "terminated": rng.random(n) < 0.3})
    return buf


def test_novelty_is_the_mean_squared_distance_to_the_k_nearest():
    archive = NoveltyArchive(threshold=0.1, max_size=10)
    assert archive.insert([[0, 0], [1, 0], [0, 2], [-3, 0]]) == 4
    # from (0, 0): distances 0 (itself: QDax does not leave it out), 1, 2, 3
    # from (1, 1): 1 to (1, 0), sqrt 2 to (0, 0) and to (0, 2), sqrt 17 to (-3, 0)
    np.testing.assert_allclose(archive.novelty([[0, 0], [1, 1]], 2, 1.0), [(0 + 1) / 2, (1 + 2) / 2])
    np.testing.assert_allclose(archive.novelty([[0, 0], [1, 1]], 3, 2.0), [2 * (0 + 1 + 4) / 3, 2 * (1 + 2 + 2) / 3])
    # more neighbours asked than stored: the mean over all four
    np.testing.assert_allclose(archive.novelty([[0, 0]], 5, 1.0), [(0 + 1 + 4 + 9) / 4])


def test_novelty_archive_update_rule():
    archive = NoveltyArchive(threshold=0.5, max_size=4)
    # one at a time in order, against the points of the batch already joined: (0.3, 0) is 0.3 from
    # (0, 0) and (1.2, 0.4) is 0.45 from (1, 0)
    assert archive.insert([[0, 0], [0.3, 0], [1, 0], [1.2, 0.4], [2, 0]]) == 3
    np.testing.assert_array_equal(archive.data[:3], [[0, 0], [1, 0], [2, 0]])
    assert archive.size == 3 and np.isnan(archive.data[3]).all()
    # (0.2, 0.2) is near the stored (0, 0); (3.3, 0) near (3, 0) of this batch; (5.5, 0) exactly 0.5
    # from (5, 0) (joins only farther than the threshold); (5, 0) overwrites the oldest, (0, 0), but
    # (0.1, 0) is still compared with the archive as it was before the batch
    assert archive.insert([[0.2, 0.2], [3, 0], [3.3, 0], [5, 0], [5.5, 0], [0.1, 0]]) == 2
    np.testing.assert_array_equal(archive.data, [[5, 0], [1, 0], [2, 0], [3, 0]])
    assert archive.inserted == 5 and archive.size == 4
    # the scores read the archive as it is now
    np.testing.assert_allclose(archive.novelty([[5, 0]], 1, 1.0), [0.0])
    # a checkpoint restores it
    again = NoveltyArchive(threshold=0.5, max_size=4)
    again.load(archive.state())
    assert again.insert([[0, 0], [4.8, 0.2]]) == 1 and again.data[1].tolist() == [0, 0]
    # threshold 0: only a point already there stays out
    assert NoveltyArchive(threshold=0.0, max_size=10).insert([[0, 0], [0, 0], [0.01, 0]]) == 2


def test_state_descriptors_undo_the_observation_scaling_and_clip_to_the_bounds():
    layout = load_layout("ant_trap")
    low, high = np.array(layout.low), np.array(layout.high)
    xy = np.array([[0.0, 0.0], [12.5, -3.0], [40.0, -20.0]])
    obs = np.zeros((3, 29))
    obs[:, :2] = 2 * (xy - low) / (high - low) - 1      # policy_observation's scaling
    np.testing.assert_allclose(state_descriptors(obs, layout), [[0, 0], [12.5, -3.0], [high[0], low[1]]], atol=1e-12)


def test_critic_target_is_the_clipped_double_q_of_the_target_networks():
    torch.manual_seed(0)
    pol = MLPPolicies(hidden=(16, 16))
    args = Args(critic_hidden=(32, 32), policy_noise=3.0, noise_clip=0.5, discount=0.9)
    td3 = TD3(pol, args, np.random.default_rng(0))
    with torch.no_grad():    # targets unlike the online networks, so taking the wrong one shows
        for p in td3.critic_target.parameters():
            p.add_(0.3 * torch.randn_like(p))
        td3.actor_target.add_(0.5 * torch.randn_like(td3.actor_target))
    b = _buffer(64).sample(64, torch.Generator().manual_seed(5))
    reward = torch.linspace(-1, 1, 64)
    gen_state = td3.gen.get_state()
    target = td3.critic_target_values(b, reward)
    # by hand, with the same noise draw
    noise = (torch.randn(b["action"].shape, generator=torch.Generator().set_state(gen_state)) * 3.0).clamp(-0.5, 0.5)
    next_a = (pol.forward(td3.actor_target, b["next_obs"][None])[0] + noise).clamp(-1, 1)
    with torch.no_grad():
        x = torch.cat([b["next_obs"], next_a], dim=1)
        q1, q2 = td3.critic_target.q1(x)[:, 0], td3.critic_target.q2(x)[:, 0]
    alive = 1.0 - b["terminated"][:, 0]
    assert 0 < alive.sum() < 64 and (q1 != q2).all()
    torch.testing.assert_close(target, reward + 0.9 * alive * torch.minimum(q1, q2))


def test_diversity_critic_trains_on_the_reward_it_is_given(monkeypatch):
    torch.manual_seed(0)
    td3 = TD3(MLPPolicies(hidden=(16, 16)), Args(critic_hidden=(32, 32), td3_batch=32), np.random.default_rng(0))
    seen = []
    original = td3.critic_target_values
    monkeypatch.setattr(td3, "critic_target_values", lambda b, reward: seen.append((b, reward)) or original(b, reward))
    td3.train(_buffer(), reward_fn=lambda b: 100.0 * b["obs"][:, 0], steps=3)
    assert len(seen) == 3 and td3.steps == 3
    for b, reward in seen:
        torch.testing.assert_close(reward, 100.0 * b["obs"][:, 0])


def test_training_updates_the_target_critic_every_step_and_the_actor_every_policy_delay():
    torch.manual_seed(0)
    td3 = TD3(MLPPolicies(hidden=(16, 16)), Args(critic_hidden=(32, 32), td3_batch=32, policy_delay=3),
              np.random.default_rng(0))
    buf = _buffer()
    actor0, target0 = td3.actor.detach().clone(), td3.critic_target.q1[0].weight.detach().clone()
    td3.train(buf, steps=2)                  # no actor step yet; the target critic moved
    assert torch.equal(td3.actor, actor0) and not torch.equal(td3.critic_target.q1[0].weight, target0)
    td3.train(buf, steps=1)                  # the third critic step brings the actor's first
    assert not torch.equal(td3.actor, actor0) and td3.steps == 3


def test_q1_shared_obs_equals_the_critic_on_every_policy_s_pairs():
    torch.manual_seed(0)
    td3 = TD3(MLPPolicies(hidden=(16, 16)), Args(critic_hidden=(32, 32)), np.random.default_rng(0))
    obs, act = torch.randn(10, 29), torch.rand(4, 10, 8) * 2 - 1
    q1, _ = td3.critic(obs.expand(4, -1, -1), act)
    torch.testing.assert_close(td3.critic.q1_shared_obs(obs, act), q1)


def test_pg_variation_raises_q_on_a_fixed_critic_and_its_threads_change_nothing(monkeypatch):
    import baselines.pga_me
    pol = MLPPolicies(hidden=(16, 16))
    buf = _buffer()
    parents = pol.init(5, np.random.default_rng(2))
    moved = []
    for threads, group in ((1, 64), (2, 64), (1, 2)):
        monkeypatch.setattr(baselines.pga_me, "PG_GROUP", group)
        torch.manual_seed(0)                 # the same critic each time
        td3 = TD3(pol, Args(critic_hidden=(32, 32), pg_steps=20, pg_batch=64, pg_lr=1e-2), np.random.default_rng(0))
        critic0 = {k: v.clone() for k, v in td3.critic.state_dict().items()}
        moved.append(td3.pg_variation(parents.copy(), buf, threads))
        for k, v in td3.critic.state_dict().items():
            assert torch.equal(v, critic0[k]), k        # the critic is not trained by the variation
        assert all(p.requires_grad for p in td3.critic.parameters())
    np.testing.assert_array_equal(moved[0], moved[1])   # two groups in two threads = one batch
    np.testing.assert_array_equal(moved[0], moved[2])   # three groups, one after the other: the same
    obs = buf.data["obs"][:500]

    def q(params):
        with torch.no_grad():
            return td3.critic.q1_shared_obs(obs, pol.forward(torch.as_tensor(params), obs.expand(len(params), -1, -1))).mean(1)
    assert (q(moved[0]) > q(parents)).all()
    assert not np.array_equal(moved[0], parents)


@pytest.fixture(scope="module")
def tiny_layout(tmp_path_factory):
    p = tmp_path_factory.mktemp("layout") / "tiny_open.json"
    p.write_text(json.dumps(TINY_OPEN))
    return p


def test_qdpg_tiny_run_resumes_with_its_settings_and_its_archive_is_scored(tiny_layout, tmp_path):
    where = ["--env", str(tiny_layout), "--runs-dir", str(tmp_path), "--run-name", "qd"]
    r = run_script("baselines/qdpg.py", *where, "--batch-size", "9", "--num-quality-pg", "3", "--num-diversity-pg", "3",
                   "--init-batch", "8", "--quality-critic-steps", "4", "--diversity-critic-steps", "6", "--pg-steps", "2",
                   "--td3-batch", "16", "--pg-batch", "8", "--replay-size", "5000", "--novelty-archive-size", "300",
                   "--checkpoint-every", "1", "--total-env-steps", "700")
    assert r.returncode == 0, r.stderr
    _, meta = load_archive(tmp_path / "qd" / "archive.safetensors")
    state = torch.load(tmp_path / "qd" / "state.pt", weights_only=True)
    first = meta["iteration"]
    assert meta["method"] == "QDPG" and first >= 2
    assert state["quality"]["td3_steps"] == 4 * (first - 1) and state["diversity"]["td3_steps"] == 6 * (first - 1)
    assert state["buffer_size"] == meta["env_steps"] and 0 < state["novelty_inserted"] <= meta["env_steps"]
    # resumed with no settings given: the run's own (tiny) ones go on, not the defaults
    r = run_script("baselines/qdpg.py", *where, "--total-env-steps", "1400", "--resume")
    assert r.returncode == 0, r.stderr
    tensors, meta2 = load_archive(tmp_path / "qd" / "archive.safetensors")
    state2 = torch.load(tmp_path / "qd" / "state.pt", weights_only=True)
    it = meta2["iteration"]
    assert it > first and meta2["env_steps"] >= 1400
    assert state2["quality"]["td3_steps"] == 4 * (it - 1) and state2["diversity"]["td3_steps"] == 6 * (it - 1)
    assert state2["buffer_size"] == meta2["env_steps"] and state2["novelty_inserted"] >= state["novelty_inserted"]
    rows = [m for t, _, m in read_messages(tmp_path / "qd" / "metrics.mcap") if t == "qd/iteration"]
    assert [m["iteration"] for m in rows] == list(range(1, it + 1))
    assert all(0 < m["novelty/size"] <= 300 and m["time/gradient_s"] >= 0 for m in rows)
    assert all("diversity/loss/critic" in m and 0 <= m["time/critic_s"] <= m["time/gradient_s"] for m in rows[1:])
    # the corrected evaluation scores the archive
    out = tmp_path / "cm.json"
    r = run_script("eval_corrected.py", "--archive", str(tmp_path / "qd" / "archive.safetensors"), "--num-evals", "1",
                   "--out", str(out), "--figures", str(tmp_path))
    assert r.returncode == 0, r.stderr
    row = json.loads(out.read_text())["tiny_open"]["QDPG"]
    assert row["evaluated_cells"] == len(tensors["cells"]) and 0 < row["coverage"] <= 1


def test_qdpg_refuses_a_batch_with_no_ga_offspring(tiny_layout, tmp_path):
    r = run_script("baselines/qdpg.py", "--env", str(tiny_layout), "--runs-dir", str(tmp_path), "--batch-size", "6",
                   "--num-quality-pg", "3", "--num-diversity-pg", "3")
    assert r.returncode == 2 and "GA" in r.stderr and len(r.stderr.strip().splitlines()) == 1
