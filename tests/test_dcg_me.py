"""DCG-ME (baselines/dcg_me.py): its critic target, reward weighting, PG variation, actor folding,
archive update, and a tiny run whose two archives eval_corrected.py scores."""
import json
import sys

import numpy as np
import pytest
import torch

import eval_corrected
from baselines import dcg_me
from baselines.dcg_me import (Args, ConditionedActor, DCCritic, DCGLearner, DCGRun, DCReplayBuffer, actor_network,
                              critic_loss, episode_lengths, fold_actor, label_transitions, scale_descriptors,
                              similarity, td3_targets)
from baselines.elites import MLPPolicies, archive_policies, evaluate_policies, load_archive
from envs import AntGoalSims, load_layout
from mcap_log import read_messages
from helpers import run_script

TINY = {"name": "tiny_open", "walls": [], "start": [0.0, 0.0], "bounds": {"low": [-2, -1], "high": [2, 3]},
        "resolution": [8, 8], "episode_length": 30, "task_reward": {"kind": "forward_velocity"},
        "reward_offset": 3.0}


@pytest.fixture(scope="module")
def tiny_layout(tmp_path_factory):
    p = tmp_path_factory.mktemp("layout") / "tiny_open.json"
    p.write_text(json.dumps(TINY))
    return p


def _batch(n: int = 4) -> dict:
    g = torch.Generator().manual_seed(0)
    return {"obs": torch.randn(n, 29, generator=g), "next_obs": torch.randn(n, 29, generator=g),
            "action": torch.rand(n, 8, generator=g) * 2 - 1,
            "reward": torch.tensor([[1.0], [2.0], [0.5], [3.0]]),
            "terminated": torch.tensor([[0.0], [1.0], [0.0], [0.0]]),
            "truncated": torch.tensor([[0.0], [0.0], [1.0], [0.0]]),
            "desc": torch.tensor([[0.0, 0.0], [0.3, 0.4], [-0.5, 0.5], [1.0, -1.0]]),
            "desc_prime": torch.tensor([[0.0, 0.0], [0.0, 0.0], [-0.5, 0.2], [0.4, -0.2]])}


def test_similarity_is_the_exponential_kernel_of_the_distance():
    d = torch.tensor([[0.3, 0.4], [0.0, 0.0], [1.0, 1.0]])
    dp = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, -1.0]])
    np.testing.assert_allclose(similarity(d, dp, 0.5).numpy(), [np.exp(-1.0), 1.0, np.exp(-4.0)], rtol=1e-6)


def test_critic_target_by_hand():
    """y = exp(-||d - d'|| / l) r + discount (1 - terminated) min(Q1', Q2') at the target actor's
    smoothed action, clipped noise and action; with stand-in networks whose values are known."""
    args = Args(lengthscale=0.5, discount=0.9, policy_noise=0.2, noise_clip=0.5)
    b = _batch()
    std_normal = torch.tensor([[-4.0] * 8, [4.0] * 8, [1.0] * 8, [-1.0] * 8])   # -0.8 -> clipped -0.5, 0.8 -> 0.5

    def actor_target(x):            # 0.9 everywhere; checks that it sees [s', d']
        assert x.shape == (4, 31)
        torch.testing.assert_close(x[:, 29:], b["desc_prime"])
        return torch.full((len(x), 8), 0.9)

    def critic_target(obs, desc_prime, action):   # Q1' = sum of the action, Q2' = Q1' + d'_x
        torch.testing.assert_close(obs, b["next_obs"])
        q1 = action.sum(-1)
        return q1, q1 + desc_prime[:, 0]

    y = td3_targets(critic_target, actor_target, b, std_normal, args).numpy()
    action = np.clip(0.9 + np.clip(0.2 * std_normal.numpy(), -0.5, 0.5), -1, 1)   # 0.4, 1, 1, 0.7
    np.testing.assert_allclose(action[:, 0], [0.4, 1.0, 1.0, 0.7], rtol=1e-6)
    q_next = np.minimum(action.sum(1), action.sum(1) + b["desc_prime"][:, 0].numpy())
    dist = np.linalg.norm(b["desc"].numpy() - b["desc_prime"].numpy(), axis=1)      # 0, 0.5, 0.3, 1.0
    weight = np.exp(-dist / 0.5)
    expected = weight * b["reward"][:, 0].numpy() + 0.9 * (1 - b["terminated"][:, 0].numpy()) * q_next
    np.testing.assert_allclose(y, expected, rtol=1e-5)
    assert y[1] == pytest.approx(np.exp(-1.0) * 2.0)          # a fall: no future
    assert y[0] == pytest.approx(1.0 + 0.9 * 8 * 0.4)         # d = d': the whole reward; the noise clipped


def test_critic_loss_leaves_out_time_limit_transitions():
    torch.manual_seed(0)
    critic = DCCritic((16, 16))
    b = _batch()
    y = torch.tensor([1.0, -2.0, 50.0, 0.5])
    with torch.no_grad():
        q1, q2 = critic(b["obs"], b["desc_prime"], b["action"])
        loss = critic_loss(critic, b, y)
    keep = torch.tensor([1.0, 1.0, 0.0, 1.0])        # row 2 is truncated: its error counts as 0, the mean is over 4
    torch.testing.assert_close(loss, (((q1 - y) * keep) ** 2).sum() / 4 + (((q2 - y) * keep) ** 2).sum() / 4)


def test_transitions_carry_their_episode_descriptor_target_and_time_limit():
    layout = load_layout("ant_trap")          # x in [0, 30], y in [-8, 8], 250 steps
    # two episodes in a row: the first falls at its 3rd step, the second runs to the time limit
    n = 3 + 250
    terminated = np.zeros(n, dtype=bool)
    terminated[2] = True
    assert list(episode_lengths(terminated, 250, 2)) == [3, 250]
    with pytest.raises(AssertionError):
        episode_lengths(terminated, 250, 3)   # a count that does not cover the transitions is refused
    res = {"obs": np.zeros((n, 29)), "action": np.zeros((n, 8)), "next_obs": np.zeros((n, 29)),
           "reward": np.full(n, -1.0), "terminated": terminated,
           "descriptor": np.array([[15.0, 0.0], [30.0, -8.0]])}
    res["reward"][0] = -5.0                                  # below -offset: clipped to 0
    passive = label_transitions(res, layout)
    np.testing.assert_allclose(passive["desc"][:3], [[0.0, 0.0]] * 3)
    np.testing.assert_allclose(passive["desc"][3:], [[1.0, -1.0]] * 250)
    np.testing.assert_array_equal(passive["desc_prime"], passive["desc"])
    np.testing.assert_allclose(passive["reward"][:2], [0.0, -1.0 + layout.reward_offset])
    assert np.flatnonzero(passive["truncated"]).tolist() == [n - 1]     # the fall is terminated, not truncated
    targets = np.array([[0.5, 0.5], [-0.2, 0.1]])
    active = label_transitions(res, layout, targets)
    np.testing.assert_allclose(active["desc_prime"][:3], [[0.5, 0.5]] * 3)
    np.testing.assert_allclose(active["desc_prime"][3:], [[-0.2, 0.1]] * 250)
    np.testing.assert_allclose(active["desc"], passive["desc"])


class _TargetCritic(torch.nn.Module):
    """A fixed critic whose best action under target d' is 0.6 * (d'_x, d'_y, d'_x, ...)."""

    def first(self, obs, desc_prime, action):
        return -((action - 0.6 * torch.cat([desc_prime] * 4, dim=-1)) ** 2).sum(-1)

    def first_shared(self, obs, desc_prime, action):     # states (B, 29) shared, targets (P, 2)
        return self.first(obs, desc_prime[:, None, :], action)


def test_pg_variation_climbs_the_critic_toward_each_parents_own_descriptor():
    pol = MLPPolicies(hidden=(16, 16), activation="relu")
    args = Args(pg_steps=40, pg_batch=32, pg_lr=5e-3, actor_hidden=(8,), critic_hidden=(8,))
    learner = DCGLearner(pol, args)
    buf = DCReplayBuffer(500)
    rng = np.random.default_rng(1)
    buf.add({"obs": rng.normal(size=(500, 29)), "action": rng.uniform(-1, 1, (500, 8)), "reward": np.zeros(500),
             "next_obs": rng.normal(size=(500, 29)), "terminated": np.zeros(500), "truncated": np.zeros(500),
             "desc": np.zeros((500, 2)), "desc_prime": np.zeros((500, 2))})
    parents = pol.init(4, rng)
    before = parents.copy()
    descs = np.array([[0.9, 0.9], [-0.9, -0.9], [0.9, -0.9], [-0.9, 0.9]])
    obs = buf.data["obs"][:200][None].expand(4, -1, -1)

    def q(critic, params, d):
        with torch.no_grad():
            a = pol.forward(torch.as_tensor(params), obs)
            return critic.first(obs, torch.as_tensor(d, dtype=torch.float32)[:, None, :].expand(4, 200, 2), a).mean(1)

    # the learner's own (fixed, untrained) critic: every child's Q1 under its parent's descriptor rises
    children = learner.pg_variation(parents, descs, buf)
    assert (q(learner.critic, children, descs) > q(learner.critic, parents, descs)).all()
    assert all(p.requires_grad for p in learner.critic.parameters())   # the critic is trainable again
    # a critic whose optimum depends on d': each child climbs toward its own parent's target
    learner.critic = _TargetCritic()
    children = learner.pg_variation(parents, descs, buf)
    own, swapped = q(learner.critic, children, descs), q(learner.critic, children, descs[[1, 0, 3, 2]])
    assert (own > q(learner.critic, parents, descs)).all() and (own > swapped).all()
    np.testing.assert_array_equal(parents, before)           # the parents are left as they were


def test_pg_offspring_in_groups_and_threads_move_as_in_one_pass(monkeypatch):
    pol = MLPPolicies(hidden=(16, 16), activation="relu")
    learner = DCGLearner(pol, Args(pg_steps=5, pg_batch=16, actor_hidden=(8,), critic_hidden=(16, 16)))
    rng = np.random.default_rng(1)
    buf = DCReplayBuffer(300)
    buf.add({"obs": rng.normal(size=(300, 29)), "action": rng.uniform(-1, 1, (300, 8)), "reward": np.zeros(300),
             "next_obs": rng.normal(size=(300, 29)), "terminated": np.zeros(300), "truncated": np.zeros(300),
             "desc": np.zeros((300, 2)), "desc_prime": np.zeros((300, 2))})
    # the critic's pass with the shared states' first layer computed once equals the plain one
    obs, desc, act = torch.randn(7, 29), torch.randn(3, 2), torch.rand(3, 7, 8)
    torch.testing.assert_close(learner.critic.first_shared(obs, desc, act),
                               learner.critic.first(obs[None].expand(3, -1, -1), desc[:, None].expand(3, 7, 2), act))
    parents, descs = pol.init(5, rng), rng.uniform(-1, 1, (5, 2))
    gen = learner.gen.get_state()
    one = learner.pg_variation(parents, descs, buf, threads=1)
    monkeypatch.setattr(dcg_me, "PG_GROUP", 2)          # 3 groups of at most 2, on 2 threads
    learner.gen.set_state(gen)
    grouped = learner.pg_variation(parents, descs, buf, threads=2)
    np.testing.assert_allclose(grouped, one, rtol=1e-4, atol=1e-6)
    assert not np.allclose(one, parents)


def test_folded_policies_act_as_the_conditioned_actor(tiny_layout):
    """Policy k of the policy archive = the actor with d' = target k: the same actions, and the same
    episodes when evaluate_policies runs either."""
    actor = actor_network((16, 12))
    params = torch.as_tensor(actor.init(1, np.random.default_rng(0)))
    params += 0.05 * torch.randn(params.shape, generator=torch.Generator().manual_seed(1))   # non-zero biases
    targets = np.array([[0.3, -0.5], [0.9, 0.1], [-1.0, 1.0]])
    folded = fold_actor(actor, params, targets)
    plain = MLPPolicies(29, 8, (16, 12), "relu")
    assert folded.shape == (3, plain.dim)
    obs = torch.randn(3, 5, 29)
    x = torch.cat([obs, torch.as_tensor(targets, dtype=torch.float32)[:, None, :].expand(3, 5, 2)], dim=-1)
    torch.testing.assert_close(plain.forward(torch.as_tensor(folded), obs), actor.forward(params.expand(3, -1), x))
    torch.testing.assert_close(
        torch.as_tensor(ConditionedActor(actor, params).act(torch.as_tensor(targets, dtype=torch.float32), obs[:, 0].numpy())),
        actor.forward(params, x[:, 0][None])[0].double())
    # run by evaluate_policies, each episode's first action is its own target's (the episodes then
    # part by float rounding, which the ant's contacts amplify)
    layout = load_layout(str(tiny_layout))
    firsts = []
    for policies, p in ((ConditionedActor(actor, params), targets), (plain, folded)):
        res = evaluate_policies(AntGoalSims(layout, 2), policies, p, seeds=[5, 6, 7], transitions=True)
        lengths = episode_lengths(res["terminated"], layout.episode_length, 3)
        firsts.append(res["action"][np.cumsum(lengths) - lengths])
    np.testing.assert_allclose(firsts[0], firsts[1], rtol=1e-5, atol=1e-6)
    assert not np.allclose(firsts[0][0], firsts[0][1])


def test_archive_update_and_the_policy_archive_cover_the_same_cells(tiny_layout, tmp_path):
    args = Args(env=str(tiny_layout), runs_dir=str(tmp_path), run_name="dcg", batch_size=4, num_pg=2, init_batch=4,
                slots=4, hidden=(8,), actor_hidden=(8,), critic_hidden=(8,), checkpoint_every=1)
    run = DCGRun(args)
    run.learner = DCGLearner(run.policies, args)
    layout = run.layout
    params = run.policies.init(4, np.random.default_rng(0))
    # offspring 0 and 1 land in one cell: the fitter (1) stays; 2 and 3 in cells of their own
    res = {"fitness": np.array([1.0, 5.0, -2.0, 0.0]),
           "descriptor": np.array([[0.1, 0.1], [0.2, 0.15], [1.9, 2.9], [-1.9, -0.9]])}
    run.tell(params, res)
    tensors, meta = load_archive(run.archive_path)
    assert meta["method"] == "DCG-ME (Archive)" and meta["activation"] == "relu" and meta["iteration"] == 1
    cells = {tuple(c): k for k, c in enumerate(tensors["cells"])}
    assert sorted(cells) == sorted({tuple(layout.cell_of(d)) for d in res["descriptor"]})
    k = cells[tuple(layout.cell_of([0.1, 0.1]))]
    assert tensors["objectives"][k] == 5.0 and np.array_equal(tensors["solutions"][k], params[1])
    # a worse offspring in a filled cell changes nothing, a better one replaces the elite
    run.tell(params[:2], {"fitness": np.array([4.0, 7.0]), "descriptor": np.array([[0.1, 0.2], [1.9, 2.8]])})
    tensors, _ = load_archive(run.archive_path)
    by_cell = {tuple(c): (o, s) for c, o, s in zip(tensors["cells"], tensors["objectives"], tensors["solutions"])}
    assert by_cell[tuple(layout.cell_of([0.1, 0.1]))][0] == 5.0
    assert by_cell[tuple(layout.cell_of([1.9, 2.9]))][0] == 7.0
    np.testing.assert_array_equal(by_cell[tuple(layout.cell_of([1.9, 2.9]))][1], params[1])
    # the policy archive: one folded actor per filled cell, conditioned on that cell's centre
    pt, pmeta = load_archive(run.policy_archive_path)
    assert pmeta["method"] == "DCG-ME (Policy)" and pmeta["hidden"] == [8] and pmeta["iteration"] == 2
    assert sorted(map(tuple, pt["cells"])) == sorted(by_cell)
    centres = np.array([layout.cell_center(c) for c in pt["cells"]])
    np.testing.assert_allclose(pt["measures"], centres)
    np.testing.assert_allclose(pt["solutions"], fold_actor(run.learner.actor_net, run.learner.actor,
                                                           scale_descriptors(layout, centres)))
    assert archive_policies(pmeta).dim == pt["solutions"].shape[1]
    run.close()


def test_tiny_run_resumes_and_both_archives_are_scored(tiny_layout, tmp_path, monkeypatch):
    common = ["--env", str(tiny_layout), "--batch-size", "8", "--num-pg", "4", "--actor-batch", "4",
              "--init-batch", "8", "--critic-steps", "3", "--pg-steps", "2", "--td3-batch", "16", "--pg-batch", "8",
              "--replay-size", "5000", "--hidden", "16", "16", "--actor-hidden", "16", "16", "--critic-hidden", "16",
              "--runs-dir", str(tmp_path), "--run-name", "dcg", "--checkpoint-every", "1"]
    r = run_script("baselines/dcg_me.py", *common, "--total-env-steps", "500")
    assert r.returncode == 0, r.stderr
    folder = tmp_path / "dcg"
    _, meta = load_archive(folder / "archive.safetensors")
    state = torch.load(folder / "state.pt", weights_only=True)
    assert meta["iteration"] >= 2 and meta["env_steps"] >= 500
    assert state["td3_steps"] == 3 * (meta["iteration"] - 1)       # no training before the first batch
    assert state["buffer_size"] == meta["env_steps"]              # the actor's rollouts are stored and counted
    log = [m for t, _, m in read_messages(folder / "metrics.mcap") if t == "qd/iteration"]
    assert all(m["actor/env_steps"] > 0 for m in log[1:]) and "actor/env_steps" not in log[0]
    assert sum(m.get("actor/env_steps", 0) for m in log) < meta["env_steps"]
    r = run_script("baselines/dcg_me.py", *common, "--total-env-steps", "1000", "--resume")
    assert r.returncode == 0, r.stderr
    _, meta2 = load_archive(folder / "archive.safetensors")
    state2 = torch.load(folder / "state.pt", weights_only=True)
    assert meta2["iteration"] > meta["iteration"] and state2["td3_steps"] == 3 * (meta2["iteration"] - 1)
    assert state2["buffer_size"] == meta2["env_steps"]
    # the stop changed nothing: a run straight to the same budget ends with the same elites and actor
    r = run_script("baselines/dcg_me.py", *common[:-4], "--run-name", "straight", "--checkpoint-every", "1",
                   "--total-env-steps", "1000")
    assert r.returncode == 0, r.stderr
    for name in ("archive", "policy_archive"):
        a, b = (load_archive(tmp_path / run / f"{name}.safetensors")[0] for run in ("dcg", "straight"))
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name} {k}")
    out = tmp_path / "cm.json"
    for name, row in (("archive", "DCG-ME (Archive)"), ("policy_archive", "DCG-ME (Policy)")):
        path = folder / f"{name}.safetensors"
        # in this process (the command line's own parsing and checks, without a second start-up)
        monkeypatch.setattr(sys, "argv", ["eval_corrected.py", "--archive", str(path), "--num-evals", "1",
                                          "--out", str(out), "--figures", str(tmp_path), "--batch", "16"])
        eval_corrected.main()
        scored = json.loads(out.read_text())["tiny_open"][row]
        assert scored["evaluated_cells"] == len(load_archive(path)[0]["cells"]) > 0
        assert scored["train_env_steps"] == meta2["env_steps"] and 0 < scored["coverage"] <= 1


def test_num_pg_must_leave_room_for_the_ga():
    r = run_script("baselines/dcg_me.py", "--batch-size", "4", "--num-pg", "4")
    assert r.returncode == 2 and "--num-pg" in r.stderr and "Traceback" not in r.stderr
