"""MAP-Elites / PGA-ME baselines: batched policies, tiny runs, archive save/load, resume, re-evaluation."""
import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import route_following as rf
from baselines.elites import (EliteController, MLPPolicies, evaluate_policies, load_archive, make_lanes,
                              policy_observation)
from baselines.pga_me import TD3, Args, ReplayBuffer
from envs import AntGoalSims, UserError, load_layout
from mcap_log import read_messages
from helpers import ROOT, TINY_OPEN, run_script


@pytest.fixture(scope="module")
def tiny_layout(tmp_path_factory):
    p = tmp_path_factory.mktemp("layout") / "tiny_open.json"
    p.write_text(json.dumps(TINY_OPEN))
    return p


def test_batched_forward_equals_each_policy_alone():
    pol = MLPPolicies(hidden=(16, 12))
    params = torch.as_tensor(pol.init(5, np.random.default_rng(0)))
    params[:, -8:] = torch.randn(5, 8)            # non-zero output biases, so biases are checked too
    obs = torch.randn(5, 7, 29)
    batched = pol.forward(params, obs)
    for p in range(5):
        # the same network built by hand from the flat vector: weight (in, out) row-major, then bias
        h, off = obs[p], 0
        for i, o in pol.layers:
            w = params[p, off:off + i * o].reshape(i, o)
            b = params[p, off + i * o:off + i * o + o]
            h = torch.tanh(h @ w + b)
            off += i * o + o
        torch.testing.assert_close(batched[p], h)
        torch.testing.assert_close(pol.forward(params[p:p + 1], obs[p:p + 1])[0], h)
    assert pol.dim == 29 * 16 + 16 + 16 * 12 + 12 + 12 * 8 + 8


def test_policy_observation_normalises_xy_by_the_bounds():
    layout = load_layout("ant_trap")
    sims = AntGoalSims(layout, 2)
    sims.reset()
    obs = policy_observation(sims, None)
    low, high = np.array(layout.low), np.array(layout.high)
    np.testing.assert_allclose(obs[:, :2], 2 * (sims.xy() - low) / (high - low) - 1)
    np.testing.assert_allclose(obs[:, 2:15], sims.qpos()[:, 2:])
    assert obs.shape == (2, 29)
    # after a step, built from the step's own observation: the same as reading the state again
    step_obs, *_, info = sims.step(np.full((2, 8), 0.3))
    np.testing.assert_array_equal(policy_observation(sims, None, step_obs, info["xy"]), policy_observation(sims, None))


def test_slot_refill_gives_each_policy_the_same_episode(tiny_layout):
    """6 policies in 6 sims at once, or 2 sims refilled as episodes end: the same results."""
    layout = load_layout(str(tiny_layout))
    pol = MLPPolicies()
    params = pol.init(6, np.random.default_rng(2))
    params[:3] *= 40.0                     # large weights: these fall early, so slots end at different times
    wide = evaluate_policies(AntGoalSims(layout, 6), pol, params, seeds=range(6))
    narrow = evaluate_policies(AntGoalSims(layout, 2), pol, params, seeds=range(6))
    np.testing.assert_allclose(narrow["fitness"], wide["fitness"], rtol=1e-5)
    np.testing.assert_allclose(narrow["descriptor"], wide["descriptor"], rtol=1e-5)
    assert narrow["env_steps"] == wide["env_steps"]


def test_lanes_run_the_same_episodes_as_one_set_of_sims(tiny_layout):
    """Two lanes in two threads, sharing the queue: each policy's episode and transitions unchanged."""
    layout = load_layout(str(tiny_layout))
    pol = MLPPolicies()
    params = pol.init(7, np.random.default_rng(3))
    params[::2] *= 40.0                    # these fall early: the lanes take policies at different times
    lanes = make_lanes(layout, 4, 2)
    assert [lane.num for lane in lanes] == [2, 2] and all(lane.nthread == 1 for lane in lanes)
    one = evaluate_policies(AntGoalSims(layout, 4), pol, params, seeds=range(7), transitions=True)
    two = evaluate_policies(lanes, pol, params, seeds=range(7), transitions=True)
    assert one["env_steps"] == two["env_steps"] == len(two["obs"])
    for k in ("fitness", "descriptor", "obs", "action", "reward", "next_obs", "terminated"):
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    # ordered by policy, then step: policy 0's episode (it falls) comes first, its steps chained
    k = int(np.argmax(two["terminated"])) + 1
    assert 1 < k < len(two["obs"])
    np.testing.assert_array_equal(two["obs"][1:k], two["next_obs"][:k - 1])
    assert two["reward"][:k].sum() == pytest.approx(two["fitness"][0])


def test_training_rollout_and_corrected_eval_agree(tiny_layout):
    """An elite scored during the search and re-evaluated by eval_corrected runs the same episode."""
    layout = load_layout(str(tiny_layout))
    pol = MLPPolicies()
    params = pol.init(3, np.random.default_rng(1))
    sims = AntGoalSims(layout, 3)
    # the search runs elite u from the reset noise of the evaluator's episode 0 of unit u
    res = evaluate_policies(sims, pol, params, seeds=[rf.episode_seed(0, u, 0) for u in range(3)], transitions=True)
    targets = np.array([layout.cell_center(layout.cell_of(xy)) for xy in res["descriptor"]])
    again = rf.evaluate_units(EliteController(pol, params), layout, targets, 1, success_radius=0.5, progress=False)
    np.testing.assert_allclose(again["objective"][:, 0], res["fitness"])
    np.testing.assert_allclose(again["final_xy"][:, 0], res["descriptor"])
    # the transitions are the steps taken: rewards sum to the fitness
    assert len(res["obs"]) == res["env_steps"] and res["obs"].shape[1] == 29
    assert np.isclose(res["reward"].sum(), res["fitness"].sum())


def test_map_elites_fills_the_archive_and_resumes(tiny_layout, tmp_path):
    common = ["--env", str(tiny_layout), "--batch-size", "8", "--init-batch", "8", "--runs-dir", str(tmp_path),
              "--run-name", "me", "--checkpoint-every", "1", "--snapshot-steps", "300", "900", "1200"]
    r = run_script("baselines/map_elites.py", *common, "--total-env-steps", "600")
    assert r.returncode == 0, r.stderr
    tensors, meta = load_archive(tmp_path / "me" / "archive.safetensors")
    first = meta["iteration"]
    assert first >= 2 and meta["env_steps"] >= 600 and meta["method"] == "MAP-Elites"
    assert len(tensors["solutions"]) >= 1 and tensors["solutions"].shape[1] == MLPPolicies().dim
    layout = load_layout(str(tiny_layout))
    for cell, m in zip(tensors["cells"], tensors["measures"]):   # each elite sits in its descriptor's cell
        assert tuple(layout.cell_of(m)) == tuple(cell)
    # a second start without --resume refuses; with it the iteration count continues
    r = run_script("baselines/map_elites.py", *common, "--total-env-steps", "1200")
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr
    r = run_script("baselines/map_elites.py", *common, "--total-env-steps", "1200", "--resume")
    assert r.returncode == 0, r.stderr
    _, meta2 = load_archive(tmp_path / "me" / "archive.safetensors")
    assert meta2["iteration"] > first and meta2["env_steps"] >= 1200
    rows = [m for t, _, m in read_messages(tmp_path / "me" / "metrics.mcap") if t == "qd/iteration"]
    assert [m["iteration"] for m in rows] == list(range(1, meta2["iteration"] + 1))   # one log across the stop
    # each row times its rollouts, within the wall time between rows
    walls = [0.0] + [m["wall_time_s"] for m in rows]
    assert all(0 < m["time/rollout_s"] <= walls[i + 1] - walls[i] + 0.5 for i, m in enumerate(rows) if i != first)
    # a snapshot at the first iteration past each milestone, the second one made by the resumed run
    snaps = {m: load_archive(tmp_path / "me" / "snapshots" / f"archive_{m}.safetensors") for m in (300, 900)}
    assert first < snaps[900][1]["iteration"] <= meta2["iteration"]
    for m, (t, meta_m) in snaps.items():
        assert m <= meta_m["env_steps"] < m + 8 * 40     # within one iteration of 8 episodes of <= 40 steps
        # the archive only grows: every cell of a snapshot is still held later
        assert {tuple(c) for c in t["cells"]} <= {tuple(c) for c in load_archive(
            tmp_path / "me" / "archive.safetensors")[0]["cells"]}

    # the corrected evaluation takes the archive
    out = tmp_path / "cm.json"
    r = run_script("eval_corrected.py", "--archive", str(tmp_path / "me" / "archive.safetensors"), "--num-evals", "2",
                   "--out", str(out), "--figures", str(tmp_path))
    assert r.returncode == 0, r.stderr
    row = json.loads(out.read_text())["tiny_open"]["MAP-Elites"]
    assert row["evaluated_cells"] == len(load_archive(tmp_path / "me" / "archive.safetensors")[0]["cells"])
    assert row["train_env_steps"] == meta2["env_steps"] and 0 < row["coverage"] <= 1
    assert row["archive_sha256"] == hashlib.sha256((tmp_path / "me" / "archive.safetensors").read_bytes()).hexdigest()
    assert out.with_suffix(".md").exists()

    # coverage against env steps: the snapshots evaluated, the final archive read from the table
    cost = tmp_path / "cost.json"
    cost.write_text(json.dumps({"gcrl": {"training": {"env_steps": 5000}, "planning": {}}}))
    curves = tmp_path / "curves.json"
    r = run_script("bench/budget_curves.py", "--env", str(tiny_layout), "--runs", str(tmp_path / "me"),
                   "--num-evals", "2", "--table", str(out), "--cost", str(cost), "--out", str(curves))
    assert r.returncode == 0, r.stderr
    pts = json.loads(curves.read_text())["points"]["MAP-Elites"]
    assert [p["env_steps"] for p in pts] == sorted({snaps[300][1]["env_steps"], snaps[900][1]["env_steps"],
                                                    meta2["env_steps"]})
    # the 1200-step snapshot is the last iteration's archive: its point is the table's row, not a re-evaluation
    assert load_archive(tmp_path / "me" / "snapshots" / "archive_1200.safetensors")[1]["env_steps"] == meta2["env_steps"]
    assert pts[-1]["coverage"] == row["coverage"] and "row of" in pts[-1]["source"]
    assert all(p["num_evals"] == 2 and 0 < p["coverage"] <= 1 for p in pts[:-1])
    assert curves.with_suffix(".png").stat().st_size > 0


def test_sigterm_saves_the_run_and_its_whole_log(tiny_layout, tmp_path):
    import signal
    import time
    proc = subprocess.Popen([sys.executable, "baselines/map_elites.py", "--env", str(tiny_layout), "--batch-size", "8",
                             "--init-batch", "8", "--runs-dir", str(tmp_path), "--run-name", "me",
                             "--checkpoint-every", "1000", "--total-env-steps", "100000000"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mcap = tmp_path / "me" / "metrics.mcap"
    deadline = time.time() + 120
    while time.time() < deadline and not (mcap.exists() and mcap.stat().st_size > 1000):
        time.sleep(0.5)                   # the log exists and some iterations ran (none checkpointed yet)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)      # a scheduler's stop: handled as Ctrl-C
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    _, meta = load_archive(tmp_path / "me" / "archive.safetensors")
    iterations = [m["iteration"] for t, _, m in read_messages(mcap) if t == "qd/iteration"]
    assert meta["iteration"] >= 1 and iterations == list(range(1, meta["iteration"] + 1))


def test_pga_me_tiny_run_and_resume(tiny_layout, tmp_path):
    common = ["--env", str(tiny_layout), "--batch-size", "8", "--num-pg", "4", "--init-batch", "8",
              "--critic-steps", "4", "--pg-steps", "2", "--td3-batch", "16", "--pg-batch", "8",
              "--replay-size", "5000", "--runs-dir", str(tmp_path), "--run-name", "pga", "--checkpoint-every", "1"]
    r = run_script("baselines/pga_me.py", *common, "--total-env-steps", "700")
    assert r.returncode == 0, r.stderr
    _, meta = load_archive(tmp_path / "pga" / "archive.safetensors")
    state = torch.load(tmp_path / "pga" / "state.pt", weights_only=True)
    assert state["td3_steps"] == 4 * (meta["iteration"] - 1)       # no critic training before the first batch
    assert state["buffer_size"] == meta["env_steps"]
    r = run_script("baselines/pga_me.py", *common, "--total-env-steps", "1400", "--resume")
    assert r.returncode == 0, r.stderr
    _, meta2 = load_archive(tmp_path / "pga" / "archive.safetensors")
    state2 = torch.load(tmp_path / "pga" / "state.pt", weights_only=True)
    assert meta2["iteration"] > meta["iteration"] and state2["td3_steps"] == 4 * (meta2["iteration"] - 1)
    assert state2["buffer_size"] == meta2["env_steps"]


def test_pg_variation_climbs_the_critic():
    pol = MLPPolicies(hidden=(16, 16))
    args = Args(pg_steps=20, pg_batch=32, pg_lr=1e-2)
    td3 = TD3(pol, args, np.random.default_rng(0))
    buf = ReplayBuffer(1000)
    rng = np.random.default_rng(1)
    buf.add({"obs": rng.normal(size=(1000, 29)), "action": rng.uniform(-1, 1, (1000, 8)),
             "reward": np.zeros(1000), "next_obs": rng.normal(size=(1000, 29)), "terminated": np.zeros(1000)})
    parents = pol.init(3, rng)
    children = td3.pg_variation(parents, buf)
    obs = buf.data["obs"][:500]

    def q(params):
        with torch.no_grad():
            return td3.critic(obs[None].expand(len(params), -1, -1),
                              pol.forward(torch.as_tensor(params), obs[None].expand(len(params), -1, -1)))[0].mean(1)
    assert (q(children) > q(parents)).all()
    assert all(p.requires_grad for p in td3.critic.parameters())   # the critic is trainable again


def test_bad_archive_one_line(tmp_path):
    (tmp_path / "junk.safetensors").write_bytes(b"not a file")
    for path, message in ((tmp_path / "missing.safetensors", "does not exist"), (tmp_path / "junk.safetensors", "corrupt")):
        with pytest.raises(UserError, match=message):
            load_archive(path)
        r = run_script("eval_corrected.py", "--archive", str(path))
        assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_random_policies_draw_fresh_networks_and_resume_to_the_same_archive(tiny_layout, tmp_path):
    """The random-policy floor: every iteration new networks; stopped and resumed, the same run."""
    common = ["--env", str(tiny_layout), "--batch-size", "8", "--runs-dir", str(tmp_path), "--checkpoint-every", "1"]
    r = run_script("baselines/random_policies.py", *common, "--run-name", "whole", "--total-env-steps", "900")
    assert r.returncode == 0, r.stderr
    for steps, extra in (("400", []), ("900", ["--resume"])):
        r = run_script("baselines/random_policies.py", *common, "--run-name", "split", "--total-env-steps", steps, *extra)
        assert r.returncode == 0, r.stderr
    whole, meta = load_archive(tmp_path / "whole" / "archive.safetensors")
    split, meta2 = load_archive(tmp_path / "split" / "archive.safetensors")
    assert meta["method"] == "Random policies" and meta["iteration"] >= 3
    assert (meta["iteration"], meta["env_steps"]) == (meta2["iteration"], meta2["env_steps"])
    for k in whole:
        np.testing.assert_array_equal(whole[k], split[k])
    # no variation: every elite is a network as drawn, LeCun-uniform weights and zero biases
    pol = MLPPolicies()
    i, o = pol.layers[0]                   # the first layer: weight (i, o) row-major, then bias (o,)
    first_weight, first_bias = whole["solutions"][:, :i * o], whole["solutions"][:, i * o:i * o + o]
    assert (i, o) == (29, 128) and pol.dim == whole["solutions"].shape[1]
    assert np.all(first_bias == 0) and np.abs(first_weight).max() <= np.sqrt(3 / i)
    assert len({s.tobytes() for s in whole["solutions"]}) == len(whole["solutions"])
