"""PGA-ME's reference settings and the runs started before them: a resumed run keeps its own."""
import json

import torch

from baselines.elites import load_archive
from baselines.pga_me import Args
from helpers import TINY_OPEN, run_script


def test_defaults_are_the_reference_settings():
    a = Args()
    assert (a.batch_size, a.num_pg, a.critic_steps, a.pg_steps, a.pg_batch, a.td3_batch) == (256, 128, 300, 100, 256, 256)
    assert (a.pg_lr, a.critic_lr, a.actor_lr, a.activation, a.hidden) == (1e-3, 3e-4, 3e-4, "relu", (128, 128))


def test_a_run_made_before_the_defaults_changed_resumes_with_its_own_settings(tmp_path):
    layout = tmp_path / "tiny_open.json"
    layout.write_text(json.dumps(TINY_OPEN))
    where = ["--env", str(layout), "--runs-dir", str(tmp_path), "--run-name", "old"]
    r = run_script("baselines/pga_me.py", *where, "--batch-size", "8", "--num-pg", "4", "--init-batch", "8",
                   "--critic-steps", "4", "--pg-steps", "2", "--td3-batch", "16", "--pg-batch", "8", "--replay-size", "5000",
                   "--activation", "tanh", "--checkpoint-every", "1", "--total-env-steps", "700")
    assert r.returncode == 0, r.stderr
    # the arguments file of a run from before --activation existed, with an option since removed
    args_file = tmp_path / "old" / "args.json"
    stored = json.loads(args_file.read_text())
    del stored["activation"]
    args_file.write_text(json.dumps(stored | {"frames": 3}))
    r = run_script("baselines/pga_me.py", *where, "--total-env-steps", "1400", "--resume")
    assert r.returncode == 0, r.stderr
    assert "--frames" in r.stderr and "no longer exist" in r.stderr
    _, meta = load_archive(tmp_path / "old" / "archive.safetensors")
    state = torch.load(tmp_path / "old" / "state.pt", weights_only=True)
    assert meta["env_steps"] >= 1400 and meta["activation"] == "tanh"
    assert state["td3_steps"] == 4 * (meta["iteration"] - 1)       # 4 critic steps an iteration, not 300
    resumed = json.loads(args_file.read_text())
    assert (resumed["critic_steps"], resumed["batch_size"], resumed["activation"], resumed["total_env_steps"]) == (
        4, 8, "tanh", 1400)


def test_a_damaged_arguments_file_is_refused_in_one_line(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "args.json").write_text("{not json")
    r = run_script("baselines/pga_me.py", "--runs-dir", str(tmp_path), "--run-name", "run", "--resume")
    assert r.returncode == 2 and "args.json" in r.stderr and len(r.stderr.strip().splitlines()) == 1
