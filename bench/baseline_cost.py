"""What each baseline costs per 1M env steps on this machine, at its reference settings (its defaults).

    python bench/baseline_cost.py --env ant_trap
    python bench/baseline_cost.py --env ant_maze --methods map_elites pga_me --iterations 3

Runs each method's script from fresh for the env steps of its random first batch plus `--iterations` full
iterations (an AntTrap episode that falls ends early, so it may run more), in a temporary run folder, and
reads its metrics log. Over the iterations after the first (which has no gradient work): wall seconds per
1M env steps, split into rollouts (`time/rollout_s`: every batch of episodes the iteration ran), gradient
work (`time/gradient_s`: critic training and policy-gradient variation) and the rest (archive, emitters,
logging), and the hours each of the issue's budgets (10M, 20M, 50M env steps) would take at that rate.
Writes bench/results/baseline_cost_<env>.json. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import importlib
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

from bench import ROOT
from envs import UserError, load_layout, run_cli
from envs.validation import check_args
from mcap_log import read_messages
from policy import atomic_write

METHODS = ("map_elites", "pga_me", "dcg_me", "qdpg")
BUDGETS = (10_000_000, 20_000_000, 50_000_000)


@dataclass
class Args:
    env: str = "ant_trap"
    """layout the methods run on"""
    methods: tuple[str, ...] = METHODS
    """which of map_elites, pga_me, dcg_me, qdpg"""
    iterations: int = 4
    """full iterations after the random first batch"""
    out: str | None = None
    """default bench/results/baseline_cost_<env>.json"""


def cost_per_million(rows: list[dict]) -> dict:
    """Seconds per 1M env steps over the iteration rows after the first (wall, rollouts, gradient work, rest)."""
    if len(rows) < 2:
        raise UserError("the run logged fewer than two iterations; raise --iterations")
    later = rows[1:]
    steps = rows[-1]["env_steps"] - rows[0]["env_steps"]
    wall = rows[-1]["wall_time_s"] - rows[0]["wall_time_s"]
    rollout = sum(r.get("time/rollout_s", 0.0) for r in later)
    gradient = sum(r.get("time/gradient_s", 0.0) for r in later)
    per = 1e6 / steps
    return {"iterations": len(later), "env_steps": int(steps), "wall_s": wall,
            "per_1m_env_steps_s": {"wall": wall * per, "rollout": rollout * per, "gradient": gradient * per,
                                   "other": (wall - rollout - gradient) * per},
            "hours_at": {f"{b // 1_000_000}M": wall * per * b / 1e6 / 3600 for b in BUDGETS}}


def default_args(method: str):
    """The method's command-line defaults (its reference settings): its script's Args dataclass."""
    if method == "map_elites":
        from baselines.elites import QDArgs
        return QDArgs()
    return importlib.import_module(f"baselines.{method}").Args()


def run_method(method: str, env: str, env_steps: int, folder: Path) -> list[dict]:
    cmd = [sys.executable, f"baselines/{method}.py", "--env", env, "--total-env-steps", str(env_steps),
           "--runs-dir", str(folder), "--run-name", method, "--checkpoint-every", str(10**6)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        raise UserError(f"{method} failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return [m for t, _, m in read_messages(folder / method / "metrics.mcap") if t == "qd/iteration"]


def main() -> None:
    args = check_args(tyro.cli(Args))
    unknown = sorted(set(args.methods) - set(METHODS))
    if unknown:
        raise UserError(f"--methods: unknown {', '.join(unknown)} (choose from {', '.join(METHODS)})")
    layout = load_layout(args.env)
    out = Path(args.out or ROOT / "bench" / "results" / f"baseline_cost_{layout.name}.json")
    L = layout.episode_length
    result = {"env": layout.name, "date": time.strftime("%Y-%m-%d"), "methods": {}}
    with tempfile.TemporaryDirectory(dir=ROOT / "runs" if (ROOT / "runs").is_dir() else None) as tmp:
        for method in args.methods:
            d = default_args(method)     # its random first batch, then offspring (and DCG-ME's actor rollouts)
            env_steps = L * (d.init_batch + args.iterations * (d.batch_size + getattr(d, "actor_batch", 0)))
            rows = run_method(method, args.env, env_steps, Path(tmp))
            result["methods"][method] = cost_per_million(rows)
            c = result["methods"][method]["per_1m_env_steps_s"]
            print(f"{method:10s} per 1M env steps: {c['wall'] / 60:6.1f} min (rollouts {c['rollout'] / 60:.1f}, "
                  f"gradient {c['gradient'] / 60:.1f}, other {c['other'] / 60:.1f}); "
                  + ", ".join(f"{k}: {h:.1f} h" for k, h in result["methods"][method]["hours_at"].items()))
    atomic_write(out, lambda t: Path(t).write_text(json.dumps(result, indent=2) + "\n"))
    print(f"-> {out}")


if __name__ == "__main__":
    run_cli(main)
