"""The training recipe (policy_recipe.py) at a tiny scale: every stage runs, each starts from the policy of
the stage before it, a finished recipe trains nothing more, and a stopped stage is resumed."""
import json
import subprocess
import sys
from pathlib import Path

from policy import load_policy
from policy_recipe import STAGES, Args, commands
from helpers import ROOT

TINY = "--num-envs 8 --num-steps 8 --num-minibatches 2 --update-epochs 1 --eval-goals 1 --nthread 1"


def _recipe(runs: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "policy_recipe.py"), "--runs-dir", str(runs),
                           "--scale", "1e-7", f"--stage-options={TINY}", *extra],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_every_stage_starts_from_the_one_before(tmp_path):
    r = _recipe(tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    previous = None
    for stage in STAGES:
        run = tmp_path / f"policy_{stage.name}"
        stored = json.loads((run / "args.json").read_text())
        assert stored["init_from"] == (None if previous is None else str(previous / "policy.safetensors"))
        agent, meta = load_policy(run / "policy.safetensors")
        assert agent.obs_frame == "heading" and meta["global_step"] == 64   # one iteration of 8 x 8
        assert stored["env"] == stage.options[stage.options.index("--env") + 1]
        previous = run
    # run again: every stage is finished, nothing is trained or written
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("policy.safetensors")}
    again = _recipe(tmp_path)
    assert again.returncode == 0 and again.stdout.count("done:") == len(STAGES), again.stdout
    assert before == {p: p.stat().st_mtime_ns for p in tmp_path.rglob("policy.safetensors")}


def test_a_stopped_stage_resumes_and_a_later_one_waits(tmp_path):
    (tmp_path / "policy_open").mkdir()
    (tmp_path / "policy_open" / "trainer_state.pt").write_bytes(b"")
    (open_stage, _, open_cmd), (_, _, walls_cmd) = commands(Args(runs_dir=str(tmp_path)))[:2]
    assert "--resume" in open_cmd and "--init-from" not in open_cmd
    assert walls_cmd[walls_cmd.index("--init-from") + 1] == str(tmp_path / "policy_open" / "policy.safetensors")
    assert open_cmd[open_cmd.index("--total-timesteps") + 1] == str(open_stage.env_steps)
    # the recipe's own budget: the paper's 100M env steps over all stages
    assert sum(s.env_steps for s in STAGES) <= 100_000_000
