"""A training run in fifths, from its MCAP log: falls, routes or goals completed, wall contact, and
the live goal-reaching speeds.

    python bench/training_summary.py results/study_ft_preview_metrics.mcap results/study_ft_speedz_metrics.mcap

Per fifth of the run's steps: episodes ended, falls (episodes ended by falling or turning over)
per 1000 env steps, goals reached per 1000 env steps (with --route-goals: routes whose final cell
was reached), and the share of steps touching a wall. Then the mean speed (m/s) toward each goal
distance of every live evaluation (`ppo_goal.py --eval-every`). BENCHMARKS.md quotes the last fifth.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import UserError, run_cli  # noqa: E402
from mcap_log import read_messages  # noqa: E402


def summarize(path: str) -> None:
    msgs = read_messages(path)
    ep = [d for t, _, d in msgs if t == "train/episode"]
    if not ep:
        raise UserError(f"'{path}' holds no train/episode messages: give a metrics.mcap written by ppo_goal.py")
    step = np.array([d["global_step"] for d in ep])
    length = np.array([d["episodic_length"] for d in ep])
    fell = np.array([d["fell"] for d in ep], dtype=float)
    goals = np.array([d["goals_reached"] for d in ep])
    walls = np.array([d.get("wall_contact_steps", 0) for d in ep])
    print(path)
    edges = np.linspace(step.min(), step.max(), 6)
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (step >= lo) & (step <= hi)
        n = length[m].sum()
        print(f"  {lo / 1e6:5.1f}-{hi / 1e6:5.1f}M steps: {m.sum():5d} episodes, falls {1000 * fell[m].sum() / n:.2f} "
              f"and goals {1000 * goals[m].sum() / n:.2f} per 1000 steps, walls touched {walls[m].sum() / n:.2%}")
    for d in (d for t, _, d in msgs if t == "eval/goal_reaching"):
        speeds = " ".join(f"{k.split('/')[0]}: {d[k]:.2f}" for k in d if k.endswith("mean_speed_mps"))
        print(f"  live eval at {d['global_step'] / 1e6:5.1f}M, m/s toward goals {speeds}")


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        return
    for path in sys.argv[1:]:
        if not Path(path).is_file():
            raise UserError(f"'{path}' is not a file: give a training run's metrics.mcap")
        summarize(path)


if __name__ == "__main__":
    run_cli(main)
