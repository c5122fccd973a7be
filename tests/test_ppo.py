"""Tests of the PPO trainer (ppo_goal.py), its checkpoints (policy.py) and its MCAP log (mcap_log.py).

Every training run here is tiny (8 envs x 16 steps = 128 steps per update) so that the whole file
stays well under two minutes on two busy cores. One module-scoped run (`smoke_run`, 2048 steps) is
shared: tests that continue or break it work on a copy.
"""
from __future__ import annotations

import json
import math
import pickle
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader
from safetensors.torch import load_file, save_file

import ppo_goal
from envs import UserError
from mcap_log import McapLogger, read_messages
from policy import Agent, CheckpointError, average, load_policy, save_policy, widen
from helpers import ROOT

# 8 envs x 16 steps per update; evaluation only on the first and the last iteration, 2 goals per distance.
TINY = ["--num-envs", "8", "--num-steps", "16", "--eval-every", str(10**9), "--eval-goals", "2",
        "--checkpoint-every", "1"]
SMOKE_STEPS = 2048                      # 16 updates
UPDATE_KEYS = {"global_step", "learning_rate", "value_loss", "policy_loss", "entropy", "old_approx_kl",
               "approx_kl", "clipfrac", "explained_variance", "steps_per_second", "collect_fraction"}
EVAL_DISTANCES = ("0.75", "1.5", "2.5", "3")
EVAL_STATS = ("goals", "success_rate", "fall_rate", "mean_steps", "mean_speed_mps")


def train(monkeypatch, runs_dir: Path, *args: str) -> None:
    """Run `ppo_goal.main` in this process with `args` on the command line."""
    monkeypatch.setattr(sys, "argv", ["ppo_goal.py", "--runs-dir", str(runs_dir), *TINY, *args])
    ppo_goal.main()


def train_subprocess(runs_dir: Path, *args: str) -> subprocess.CompletedProcess:
    """Run ppo_goal.py as a program (for exit codes and stderr), at most 120 s."""
    return subprocess.run([sys.executable, str(ROOT / "ppo_goal.py"), "--runs-dir", str(runs_dir), *TINY, *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def mcap_messages(path: Path) -> list[tuple[str, dict]]:
    """(topic, decoded JSON) of every message, through the mcap library's own reader."""
    with open(path, "rb") as f:
        return [(ch.topic, json.loads(msg.data)) for _, ch, msg in make_reader(f).iter_messages()]


def message_lines(stderr: str) -> list[str]:
    """Non-empty stderr lines that are not tqdm's progress bar (which draws with carriage returns)."""
    return [line for line in stderr.splitlines() if line.strip() and "\r" not in line and "step/s" not in line]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """runs/smoke after a 2048-step run with 50-step episodes (so that episodes end); its folder."""
    runs = tmp_path_factory.mktemp("runs")
    with pytest.MonkeyPatch.context() as mp:
        train(mp, runs, "--run-name", "smoke", "--total-timesteps", str(SMOKE_STEPS), "--episode-length", "50")
    return runs / "smoke"


def copy_run(run_dir: Path, runs: Path) -> Path:
    runs.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copytree(run_dir, runs / run_dir.name))


# --- a short run: checkpoint and log ---------------------------------------------------------------
def test_smoke_run_checkpoint_loads(smoke_run):
    agent, meta = load_policy(smoke_run / "policy.safetensors")
    assert (meta["obs_dim"], meta["act_dim"], meta["hidden"]) == (29, 8, [64, 64])
    assert meta["env"] == "ant_open" and meta["goal_radius"] == 3.0 and meta["success_radius"] == 0.5
    assert meta["global_step"] == SMOKE_STEPS
    assert meta["args"]["num_envs"] == 8 and meta["args"]["total_timesteps"] == SMOKE_STEPS
    assert meta["reward_config"] == meta["args"]["reward"]
    # The observation normaliser was trained (16 updates x 128 observations) and saved with the weights.
    assert float(agent.obs_count) == pytest.approx(SMOKE_STEPS, abs=1e-3)
    a = agent.act(np.zeros((3, 29)))
    assert a.shape == (3, 8) and np.isfinite(a).all() and (np.abs(a) <= 1).all()
    state = torch.load(smoke_run / "trainer_state.pt", weights_only=True)
    assert state["global_step"] == SMOKE_STEPS and state["iteration"] == SMOKE_STEPS // 128


def test_smoke_run_mcap_decodes(smoke_run):
    msgs = mcap_messages(smoke_run / "metrics.mcap")
    updates = [m for t, m in msgs if t == "train/update"]
    evals = [m for t, m in msgs if t == "eval/goal_reaching"]
    episodes = [m for t, m in msgs if t == "train/episode"]
    assert len(updates) == SMOKE_STEPS // 128
    assert all(UPDATE_KEYS <= set(m) for m in updates)
    assert [m["global_step"] for m in updates] == list(range(128, SMOKE_STEPS + 1, 128))
    assert all(math.isfinite(m["value_loss"]) and m["steps_per_second"] > 0 for m in updates)
    assert 0.0 < updates[-1]["learning_rate"] < updates[0]["learning_rate"] <= 3e-4   # annealed
    # Evaluated on the first and the last iteration (--eval-every is far away).
    assert [m["global_step"] for m in evals] == [128, SMOKE_STEPS]
    for d in EVAL_DISTANCES:
        assert all(f"d{d}/{k}" in evals[0] for k in EVAL_STATS)
        assert evals[0][f"d{d}/goals"] == 2 and 0.0 <= evals[0][f"d{d}/success_rate"] <= 1.0
    # 256 steps per env with 50-step episodes: every env finished several; truncation at exactly 50.
    assert len(episodes) >= 8 * 4
    assert all({"episodic_return", "episodic_length", "goals_reached", "fell"} <= set(m) for m in episodes)
    assert all(m["episodic_length"] == 50 for m in episodes if not m["fell"])
    assert all(1 <= m["episodic_length"] <= 50 for m in episodes)


# --- --resume ------------------------------------------------------------------------------------------
def test_resume_continues_step_count_and_log(smoke_run, tmp_path, monkeypatch, capsys):
    run = copy_run(smoke_run, tmp_path / "runs")
    # Only the new budget on the command line: the run's own --episode-length 50 comes from its checkpoint.
    train(monkeypatch, run.parent, "--run-name", "smoke", "--resume", "--total-timesteps", str(SMOKE_STEPS + 512))
    assert f"resuming {run} at step {SMOKE_STEPS:,}" in capsys.readouterr().out
    _, meta = load_policy(run / "policy.safetensors")
    assert meta["global_step"] == SMOKE_STEPS + 512
    assert meta["args"]["episode_length"] == 50 and meta["args"]["total_timesteps"] == SMOKE_STEPS + 512
    assert json.loads((run / "args.json").read_text())["episode_length"] == 50
    updates = [m["global_step"] for t, m in mcap_messages(run / "metrics.mcap") if t == "train/update"]
    # The first run's 16 updates are still there, followed by the 4 new ones.
    assert updates == list(range(128, SMOKE_STEPS + 512 + 1, 128))
    episodes_before = [m for t, m in mcap_messages(smoke_run / "metrics.mcap") if t == "train/episode"]
    episodes_after = [m for t, m in mcap_messages(run / "metrics.mcap") if t == "train/episode"]
    assert episodes_after[:len(episodes_before)] == episodes_before


def test_resume_ignores_stored_options_that_no_longer_exist_with_a_warning(smoke_run, tmp_path, monkeypatch, capsys):
    """A run started before options were removed (its checkpoint's args name them) resumes; each
    removed option is named once, on one warning line."""
    run = copy_run(smoke_run, tmp_path / "runs")
    agent, meta = load_policy(run / "policy.safetensors")
    meta["args"].update(frames=["r0"], goal_hold_steps=0, route_preview=False)
    meta["args"]["reward"]["route_progress"] = 0.0
    save_policy(run / "policy.safetensors", agent, meta)
    train(monkeypatch, run.parent, "--run-name", "smoke", "--resume", "--total-timesteps", str(SMOKE_STEPS + 128))
    out = capsys.readouterr()
    warnings = [ln for ln in out.err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 2, out.err
    assert warnings[0].endswith("ignored: --frames, --goal-hold-steps, --route-preview")
    assert warnings[1].endswith("ignored: --reward.route-progress")
    assert f"resuming {run} at step {SMOKE_STEPS:,}" in out.out
    assert load_policy(run / "policy.safetensors")[1]["global_step"] == SMOKE_STEPS + 128


def test_resume_refuses_other_num_envs(smoke_run, tmp_path, monkeypatch):
    run = copy_run(smoke_run, tmp_path / "runs")
    with pytest.raises(UserError, match="--num-envs 8"):
        train(monkeypatch, run.parent, "--run-name", "smoke", "--resume", "--num-envs", "16")


def test_resume_and_fresh_run_refuse_wrong_folder(smoke_run, tmp_path, monkeypatch):
    with pytest.raises(UserError, match="no checkpoint"):
        train(monkeypatch, tmp_path, "--run-name", "absent", "--resume")
    with pytest.raises(UserError, match="already holds a run"):
        train(monkeypatch, smoke_run.parent, "--run-name", "smoke")


# --- GAE ------------------------------------------------------------------------------------------------
def test_compute_gae_by_hand():
    """T=3, N=1: step 0 truncated (done, not terminated), step 1 ordinary, step 2 terminated.

    gamma 0.9, lambda 0.8, V = (0.5, 1.0, 1.5), V(next) = 2.0, r = (1, 2, 3):
      t=2: delta = 3 + 0.9*2.0*(1-1) - 1.5 = 1.5          A = 1.5  (terminated: no bootstrap)
      t=1: delta = 2 + 0.9*1.5 - 1.0 = 2.35               A = 2.35 + 0.72*1.5 = 3.43
      t=0: delta = 1 + 0.9*1.0*(1-0) - 0.5 = 1.4          A = 1.4  (truncated: bootstrap kept, chain cut)
    """
    col = lambda *x: torch.tensor(x, dtype=torch.float32)[:, None]   # (T,) -> (T, 1)
    adv, ret = ppo_goal.compute_gae(rewards=col(1, 2, 3), values=col(0.5, 1.0, 1.5), next_value=torch.tensor([2.0]),
                                    terminated=col(0, 0, 1), dones=col(1, 0, 1), gamma=0.9, lam=0.8)
    assert adv.shape == ret.shape == (3, 1)
    torch.testing.assert_close(adv[:, 0], torch.tensor([1.4, 3.43, 1.5]))
    torch.testing.assert_close(ret[:, 0], torch.tensor([1.9, 4.43, 3.0]))


def test_compute_gae_no_dones_is_discounted_td_sum():
    """Without dones, A_t = sum_k (gamma lambda)^k delta_{t+k}, bootstrapping from next_value at the end."""
    rng = np.random.default_rng(0)
    r, v, nv = rng.normal(size=(5, 2)), rng.normal(size=(5, 2)), rng.normal(size=2)
    zeros = torch.zeros(5, 2, dtype=torch.float64)
    adv, _ = ppo_goal.compute_gae(torch.as_tensor(r), torch.as_tensor(v), torch.as_tensor(nv), zeros, zeros, 0.99, 0.95)
    v_next = np.vstack([v[1:], nv[None]])
    delta = r + 0.99 * v_next - v
    expected = np.array([sum((0.99 * 0.95) ** k * delta[t + k] for k in range(5 - t)) for t in range(5)])
    np.testing.assert_allclose(adv.numpy(), expected, rtol=1e-12)


# --- seeding --------------------------------------------------------------------------------------------
def test_same_seed_same_first_update(tmp_path, monkeypatch):
    weights = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        train(monkeypatch, tmp_path, "--run-name", name, "--seed", str(seed), "--total-timesteps", "128")
        weights[name] = load_file(tmp_path / name / "policy.safetensors")
    assert weights["a"].keys() == weights["b"].keys()
    for k in weights["a"]:
        assert torch.equal(weights["a"][k], weights["b"][k]), k
    assert not torch.equal(weights["a"]["actor_mean.0.weight"], weights["c"]["actor_mean.0.weight"])
    assert not torch.equal(weights["a"]["obs_mean"], weights["c"]["obs_mean"])   # other reset noise


@pytest.mark.parametrize("route_goals", [False, True])
def test_stepping_the_envs_in_two_halves_trains_as_stepping_them_at_once(tmp_path, monkeypatch, route_goals):
    """The halves' turns (policy for one half while the other's physics runs) change no number: the
    same weights, observation statistics and log as with all envs in one part, through episode ends."""
    runs, halves = {}, ppo_goal.env_parts
    assert len(halves(8)) == 2
    for name, parts in (("halves", halves), ("whole", lambda n: [slice(0, n)])):
        monkeypatch.setattr(ppo_goal, "env_parts", parts)
        train(monkeypatch, tmp_path, "--run-name", name, "--total-timesteps", "512", "--episode-length", "20",
              *(["--env", "ant_maze", "--route-goals"] if route_goals else []))
        runs[name] = load_file(tmp_path / name / "policy.safetensors")
        episodes = [m for t, m in mcap_messages(tmp_path / name / "metrics.mcap") if t == "train/episode"]
        runs[name + "_episodes"] = episodes
    assert runs["whole_episodes"]
    for k in runs["whole"]:
        assert torch.equal(runs["halves"][k], runs["whole"][k]), k
    assert runs["halves_episodes"] == runs["whole_episodes"]


# --- refused checkpoints --------------------------------------------------------------------------------
class _RunsCode:
    """Unpickling this runs `exec`, which would create the marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",)


def test_load_policy_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "nope.safetensors")


def test_load_policy_folder(tmp_path):
    with pytest.raises(CheckpointError, match="is a folder"):
        load_policy(tmp_path)


@pytest.mark.parametrize("first_bytes", [b"\x80", b"PK"], ids=["0x80", "PK"])
def test_load_policy_accepts_header_size_that_looks_like_pickle(tmp_path, first_bytes):
    """A safetensors header of 128 + 256k bytes starts the file with 0x80 (pickle's first byte), one of
    0x4B50 + 65536k bytes with "PK" (zip's): such a checkpoint is still a good one."""
    path, agent = tmp_path / "p.safetensors", Agent()
    target = int.from_bytes(first_bytes, "little")
    modulus = 256 ** len(first_bytes)
    save_policy(path, agent, {"pad": ""})
    pad = (target - int.from_bytes(path.read_bytes()[:8], "little")) % modulus
    for extra in range(0, 64):   # safetensors pads the header to a multiple of 8: search near the estimate
        save_policy(path, agent, {"pad": "x" * (pad + extra)})
        if path.read_bytes()[:len(first_bytes)] == first_bytes:
            break
    assert path.read_bytes()[:len(first_bytes)] == first_bytes
    loaded, meta = load_policy(path)
    assert len(meta["pad"]) == pad + extra
    torch.testing.assert_close(loaded.actor_logstd, agent.actor_logstd)


# fixed "random" bytes: os.urandom began with a pickle opcode (0x80) in 1 run of 256 and got the
# pickle refusal instead, a right answer to another input
@pytest.mark.parametrize("data", [b"", b"\x00" * 7, random.Random(0).randbytes(4096), b"\xff" * 8 + b"{not json"],
                         ids=["empty", "short", "random", "huge-header"])
def test_load_policy_corrupt_bytes(tmp_path, data):
    path = tmp_path / "bad.safetensors"
    path.write_bytes(data)
    with pytest.raises(CheckpointError, match="corrupt or not a safetensors file"):
        load_policy(path)


def test_load_policy_truncated_file(tmp_path):
    path = tmp_path / "p.safetensors"
    save_policy(path, Agent(), {"env": "ant_open"})
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(path)


@pytest.mark.parametrize("zipfile", [True, False], ids=["torch.save", "torch.save-legacy"])
def test_load_policy_refuses_pickle_without_running_it(tmp_path, zipfile):
    marker = tmp_path / "executed"
    path = tmp_path / "evil.safetensors"
    torch.save({"weights": Agent().state_dict(), "payload": _RunsCode(marker)}, path,
               _use_new_zipfile_serialization=zipfile)
    with pytest.raises(CheckpointError, match="pickle/torch.save file; it is refused"):
        load_policy(path)
    assert not marker.exists()
    pickle.loads(pickle.dumps(_RunsCode(marker)))   # the payload is live: unpickling it does run code
    assert marker.exists()


def test_load_policy_refuses_plain_pickle(tmp_path):
    """A protocol-0 pickle does not start with the pickle magic byte; safetensors refuses it as corrupt."""
    marker = tmp_path / "executed"
    path = tmp_path / "evil.safetensors"
    path.write_bytes(pickle.dumps(_RunsCode(marker), protocol=0))
    with pytest.raises(CheckpointError):
        load_policy(path)
    assert not marker.exists()


def test_load_policy_refuses_other_obs_dim(tmp_path):
    path = tmp_path / "p30.safetensors"
    save_policy(path, Agent(obs_dim=30), {"env": "ant_open"})
    with pytest.raises(CheckpointError, match=r"observations of size 30 and actions of size 8; this env has 29 \(or "
                                              r"31 with the route preview\) and 8"):
        load_policy(path)


def test_load_policy_refuses_metadata_mismatch(tmp_path):
    path = tmp_path / "p.safetensors"
    tensors = {k: v.contiguous() for k, v in Agent(hidden=(32, 32)).state_dict().items()}
    meta = {"format": 1, "obs_dim": 29, "act_dim": 8, "hidden": [64, 64]}
    save_file(tensors, str(path), metadata={"gcrl": json.dumps(meta)})
    with pytest.raises(CheckpointError, match="does not match its own metadata"):
        load_policy(path)
    save_file(tensors, str(path))   # no "gcrl" metadata at all
    with pytest.raises(CheckpointError, match="no 'gcrl' metadata"):
        load_policy(path)


def test_checkpoint_round_trip(tmp_path):
    agent = Agent()
    agent.update_obs_stats(torch.randn(64, 29, dtype=torch.float64) * 3 + 1)
    save_policy(tmp_path / "p.safetensors", agent, {"env": "ant_open", "global_step": 5})
    loaded, meta = load_policy(tmp_path / "p.safetensors")
    obs = np.random.default_rng(1).normal(size=(10, 29))
    np.testing.assert_array_equal(loaded.act(obs), agent.act(obs))
    assert meta["global_step"] == 5 and meta["format"] == 1


# --- normalisers ----------------------------------------------------------------------------------------
def test_reward_normalizer_matches_numpy():
    rng = np.random.default_rng(0)
    n, steps, gamma = 4, 6, 0.9
    rewards = rng.normal(2.0, 3.0, (steps, n))
    terminated = np.zeros((steps, n))
    terminated[2, 1] = terminated[4, 3] = 1.0
    norm = ppo_goal.RewardNormalizer(n, gamma)
    ret, rets, outs = np.zeros(n), [], []
    for t in range(steps):
        outs.append(norm(rewards[t], terminated[t]))
        ret = ret * gamma * (1.0 - terminated[t]) + rewards[t]   # discounted return, cut by termination
        rets.append(ret.copy())
    rets = np.concatenate(rets)
    # The prior (mean 0, var 1, count 1e-4) weighs 1e-4 against 24 samples.
    assert norm.mean == pytest.approx(rets.mean(), rel=1e-4)
    assert norm.var == pytest.approx(rets.var(), rel=1e-4)
    assert norm.count == pytest.approx(n * steps, abs=1e-3)
    np.testing.assert_allclose(outs[-1], rewards[-1] / np.sqrt(norm.var + 1e-8), rtol=1e-12)
    # Round trip through the checkpoint state.
    other = ppo_goal.RewardNormalizer(n, gamma)
    other.load(norm.state())
    assert (other.mean, other.var, other.count) == (norm.mean, norm.var, norm.count)
    np.testing.assert_array_equal(other.ret, norm.ret)


def test_reward_normalizer_clips():
    norm = ppo_goal.RewardNormalizer(3, 0.99)
    out = norm(np.array([1e3, 1e3, 1e3]), np.zeros(3))   # var ~ 25 after one constant batch: 1e3/5 > 10
    np.testing.assert_array_equal(out, [10.0, 10.0, 10.0])
    np.testing.assert_array_equal(ppo_goal.RewardNormalizer(3, 0.99)(-out * 100, np.zeros(3)), [-10.0] * 3)


def test_agent_obs_stats_match_numpy():
    rng = np.random.default_rng(0)
    a, b = rng.normal(3.0, 2.0, (100, 29)), rng.normal(-1.0, 0.5, (50, 29))
    agent = Agent()
    agent.update_obs_stats(torch.as_tensor(a))
    agent.update_obs_stats(torch.as_tensor(b, dtype=torch.float32))   # float32 input is promoted
    both = np.vstack([a, b])
    np.testing.assert_allclose(agent.obs_mean.numpy(), both.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(agent.obs_var.numpy(), both.var(0), rtol=1e-5)
    assert float(agent.obs_count) == pytest.approx(150, abs=1e-3)
    x = np.vstack([both[:3], np.full((1, 29), 1e3)])
    expected = np.clip((x - both.mean(0)) / np.sqrt(both.var(0) + 1e-8), -10, 10)
    got = agent.normalize(torch.as_tensor(x))
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-4, atol=1e-4)
    assert (got[3] == 10.0).all()


# --- MCAP logger ----------------------------------------------------------------------------------------
def test_mcap_log_is_readable_while_written_and_after_resume(tmp_path):
    """Flushed messages are on disk before close (a killed run keeps them), and resume keeps them too."""
    path = tmp_path / "m.mcap"
    log = McapLogger(path, flush_every=5)
    for i in range(12):
        log.log("train/update", {"global_step": i})
    assert [m["global_step"] for _, _, m in read_messages(path)] == list(range(10))   # no footer yet
    log.close()
    log = McapLogger(path, resume=True)
    assert len(read_messages(path)) == 12            # copied and on disk before any new message
    log.log("train/update", {"global_step": 12})
    log.close()
    assert [m["global_step"] for t, m in mcap_messages(path)] == list(range(13))


# --- errors on the command line: one line, exit code 2, no traceback -------------------------------------
def test_nan_reward_stops_with_one_line_and_keeps_checkpoint(smoke_run, tmp_path):
    run = copy_run(smoke_run, tmp_path / "runs")
    before = {name: (run / name).read_bytes() for name in ("policy.safetensors", "trainer_state.pt")}
    proc = train_subprocess(run.parent, "--run-name", "smoke", "--resume", "--total-timesteps",
                            str(SMOKE_STEPS + 256), "--reward.goal", "1e308")
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = message_lines(proc.stderr)   # stderr also carries tqdm's bar, drawn before the error
    # and numpy's warnings of the overflow (a coefficient of 1e308 is finite, so the command line takes it)
    lines = [line for line in lines if "Warning: " not in line and not line.startswith(" ")]
    assert len(lines) == 1 and lines[0].startswith("error: NaN/inf in the PPO loss at step 2,176"), proc.stderr
    assert "the last good checkpoint" in lines[0]
    for name, data in before.items():
        assert (run / name).read_bytes() == data, f"{name} was overwritten"
    assert len([m for t, m in mcap_messages(run / "metrics.mcap") if t == "train/update"]) == SMOKE_STEPS // 128


def test_unknown_env_lists_layouts(tmp_path):
    proc = train_subprocess(tmp_path, "--env", "nope")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: unknown env 'nope': known layouts are ant_maze, ant_open, ant_trap")
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())   # refused before anything was written


def test_init_action_std_sets_a_fine_tunes_starting_std(smoke_run, tmp_path, monkeypatch):
    source, _ = load_policy(smoke_run / "policy.safetensors")
    train(monkeypatch, tmp_path, "--run-name", "wider", "--total-timesteps", "128",
          "--init-from", str(smoke_run / "policy.safetensors"), "--init-action-std", "0.4")
    tuned, _ = load_policy(tmp_path / "wider" / "policy.safetensors")
    # one update moves the log-std by a few learning rates at most
    np.testing.assert_allclose(tuned.actor_logstd.detach().exp().numpy(), 0.4, rtol=0.02)
    assert not np.allclose(source.actor_logstd.detach().exp().numpy(), 0.4, rtol=0.2)
    with pytest.raises(UserError, match="--init-action-std must be above 0, got -1.0"):
        train(monkeypatch, tmp_path, "--run-name", "bad", "--init-action-std", "-1")


def test_widen_keeps_the_function_and_trains_the_new_units(smoke_run, tmp_path, monkeypatch):
    source, _ = load_policy(smoke_run / "policy.safetensors")
    obs = torch.randn(32, source.obs_dim) * 3
    wide = widen(source, (96, 80))
    assert [m.out_features for m in wide.actor_mean if isinstance(m, torch.nn.Linear)] == [96, 80, 8]
    np.testing.assert_allclose(wide.act(obs.numpy()), source.act(obs.numpy()), atol=1e-6)
    torch.testing.assert_close(wide.get_value(obs), source.get_value(obs), atol=1e-5, rtol=0)
    with pytest.raises(UserError, match=r"cannot widen hidden sizes \(64, 64\) to \(32, 64\)"):
        widen(source, (32, 64))
    # a fine-tune with a wider --hidden starts from the widened source and moves its new units' zeros
    train(monkeypatch, tmp_path, "--run-name", "wide", "--total-timesteps", "256", "--hidden", "96", "80",
          "--init-from", str(smoke_run / "policy.safetensors"))
    tuned, meta = load_policy(tmp_path / "wide" / "policy.safetensors")
    assert meta["hidden"] == [96, 80]
    assert tuned.actor_mean[4].weight[:, 64:].abs().max() > 0
    with pytest.raises(UserError, match="--init-from .*: cannot widen .*pass --hidden 64 64 to keep"):
        train(monkeypatch, tmp_path, "--run-name", "narrow", "--hidden", "32", "32",
              "--init-from", str(smoke_run / "policy.safetensors"))


def test_a_soup_averages_the_weights_and_refuses_other_architectures(smoke_run, tmp_path):
    source, meta = load_policy(smoke_run / "policy.safetensors")
    other = Agent(source.obs_dim, source.act_dim, source.hidden)      # another init: every tensor differs
    other.load_state_dict({k: v * 3 + 1 for k, v in source.state_dict().items()})
    save_policy(tmp_path / "other.safetensors", other, {"global_step": 7})
    soup = average([source, other], [3, 1])
    for name, tensor in soup.state_dict().items():
        torch.testing.assert_close(tensor, (0.75 * source.state_dict()[name].double()
                                            + 0.25 * other.state_dict()[name].double()).to(tensor.dtype))
    # a soup of one policy with itself computes its actions
    obs = torch.randn(16, source.obs_dim).numpy() * 3
    np.testing.assert_allclose(average([source, source]).act(obs), source.act(obs), atol=1e-6)
    with pytest.raises(UserError, match="policy 1 has 29 inputs in the world frame and hidden sizes \\[32, 32\\]"):
        average([source, Agent(hidden=(32, 32))])
    with pytest.raises(UserError, match="needs as many weights"):
        average([source, other], [1])
    # the CLI writes a checkpoint that loads and says what it is made of
    out = tmp_path / "soup.safetensors"
    proc = subprocess.run([sys.executable, "policy_soup.py", "--ckpts", str(smoke_run / "policy.safetensors"),
                           str(tmp_path / "other.safetensors"), "--weights", "3", "1", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded, soup_meta = load_policy(out)
    np.testing.assert_allclose(loaded.act(obs), soup.act(obs), atol=1e-6)
    assert [i["weight"] for i in soup_meta["soup_of"]] == [0.75, 0.25]
    assert soup_meta["soup_of"][1]["global_step"] == 7 and soup_meta["env"] == meta["env"]
    proc = subprocess.run([sys.executable, "policy_soup.py", "--ckpts", str(smoke_run / "policy.safetensors"),
                           "--out", str(tmp_path / "one.safetensors")], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip() == "error: averaging needs two or more policies"
    assert not (tmp_path / "one.safetensors").exists()


def test_the_route_preview_starts_as_the_source_and_a_single_goal_is_a_routes_end(smoke_run):
    source, _ = load_policy(smoke_run / "policy.safetensors")
    obs = torch.randn(32, source.obs_dim, dtype=torch.float64) * 3
    seeing = widen(source, source.hidden, preview=True)
    assert seeing.preview and seeing.obs_dim == source.obs_dim + 2
    ahead = torch.cat([obs, torch.randn(32, 2, dtype=torch.float64) * 3], dim=1)   # any preview at all
    np.testing.assert_allclose(seeing.act(ahead.numpy()), source.act(obs.numpy()), atol=1e-6)
    torch.testing.assert_close(seeing.get_value(ahead), source.get_value(obs), atol=1e-5, rtol=0)
    torch.testing.assert_close(seeing.obs_mean[-2:], source.obs_mean[:2])
    # once its preview weights move, the env's 29 columns alone mean "the goal is the end"
    with torch.no_grad():
        seeing.actor_mean[0].weight[:, -2:] += 0.5
    end = torch.cat([obs, obs[:, :2]], dim=1)
    np.testing.assert_allclose(seeing.act(obs.numpy()), seeing.act(end.numpy()))
    assert not np.allclose(seeing.act(ahead.numpy()), seeing.act(end.numpy()), atol=1e-3)
    with pytest.raises(UserError, match="cannot drop the route preview"):
        widen(seeing, seeing.hidden, preview=False)


@pytest.mark.parametrize("flag", ["--checkpoint-every", "--num-envs", "--total-timesteps"])
def test_nonpositive_settings_refused(tmp_path, monkeypatch, flag):
    with pytest.raises(UserError, match=f"{flag} must be at least 1, got 0"):
        train(monkeypatch, tmp_path, "--run-name", "x", flag, "0")


class Still:
    """Stand-in policy for the stand-in physics below: the actions do not matter there."""

    def act(self, obs):
        return np.zeros((len(obs), 8))


class ConstantSpeedSims(__import__("envs").AntGoalSims):
    """Stand-in physics: the torso glides straight at the goal at SPEED m/s, upright, whatever the action."""
    SPEED = 0.9

    def _physics(self, idx, action):
        xy_before = self.xy(idx)
        for i in idx.tolist():
            d = self.goals[i] - self._qpos[i][:2]
            self._qpos[i][:2] += d / np.linalg.norm(d) * self.SPEED * self.dt
            self._qvel[i][:] = 0.0
        return xy_before, self.qpos(idx), self.qvel(idx), None


def test_goal_reaching_speed_is_exact_on_a_constant_speed_stand_in():
    from goal_reaching import evaluate_goal_reaching

    res = evaluate_goal_reaching(Still(), "ant_open", [2.5, 1.5], 20, success_radius=0.5, max_steps=200,
                                 sims_class=ConstantSpeedSims, batch=8)
    for d0 in (2.5, 1.5):
        steps = np.ceil((d0 - 0.5) / (0.9 * 0.05))      # 45 and 23 steps of 4.5 cm
        r = res[f"{d0:g}"]
        assert r["success_rate"] == 1.0 and r["fall_rate"] == 0.0 and r["mean_steps"] == steps
        assert r["mean_speed_mps"] == pytest.approx((d0 - 0.5) / (steps * 0.05), rel=1e-12)
        assert 0.9 * (steps - 1) / steps <= r["mean_speed_mps"] <= 0.9   # within one step of the true speed
    # too slow for the step limit: no success, no speed
    res = evaluate_goal_reaching(Still(), "ant_open", [2.5], 4, max_steps=10, sims_class=ConstantSpeedSims)
    assert res["2.5"]["success_rate"] == 0.0 and res["2.5"]["mean_speed_mps"] is None


class StraightLineSims(ConstantSpeedSims):
    """Stand-in physics: the torso glides at SPEED m/s along its first heading to the goal, never stopping."""

    def _physics(self, idx, action):
        xy_before = self.xy(idx)
        if not hasattr(self, "heading"):
            d = self.goals - self.xy()
            self.heading = d / np.linalg.norm(d, axis=1, keepdims=True)
        for i in idx.tolist():
            self._qpos[i][:2] += self.heading[i] * self.SPEED * self.dt
        return xy_before, self.qpos(idx), self.qvel(idx), None


def test_goal_reaching_hold_measures_how_the_ant_stays_on_its_goal():
    from goal_reaching import evaluate_goal_reaching

    d0, hold, step = 2.5, 30, 0.9 * 0.05
    arrive = int(np.ceil((d0 - 0.5) / step))
    after = np.abs(d0 - step * (arrive + np.arange(1, hold + 1)))   # distance on each held step
    res = evaluate_goal_reaching(Still(), "ant_open", [d0], 6, max_steps=200, hold_steps=hold,
                                 sims_class=StraightLineSims)["2.5"]
    assert res["success_rate"] == 1.0 and res["mean_steps"] == arrive
    assert res["hold_inside_rate"] == pytest.approx(np.mean(after < 0.5))
    assert 0 < res["hold_inside_rate"] < 1
    assert res["hold_final_distance_m"] == pytest.approx(after[-1], abs=1e-9)
    # an ant that homes on its goal stays inside the whole hold
    res = evaluate_goal_reaching(Still(), "ant_open", [d0], 6, hold_steps=hold, sims_class=ConstantSpeedSims)["2.5"]
    assert res["hold_inside_rate"] == 1.0 and res["hold_final_distance_m"] < step
    assert "hold_inside_rate" not in evaluate_goal_reaching(Still(), "ant_open", [d0], 2,
                                                             sims_class=ConstantSpeedSims)["2.5"]


# --- training on routes (envs/routes.py) ------------------------------------------------------------
def _maze_vec(num: int, **kw):
    from envs import AntGoalVectorEnv
    from envs.generate import generate_layout
    from envs.layout import layout_from_dict
    return AntGoalVectorEnv(num, layout_from_dict(generate_layout(0, 2, 2, 4.0)), nthread=1, **kw)


def test_each_training_route_draws_its_corner_tolerance_and_one_tolerance_draws_nothing():
    from envs.routes import RouteGoals
    one = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0)
    same = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0, corner_tolerances=(0.25,))
    two = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0, corner_tolerances=(0.25, 0.4))
    for r in (one, same, two):
        r.reset(seed=3)
    np.testing.assert_array_equal(one.wps, same.wps)            # the route stream is the same as before
    assert set(one.tolerance) == {0.25} and set(two.tolerance) == {0.25, 0.4}
    # the look-ahead of a route at 0.4 m skips a waypoint 0.3 m off its line; at 0.25 m it stops there
    xy = two.sims.xy()[:2]
    legs = np.array([[0.0, 0.0], [1.0, 0.3]] + [[1.8, 0.0]] * (two.wps.shape[1] - 2))
    two.wps[:2] = xy[:, None, :] + legs
    two.last[:2], two.wp_i[:2], two.tolerance[:2] = 2, 0, [0.25, 0.4]
    two._hand_on_goals(np.arange(two.num_envs))
    np.testing.assert_allclose(two.sims.goals[:2], xy + [[1.0, 0.3], [1.8, 0.0]])


def test_each_training_route_draws_its_lookahead_and_a_short_one_hands_the_waypoints_one_by_one():
    from envs.routes import LOOKAHEAD, RouteGoals
    one = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0)
    same = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0, lookaheads=(LOOKAHEAD,))
    two = RouteGoals(_maze_vec(8, random_starts=True), max_route_cells=5, seed=0, lookaheads=(2.0, 0.3))
    for r in (one, same, two):
        r.reset(seed=3)
    np.testing.assert_array_equal(one.wps, same.wps)            # the route stream is the same as before
    assert set(one.lookahead) == {LOOKAHEAD} and set(two.lookahead) == {2.0, 0.3}
    # a straight route of 1 m legs, the torso 0.4 m short of its first waypoint: at 2 m the first counts
    # as passed (within 0.5 m) and the goal is the farthest waypoint within 2 m; at 0.3 m the first is
    # neither passed (0.3 m) nor skipped
    xy = two.sims.xy()[:2]
    legs = np.array([[0.4, 0.0], [1.4, 0.0], [2.4, 0.0]] + [[3.4, 0.0]] * (two.wps.shape[1] - 3))
    two.wps[:2] = xy[:, None, :] + legs
    two.last[:2], two.wp_i[:2], two.lookahead[:2], two.tolerance[:2] = 3, 0, [2.0, 0.3], 0.25
    two._hand_on_goals(np.arange(two.num_envs))
    np.testing.assert_array_equal(two.wp_i[:2], [1, 0])
    np.testing.assert_allclose(two.sims.goals[:2], xy + [[1.4, 0.0], [0.4, 0.0]])


def test_route_goals_follow_walkable_paths_and_chain_routes():
    from envs.ground_truth import ANT_BODY_RADIUS, wall_clearance
    from envs.routes import RouteGoals
    vec = _maze_vec(6, random_starts=True)
    routes = RouteGoals(vec, max_route_cells=5, seed=0)
    obs, _ = routes.reset(seed=0)
    cell = float(np.max(vec.layout.cell_size))
    for e in range(6):
        w = routes.wps[e, :routes.last[e] + 1]
        assert 2 <= len(w) <= 6                                              # 1 to 5 graph steps
        assert (np.linalg.norm(np.diff(w, axis=0), axis=1) <= np.sqrt(2) * cell + 1e-9).all()
        assert (wall_clearance(vec.layout, w) > ANT_BODY_RADIUS).all()       # free cell centres
        assert any(np.allclose(vec.sims.goals[e], p) for p in w)             # the goal is on the route
    np.testing.assert_allclose(obs[:, :2], vec.sims.goals - vec.sims.xy())

    # Stand-in physics: the torso glides at its goal at 2 m/s. Every route ends, and a new one starts.
    def glide(idx, action):
        before = vec.sims.xy(idx)
        for i in idx.tolist():
            d = vec.sims.goals[i] - vec.sims._qpos[i][:2]
            vec.sims._qpos[i][:2] += d * min(1.0, 2.0 * vec.sims.dt / max(np.linalg.norm(d), 1e-9))
        return before, vec.sims.qpos(idx), vec.sims.qvel(idx), None
    vec.sims._physics = glide
    reached = np.zeros(6, dtype=int)
    for _ in range(300):
        obs, _, term, trunc, info = routes.step(np.zeros((6, 8)))
        reached += info["goal_reached"]
        live = ~(term | trunc)
        np.testing.assert_allclose(obs[live, :2], (vec.sims.goals - vec.sims.xy())[live])
    assert (reached >= 2).all(), reached


def test_route_goals_hold_the_final_cell_before_the_next_route():
    from envs.routes import RouteGoals
    vec = _maze_vec(1)
    routes = RouteGoals(vec, max_route_cells=3, hold_steps=20, seed=1)
    routes.reset(seed=1)
    vec.sims._physics = lambda idx, action: (vec.sims.xy(idx), vec.sims.qpos(idx), vec.sims.qvel(idx), None)
    final = routes.wps[0, routes.last[0]].copy()
    vec.sims._qpos[0][:2] = final                   # the torso put on the final cell, the route followed
    routes.wp_i[0] = routes.last[0]
    goals = []
    for _ in range(25):
        _, _, _, _, info = routes.step(np.zeros((1, 8)))
        goals.append(vec.sims.goals[0].copy())
        if len(goals) == 1:
            assert info["goal_reached"][0]
    held = [np.allclose(g, final) for g in goals]
    assert all(held[:20]) and not held[20]          # 20 steps on it, then a new route's first goal


def test_route_goals_refuse_a_resampling_env_and_need_no_walls():
    from envs import AntGoalVectorEnv
    from envs.routes import RouteGoals
    with pytest.raises(ValueError, match="without resample_goal_on_success"):
        RouteGoals(_maze_vec(2, resample_goal_on_success=True))
    # open floor: every cell is joined to its neighbours, so routes exist without walls too
    assert RouteGoals(AntGoalVectorEnv(2, "ant_open", nthread=1)).cells


def test_route_goals_run_trains(tmp_path, monkeypatch):
    """A run with --route-goals trains on routes: after every step each env's goal is a waypoint of its
    current route, routes lead away from their start cells, and the checkpoint says so.
    Planted bug it catches: --route-goals ignored (the env's own goals, no routes walked)."""
    from envs.routes import RouteGoals
    seen = []
    step = RouteGoals._step

    def spy(self, actions, envs):
        out = step(self, actions, envs)
        seen.append((self.wps.copy(), self.last.copy(), self.sims.goals.copy()))
        return out

    monkeypatch.setattr(RouteGoals, "_step", spy)
    train(monkeypatch, tmp_path, "--run-name", "routes", "--env", "ant_walls", "--random-starts",
          "--route-goals", "--route-cells", "6", "--total-timesteps", "256")
    assert len(seen) == 2 * 256 // 8                # every step of each half of the envs went through the routes
    for wps, last, goals in seen:
        assert np.isclose(wps, goals[:, None]).all(axis=-1).any(axis=1).all()
        assert (last <= 6).all()
    assert max(int(last.max()) for _, last, _ in seen) >= 2
    _, meta = load_policy(tmp_path / "routes" / "policy.safetensors")
    assert meta["global_step"] == 256
    assert json.loads((tmp_path / "routes" / "args.json").read_text())["route_goals"] is True


def test_preview_points_lie_past_the_goal_and_end_on_the_final_waypoint():
    from envs.routes import preview_points
    # an L: east along y = 0, then north; padded with the last waypoint
    path = np.array([[0, 0], [0.5, 0], [1, 0], [1.5, 0], [1.5, 0.5], [1.5, 1], [1.5, 1.5], [1.5, 1.5]], dtype=float)
    wps, last = np.repeat(path[None], 4, 0), np.full(4, 6)
    got = preview_points(wps, np.array([0, 3, 5, 6]), last, ahead=1.0)
    np.testing.assert_allclose(got, [[1, 0],        # the first waypoint 1 m on
                                     [1.5, 1],      # round the corner: the direction after it
                                     [1.5, 1.5],    # less than 1 m left: the final waypoint
                                     [1.5, 1.5]])   # the goal is the final one: the goal itself


def test_charged_training_routes_run_along_rows_and_columns_and_turn_seldom():
    from envs import AntGoalVectorEnv
    from envs.routes import RouteGoals
    plain = RouteGoals(AntGoalVectorEnv(1, "ant_open", nthread=1), max_route_cells=8, seed=0)
    charged = RouteGoals(AntGoalVectorEnv(1, "ant_open", nthread=1), max_route_cells=8, seed=0,
                         off_axis_cost=1.0, turn_cost=1.0)
    start = plain.cells[len(plain.cells) // 2]
    short, cheap = plain.shortest_tree(start), charged.charged_tree(start)

    def path(parent, v):
        out = []
        while v is not None:
            out.append(v)
            v = parent[v]
        return np.array(out[::-1])

    far = (start[0] + 4, start[1] + 3)             # 4 steps of the shortest paths, 3 of them diagonal
    s, c = path(short, far), path(cheap, far)
    assert len(s) == 5 and (np.abs(np.diff(s, axis=0)).sum(axis=1) == 2).sum() == 3
    steps = np.diff(c, axis=0)
    assert len(c) == 8 and (np.abs(steps).sum(axis=1) == 1).all()              # 7 steps along the axes
    assert (np.abs(np.diff(steps, axis=0)).sum(axis=1) > 0).sum() == 1          # one right-angle turn
    assert max(len(path(cheap, v)) for v in cheap) <= 9                          # still 8 steps at most
    # a route drawn by the env follows one of the trees; a fraction of 0 draws only shortest paths
    mixed = RouteGoals(AntGoalVectorEnv(1, "ant_open", nthread=1), max_route_cells=8, seed=0,
                       off_axis_cost=1.0, charged_fraction=0.0)
    np.testing.assert_array_equal(mixed.route_from(plain.cell_xy[0]), plain.route_from(plain.cell_xy[0]))
