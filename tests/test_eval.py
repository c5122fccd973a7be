"""Corrected metrics: archive insertion, QD-score offset, coverage, DEM; bad input to the CLIs."""
import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

import eval_corrected as ec
import route_following as rf
from envs import UserError, load_layout
from envs.reward import torso_up
from policy import Agent, load_policy, save_policy
from helpers import ROOT, run_script


def test_metrics_on_known_results():
    layout = load_layout("ant_trap")         # 32 x 32 cells, offset 3.38 x 250
    routes = [rf.Route((0, 16), np.zeros((1, 2))), rf.Route((1, 16), np.zeros((1, 2))),
              rf.Route((5, 5), np.zeros((1, 2)))]
    c0, c1, c2 = (layout.cell_center(r.cell) for r in routes)
    # routes 0 and 1 both end in cell (0, 16): they compete, the better objective stays
    final_xy = np.stack([np.stack([c0, c0 + 0.1]), np.stack([c0, c0]), np.stack([c2, c2])])
    objective = np.array([[100.0, 200.0], [50.0, 50.0], [-10.0, 10.0]])
    flipped = np.array([[False, False], [False, True], [False, False]])
    arrival = np.array([[40, 60], [-1, 90], [-1, -1]])     # the step each episode got to its target (-1: never)
    res = {"objective": objective, "final_xy": final_xy, "fell": np.zeros((3, 2), bool), "flipped": flipped,
           "arrival": arrival}
    m, archive, dem_grid = ec.corrected_metrics(layout, [r.cell for r in routes], res, "mean")
    offset = 3.38 * 250
    assert m["filled_cells"] == 2
    assert m["arrival_rate"] == pytest.approx(3 / 6) and m["arrived_cells"] == 2     # half the episodes is enough
    assert m["dem_arrived_cells"] == pytest.approx(np.mean([np.sqrt(0.02) / 2, np.linalg.norm(c0 - c1)]))
    assert m["fall_rate"] == 0.0 and m["flip_rate"] == pytest.approx(1 / 6)
    assert m["coverage"] == pytest.approx(2 / 1024)
    assert m["qd_score"] == pytest.approx((150.0 + offset) + (0.0 + offset))
    assert m["best"] == pytest.approx(150.0 + offset)
    expected_dem = np.mean([np.mean([0.0, np.sqrt(0.02)]), np.linalg.norm(c0 - c1), 0.0])
    assert m["dem"] == pytest.approx(expected_dem)
    assert dem_grid[1, 16] == pytest.approx(np.linalg.norm(c0 - c1))
    # both filled cells lie in the open (the start cell, and 1.75 m from the trap's wall)
    assert m["coverage_of_reachable"] == pytest.approx(2 / m["reachable_cells"])
    assert m["reachable_cells_slim"] > m["reachable_cells"]          # a slim body fits closer to walls
    assert m["coverage_of_reachable_slim"] == pytest.approx(2 / m["reachable_cells_slim"])


def test_the_median_aggregate_scores_each_cell_by_its_middle_episode():
    """QDax's protocol (`--aggregate median`): each cell's objective and final xy are the median over its
    episodes. Planted bug it catches: a median computed as a mean (the outlier episodes below move the
    mean's objective and its end point into another cell, and the median's not)."""
    layout = load_layout("ant_trap")
    cells = [(0, 16), (1, 16), (5, 5)]
    c0, c1, c2 = (layout.cell_center(c) for c in cells)
    width = (layout.high[0] - layout.low[0]) / layout.resolution[0]
    # unit 2's third episode ends 3 cells east of its cell with a large objective: the mean end lies a cell east
    final_xy = np.stack([np.stack([c0, c0 + 0.1, c0]), np.stack([c1, c1, c1]), np.stack([c2, c2, c2 + [3 * width, 0]])])
    objective = np.array([[100.0, 200.0, 0.0], [50.0, 50.0, 50.0], [-10.0, 10.0, 500.0]])
    res = {"objective": objective, "final_xy": final_xy, "fell": np.zeros((3, 3), bool),
           "flipped": np.zeros((3, 3), bool), "arrival": np.zeros((3, 3), int)}
    offset = layout.reward_offset * layout.episode_length
    median, archive, _ = ec.corrected_metrics(layout, cells, res, "median")
    filled = ec.filled_cells(layout, archive)
    assert filled[0, 16] and filled[1, 16] and filled[5, 5] and filled.sum() == 3
    assert median["qd_score"] == pytest.approx((100.0 + offset) + (50.0 + offset) + (10.0 + offset))
    assert median["best"] == pytest.approx(100.0 + offset)
    mean, archive, _ = ec.corrected_metrics(layout, cells, res, "mean")
    assert not ec.filled_cells(layout, archive)[5, 5] and ec.filled_cells(layout, archive)[6, 5]
    assert mean["best"] == pytest.approx(500.0 / 3 + offset)


def test_episodes_given_as_nan_are_left_out_of_their_cells_aggregate():
    layout = load_layout("ant_trap")
    cells = [(0, 16), (5, 5)]
    c0, c1 = (layout.cell_center(c) for c in cells)
    far = c0 + [4.0, 0.0]                                   # an episode that ended 4 m away, in another cell
    res = {"objective": np.array([[10.0, -90.0], [5.0, 7.0]]), "final_xy": np.stack([[c0, far], [c1, c1]]),
           "fell": np.zeros((2, 2), bool), "flipped": np.zeros((2, 2), bool), "arrival": np.zeros((2, 2), int)}
    m, _, _ = ec.corrected_metrics(layout, cells, res)
    assert m["dem"] == pytest.approx(1.0)                   # (0 + 4) / 2 for cell 0, 0 for cell 1
    left_out = {**res, "objective": np.array([[10.0, np.nan], [5.0, 7.0]]),
                "final_xy": np.stack([[c0, [np.nan, np.nan]], [c1, c1]])}
    alike = {**res, "objective": np.array([[10.0, 10.0], [5.0, 7.0]]), "final_xy": np.stack([[c0, c0], [c1, c1]])}
    m_out, a_out, _ = ec.corrected_metrics(layout, cells, left_out)
    m_alike, a_alike, _ = ec.corrected_metrics(layout, cells, alike)
    for k in ("coverage", "qd_score", "best", "dem", "filled_cells"):
        assert m_out[k] == pytest.approx(m_alike[k]), k
    assert m_out["dem"] == 0.0 and ec.filled_cells(layout, a_out)[0, 16]


def test_evaluate_routes_runs_full_episodes():
    layout = load_layout("ant_trap")
    torch.manual_seed(0)
    agent = Agent()
    routes = [rf.Route((0, 16), np.array([layout.cell_center((0, 16)), layout.cell_center((1, 16))]))]
    res = rf.evaluate_routes(agent, layout, routes, 3, success_radius=0.5, batch=2, progress=False)
    assert res["objective"].shape == (1, 3) and res["final_xy"].shape == (1, 3, 2)
    assert np.all(res["final_xy"][..., 0] >= 0)           # clipped to the trap's bounds
    z_lo, z_hi = layout.healthy_z                          # the torso's end height: in range unless it fell
    inside = (res["final_z"] >= z_lo) & (res["final_z"] <= z_hi)
    np.testing.assert_array_equal(inside, ~res["fell"])
    # reruns agree exactly, and so does another batch size (route_following.MIN_FORWARD_ROWS)
    res2 = rf.evaluate_routes(agent, layout, routes, 3, success_radius=0.5, batch=2, progress=False)
    np.testing.assert_array_equal(res["objective"], res2["objective"])
    res3 = rf.evaluate_routes(agent, layout, routes, 3, success_radius=0.5, batch=3, progress=False)
    np.testing.assert_array_equal(res["objective"], res3["objective"])


def test_route_following_hands_a_preview_policy_the_point_after_its_goal():
    from envs.routes import preview_points
    layout = load_layout("ant_open")
    seen = []

    class Seeing(Agent):
        def act(self, obs, deterministic=True, noise=None):
            seen.append(obs.copy())
            return np.zeros((len(obs), 8))

    path = np.array([[0.5 * k, 0.0] for k in range(1, 9)] + [[4.0, 0.5 * k] for k in range(1, 5)])
    res = rf.evaluate_routes(Seeing(obs_dim=31), layout, [rf.Route((0, 0), path)], 1, success_radius=0.3,
                             progress=False)
    # one episode: its observation, padded to the forward pass's least rows (route_following.MIN_FORWARD_ROWS)
    assert res["objective"].shape == (1, 1) and all(o.shape == (4, 31) and (o == o[0]).all() for o in seen)
    # standing at the start, the goal is 2 m on (the look-ahead) and the preview 1 m past it
    np.testing.assert_allclose(seen[0][0, :2], [2.0, 0.0], atol=0.05)
    np.testing.assert_allclose(seen[0][0, 29:] - seen[0][0, :2],
                               preview_points(path[None], np.array([3]), np.array([11]))[0] - path[3])


def test_sampled_route_actions_are_seeded_and_mean_when_holding():
    layout = load_layout("ant_trap")
    torch.manual_seed(0)
    agent = Agent()
    agent.actor_logstd.data[:] = np.log(0.3)
    far = [layout.cell_center((0, 16)), layout.cell_center((6, 16))]        # 6 m away: sampled actions
    routes = [rf.Route((6, 16), np.array(far)), rf.Route((0, 16), np.array([far[0], far[0]]))]
    kw = dict(success_radius=0.5, progress=False, route_actions="sample")
    res = rf.evaluate_routes(agent, layout, routes, 3, batch=2, **kw)
    np.testing.assert_array_equal(res["objective"], rf.evaluate_routes(agent, layout, routes, 3, batch=2, **kw)["objective"])
    other_seed = rf.evaluate_routes(agent, layout, routes, 3, batch=2, seed=1, **kw)
    assert not np.allclose(res["objective"][0], other_seed["objective"][0])  # the noise comes from the episode's seed
    mean = rf.evaluate_routes(agent, layout, routes, 3, batch=2, success_radius=0.5, progress=False)
    assert not np.allclose(res["objective"][0], mean["objective"][0])      # en route: samples
    np.testing.assert_allclose(res["objective"][1], mean["objective"][1], rtol=1e-6)  # holding its cell: the mean
    with pytest.raises(UserError, match="route actions must be 'mean' or 'sample'"):
        rf.RouteController(agent, routes, 0.5, 2.0, "noisy")


def test_a_stalled_ant_acts_with_samples_until_it_moves_but_not_while_holding_its_cell():
    layout = replace(load_layout("ant_open"), episode_length=30)
    noisy_steps = {}

    class Standing(Agent):       # stands still (zero actions); counts the steps each env was handed noise
        def act(self, obs, deterministic=True, noise=None):
            if noise is not None:
                for row in np.flatnonzero(np.abs(noise).sum(1) > 0):
                    key = "far" if np.linalg.norm(obs[row, :2]) > 3 else "near"
                    noisy_steps[key] = noisy_steps.get(key, 0) + 1
            return np.zeros((len(obs), 8))

    routes = [rf.Route((9, 0), np.array([[2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])),    # its goal 2 m, then 6 m away
              rf.Route((0, 0), np.array([[1.0, 0.0]]))]                          # within the hold radius
    agent = Standing()
    for steps, expect in ((0, {}), (5, {"far": 30 - 4})):
        noisy_steps.clear()
        ctl = rf.RouteController(agent, routes, rf.PASS_RADIUS, 6.0, "mean", rf.HOLD_RADIUS, steps)
        rf.evaluate_units(ctl, layout, np.array([r.waypoints[-1] for r in routes]), 1, success_radius=0.3,
                          progress=False)
        assert noisy_steps == expect      # from the 5th step standing within STALL_RADIUS of the start
    with pytest.raises(UserError, match="--stall-steps must be 0"):
        rf.RouteController(agent, routes, 0.5, 2.0, "mean", stall_steps=-1)


def test_a_cell_beside_a_wall_is_held_at_its_nearest_point_clear_of_the_wall():
    from envs.ground_truth import hold_point, wall_clearance
    layout = load_layout("ant_maze")          # 1.125 m cells; the wall x = 20 (radius 0.5) from y = -4 to 19
    beside, open_cell = (21, 4), (5, 5)         # centres 0.31 m and 5.7 m from a wall face
    centre = layout.cell_center(beside)
    point = hold_point(layout, beside, 0.75)
    assert wall_clearance(layout, point)[0] >= 0.75
    np.testing.assert_allclose(point, [19.5 - 0.7625, centre[1]])     # straight off the face, on the 0.025 m grid
    assert np.all(np.abs(point - centre) <= layout.cell_size / 2 - 0.1)      # inside the cell, 0.1 m from its edges
    np.testing.assert_array_equal(hold_point(layout, open_cell, 0.75), layout.cell_center(open_cell))
    far = hold_point(layout, beside, 5.0)       # no point of the cell is that clear: the clearest one
    assert far[0] == pytest.approx(centre[0] - (layout.cell_size[0] / 2 - 0.1), abs=0.025)   # the grid point nearest the edge
    routes = [rf.Route(c, np.array([[0.0, 0.0], layout.cell_center(c)])) for c in (beside, open_cell)]
    held = ec.held_off_walls(layout, routes, 0.75)
    np.testing.assert_array_equal(held[0].waypoints, [[0.0, 0.0], point])
    assert held[1] is routes[1]
    with pytest.raises(UserError, match="--hold-clearance is a distance"):
        ec.held_off_walls(layout, routes, 0.0)


def test_table_lists_ours_beside_paper(tmp_path):
    row = {"qd_score": 4.0e5, "coverage": 0.5, "best": 1000.0, "dem": 0.3, "num_evals": 50, "aggregate": "mean",
           "evaluated_cells": 10, "episode_length": 250, "plan": "p.json", "ckpt": "c", "wall_time_s": 1.0}
    baseline = {**row, "coverage": 0.25, "archive": "a.safetensors", "train_env_steps": 10_000_000,
                "train_wall_time_s": 600.0}
    row.update(arrived_cells=7, dem_arrived_cells=0.125, stall_steps=40, hold_clearance=0.75,
               held_off_walls=3)
    ec.write_table({"ant_trap": {"MAP-Elites": baseline, ec.METHOD: row}}, tmp_path / "t.md")
    text = (tmp_path / "t.md").read_text()
    assert "Reached in at least half of their episodes: 7 cells, DEM over them 0.12." in text
    assert "standing still on its way for 40 steps" in text
    assert "3 cells within 0.75 m of a wall were held at their point that far from it" in text
    assert text.count("Reached in at least half") == 1 and text.count("standing still") == 1   # not the baseline's
    ours = "| GCRL + Dijkstra (ours, MuJoCo) | 4.00 | 50.00% | 1000 | 0.30 | - | - | - | - |"
    me = "| MAP-Elites (ours, MuJoCo) | 4.00 | 25.00% | 1000 | 0.30 | - | - | - | - |"
    assert ours in text and me in text and text.index(ours) < text.index(me)   # our method first
    assert "archive `a.safetensors` (10,000,000 env steps, 10 min of search)" in text
    assert "| GCRL + Dijkstra (paper, Brax) | 4.48 | 42.93% | 1090 | 0.39 | 29.11 | 54.33% | 12034 | 0.52 |" in text


@pytest.fixture(scope="module")
def tiny_plan(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    ckpt = d / "p.safetensors"
    save_policy(ckpt, Agent(), {"env": "ant_open", "goal_radius": 3.0, "success_radius": 0.5})
    r = run_script("dijkstra_planner.py", "--ckpt", str(ckpt), "--env", "ant_trap", "--probe-steps", "3",
                   "--out", str(d / "plan.json"), "--journal", str(d / "j.jsonl"))
    assert r.returncode == 0, r.stderr
    return d, ckpt


def test_planner_cli_maps_a_reduced_trap_with_a_shortest_path_tree(tmp_path):
    """The shipped policy maps AntTrap's walls on an 8 x 8 grid of 1 m cells (about 10 s): more than half the
    cells, each with a route from the start whose distance is its parent's plus a positive edge.
    Planted bug it catches: a plan that holds only the start cell."""
    d = load_layout("ant_trap").to_dict()
    d.update(name="trap_8x8", bounds={"low": [0, -4], "high": [8, 4]}, resolution=[8, 8])
    (tmp_path / "trap_8x8.json").write_text(json.dumps(d))
    r = run_script("dijkstra_planner.py", "--ckpt", "results/policy.safetensors", "--env", str(tmp_path / "trap_8x8.json"),
                   "--out", str(tmp_path / "plan.json"), "--journal", str(tmp_path / "j.jsonl"))
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["env"] == "trap_8x8" and len(plan["cells"]) == 64
    for key in ("layout", "ckpt", "probes", "env_steps", "wall_time_s", "args"):
        assert key in plan
    reached = {tuple(c["index"]): c for c in plan["cells"] if c["reached"]}
    assert len(reached) >= 20                       # out of the U and round its walls
    start = next(c for c in reached.values() if c["parent"] is None)
    assert start["dist"] == 0.0 and len(start["path"]) == 1
    for c in reached.values():
        path = np.array(c["path"])
        np.testing.assert_allclose(path[0], start["center"])
        np.testing.assert_allclose(path[-1], c["center"])
        assert (np.linalg.norm(np.diff(path, axis=0), axis=1) < 1.5).all()      # neighbour to neighbour
        parent = reached.get(tuple(c["parent"] or ()))
        if parent is not None:
            assert c["dist"] > parent["dist"]
    assert (tmp_path / "plan.png").stat().st_size > 5000


def test_eval_cli_writes_metrics(tiny_plan, tmp_path):
    d, _ = tiny_plan
    r = run_script("eval_corrected.py", "--plan", str(d / "plan.json"), "--num-evals", "1", "--out",
                   str(tmp_path / "m.json"), "--figures", str(tmp_path), "--episodes-out", str(tmp_path / "episodes.npz"))
    assert r.returncode == 0, r.stderr
    row = json.loads((tmp_path / "m.json").read_text())["ant_trap"][ec.METHOD]
    for key in ("qd_score", "coverage", "best", "dem", "num_evals", "aggregate", "episode_length", "plan", "ckpt",
                "wall_time_s"):
        assert key in row
    assert 0 < row["coverage"] <= 1 and row["num_evals"] == 1
    assert (tmp_path / "m.md").exists() and (tmp_path / "corrected_archive_ant_trap.png").exists()
    assert "training goal radius" not in r.stderr
    # the episodes written beside the row give the row back
    with np.load(tmp_path / "episodes.npz", allow_pickle=False) as ep:
        episodes = {k: ep[k] for k in ep.files}
    assert episodes["objective"].shape == (row["evaluated_cells"], 1) and episodes["final_xy"].shape[-1] == 2
    again, _, _ = ec.corrected_metrics(load_layout("ant_trap"), [tuple(c) for c in episodes["cells"]], episodes)
    assert again["coverage"] == row["coverage"] and again["dem"] == pytest.approx(row["dem"])


def test_planner_maps_with_several_frames_and_starts_and_the_evaluator_walks_each_cell_in_its_frame(tiny_plan, tmp_path):
    d, ckpt = tiny_plan
    r = run_script("dijkstra_planner.py", "--ckpt", str(ckpt), "--env", "ant_trap", "--probe-steps", "3",
                   "--frames", "r0", "mr90", "--start-seeds", "2", "--route-trials", "2", "--runoff-routes", "2",
                   "--runoff-trials", "1", "--corner-tolerances", "0.25", "0.4",
                   "--out", str(tmp_path / "plan.json"), "--journal", str(tmp_path / "j.journal.jsonl"))
    assert r.returncode == 0, r.stderr
    for name in ("j.r0", "j.mr90", "j.seed1.r0", "j.seed1.mr90"):       # one plan per frame and start
        assert (tmp_path / f"{name}.journal.jsonl").exists()
    plan = json.loads((tmp_path / "plan.json").read_text())
    # each plan walked with each corner tolerance: two candidates per plan
    assert set(plan["frames"]) == {f"{p}~ct{t}" for p in ("r0", "mr90", "r0@seed1", "mr90@seed1") for t in (0.25, 0.4)}
    reached = [c for c in plan["cells"] if c["reached"]]
    assert sum(v["chosen_cells"] for v in plan["frames"].values()) == len(reached) >= 1
    assert {c["frame"] for c in reached} <= {"r0", "mr90"} and {c["start_seed"] for c in reached} <= {0, 1}
    # every reached cell was walked twice in each plan that reached it, the runoff's finalists once
    # more, and each keeps its chosen route's walks
    walks = plan["route_trials"]
    assert walks["trials"] == 2 and walks["episodes"] >= 2 * len(reached)
    assert walks["runoff"]["episodes"] <= 2 * walks["runoff"]["cells"] <= 2 * len(reached)
    assert all(0 <= v["walks_upset"] <= 1 for v in plan["frames"].values())
    for c in reached:
        t = c["route_trials"]
        assert t["walks"] in (2, 3) and 0 <= t["in_cell"] <= t["walks"] and 0 <= t["upset"] <= t["walks"]
        assert 0 <= t["arrival"] <= 250 and t["error"] >= 0
    assert sum(c["route_trials"]["walks"] == 3 for c in reached) == walks["runoff"]["cells"]
    assert [r.frame for r in rf.routes_from_plan(plan)] == [c["frame"] for c in reached]
    assert [r.corner_tolerance for r in rf.routes_from_plan(plan)] == [c["corner_tolerance"] for c in reached]
    assert {c["corner_tolerance"] for c in reached} <= {0.25, 0.4}
    r = run_script("eval_corrected.py", "--plan", str(tmp_path / "plan.json"), "--num-evals", "1", "--out",
                   str(tmp_path / "m.json"), "--figures", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "m.json").read_text())["ant_trap"]
    walked = sum(c["route_trials"]["in_cell"] > 0 for c in reached)
    assert rows[ec.METHOD]["evaluated_cells"] == len(reached)
    assert rows[ec.WALKED_METHOD]["evaluated_cells"] == walked
    assert sum(rows[ec.METHOD]["corner_tolerance"].values()) == len(reached)


def test_each_route_is_walked_through_its_frame():
    from envs.symmetry import frame_named

    class Affine:          # a stand-in policy whose action depends on every input
        preview = False
        w = np.random.default_rng(0).normal(size=(29, 8))

        def act(self, obs, deterministic=True, noise=None):
            return np.tanh(obs @ self.w) + (0 if noise is None else noise)

    obs = np.random.default_rng(1).normal(size=(4, 29))
    frames = np.array(["r0", "mr90", "r0", "r270"])
    out = rf.act_in_frames(Affine(), obs, frames)
    for i, name in enumerate(frames):
        f = frame_named(name)
        np.testing.assert_allclose(out[i], f.action_back(Affine().act(f.obs(obs[i:i + 1])))[0])


def test_eval_warns_of_a_lookahead_beyond_the_training_goal_radius(tiny_plan, tmp_path):
    d, _ = tiny_plan
    r = run_script("eval_corrected.py", "--plan", str(d / "plan.json"), "--num-evals", "1", "--lookahead", "4",
                   "--out", str(tmp_path / "m.json"), "--figures", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "--lookahead 4 m is beyond the policy's training goal radius (3 m)" in r.stderr


@pytest.mark.parametrize("make_args, message", [
    (lambda d: ["eval_corrected.py", "--plan", str(d / "plan.json"), "--env", "ant_maze"], "was made for layout"),
    (lambda d: ["eval_corrected.py", "--plan", str(d / "plan.json"), "--num-evals", "0"], "--num-evals"),
    (lambda d: ["eval_corrected.py", "--plan", str(d / "missing.json")], "does not exist"),
    (lambda d: ["eval_corrected.py", "--plan", str(d / "j.jsonl")], "corrupt"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "nope.safetensors")], "does not exist"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--env", "moon"], "unknown env"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--frames", "r45"], "unknown frame 'r45'"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--route-trials", "2"], "give two frames or more"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--start-seeds", "0"], "--start-seeds must be at least 1"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--frames", "all", "--runoff-routes", "4"],
     "give --route-trials too"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--corner-tolerances", "0.25", "0.4"],
     "give --route-trials too"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--corner-tolerances", "-1"],
     "--corner-tolerances must be"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--hazard-rounds", "1", "--hazard-walks", "0"],
     "--hazard-walks must be at least 1"),
    (lambda d: ["dijkstra_planner.py", "--ckpt", str(d / "p.safetensors"), "--turn-cost", "-1"],
     "--turn-cost must be 0 or more"),
    (lambda d: ["bench/upset_places.py", "--plan", str(d / "plan.json"), "--episodes", str(d / "missing.npz")],
     "is not an eval_corrected.py --episodes-out file"),
])
def test_bad_input_one_line(tiny_plan, make_args, message):
    d, _ = tiny_plan
    r = run_script(*make_args(d))
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().startswith("error:") and len(r.stderr.strip().splitlines()) == 1


def test_follow_route_looks_ahead_on_straight_stretches_and_stops_at_corners():
    # an L-shaped path: east along y = 0, then north along x = 3
    path = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3]], dtype=float)[None]
    last = np.array([6])
    xy = np.array([[0.1, 0.0]])
    wp_i, goal = rf.follow_route(path, np.array([0]), last, xy, pass_radius=0.3, lookahead=2.5)
    assert wp_i[0] == 1                 # (0, 0) is within the success radius: passed
    assert goal[0] == 2                 # farthest waypoint within 2.5 m: (2, 0); (3, 0) is 2.9 m away
    # with a long look-ahead the corner stops it
    _, goal = rf.follow_route(path, np.array([1]), last, xy, pass_radius=0.3, lookahead=10.0)
    assert goal[0] == 3                 # (3, 1) would cut the corner at (3, 0) by more than 0.25 m
    # past the corner the goal runs up the second leg
    _, goal = rf.follow_route(path, np.array([4]), last, np.array([[3.0, 0.2]]), pass_radius=0.3, lookahead=10.0)
    assert goal[0] == 6
    # plain rule: look-ahead equal to the success radius steers at the next waypoint
    _, goal = rf.follow_route(path, np.array([0]), last, xy, pass_radius=0.3, lookahead=0.3)
    assert goal[0] == 1


def test_follow_route_skips_a_zigzag_within_each_envs_corner_tolerance():
    # a path whose second waypoint lies 0.3 m off the straight line from the torso to the third
    path = np.array([[0, 0], [1, 0.3], [2, 0], [3, 0]], dtype=float)[None].repeat(3, 0)
    last, xy, first = np.full(3, 3), np.zeros((3, 2)), np.ones(3, dtype=int)
    _, goal = rf.follow_route(path, first, last, xy, pass_radius=0.3, lookahead=10.0)
    assert (goal == 1).all()            # the default, 0.25 m: the goal waits at the zigzag
    _, goal = rf.follow_route(path, first, last, xy, pass_radius=0.3, lookahead=10.0,
                              corner_tolerance=np.array([0.25, 0.35, 0.2]))
    assert goal.tolist() == [1, 3, 1]   # one tolerance per env: only the second cuts it


def test_routes_leave_out_the_start_cells_centre():
    # the planner probes the start's edges from the reset state, so no route steers at the start
    # cell's centre first; a route to the start cell itself keeps it as its goal
    start, mid, end = [0.47, 0.25], [-0.47, 0.75], [-0.47, 1.25]
    plan = {"cells": [{"index": [0, 16], "reached": True, "path": [start]},
                      {"index": [0, 18], "reached": True, "path": [start, mid, end]},
                      {"index": [9, 9], "reached": False, "path": []}]}
    routes = rf.routes_from_plan(plan)
    assert [r.cell for r in routes] == [(0, 16), (0, 18)]
    np.testing.assert_array_equal(routes[0].waypoints, [start])
    np.testing.assert_array_equal(routes[1].waypoints, [mid, end])


class StillController:
    """Stand-in controller for `evaluate_units`: every ant gets zero actions."""

    def begin(self, sims, units):
        pass

    def act(self, sims, a):
        return np.zeros((len(a), 8))


def test_an_ant_on_its_back_counts_as_flipped_not_fallen():
    class FlipAtStart(StillController):
        def begin(self, sims, units):
            for i in range(len(units)):
                if units[i] == 1:                                   # unit 1 starts on its back
                    sims.bind("qpos")[i, 2:7] = [0.4, 0.0, 1.0, 0.0, 0.0]
                    sims.forward([i])

    layout = load_layout("ant_trap")
    assert torso_up(np.array([1.0, 0, 0, 0])) == pytest.approx(1.0)
    assert torso_up(np.array([0.0, 1, 0, 0])) == pytest.approx(-1.0)      # 180 degrees about x
    res = rf.evaluate_units(FlipAtStart(), layout, np.zeros((2, 2)), 2, success_radius=0.5, progress=False)
    np.testing.assert_array_equal(res["flipped"], [[False, False], [True, True]])
    assert not res["fell"].any()


def test_every_unit_and_evaluation_starts_from_its_own_reset_noise():
    res = rf.evaluate_units(StillController(), load_layout("ant_trap"), np.zeros((3, 2)), 2, success_radius=0.5,
                            progress=False)
    xy = res["final_xy"]                                           # (unit, eval, 2); only the noise moves it
    assert not np.allclose(xy[:, 0], xy[:, 1])                     # evaluations differ
    assert not np.allclose(xy[0], xy[1]) and not np.allclose(xy[0], xy[2])     # and so do units


def test_compare_episodes_finds_the_cells_arrived_in_one_evaluation_only(tmp_path):
    layout = load_layout("ant_trap")
    cells = [(3, 4), (20, 5), (20, 25)]
    targets = np.array([layout.cell_center(c) for c in cells])

    def episodes(arrived_rows):            # 2 episodes per cell; a row that arrives ends at the centre
        res = {"objective": np.zeros((3, 2)), "final_xy": np.repeat(targets[:, None] + 3.0, 2, axis=1),
               "fell": np.zeros((3, 2), bool), "flipped": np.zeros((3, 2), bool), "arrival": np.full((3, 2), -1)}
        for u in arrived_rows:
            res["final_xy"][u], res["arrival"][u] = targets[u], 40
        res["fell"][2] = 2 not in arrived_rows
        return res

    for name, rows in (("a", [0, 1, 2]), ("b", [0])):
        ec.save_episodes(tmp_path / f"{name}.npz", cells, targets, episodes(rows))
    r = run_script("bench/compare_episodes.py", "--episodes", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"),
                   "--figure", str(tmp_path / "c.png"))
    assert r.returncode == 0, r.stderr
    start_row = int(layout.cell_of(layout.start)[1])
    below = sum(c[1] < start_row for c in cells[1:])
    assert f"arrived in A only: 2 cells ({below} below" in r.stdout and "upset in 50.0%" in r.stdout
    assert "arrived in B only: 0 cells" in r.stdout and (tmp_path / "c.png").exists()
    assert "mean arrival step there (never: 250): A 40, B 250" in r.stdout   # the two cells only A arrived at
    for name, frame in (("a", "r0"), ("b", "r90")):      # B walks the same straight routes in another frame
        (tmp_path / f"{name}.json").write_text(json.dumps({"env": "ant_trap", "ckpt": "p", "layout": layout.to_dict(),
            "cells": [{"index": list(c), "reached": True, "frame": frame,
                       "path": [list(layout.start), layout.cell_center(c).tolist()]} for c in cells]}))
    r = run_script("bench/compare_episodes.py", "--episodes", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"),
                   "--plans", str(tmp_path / "a.json"), str(tmp_path / "b.json"))
    length = np.mean([np.linalg.norm(targets[u] - layout.start) for u in (1, 2)])
    assert r.returncode == 0, r.stderr
    assert f"routes A {length:.2f} m, B {length:.2f} m on average; 2 walked in another frame, 0 on other" in r.stdout
    # every route differs (its frame): A's episodes all ended inside, B's in cell 0 only, and cell 2's went down
    assert "other route: 3 cells; episodes ended inside A 100.0%, B 33.3%; upset A 0.0%, B 33.3%" in r.stdout
    assert "same route:" not in r.stdout
    r = run_script("bench/compare_episodes.py", "--episodes", str(tmp_path / "a.npz"), str(tmp_path / "missing.npz"))
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr


def test_episode_metrics_of_the_first_evaluations_are_those_of_a_shorter_run(tmp_path):
    from bench.episode_metrics import episode_metrics, eval_counts
    layout = load_layout("ant_trap")
    cells = [(3, 4), (20, 5)]
    targets = np.array([layout.cell_center(c) for c in cells])
    # 3 episodes per cell: the first ends on its centre and arrives at step 30, the others 1 m off, upset
    res = {"objective": np.zeros((2, 3)), "final_xy": np.repeat(targets[:, None] + [1.0, 0.0], 3, axis=1),
           "fell": np.ones((2, 3), bool), "flipped": np.zeros((2, 3), bool), "arrival": np.full((2, 3), -1)}
    res["final_xy"][:, 0], res["fell"][:, 0], res["arrival"][:, 0] = targets, False, 30
    ec.save_episodes(tmp_path / "a.npz", cells, targets, res)
    first = episode_metrics(dict(np.load(tmp_path / "a.npz")), layout, first_evals=1)
    every = episode_metrics(dict(np.load(tmp_path / "a.npz")), layout)
    assert (first["evals"], first["upsets"], first["dem"], first["median_arrival_step"]) == (1, 0, 0.0, 30.0)
    assert (every["evals"], every["upsets"], every["median_arrival_step"]) == (3, 4, 30.0)
    assert every["dem"] == pytest.approx(2 / 3) and first["filled_cells"] == 2
    r = run_script("bench/episode_metrics.py", "--episodes", str(tmp_path / "a.npz"), "--first-evals", "1")
    assert r.returncode == 0 and "(1 evals): coverage" in r.stdout and "upsets 0 (0.00%)" in r.stdout, r.stderr
    r = run_script("bench/episode_metrics.py", "--episodes", str(tmp_path / "a.npz"), "--first-evals", "4")
    assert r.returncode == 2 and "--first-evals must be within 1..3" in r.stderr and "Traceback" not in r.stderr
    # the median of a cell's 3 end points is one of the two 1 m off: the DEM, a mean of distances, stays
    median = episode_metrics(dict(np.load(tmp_path / "a.npz")), layout, aggregate="median")
    assert median["dem"] == pytest.approx(every["dem"]) and median["filled_cells"] == 2
    assert eval_counts(3) == [1, 2, 3] and eval_counts(50) == [1, 2, 3, 5, 10, 20, 30, 40, 50]
    r = run_script("bench/episode_metrics.py", "--episodes", str(tmp_path / "a.npz"), "--figure", str(tmp_path / "k.png"))
    assert r.returncode == 0, r.stderr
    # 4 upset episodes in both cells; without them each cell keeps its first episode, on its centre
    assert "upsets 4 (66.67%) in 2 cells" in r.stdout and "upset episodes: coverage 0.20% (2), DEM 0.000" in r.stdout
    # at K = 1 both cells hold their first episode, on its centre: 2 of 1024 cells, DEM 0
    assert "  mean   1: 0.20% / 0.000, 2: 0.20% / 0.500, 3: 0.20% / 0.667" in r.stdout, r.stdout
    assert (tmp_path / "k.png").stat().st_size > 1000


def test_upset_places_charges_each_upset_to_the_metres_walked_on_its_kind_of_leg():
    from bench.upset_places import STEP, upset_places
    from envs.layout import layout_from_dict
    layout = layout_from_dict({
        "name": "open", "walls": [], "start": [0.5, 0.5], "bounds": {"low": [0, 0], "high": [10, 10]},
        "resolution": [10, 10], "episode_length": 100, "task_reward": {"kind": "forward_velocity"},
        "reward_offset": 0.0})
    plan = {"layout": layout.to_dict(), "cells": [
        {"index": [5, 0], "reached": True, "path": [[0.5, 0.5], [5.5, 0.5]]},        # 5 m along the x axis
        {"index": [4, 4], "reached": True, "path": [[0.5, 0.5], [4.5, 4.5]]}]}       # 5.66 m on the diagonal
    ep = {"cells": np.array([[5, 0], [4, 4]]), "arrival": np.array([[10, 10], [-1, 30]]),
          "fell": np.zeros((2, 2), bool), "flipped": np.array([[False, False], [True, True]]),
          "final_xy": np.array([[[5.5, 0.5], [5.5, 0.5]], [[2.5, 2.5], [4.5, 4.5]]])}
    res = upset_places(layout, plan, ep, turn_degrees=30.0)
    assert res["upset_before_arrival"] == 1 and res["upset_after_arrival"] == 1    # the second flipped holding
    axis, _, diagonal = res["tables"]["axis"]
    assert axis["upsets"] == 0 and axis["km"] * 1000 == pytest.approx(2 * 5.0, abs=2 * STEP)
    # the arrived walk's whole 5.66 m and the upset one's 2.83 m, to where it turned over
    assert diagonal["upsets"] == 1 and diagonal["km"] * 1000 == pytest.approx(1.5 * np.hypot(4, 4), abs=2 * STEP)
    assert res["tables"]["turn"][-1]["km"] == pytest.approx(res["km_walked"], abs=1e-9)     # no turns at all
    np.testing.assert_allclose(res["points"], [[2.5, 2.5]], atol=STEP)
    assert res["arrival_step_median"] == 10                 # of the arrival steps 10, 10 and 30
    assert res["route_speed_median"] == pytest.approx(5.0 / (10 * 0.05), abs=2 * STEP)
    with pytest.raises(UserError, match="no route in the plan"):
        upset_places(layout, {**plan, "cells": plan["cells"][:1]}, ep, turn_degrees=30.0)


def test_turn_stability_charges_an_upset_to_the_turn_beside_it_or_else_to_its_leg():
    from bench.turn_stability import staircase
    from bench.upset_places import tally
    wps = staircase(0, 1, leg=4.0, legs=2, spacing=1.0)           # east 4 m, then left: north 4 m
    np.testing.assert_allclose(wps[[0, 3, 4, -1]], [[1, 0], [4, 0], [4, 1], [4, 4]])
    passes, turn_upsets, metres, leg_upsets = np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(4), np.zeros(4)
    # arrived; turned over 0.5 m past the corner (the turn's); turned over 0.5 m out (the east leg's)
    tally(np.zeros(2), wps, np.array([True, False, False]), np.array([False, True, True]),
          np.array([[4.0, 4.0], [4.0, 0.5], [0.5, 0.0]]), 1.0, passes, turn_upsets, metres, leg_upsets)
    assert passes[0, 0] == 2 and passes.sum() == 2 and turn_upsets[0, 0] == 1 and turn_upsets.sum() == 1
    assert leg_upsets.tolist() == [1, 0, 0, 0]
    # outside the turn's window: 3 m east in two walks, 0.5 m in the third, 3 m north in the arrived one
    np.testing.assert_allclose(metres, [6.5, 3.0, 0, 0], atol=1e-9)


def test_dem_parts_split_the_dem_by_how_the_episodes_ended():
    from bench.upset_places import dem_parts
    ep = {"targets": np.array([[0.0, 0.0], [10.0, 0.0]]), "arrival": np.array([[5, -1, -1], [-1, 7, -1]]),
          "fell": np.array([[False, False, False], [True, False, False]]),
          "flipped": np.array([[False, False, False], [False, True, False]]),
          "final_xy": np.array([[[0.1, 0.0], [3.0, 0.0], [0.5, 0.0]], [[4.0, 0.0], [10.0, 2.0], [7.0, 0.0]]])}
    parts = {p["kind"]: p for p in dem_parts(ep)}
    # errors: 0.1 arrived; 3.0 and 3.0 stood still short (over 1 m); 0.5 short within 1 m; 6.0 fell; 2.0 flipped after arriving
    assert parts["upset before arriving"]["dem_part"] == pytest.approx(6.0 / 6)
    assert parts["upset after arriving"]["mean_error"] == pytest.approx(2.0)
    assert parts["upright, never arrived, over 1 m off"]["share"] == pytest.approx(2 / 6)
    assert parts["upright, never arrived, over 1 m off"]["dem_part"] == pytest.approx(6.0 / 6)
    assert parts["upright, never arrived, within 1 m"]["mean_error"] == pytest.approx(0.5)
    assert parts["arrived, upright"]["share"] == pytest.approx(1 / 6)
    assert sum(p["dem_part"] for p in parts.values()) == pytest.approx(np.mean([0.1, 3.0, 0.5, 6.0, 2.0, 3.0]))


def test_upset_places_cli_prints_its_tables_and_stops_quietly_on_a_closed_pipe(tmp_path):
    layout = load_layout("ant_trap")
    cell = (20, 16)
    path = [list(layout.start), layout.cell_center(cell).tolist()]
    (tmp_path / "plan.json").write_text(json.dumps({"env": "ant_trap", "ckpt": "p", "layout": layout.to_dict(), "cells": [
        {"index": list(cell), "reached": True, "path": path}]}))
    ec.save_episodes(tmp_path / "e.npz", [cell], layout.cell_center(cell)[None], {
        "objective": np.zeros((1, 2)), "final_xy": np.array([[path[1], [5.0, 0.5]]]), "fell": np.array([[False, True]]),
        "flipped": np.zeros((1, 2), bool), "arrival": np.array([[100, -1]])})
    cmd = [sys.executable, "bench/upset_places.py", "--plan", str(tmp_path / "plan.json"), "--episodes",
           str(tmp_path / "e.npz"), "--figure", str(tmp_path / "u.png")]
    r = run_script(*cmd[1:])
    assert r.returncode == 0, r.stderr
    assert "upset before arriving: 1" in r.stdout and (tmp_path / "u.png").exists()
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    p.stdout.close()                    # the reader is gone before the first line (`| head -0`)
    err = p.stderr.read()
    assert p.wait(timeout=120) == 141 and "Traceback" not in err


def test_dem_frontier_rescores_a_saved_evaluation_and_its_first_row_is_the_table(tmp_path):
    """The shipped trap plan's committed 50-evaluation episodes, scored by `bench/dem_frontier.py --episodes`:
    no simulation, and the every-cell row is the table's row; the episodes of another plan (the maze's) are refused."""
    episodes = "results/corrected_episodes_ant_trap.npz"
    r = run_script("bench/dem_frontier.py", "--plan", "results/plan_ant_trap.json", "--episodes", episodes,
                   "--out", str(tmp_path / "f.json"))
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "f.json").read_text())
    table = json.loads((ROOT / "results/corrected_metrics.json").read_text())["ant_trap"][ec.METHOD]
    rows = {row["subset"]: row for row in out["rows"]}
    every = rows["every mapped cell (the table's row)"]
    assert every["coverage"] == table["coverage"] and every["dem"] == pytest.approx(table["dem"])
    assert out["num_evals"] == 50 and out["episodes"] == episodes
    # fewer cells, each walked in by the planner more often: the DEM falls
    kept = [rows[k] for k in ("walks ended inside at least once (walked cells)", "walks ended inside >= 100%")]
    assert every["evaluated_cells"] > kept[0]["evaluated_cells"] > kept[1]["evaluated_cells"]
    assert every["dem"] > kept[0]["dem"] > kept[1]["dem"]
    assert (tmp_path / "f.png").stat().st_size > 1000
    r = run_script("bench/dem_frontier.py", "--plan", "results/plan_ant_trap.json", "--episodes",
                   "results/corrected_episodes_ant_maze.npz", "--out", str(tmp_path / "g.json"))
    assert r.returncode != 0 and "Traceback" not in r.stderr and "reached cells of" in r.stderr


def test_a_plan_of_the_papers_rule_is_its_own_row_with_its_seed(tmp_path):
    """A plan made with `--recipe paper` or `paper_episode` is scored into a row of its own (and files of
    its own), beside the full recipe's; every row records the evaluator's seed and env steps."""
    plan = json.loads((ROOT / "results/plan_ant_trap.json").read_text())
    for recipe, tag in (("paper", "ant_trap_paper"), ("paper_episode", "ant_trap_paper_episode"), ("trap", "ant_trap")):
        (tmp_path / f"{recipe}.json").write_text(json.dumps(dict(plan, recipe=recipe)))
        method = ec.plan_units(ec.parse_args(["--plan", str(tmp_path / f"{recipe}.json")]))[0]
        assert ec.row_tag(load_layout("ant_trap"), method) == tag
        assert (method == ec.METHOD) == (recipe == "trap")
    row = {"num_evals": 1, "aggregate": "mean", "evaluated_cells": 1, "episode_length": 250, "plan": "p", "ckpt": "c",
           "wall_time_s": 1.0, "seed": 100, "env_steps": 2_500_000, "qd_score": 1.0, "coverage": 0.1, "best": 1.0,
           "dem": 0.5}
    ec.write_table({"ant_trap": {ec.PAPER_RULE_METHODS["paper"][0]: row}}, tmp_path / "t.md")
    text = (tmp_path / "t.md").read_text()
    assert "| GCRL + Dijkstra, paper's rule (ours, MuJoCo) |" in text and "evaluator seed 100, 2.5M env steps" in text


@pytest.mark.parametrize("route_actions", ["mean", "sample"])
def test_a_block_stepped_in_two_parts_in_turn_equals_one_part(route_actions):
    """`route_following._run_block` steps its episodes in two parts that take turns (one's physics runs
    while the policy acts for the other): every result equals stepping all of them at once, with falls,
    arrivals and sampled actions among them."""
    import route_following as rf
    layout = load_layout("ant_trap")
    agent, _ = load_policy("results/policy.safetensors")
    agent.actor_logstd.data[:] = 0.0           # samples of std 1: some ants fall, the rest arrive
    cells = [(0, 16), (1, 16), (2, 16), (1, 17), (2, 15), (3, 16)]
    routes = [rf.Route(c, np.array([layout.start, layout.cell_center(c)])) for c in cells]
    ctl = rf.RouteController(agent, routes, 0.5, 2.0, route_actions)
    targets = np.array([r.waypoints[-1] for r in routes])
    job = rf.EpisodeJob(ctl, layout, targets, 0.5, 3, 18)
    chunk = [(u, k) for u in range(len(routes)) for k in range(3)]
    one, two = ({}, {})
    for parts, out in ((1, one), (2, two)):
        sims = job.make_sims(1)
        with rf.one_torch_thread():           # as run_block runs it
            out.update(rf._run_block(job, sims, chunk, parts=parts))
        sims.close()
    assert (one["arrival"] >= 0).any() and (route_actions == "mean" or one["fell"].any())
    for key in one:
        np.testing.assert_array_equal(np.asarray(one[key]), np.asarray(two[key]), err_msg=key)


def test_row_files_are_named_without_spaces_or_brackets():
    layout = load_layout("ant_trap")
    names = {m: ec.row_tag(layout, m) for m in ("MAP-Elites", "PGA-ME", "DCG-ME (Archive)", "DCG-ME (Policy)", "QDPG")}
    assert names == {"MAP-Elites": "ant_trap_map_elites", "PGA-ME": "ant_trap_pga_me",
                     "DCG-ME (Archive)": "ant_trap_dcg_me_archive", "DCG-ME (Policy)": "ant_trap_dcg_me_policy",
                     "QDPG": "ant_trap_qdpg"}
