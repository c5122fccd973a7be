"""`make demo`: the shipped policy maps AntTrap with Dijkstra and scores the plan (about 10 minutes on 2 cores).

Writes to runs/demo/ (never over the committed results/). The full table: `make reproduce`.
"""
import argparse
import subprocess
import sys
from pathlib import Path

CKPT = Path("results/policy.safetensors")
OUT = Path("runs/demo")


def run(*cmd: str) -> None:
    print("$", " ".join(cmd), flush=True)
    if subprocess.call([sys.executable, *cmd]) != 0:
        sys.exit(1)


if __name__ == "__main__":
    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()   # --help, and no stray flags
    OUT.mkdir(parents=True, exist_ok=True)
    if not CKPT.exists():
        print(f"{CKPT} is not there yet: running a short training demo instead")
        run("ppo_goal.py", "--total-timesteps", "200000", "--run-name", "demo", "--runs-dir", str(OUT),
            "--eval-every", "100000")
        sys.exit(0)
    run("dijkstra_planner.py", "--ckpt", str(CKPT), "--env", "ant_trap", "--frames", "all", "--route-trials", "2",
        "--out", str(OUT / "plan_ant_trap.json"),
        "--journal", str(OUT / "plan_ant_trap.journal.jsonl"))
    run("eval_corrected.py", "--plan", str(OUT / "plan_ant_trap.json"), "--num-evals", "5",
        "--out", str(OUT / "corrected_metrics.json"), "--figures", str(OUT))
    print((OUT / "corrected_metrics.md").read_text())
    print(f"plan image: {OUT / 'plan_ant_trap.png'}; heatmaps in {OUT}/")
