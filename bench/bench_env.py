"""Environment throughput, in env steps/s (one step = 0.05 s = 5 MuJoCo steps), on each layout:

  (a) raw      one thread, `mujoco.mj_step(m, d, nstep=5)` on the env's own model, random controls:
               the per-core physics ceiling, no env logic at all;
  (b) rollout  `mujoco.rollout.Rollout(nthread)` stepping the same batch, one call per env step:
               MuJoCo's own multi-threaded rollout speed, the ceiling every path is measured against;
  (c) native   `AntGoalVectorEnv` (`mujoco.batch` under it) with random actions, at the same batches
               and threads as (b): observations, rewards, resets and autoreset included;
  (d) sync     `gymnasium.vector.SyncVectorEnv` of 8 `AntGoalEnv`.

Every measurement resets an ant whose torso leaves the layout's healthy z range, as the envs do.
Measurements run round-robin `--repeats` times and report the median, so that a change in the
machine's load hits all of them alike. Prints a markdown table with each row's ratio to (b) at the
same batch (the median of the ratios paired within each round), to (a) and to (d), and the CPU time per
env step (all threads), which depends little on other load, also as a ratio to (b)'s; writes bench/results/bench_env.json. Targets: (c) >= 0.95 of (b) at batches 256 and 1024,
and CPU per env step of (c) within 1.1x of (a).

    python bench/bench_env.py [--layouts ant_maze ant_trap] [--seconds 2] [--repeats 3]
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import gymnasium
import mujoco
import numpy as np
import tyro
from mujoco import rollout

from bench import ROOT
from envs import ACT_DIM, AntGoalEnv, AntGoalVectorEnv, load_layout, run_cli
from envs.model import FRAME_SKIP, build_model
from envs.validation import check_args

OUT = ROOT / "bench" / "results" / "bench_env.json"
NPOOL = 8      # distinct random action batches, cycled, so that drawing them is not timed

Stepper = tuple[Callable[[], None], int]   # (one call, env steps it makes)


def timed(step: Callable[[], None], env_steps: int, seconds: float) -> tuple[float, float]:
    """Call `step` (which makes `env_steps` env steps) for about `seconds`.

    Returns (env steps/s of wall time, CPU microseconds per env step summed over all of this
    process's threads). The CPU cost hardly depends on what else runs on the machine, where the
    throughput depends on the cores we got.
    """
    step()                                   # warm-up: first-touch allocation, thread start
    calls, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        step()
        calls += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = calls * env_steps
    return n / wall, cpu / n * 1e6


def raw_stepper(layout, rng, chunk: int = 64) -> Stepper:
    """(a) One MjData in a plain loop; `chunk` env steps per call keep the timer out of the loop."""
    m = build_model(layout)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ctrl = rng.uniform(-1, 1, (chunk, ACT_DIM))
    z_lo, z_hi = layout.healthy_z

    def step():
        for c in ctrl:
            d.ctrl[:] = c
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
            if not z_lo <= d.qpos[2] <= z_hi:
                mujoco.mj_resetData(m, d)
                mujoco.mj_forward(m, d)
    return step, chunk


def rollout_stepper(layout, rng, n: int, nthread: int) -> Stepper:
    """(b) One `Rollout.rollout` call per env step of the batch (n, nstep = 5), controls held. Rollout is
    stateless: every call starts the solver from a zero warmstart (the env carries it over)."""
    m = build_model(layout)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS             # what rollout takes and returns
    d0 = mujoco.MjData(m)
    mujoco.mj_forward(m, d0)
    init = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d0, init, spec)
    z = 1 + 2                                              # FULLPHYSICS = [time, qpos, qvel, ...]
    assert init[z] == d0.qpos[2]
    state = np.tile(init, (n, 1))
    out = np.empty((n, FRAME_SKIP, len(init)))             # reused: no allocation per call
    ctrl = rng.uniform(-1, 1, (NPOOL, n, 1, ACT_DIM))       # nstep axis 1: rollout tiles it to 5
    runner, datas = rollout.Rollout(nthread=nthread), [mujoco.MjData(m) for _ in range(nthread)]
    z_lo, z_hi = layout.healthy_z
    k = [0]

    def step():
        runner.rollout(m, datas, state, ctrl[k[0] % NPOOL], nstep=FRAME_SKIP, state=out)
        state[:] = out[:, -1]
        state[(state[:, z] < z_lo) | (state[:, z] > z_hi)] = init
        k[0] += 1
    return step, n


def native_stepper(layout, rng, n: int, nthread: int) -> Stepper:
    """(c) The native vector env (NEXT_STEP autoreset), random actions."""
    vec = AntGoalVectorEnv(n, layout, nthread=nthread)
    vec.reset(seed=0)
    actions = rng.uniform(-1, 1, (NPOOL, n, ACT_DIM)).astype(np.float32)
    k = [0]

    def step():
        vec.step(actions[k[0] % NPOOL])
        k[0] += 1
    return step, n


def sync_stepper(layout, rng, n: int = 8) -> Stepper:
    """(d) Gymnasium's SyncVectorEnv of `n` single envs (its own NEXT_STEP autoreset)."""
    vec = gymnasium.vector.SyncVectorEnv([partial(AntGoalEnv, layout) for _ in range(n)])
    vec.reset(seed=0)
    actions = rng.uniform(-1, 1, (NPOOL, n, ACT_DIM)).astype(np.float32)
    k = [0]

    def step():
        vec.step(actions[k[0] % NPOOL])
        k[0] += 1
    return step, n


def bench_layout(name: str, sizes: list[int], nthread: int, seconds: float, repeats: int) -> dict:
    """Median env steps/s of every measurement on layout `name`, measured round-robin `repeats` times
    so that a change in the machine's load hits all of them alike."""
    layout, rng = load_layout(name), np.random.default_rng(0)
    rows = {"raw": dict(what="raw mj_step loop", batch=1, threads=1, make=partial(raw_stepper, layout, rng))}
    for n in sizes:
        rows[f"rollout_{n}"] = dict(what="mujoco.rollout.Rollout", batch=n, threads=nthread,
                                    make=partial(rollout_stepper, layout, rng, n, nthread))
    for n in sizes:
        rows[f"native_{n}"] = dict(what="AntGoalVectorEnv", batch=n, threads=nthread,
                                   make=partial(native_stepper, layout, rng, n, nthread))
    rows["sync_8"] = dict(what="SyncVectorEnv x AntGoalEnv", batch=8, threads=1,
                          make=partial(sync_stepper, layout, rng))
    steppers = {key: row.pop("make")() for key, row in rows.items()}
    samples: dict[str, list[tuple[float, float]]] = {key: [] for key in rows}
    for _ in range(repeats):
        for key, (step, env_steps) in steppers.items():
            samples[key].append(timed(step, env_steps, seconds))
    for key, row in rows.items():
        rate, cpu = np.median(samples[key], axis=0)
        row.update(steps_per_s=float(rate), cpu_us_per_step=float(cpu), samples=samples[key])
    raw, sync = rows["raw"], rows["sync_8"]
    for key, row in rows.items():
        ceiling = rows.get(f"rollout_{row['batch']}")
        # Paired within each round (the two ran seconds apart, under the same load), then the median.
        paired = [a[0] / b[0] for a, b in zip(samples[key], ceiling["samples"])] if ceiling else None
        row.update(vs_rollout=float(np.median(paired)) if ceiling else None,
                   cpu_vs_rollout=ceiling["cpu_us_per_step"] / row["cpu_us_per_step"] if ceiling else None,
                   vs_raw=row["steps_per_s"] / raw["steps_per_s"], vs_sync=row["steps_per_s"] / sync["steps_per_s"],
                   cpu_vs_raw=row["cpu_us_per_step"] / raw["cpu_us_per_step"])
    return rows


def markdown(results: dict) -> str:
    lines = ["| layout | measurement | batch | threads | env steps/s | x rollout (same batch) | x raw 1-core "
             "| x SyncVectorEnv | CPU us / env step | CPU x raw | x rollout, per CPU second |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, rows in results.items():
        for row in rows.values():
            vs_rollout = "" if row["vs_rollout"] is None else f"{row['vs_rollout']:.2f}"
            lines.append(f"| {name} | {row['what']} | {row['batch']} | {row['threads']} | {row['steps_per_s']:,.0f} "
                         f"| {vs_rollout} | {row['vs_raw']:.2f} | {row['vs_sync']:.2f} "
                         f"| {row['cpu_us_per_step']:.0f} | {row['cpu_vs_raw']:.2f} "
                         f"| {'' if row['cpu_vs_rollout'] is None else format(row['cpu_vs_rollout'], '.2f')} |")
    return "\n".join(lines)


def targets(results: dict) -> list[str]:
    """Issue targets per layout and batch: the vector env >= 0.95 of the rollout ceiling, CPU <= 1.1x raw."""
    out = []
    for name, rows in results.items():
        for key, row in rows.items():
            if not key.startswith("native_"):
                continue
            out.append(f"{name} batch {row['batch']}: vector env = {row['vs_rollout']:.2f} of the rollout ceiling "
                       f"(target >= 0.95: {'met' if row['vs_rollout'] >= 0.95 else 'NOT met'}); CPU per env step "
                       f"{row['cpu_vs_raw']:.2f}x the raw loop's (target <= 1.1: "
                       f"{'met' if row['cpu_vs_raw'] <= 1.1 else 'NOT met'})")
    return out


def write_json(path: Path, payload: dict) -> None:
    """Write atomically: a reader never sees a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    os.replace(tmp, path)


@dataclass
class Args:
    layouts: tuple[str, ...] = ("ant_maze", "ant_trap")
    """layouts to measure, each with its own model"""
    seconds: float = 1.0
    """duration of each measurement (s)"""
    repeats: int = 1
    """round-robin passes over the measurements; the median is reported"""
    sizes: tuple[int, ...] = (256, 1024)
    """batch sizes of the rollout ceiling and the vector env"""
    nthread: int = 2
    """threads of the rollout and the vector env"""
    out: str = str(OUT)
    """JSON file to write"""


def main() -> None:
    a = check_args(tyro.cli(Args, description=__doc__.split("\n\n")[0]))
    for name in a.layouts:
        load_layout(name)                    # fail on a bad name before any measurement
    load_before = os.getloadavg()
    t0 = time.time()
    results = {name: bench_layout(name, list(a.sizes), a.nthread, a.seconds, a.repeats) for name in a.layouts}
    table, checks = markdown(results), targets(results)
    print(table)
    print("\n".join(checks))
    write_json(Path(a.out), {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "wall_s": round(time.time() - t0, 1),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "mujoco": mujoco.__version__,
                    "gymnasium": gymnasium.__version__,
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "args": {k: v for k, v in asdict(a).items() if k != "out"},
        "results": results,
        "targets": checks,
        "table": table,
    })
    print(f"wrote {a.out}")


if __name__ == "__main__":
    run_cli(main)
