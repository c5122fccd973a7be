"""The policy's training recipe: a chain of `ppo_goal.py` stages, from scratch, in 100M env steps.

    python policy_recipe.py                # train every stage in turn; run it again to go on after a stop
    python policy_recipe.py --dry-run      # print each stage's command and state, train nothing

Each stage is one `ppo_goal.py` run in runs/<prefix>_<stage>/ with the options below. The first starts
from fresh weights; every later one starts from the policy of the stage before it (`--init-from`). A
stage that was stopped resumes (`--resume`) and a finished one is skipped, so the same command carries
the whole recipe over any number of stops. The last stage's policy.safetensors is the result.

| stage | env steps | what it teaches |
|---|---|---|
| open  | 60M | to walk and run toward goals up to 5 m away on the open floor, in the heading frame |
| walls | 40M | to follow routes among walls, charged for touching them: half the routes with the goal 2 m ahead (the full recipe's evaluator), half waypoint by waypoint, each passed within 0.3 m (the paper's rule) |
"""
from __future__ import annotations

import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from envs import UserError, run_cli
from envs.validation import check_args
from policy import read_policy_meta

TRAINER = Path(__file__).resolve().parent / "ppo_goal.py"

COMMON = ("--obs-frame", "heading", "--hidden", "128", "128", "--terminate-on-flip", "--reward.progress", "5")


@dataclass(frozen=True)
class Stage:
    name: str
    env_steps: int
    options: tuple[str, ...]


STAGES = (
    Stage("open", 60_000_000, ("--env", "ant_open", "--goal-radius", "5", *COMMON)),
    Stage("walls", 40_000_000, ("--env", "ant_walls", "--random-starts", "--route-goals", "--route-cells", "20",
                                "--route-hold-steps", "50", "--route-lookaheads", "2.0", "0.3", "--success-radius", "0.3",
                                "--reward.wall-contact", "-1", *COMMON)),
)


@dataclass
class Args:
    prefix: str = "policy"
    """run-name prefix: stage S trains in <runs-dir>/<prefix>_S"""
    runs_dir: str = "runs"
    """folder of the runs"""
    scale: float = 1.0
    """multiply every stage's env steps by this (a tiny value tries the recipe in seconds)"""
    stage_options: str = ""
    """more ppo_goal.py options for every stage, one string: --stage-options="--num-envs 8 --eval-goals 2" """
    dry_run: bool = False
    """print each stage's command and state, train nothing"""


def stage_steps(stage: Stage, scale: float) -> int:
    return max(1, round(stage.env_steps * scale))


def finished(policy: Path) -> bool:
    """Whether the run that wrote `policy` trained all the iterations its arguments asked for."""
    if not policy.exists():
        return False
    meta = read_policy_meta(policy)
    args = meta.get("args", {})
    batch = int(args["num_envs"]) * int(args["num_steps"])
    return int(meta["global_step"]) >= max(1, int(args["total_timesteps"]) // batch) * batch


def commands(args: Args) -> list[tuple[Stage, Path, list[str]]]:
    """Each stage, its run folder and the ppo_goal.py command that continues it from where it stands."""
    out, previous = [], None
    extra = shlex.split(args.stage_options)
    for stage in STAGES:
        run = Path(args.runs_dir) / f"{args.prefix}_{stage.name}"
        cmd = ["ppo_goal.py", "--run-name", run.name, "--runs-dir", args.runs_dir,
               "--total-timesteps", str(stage_steps(stage, args.scale)), *stage.options, *extra]
        if (run / "trainer_state.pt").exists():
            cmd.append("--resume")
        elif previous is not None:
            cmd += ["--init-from", str(previous / "policy.safetensors")]
        out.append((stage, run, cmd))
        previous = run
    return out


def main() -> None:
    args = check_args(tyro.cli(Args, description=__doc__.split("\n\n")[0]))
    for stage, run, cmd in commands(args):
        done = finished(run / "policy.safetensors")
        print(f"[{stage.name}] {'done' if done else 'to train'}: python {shlex.join(cmd)}", flush=True)
        if done or args.dry_run:
            continue
        if "--init-from" in cmd and not finished(Path(cmd[cmd.index("--init-from") + 1])):
            raise UserError(f"stage {stage.name} needs the previous stage's finished policy")
        code = subprocess.call([sys.executable, str(TRAINER), *cmd[1:]])
        if code != 0:
            raise UserError(f"stage {stage.name} stopped (exit {code}); run the same command again to resume it")
    if not args.dry_run:
        print(f"policy: {run / 'policy.safetensors'}")


if __name__ == "__main__":
    run_cli(main)
