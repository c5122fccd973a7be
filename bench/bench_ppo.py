"""End-to-end PPO training throughput on ant_open: ppo_goal.py vs stable-baselines3 vs the physics ceiling.

    python bench/bench_ppo.py                    # under a minute on 2 cores
    python bench/bench_ppo.py --ours-iterations 3 --sb3-steps 8192 --physics-seconds 1

All numbers are env (control) steps per second, one step = 0.05 s of simulated time = 5 mj_steps.
Measured in one run, in this order:

  physics 1 thread    raw `mj_step(m, d, nstep=5)` loop on one MjData of the ant_open model, random
                      controls: what one core can simulate with no Python env around it.
  physics 2 threads   the same loop in two Python threads, each its own MjData (mj_step releases the GIL).
  rollout (x2)        `mujoco.rollout.Rollout(nthread=2)` stepping 128 sims of the same model, random
                      controls: the physics ceiling (the denominator of the ratio). Measured before
                      and after our trainer; the mean is the ceiling, so that a load change in between
                      moves both sides of the ratio alike.
  vector env (x2)     `AntGoalVectorEnv(128, nthread=2)` with random actions (rewards, observations,
                      autoreset), measured beside the rollout: what any trainer on this env can reach.
  ppo_goal.py         `ppo_goal.main` in this process with its defaults (128 envs x 64 steps, 8 x 1024
                      minibatches, 4 epochs). Steps/s is the `steps_per_second` each update logs to
                      metrics.mcap: rollout collection + GAE + the PPO update, not the goal-reaching
                      evaluation or the checkpoint. The first (warm-up) iteration is left out.
  stable-baselines3   `PPO("MlpPolicy")` on `gymnasium.make("AntOpen-v0")` x 8 in a DummyVecEnv with
                      VecNormalize (our trainer normalises observations and rewards too), the same
                      64-64 Tanh actor and critic, rollout 8 x 1024 = 8192, minibatch 1024, 4 epochs,
                      device cpu. Steps/s is steps / wall time of `learn()`. Run twice: with torch's
                      default thread count (what a user gets) and with 1 thread (its best here: on
                      busy cores OpenMP spin-waits on every one-env-batch matmul, >10x slower). The
                      ratio to sb3 is taken against the faster of the two.

Ratios taken in one run stay meaningful on a loaded machine (another job halves every number but
not their ratios). Targets: ours >= 10x sb3 and >= 0.7 of the rollout ceiling. Writes
bench/results/bench_ppo.json (atomically) and prints a markdown table.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch
import tyro

from bench import ROOT
import ppo_goal
from bench.bench_env import native_stepper, rollout_stepper, timed
from envs import load_layout, run_cli
from envs.model import FRAME_SKIP, build_model
from envs.validation import check_args
from mcap_log import read_messages

TARGET_VS_SB3 = 10.0
TARGET_VS_CEILING = 0.7


@dataclass
class Args:
    ours_iterations: int = 5
    """PPO iterations of 8192 steps for ppo_goal.py; the first is warm-up and not counted"""
    sb3_steps: int = 8192
    """env steps for each stable-baselines3 run (8192 per rollout)"""
    physics_seconds: float = 2.0
    """seconds per physics-ceiling measurement"""
    num_envs: int = 128
    """envs of the trainer, the rollout ceiling and the vector env"""
    nthread: int = 2
    """physics threads"""
    out: str = str(ROOT / "bench" / "results" / "bench_ppo.json")


def raw_physics(seconds: float, nthread: int) -> float:
    """Control steps/s of bare `mj_step(nstep=5)` loops, one MjData per thread, random controls."""
    model = build_model(load_layout("ant_open"))
    ctrl = np.random.default_rng(0).uniform(-1, 1, (1000, model.nu))
    counts = [0] * nthread
    stop = threading.Event()

    def loop(k: int) -> None:
        d = mujoco.MjData(model)
        while not stop.is_set():
            for c in ctrl:              # 1000 control steps, then a reset: the ant may have flipped
                d.ctrl[:] = c
                mujoco.mj_step(model, d, nstep=FRAME_SKIP)
            counts[k] += len(ctrl)
            mujoco.mj_resetData(model, d)

    threads = [threading.Thread(target=loop, args=(k,)) for k in range(nthread)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    return sum(counts) / (time.perf_counter() - t0)


def vector_env_random(seconds: float, num_envs: int, nthread: int) -> float:
    """Env steps/s of `AntGoalVectorEnv` (NEXT_STEP autoreset, rewards, observations) with random actions."""
    return timed(*native_stepper(load_layout("ant_open"), np.random.default_rng(0), num_envs, nthread), seconds)[0]


def rollout_random(seconds: float, num_envs: int, nthread: int) -> float:
    """Env steps/s of `mujoco.rollout.Rollout` on the same batch and threads: the physics ceiling."""
    return timed(*rollout_stepper(load_layout("ant_open"), np.random.default_rng(0), num_envs, nthread), seconds)[0]


def ours(iterations: int, num_envs: int, nthread: int) -> dict:
    """Run ppo_goal.main with its defaults for `iterations` updates; steps/s from its MCAP log."""
    batch = num_envs * 64
    with tempfile.TemporaryDirectory() as runs:
        argv = ["ppo_goal.py", "--env", "ant_open", "--runs-dir", runs, "--run-name", "bench",
                "--num-envs", str(num_envs), "--nthread", str(nthread),
                "--total-timesteps", str(iterations * batch), "--checkpoint-every", str(10**6),
                "--eval-every", str(10**12), "--eval-goals", "1"]
        old_argv, sys.argv = sys.argv, argv
        old_threads = torch.get_num_threads()
        t0 = time.perf_counter()
        try:   # tqdm's bar and the final print are noise in a benchmark's output
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                ppo_goal.main()
        finally:
            # main() sets its own --torch-threads for the process; give sb3 back torch's default.
            ours_threads = torch.get_num_threads()
            sys.argv = old_argv
            torch.set_num_threads(old_threads)
        wall = time.perf_counter() - t0
        updates = [m for t, _, m in read_messages(Path(runs) / "bench" / "metrics.mcap") if t == "train/update"]
    timed = updates[1:] if len(updates) > 1 else updates
    seconds = sum(batch / m["steps_per_second"] for m in timed)   # time of collection + update
    return {"steps_per_second": len(timed) * batch / seconds, "iterations_timed": len(timed),
            "batch": batch, "collect_fraction": float(np.mean([m["collect_fraction"] for m in timed])),
            "per_iteration_sps": [round(m["steps_per_second"]) for m in updates], "wall_s_incl_eval": wall,
            "torch_threads": ours_threads, "update_threads": ppo_goal.Args().update_threads}


def sb3(steps: int, torch_threads: int) -> dict:
    """stable-baselines3 PPO, end to end, on 8 single AntOpen-v0 envs (gymnasium.make)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(torch_threads)
    n_envs = 8
    venv = VecNormalize(make_vec_env("AntOpen-v0", n_envs=n_envs, seed=0, vec_env_cls=DummyVecEnv), gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=1024, batch_size=1024, n_epochs=4, learning_rate=3e-4,
                gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh),
                device="cpu", seed=0, verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    venv.close()
    return {"steps_per_second": model.num_timesteps / wall, "steps": int(model.num_timesteps),
            "torch_threads": torch.get_num_threads(), "n_envs": n_envs, "n_steps": 1024, "batch_size": 1024, "n_epochs": 4}


def write_json_atomic(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main() -> None:
    args = check_args(tyro.cli(Args))
    default_threads = torch.get_num_threads()
    load_start = os.getloadavg()
    t_start = time.time()
    res: dict[str, dict | float] = {}
    print("physics 1 thread ...", file=sys.stderr)
    res["physics_1thread"] = raw_physics(args.physics_seconds, 1)
    print("physics 2 threads ...", file=sys.stderr)
    res["physics_2threads"] = raw_physics(args.physics_seconds, 2)
    print("rollout ceiling and vector env, random actions ...", file=sys.stderr)
    before = rollout_random(args.physics_seconds, args.num_envs, args.nthread)
    vec_before = vector_env_random(args.physics_seconds, args.num_envs, args.nthread)
    print(f"ppo_goal.py, {args.ours_iterations} iterations ...", file=sys.stderr)
    res["ours"] = ours(args.ours_iterations, args.num_envs, args.nthread)
    print("rollout ceiling and vector env, random actions (again) ...", file=sys.stderr)
    vec_after = vector_env_random(args.physics_seconds, args.num_envs, args.nthread)
    after = rollout_random(args.physics_seconds, args.num_envs, args.nthread)
    res["rollout_random"] = {"steps_per_second": 0.5 * (before + after), "before": before, "after": after}
    res["vector_env_random"] = {"steps_per_second": 0.5 * (vec_before + vec_after), "before": vec_before,
                                "after": vec_after}
    for key, threads in (("sb3_torch_1thread", 1), ("sb3_torch_default_threads", default_threads)):
        print(f"stable-baselines3, {args.sb3_steps} steps, {threads} torch thread(s) ...", file=sys.stderr)
        res[key] = sb3(args.sb3_steps, threads)
    torch.set_num_threads(default_threads)

    o = res["ours"]["steps_per_second"]
    ceiling = res["rollout_random"]["steps_per_second"]
    best_sb3 = max(res["sb3_torch_1thread"]["steps_per_second"], res["sb3_torch_default_threads"]["steps_per_second"])
    ratios = {"ours_vs_sb3": o / best_sb3, "ours_vs_ceiling_2thread": o / ceiling, "ceiling_vs_sb3": ceiling / best_sb3}
    rows = [
        ("raw mj_step, 1 thread (no env)", res["physics_1thread"]),
        ("raw mj_step, 2 threads (no env)", res["physics_2threads"]),
        (f"mujoco.rollout.Rollout x{args.num_envs}, {args.nthread} threads, random controls (ceiling)", ceiling),
        (f"AntGoalVectorEnv x{args.num_envs}, {args.nthread} threads, random actions",
         res["vector_env_random"]["steps_per_second"]),
        (f"ppo_goal.py end to end ({res['ours']['batch']}/update, "
         f"{res['ours']['collect_fraction']:.0%} collecting)", o),
        ("stable-baselines3 PPO end to end (8 x AntOpen-v0, VecNormalize), 1 torch thread",
         res["sb3_torch_1thread"]["steps_per_second"]),
        (f"stable-baselines3 PPO end to end, {default_threads} torch threads (default)",
         res["sb3_torch_default_threads"]["steps_per_second"]),
    ]
    print("\n| what | env steps/s | ppo_goal.py / this |\n|---|---:|---:|")
    for name, v in rows:
        print(f"| {name} | {v:,.0f} | {o / v:.2f} |")
    print(f"\nours / best sb3 = {ratios['ours_vs_sb3']:.1f}x (target >= {TARGET_VS_SB3:g}x); "
          f"ours / 2-thread ceiling = {ratios['ours_vs_ceiling_2thread']:.2f} (target >= {TARGET_VS_CEILING})")
    print(f"bound: the 2-thread ceiling itself is {ratios['ceiling_vs_sb3']:.1f}x the best sb3 run")
    print(f"load average at start {load_start[0]:.2f} on {os.cpu_count()} cores")

    write_json_atomic(Path(args.out), {
        "benchmark": "bench/bench_ppo.py", "unit": "env steps per second (0.05 s control steps)",
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_start)), "duration_s": time.time() - t_start,
        "machine": {"cpus": os.cpu_count(), "load_average_at_start": load_start, "python": platform.python_version(),
                    "torch": torch.__version__, "mujoco": mujoco.__version__},
        "args": {k: v for k, v in asdict(args).items() if k != "out"}, "results": res, "ratios": ratios,
        "targets": {"ours_vs_sb3": TARGET_VS_SB3, "ours_vs_ceiling_2thread": TARGET_VS_CEILING},
        "meets_targets": {"ours_vs_sb3": ratios["ours_vs_sb3"] >= TARGET_VS_SB3,
                          "ours_vs_ceiling_2thread": ratios["ours_vs_ceiling_2thread"] >= TARGET_VS_CEILING},
    })
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    run_cli(main)
