"""Speed toward goals over training: where the curves flattened (the speed study, BENCHMARKS.md).

    python bench/speed_study.py          # results/speed_study.png

Reads the live goal-reaching evaluations ("eval/goal_reaching", 64 goals per distance every 2M
steps) of the shipped policy's training logs, in order (pretraining, then the fine-tune with the
larger progress weight), and plots success and mean speed per goal distance against the
cumulative env steps.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import UserError, run_cli  # noqa: E402
from mcap_log import read_messages  # noqa: E402
from policy import atomic_write  # noqa: E402


@dataclass
class Args:
    logs: tuple[str, ...] = ("results/base_policy_metrics.mcap", "results/policy_metrics.mcap",
                             "results/study_ft_progress5_cont_metrics.mcap", "results/study_ft_progress10_metrics.mcap")
    """training logs, chained: each run starts where the one before ended (a grey line)"""
    labels: tuple[str, ...] = ("pretraining (progress 2)", "fine-tune (progress 5, shipped)",
                               "fine-tune (progress 5, cont.)", "fine-tune (progress 10)")
    distances: tuple[str, ...] = ("0.75", "1.5", "2.5", "3")
    out: str = "results/speed_study.png"


def main() -> None:
    args = tyro.cli(Args)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_v, ax_s) = plt.subplots(1, 2, figsize=(11, 4))
    offset = 0.0
    for k, (log, label) in enumerate(zip(args.logs, args.labels)):
        evals = [m for t, _, m in read_messages(ROOT / log) if t == "eval/goal_reaching"]
        if not evals:
            raise UserError(f"{log} holds no eval/goal_reaching records")
        steps = [(offset + m["global_step"]) / 1e6 for m in evals]
        for j, d in enumerate(args.distances):
            speed = [m[f"d{d}/mean_speed_mps"] if m[f"d{d}/mean_speed_mps"] >= 0 else float("nan") for m in evals]
            ax_v.plot(steps, speed, color=f"C{j}", ls="-" if k else "--", marker=".",
                      label=f"{d} m" if k == 0 else None)
            ax_s.plot(steps, [100 * m[f"d{d}/success_rate"] for m in evals], color=f"C{j}", ls="-" if k else "--",
                      marker=".")
        ax_v.text(steps[0] + 0.3, 0.12, label, rotation=90, fontsize=7, va="bottom", color="dimgrey")
        offset = offset + evals[-1]["global_step"]
        for ax in (ax_v, ax_s):
            ax.axvline(offset / 1e6, color="grey", lw=0.6)
    ax_v.axhline(1.2, color="k", ls=":", lw=0.8)
    ax_v.text(0.5, 1.22, "target 1.2 m/s", fontsize=8)
    ax_v.set(xlabel="env steps (M)", ylabel="mean speed toward the goal (m/s)",
             title="speed per goal distance (each run from the grey line before it)")
    ax_v.title.set_fontsize(9)
    ax_s.legend(*ax_v.get_legend_handles_labels(), title="goal distance", fontsize=8, loc="lower right")
    ax_s.set(xlabel="env steps (M)", ylabel="success (%)", ylim=(0, 102), title="success within 200 steps")
    fig.tight_layout()
    atomic_write(ROOT / args.out, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    print(f"-> {args.out}")


if __name__ == "__main__":
    run_cli(main)
