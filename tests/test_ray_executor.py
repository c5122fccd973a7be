"""Episodes on Ray workers (`ray_executor`) against the same episodes run here: grouped in other
blocks, on a local Ray instance of 2 workers, with a worker killed while it holds blocks, and with
the driver killed and resumed. One Ray instance serves the whole module (its start takes seconds)."""
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import ray

import dijkstra_planner as dp
import eval_corrected as ec
import route_following as rf
from baselines.elites import MLPPolicies, save_archive
from envs import UserError, load_layout
from envs.validation import check_args
from ray_executor import RAY_OPTION_RANGES, RayExecutor
from helpers import ROOT

RESULTS = ("objective", "final_xy", "fell", "flipped", "arrival", "flip_step", "final_z")


def same(a: dict, b: dict) -> None:
    """Every episode's results bit for bit, and the env steps behind them."""
    for k in RESULTS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["env_steps"] == b["env_steps"]


@pytest.fixture(scope="module")
def executor():
    """Two workers on a local Ray instance, shared by the module's tests."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    ex = RayExecutor("local", 2)
    yield ex
    ex.close()
    ray.shutdown()


def maze_plan(folder: Path, cells: int, episode_length: int) -> Path:
    """A small maze plan: the shipped maze plan's first `cells` routes of 3-5 waypoints, on
    the maze with `episode_length`-step episodes, walked by the shipped policy."""
    shipped = json.loads((ROOT / "results" / "plan_ant_maze.json").read_text())
    reached = [c for c in shipped["cells"] if c["reached"] and 3 <= len(c["path"]) <= 5][:cells]
    plan = dict(shipped, cells=reached, ckpt=str(ROOT / "results" / "policy.safetensors"),
                layout=dict(shipped["layout"], episode_length=episode_length))
    path = folder / "plan.json"
    path.write_text(json.dumps(plan))
    return path


def plan_job(path: Path):
    """(layout, controller, targets, success radius) of the plan at `path`, followed by the maze's
    rule with an ant that stands still for 10 steps acting with samples (their noise is each
    episode's own)."""
    _, layout, controller, _, targets, radius, _, _ = ec.plan_units(
        ec.parse_args(["--plan", str(path), "--recipe", "maze", "--stall-steps", "10"]))
    return layout, controller, targets, radius


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    return plan_job(maze_plan(tmp_path_factory.mktemp("maze"), cells=6, episode_length=40))


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """A baseline archive of 10 random elites (16-16 MLPs) on the maze with 40-step episodes."""
    from ribs.archives import GridArchive
    layout = replace(load_layout("ant_maze"), episode_length=40)
    policies = MLPPolicies(hidden=(16, 16))
    grid = GridArchive(solution_dim=policies.dim, dims=list(layout.resolution), ranges=list(zip(layout.low, layout.high)))
    rng = np.random.default_rng(0)
    xy = np.array([layout.cell_center((i, 2 * i)) for i in range(10)])
    grid.add(policies.init(10, rng), rng.normal(size=10), xy)
    path = tmp_path_factory.mktemp("archive") / "archive.safetensors"
    save_archive(path, grid, {"method": "MAP-Elites", "env": layout.name, "layout": layout.to_dict(), "obs_dim": 29,
                              "act_dim": 8, "hidden": [16, 16], "iteration": 1, "env_steps": 0, "wall_time_s": 0.0})
    _, layout, controller, _, targets, radius, _, _ = ec.archive_units(ec.parse_args(["--archive", str(path)]))
    assert len(targets) == 10
    return layout, controller, targets, radius


def run(job, evals: int, batch: int, **kw) -> dict:
    """`evaluate_units` of `job`; here on one thread, as a worker steps its sims (a second thread
    waiting on a busy core for each step of a few sims costs more than the step)."""
    layout, controller, targets, radius = job
    return rf.evaluate_units(controller, layout, targets, evals, success_radius=radius, batch=batch, nthread=1,
                             progress=False, **kw)


@pytest.fixture(scope="module")
def local(maze, archive):
    """Each job's episodes run here in one block: the maze plan's 6 routes x 2, the archive's 10 elites x 3."""
    return {"maze": run(maze, 2, batch=12), "archive": run(archive, 3, batch=30)}


def test_an_episode_does_not_depend_on_the_episodes_beside_it(maze, archive, local, monkeypatch):
    """Blocks of 1 and 5 episodes give the numbers of one block of all: the policy's forward pass is
    padded to 4 rows. Planted bug it catches: without the padding (1 row), one-episode blocks differ."""
    assert local["maze"]["fell"].sum() < local["maze"]["fell"].size    # the ants walk: actions decide the numbers
    same(run(maze, 2, batch=5), local["maze"])
    same(run(archive, 3, batch=1), local["archive"])                  # the elites' batched MLPs, alike
    monkeypatch.setattr(rf, "MIN_FORWARD_ROWS", 1)
    assert not np.array_equal(run(maze, 2, batch=1)["final_xy"], local["maze"]["final_xy"])


def test_ray_gives_the_local_numbers_on_a_maze_plan_and_a_baseline_archive(executor, maze, archive, local):
    for name, job, evals, batch in (("maze", maze, 2, 1), ("archive", archive, 3, 3)):      # 12 and 10 blocks
        before = executor.blocks_done.copy()
        same(run(job, evals, batch=batch, executor=executor), local[name])
        done = executor.blocks_done - before
        assert sum(done.values()) >= 8 and len(done) == 2 and min(done.values()) >= 2    # both workers ran blocks


def test_a_killed_worker_s_blocks_run_elsewhere_once(executor, maze, local, tmp_path):
    class KillOnFirstBlock:
        """Kills a worker as the first block comes back, when each worker holds one unfinished block or two."""
        def __init__(self):
            self.killed = None

        def run(self, job, blocks):
            for k, item in enumerate(executor.run(job, blocks)):
                if k == 0:
                    self.killed = executor.worker_pids()[0]
                    os.kill(self.killed, signal.SIGKILL)
                yield item

    journal = tmp_path / "walks.journal.jsonl"
    killer, retried, replaced = KillOnFirstBlock(), executor.retried_blocks, executor.replaced_workers
    res = run(maze, 2, batch=1, executor=killer, journal=journal)
    same(res, local["maze"])
    assert killer.killed not in executor.worker_pids() and len(executor.worker_pids()) == 2
    assert executor.replaced_workers == replaced + 1 and executor.retried_blocks - retried >= 1
    blocks = [json.loads(line)["lo"] for line in journal.read_text().splitlines()[1:]]
    assert sorted(blocks) == list(range(12))                   # each block journaled once
    same(run(maze, 2, batch=1, journal=journal, resume=True), local["maze"])


def test_the_planner_s_route_walks_on_ray_are_its_local_walks(executor, tmp_path):
    """`walk_frame_routes` (the planner's --route-trials) of two plans, walked in two frames."""
    from planner.route_choice import walk_frame_routes
    opened = ec.open_plan(str(maze_plan(tmp_path, cells=4, episode_length=30)))
    cells = opened.plan["cells"]
    plans = {"r0": cells, "mr90": [dict(c, frame="mr90") for c in cells]}
    here, steps = walk_frame_routes(opened.agent, opened.layout, plans, 2, 0.3, progress=False)
    there, ray_steps = walk_frame_routes(opened.agent, opened.layout, plans, 2, 0.3, progress=False, executor=executor)
    assert ray_steps == steps > 0 and here.keys() == there.keys()
    for label in plans:
        for stat, values in here[label].items():
            np.testing.assert_array_equal(values, there[label][stat], err_msg=f"{label} {stat}")


def test_a_killed_driver_resumes_on_ray_and_nothing_imports_ray_without_it(executor, tmp_path):
    """The evaluator run here (`-X importtime` lists every module it imported: no Ray), then on the
    module's Ray instance, by its address, killed after two blocks and run again with --resume."""
    plan = maze_plan(tmp_path, cells=6, episode_length=100)
    common = ["eval_corrected.py", "--plan", str(plan), "--recipe", "maze", "--num-evals", "3", "--batch", "2", "--nthread", "1",
              "--figures", str(tmp_path)]
    local = subprocess.run([sys.executable, "-X", "importtime", *common, "--out", str(tmp_path / "local.json"),
                            "--episodes-out", str(tmp_path / "local.npz")], cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
    assert local.returncode == 0, local.stderr[-2000:]
    imported = {line.split("|")[-1].strip() for line in local.stderr.splitlines() if line.startswith("import time:")}
    assert {"route_following", "ray_executor"} <= imported
    assert not {m for m in imported if m == "ray" or m.startswith("ray.")}
    executor.close()                   # its workers hold the instance's 2 CPUs; the next run gets them back
    journal = tmp_path / "ray.journal.jsonl"
    on_ray = [*common, "--out", str(tmp_path / "ray.json"), "--episodes-out", str(tmp_path / "ray.npz"),
              "--journal", str(journal), "--ray", ray.get_runtime_context().gcs_address]
    log = tmp_path / "driver.log"
    with open(log, "w") as out:
        driver = subprocess.Popen([sys.executable, *on_ray], cwd=ROOT, stdout=out, stderr=out)
    deadline = time.time() + 120
    while time.time() < deadline and driver.poll() is None:
        if journal.exists() and len(journal.read_text().splitlines()) >= 3:     # the header and 2 blocks
            break
        time.sleep(0.02)
    driver.send_signal(signal.SIGKILL)
    assert driver.wait(timeout=30) == -signal.SIGKILL, log.read_text()[-2000:]
    held = len(journal.read_text().splitlines()) - 1
    assert 2 <= held < 9 and not (tmp_path / "ray.npz").exists()
    again = subprocess.run([sys.executable, *on_ray, "--resume"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    row = json.loads((tmp_path / "ray.json").read_text())["ant_maze"][ec.METHOD]
    assert row["resumed_episodes"] >= 2 * 2 and row["ray_workers"] == 2
    with np.load(tmp_path / "local.npz") as a, np.load(tmp_path / "ray.npz") as b:
        for k in ("cells", "targets", *RESULTS):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_ray_options_are_checked(executor):
    with pytest.raises(UserError, match="the Ray cluster has 2 CPUs"):
        RayExecutor("local", 3)
    with pytest.raises(UserError, match="--ray-workers must be"):
        RayExecutor("local", 0)
    for script in (ec, dp):
        with pytest.raises(UserError, match="--ray-workers must be at least 1, got 0"):
            check_args(script.parse_args(["--ray", "local", "--ray-workers", "0"]), ranges=RAY_OPTION_RANGES)
