"""What several test modules share: the repository's root, a tiny open layout and a way to run a script."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# 8 x 8 cells of 0.5 m with no walls and 40-step episodes: a QD run on it takes seconds
TINY_OPEN = {"name": "tiny_open", "walls": [], "start": [0.0, 0.0], "bounds": {"low": [-2, -2], "high": [2, 2]},
             "resolution": [8, 8], "episode_length": 40, "task_reward": {"kind": "forward_velocity"},
             "reward_offset": 3.0}


def run_script(*args: str) -> subprocess.CompletedProcess:
    """`python *args` in the repository's root, its output captured."""
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
