"""Named recipes against the flag lists they replace: each recipe parses to the same settings as
its flags, and plans on a reduced AntTrap what those flags planned before the recipes existed
(tests/golden/, each plan beside the command that made it). The paper's recipe, run on a stand-in
graph, gives networkx's shortest paths, and the evaluator follows its plans waypoint by waypoint."""
import json
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

import dijkstra_planner as dp
import eval_corrected as ec
from planner.edge_costs import EdgeCosts
from planner.recipes import RECIPES
from route_following import FOLLOW_RULES
from test_planner import StraightLineRunner, small_layout, truth_graph, uneven
from helpers import ROOT

GOLDEN = ROOT / "tests" / "golden"
COMPARED = ("index", "dist", "parent", "path", "frame", "corner_tolerance", "start_seed", "route_trials")
# the flags `make reproduce` passed before the recipes, and the paper's rule as issues 52 and 53 give it
FLAGS = {
    "trap": ["--frames", "all", "--start-seeds", "3", "--corner-tolerances", "0.25", "0.4", "--route-trials", "2",
             "--runoff-routes", "6", "--hazard-rounds", "1"],
    "maze": ["--off-axis-cost", "1", "--turn-cost", "1", "--hazard-rounds", "1"],
    "paper": ["--mode", "exact", "--trials", "1", "--min-successes", "1", "--edge-speed", "0", "--contact-cost", "0"],
    "default": [],
}
# each golden plan made again with a recipe; the reductions of its command (layout, probe length,
# for the trap two frames and two starts) given as flags that override the recipe
AGAIN = {
    "paper": ["--recipe", "paper"],
    "plain": ["--recipe", "paper", "--mode", "async"],
    "maze": ["--recipe", "maze"],
    "trap": ["--recipe", "trap", "--frames", "r0", "mr90", "--start-seeds", "2"],
}
REDUCED = ["--env", "tests/golden/ant_trap_small.json", "--probe-steps", "50"]


def settings(args: dp.Args) -> dict:
    return {k: v for k, v in asdict(args).items() if k != "recipe"}


@pytest.mark.parametrize("name", sorted(FLAGS))
def test_each_recipe_sets_what_its_flags_set(name):
    assert settings(dp.parse_args(["--recipe", name])) == settings(dp.parse_args(FLAGS[name]))
    assert dp.parse_args(["--recipe", name]).recipe == name
    assert settings(dp.parse_args(FLAGS["default"])) == settings(dp.Args())


def test_a_flag_overrides_its_recipe():
    args = dp.parse_args(["--recipe", "paper", "--trials", "3", "--frames", "all"])
    assert (args.mode, args.edge_speed, args.trials, args.frames) == ("exact", 0.0, 3, ("all",))
    assert dp.parse_args(["--recipe=trap"]).start_seeds == 3


@pytest.mark.parametrize("name", sorted(AGAIN))
def test_the_golden_commands_are_the_recipes_with_reductions(name):
    command = json.loads((GOLDEN / f"plan_{name}.command.json").read_text())["command"][2:]
    cut = command.index("--out")
    assert settings(dp.parse_args(command[:cut])) == settings(dp.parse_args(REDUCED + AGAIN[name]))


@pytest.mark.parametrize("name", ["paper", "plain", "maze", "trap"])
def test_recipes_plan_what_their_flags_planned(name, tmp_path):
    """The trap's recipe takes about a minute on 2 cores: 8 plans, 1,250 walks."""
    out = tmp_path / "plan.json"
    r = subprocess.run([sys.executable, "dijkstra_planner.py", *REDUCED, *AGAIN[name], "--out", str(out),
                        "--journal", str(tmp_path / "plan.journal.jsonl")],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    plan, golden = json.loads(out.read_text()), json.loads((GOLDEN / f"plan_{name}.json").read_text())
    cells = [{k: c[k] for k in COMPARED if k in c} for c in plan["cells"] if c["reached"]]
    assert len(cells) == golden["reached_cells"] == plan["reached_cells"]
    for ours, theirs in zip(cells, golden["cells"]):
        assert ours == theirs, ours["index"]
    assert (plan["probes"], plan["env_steps"]) == (golden["probes"], golden["env_steps"])
    assert plan["recipe"] == AGAIN[name][1] and plan["follow"] == RECIPES[AGAIN[name][1]].follow
    if name == "paper":     # the evaluator hands the paper's plan's waypoints one by one
        _, _, controller, _, _, radius, source, _ = ec.plan_units(ec.parse_args(["--plan", str(out)]))
        assert controller.lookahead == controller.pass_radius == radius == 0.3
        assert (controller.route_actions, controller.stall_steps, source["follow"]) == ("mean", 0, "paper")


def test_the_paper_recipe_gives_networkx_shortest_paths():
    """Exact Dijkstra with the paper's edge cost (the length), its edges probed by a stand-in that
    succeeds where the straight segment keeps clear of the wall, on a 6 x 6 grid."""
    layout, paper = small_layout(), RECIPES["paper"]
    costs = EdgeCosts(layout, edge_speed=paper.edge_speed, contact_cost=paper.contact_cost,
                      off_axis_cost=paper.off_axis_cost, turn_cost=paper.turn_cost)
    runner = StraightLineRunner(layout, steps=uneven, trials=paper.trials, min_successes=paper.min_successes)
    res = dp.plan(layout, runner, np.zeros(2), costs=costs, mode=paper.mode, progress=False)
    graph = truth_graph(layout)
    lengths, paths = nx.single_source_dijkstra(graph, (0, 0))
    reached = {(int(i), int(j)) for i, j in zip(*np.nonzero(np.isfinite(res["dist"])))}
    assert reached == set(lengths)
    for cell, d in lengths.items():
        assert res["dist"][cell] == pytest.approx(d, abs=1e-9), cell
        ours = [tuple(int(v) for v in layout.cell_of(xy)) for xy in dp.tree_path(layout, res, cell)]
        assert ours[0] == (0, 0) and ours[-1] == cell
        # a shortest path of networkx's graph, edge by edge (ties may pick another of equal length)
        assert sum(graph.edges[a, b]["weight"] for a, b in zip(ours, ours[1:])) == pytest.approx(d, abs=1e-9)
    assert runner.calls == res["probes"]          # one trial per probe


def test_the_evaluator_follows_by_the_plans_recipe_unless_told(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"follow": "maze"}))
    maze, paper = FOLLOW_RULES["maze"], FOLLOW_RULES["paper"]
    args = ec.parse_args(["--plan", str(plan)])
    assert (args.stall_steps, args.hold_clearance, args.lookahead) == (maze.stall_steps, maze.hold_clearance,
                                                                       maze.lookahead)
    told = ec.parse_args(["--plan", str(plan), "--recipe", "paper", "--stall-steps", "10"])
    assert (told.lookahead, told.pass_radius, told.stall_steps, told.hold_clearance) == (None, None, 10, None)
    assert paper.lookahead is None and paper.stall_steps == 0 and paper.hold_clearance is None
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"cells": []}))           # a plan from before the recipes: today's defaults
    assert replace(ec.parse_args(["--plan", str(old)]), plan=ec.Args.plan) == ec.Args()


def test_a_plan_made_before_the_recipes_is_followed_by_todays_defaults_or_the_recipe_named():
    """results/plan_ant_trap.json records options since removed (--frame-risk, --route-score, ...) and no
    recipe: the evaluator loads it and follows it as before; the maze plan with --recipe maze as
    `make reproduce` evaluates it."""
    trap = str(ROOT / "results" / "plan_ant_trap.json")
    assert "frame_risk" in json.loads(Path(trap).read_text())["args"]
    _, _, controller, cells, _, _, source, _ = ec.plan_units(ec.parse_args(["--plan", trap]))
    assert (controller.lookahead, controller.pass_radius, controller.stall_steps) == (2.0, 0.5, 0)
    assert source["follow"] == "default" and len(cells) > 900
    maze = str(ROOT / "results" / "plan_ant_maze.json")
    _, _, controller, _, _, _, source, _ = ec.plan_units(ec.parse_args(["--plan", maze, "--recipe", "maze"]))
    assert controller.stall_steps == 40 and "hold_clearance" not in source      # no recipe reads the wall map
    _, _, _, _, _, _, source, _ = ec.plan_units(ec.parse_args(["--plan", maze, "--recipe", "maze", "--hold-clearance", "0.75"]))
    assert source["hold_clearance"] == 0.75 and source["held_off_walls"] > 0


def test_paper_episode_keeps_the_cells_whose_path_fits_the_episode():
    """The other reading of the paper's rule: a cell is kept only if its path's probes took no more
    steps in all than the episode. Its steps are the sum of its tree path's probe lengths."""
    from planner.probes import Probe
    layout = small_layout()
    res = dp.plan(layout, StraightLineRunner(layout, steps=uneven), np.zeros(2),
                  costs=EdgeCosts(layout, edge_speed=0.0, contact_cost=0.0), mode="exact", progress=False)
    reached = {(int(i), int(j)) for i, j in zip(*np.nonzero(np.isfinite(res["dist"])))}
    for cell in reached:
        path = [tuple(int(v) for v in layout.cell_of(xy)) for xy in dp.tree_path(layout, res, cell)]
        assert res["steps"][cell] == sum(uneven(Probe(a, b)) for a, b in zip(path, path[1:])), cell
    limit = float(np.median([res["steps"][c] for c in reached]))
    cells = dp.plan_to_json(layout, res, max_steps=limit)
    kept = {tuple(c["index"]) for c in cells if c["reached"]}
    assert kept == {c for c in reached if res["steps"][c] <= limit} and 0 < len(kept) < len(reached)
    assert {tuple(c["index"]) for c in dp.plan_to_json(layout, res) if c["reached"]} == reached
    assert all(c["path_steps"] == res["steps"][tuple(c["index"])] for c in cells if c["reached"])
    episode, paper = dp.parse_args(["--recipe", "paper_episode"]), dp.parse_args(["--recipe", "paper"])
    assert settings(episode) == dict(settings(paper), within_episode=True) and not paper.within_episode
    assert RECIPES["paper_episode"].follow == "paper"
