"""Learning curves of a training run from its MCAP log.

    python plot_curves.py runs/<run>/metrics.mcap --out results/learning_curves.png
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from envs import UserError, run_cli
from envs.validation import check_args, refuse_overwrite
from mcap_log import read_messages
from policy import atomic_write


def plot_learning_curves(mcap_path: str | Path, png: str | Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    msgs = read_messages(mcap_path)
    if not msgs:
        raise UserError(f"'{mcap_path}' holds no readable MCAP messages")
    ep = [m for t, _, m in msgs if t == "train/episode"]
    up = [m for t, _, m in msgs if t == "train/update"]
    ev = [m for t, _, m in msgs if t == "eval/goal_reaching"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))

    def smooth(x, k=200):
        x = np.asarray(x, float)
        return np.convolve(x, np.ones(k) / k, mode="valid") if len(x) > k else x

    if ep:
        s = np.array([e["global_step"] for e in ep]) / 1e6
        for ax, key, label in ((axes[0, 0], "episodic_return", "episodic return (training reward)"),
                               (axes[0, 1], "goals_reached", "goals reached per episode")):
            y = smooth([e[key] for e in ep])
            ax.plot(s[len(s) - len(y):], y)
            ax.set(xlabel="env steps (M)", title=label)
    if ev:
        s = np.array([e["global_step"] for e in ev]) / 1e6
        dists = sorted({k.split("/")[0] for k in ev[0] if k.startswith("d")}, key=lambda d: float(d[1:]))
        for d in dists:
            axes[1, 0].plot(s, [e[f"{d}/success_rate"] for e in ev], marker=".", label=f"{d[1:]} m")
            axes[1, 1].plot(s, [max(e[f"{d}/mean_speed_mps"], 0) for e in ev], marker=".", label=f"{d[1:]} m")
        axes[1, 0].set(xlabel="env steps (M)", title="goal-reaching success (mean action, 200 steps)", ylim=(0, 1.02))
        axes[1, 1].set(xlabel="env steps (M)", title="mean speed toward the goal (m/s)")
        axes[1, 0].legend(fontsize=8)
        axes[1, 1].legend(fontsize=8)
    if up:
        sps = np.median([u["steps_per_second"] for u in up])
        fig.suptitle(f"{Path(mcap_path).parent.name}: {up[-1]['global_step'] / 1e6:.1f}M steps, "
                     f"median {sps:,.0f} steps/s end to end", fontsize=10)
    fig.tight_layout()
    atomic_write(Path(png), lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)


@dataclass
class Args:
    mcap: tyro.conf.Positional[str]
    """metrics.mcap of a run"""
    out: str | None = None
    """the figure; default: learning_curves.png beside the log"""


def main() -> None:
    args = check_args(tyro.cli(Args))
    out = args.out or Path(args.mcap).parent / "learning_curves.png"
    refuse_overwrite({"the log": args.mcap}, {"--out": out})
    plot_learning_curves(args.mcap, out)


if __name__ == "__main__":
    run_cli(main)
