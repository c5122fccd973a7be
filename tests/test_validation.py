"""The input checks (envs/validation.py and the loaders built on it): random and mutated layouts,
maps, plans and options either load into something valid or raise UserError, never anything else;
every committed layout, map, plan and archive still loads; and on the command line each kind of bad
input is one line on stderr and exit status 2, before any simulation starts."""
import copy
import dataclasses
import functools
import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs import UserError, load_layout
from envs.ascii_maze import parse_map
from envs.layout import LAYOUT_DIR, MAX_ARCHIVE_CELLS, Layout, layout_from_dict
from envs.plans import FRAME_NAMES, check_plan, read_plan
from envs.validation import OPTION_RANGES, Range, check_args, numeric_options, refuse_overwrite
from helpers import ROOT

SETTINGS = settings(max_examples=150, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
TRAP_PLAN = ROOT / "results" / "plan_ant_trap.json"

# --- random and mutated documents --------------------------------------------------------------
numbers = st.one_of(st.floats(-50, 50), st.integers(-50, 50), st.integers(-10**12, 10**12),
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0, -1, 1, 0.5, 1e6, 1e308, 2**63, 10**100]))
json_values = st.recursive(st.none() | st.booleans() | numbers | st.text(max_size=4),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                                       max_size=3),
                           max_leaves=6)


def mutate(data, doc, edits: int = 3):
    """A deep copy of the JSON document `doc` with 1..`edits` random edits: a value somewhere (mostly
    deep inside) replaced by a number or any JSON value, or a key deleted."""
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, edits))):
        parent, key, node = None, None, doc
        while isinstance(node, (dict, list)) and node and (parent is None or data.draw(st.integers(0, 4)) > 0):
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            parent, key = node, data.draw(st.sampled_from(keys))
            node = parent[key]
        if parent is None:
            return data.draw(json_values)
        action = data.draw(st.sampled_from(["number", "any", "delete"]))
        if action == "delete" and isinstance(parent, dict):
            del parent[key]
        elif action == "number" or isinstance(node, (int, float)):
            parent[key] = data.draw(numbers)
        else:
            parent[key] = data.draw(json_values)
    return doc


def committed_layouts() -> list[Path]:
    return sorted(LAYOUT_DIR.glob("*.json")) + sorted(LAYOUT_DIR.glob("*.txt"))


def committed_plans() -> list[Path]:
    return sorted((ROOT / "results").glob("**/plan_*.json"))


@functools.cache
def _small_plan() -> str:
    plan = json.loads(TRAP_PLAN.read_text())
    reached = [c for c in plan["cells"] if c["reached"]]
    other = [c for c in plan["cells"] if not c["reached"]]
    return json.dumps({k: plan[k] for k in ("env", "layout", "ckpt", "success_radius")} | {"cells": reached[:4] + other[:2]})


def small_plan() -> dict:
    """The shipped trap plan cut to six cells (reached and not): mutations then hit cells often."""
    return json.loads(_small_plan())


def assert_valid_layout(layout: Layout) -> None:
    """What every tool may rely on in a loaded layout."""
    numbers_ = [*layout.start, *layout.low, *layout.high, *layout.healthy_z, layout.reward_offset,
                layout.success_radius, *(layout.target or ())]
    for w in layout.walls:
        numbers_ += [*w.start, *w.end, w.radius]
    for b in layout.boxes:
        numbers_ += [*b.center, *b.half_size, b.height]
    assert all(math.isfinite(x) for x in numbers_)
    assert layout.low[0] < layout.high[0] and layout.low[1] < layout.high[1]
    assert 1 <= layout.resolution[0] * layout.resolution[1] <= MAX_ARCHIVE_CELLS
    assert layout.episode_length >= 1 and layout.success_radius > 0
    assert all(w.radius > 0 for w in layout.walls) and all(min(b.half_size) > 0 for b in layout.boxes)
    for point in (layout.start, layout.target):
        if point is not None:
            assert all(layout.low[i] <= point[i] <= layout.high[i] for i in range(2))
    assert layout_from_dict(layout.to_dict()) == layout      # it writes back what it read


# --- every committed input still loads -----------------------------------------------------------
@pytest.mark.parametrize("path", committed_layouts(), ids=lambda p: p.name)
def test_every_committed_layout_and_map_loads(path):
    assert_valid_layout(load_layout(path))
    assert load_layout(path.stem) == load_layout(path)


def test_every_committed_plan_and_archive_loads():
    plans = committed_plans()
    assert TRAP_PLAN in plans and len(plans) >= 2
    for path in plans:
        plan = read_plan(str(path))
        assert_valid_layout(layout_from_dict(plan["layout"]))
    from baselines.elites import load_archive
    archives = sorted((ROOT / "results" / "baselines").glob("*/archive.safetensors"))
    for path in archives:
        tensors, meta = load_archive(path)
        assert len(tensors["cells"]) == len(tensors["solutions"])


# --- layouts -------------------------------------------------------------------------------------
@SETTINGS
@given(data=st.data(), name=st.sampled_from(["ant_trap", "ant_maze", "ant_walls"]))
def test_a_mutated_layout_loads_valid_or_raises_user_error(data, name):
    doc = mutate(data, json.loads((LAYOUT_DIR / f"{name}.json").read_text()))
    try:
        layout = layout_from_dict(doc, "mutated.json")
    except UserError as e:
        assert "mutated.json" in str(e) and "\n" not in str(e)
        return
    assert_valid_layout(layout)


def test_a_layout_is_refused_where_it_is_inconsistent_or_absurd():
    trap = load_layout("ant_trap").to_dict()
    cases = {
        "start inside a wall": ({**trap, "start": [5.0, 0.0]}, "start (5.0, 0.0) lies inside walls[0]"),
        "target inside a box": ({**trap, "boxes": [{"center": [10, 0], "half_size": [1, 1], "height": 1}],
                                 "task_reward": {"kind": "distance_to_target", "target": [10.5, 0]}},
                                "'target' (10.5, 0.0) lies inside boxes[0]"),
        "target outside": ({**trap, "task_reward": {"kind": "distance_to_target", "target": [99, 0]}},
                           "lies outside the archive bounds"),
        "absurd resolution": ({**trap, "resolution": [200000, 200000]}, "at most 10,000"),
        "huge coordinate": ({**trap, "bounds": {"low": [0, -8], "high": [1e300, 8]}}, "'high' must be within"),
        "nan radius": ({**trap, "walls": [{"from": [5, -2], "to": [5, 2], "radius": float("nan")}]}, "'radius'"),
        "long episodes": ({**trap, "episode_length": 10**9}, "'episode_length' must be a positive integer"),
        "bad healthy_z": ({**trap, "healthy_z": [1.0, 0.2]}, "'healthy_z' must be [z_min, z_max]"),
        "name not text": ({**trap, "name": ["ant"]}, "'name' must be a string"),
    }
    for what, (doc, message) in cases.items():
        with pytest.raises(UserError) as err:
            layout_from_dict(doc, "edited.json")
        assert message in str(err.value) and "edited.json" in str(err.value), what


@SETTINGS
@given(raw=st.binary(max_size=64) | st.text(max_size=64).map(str.encode), suffix=st.sampled_from([".json", ".txt"]))
def test_any_file_given_as_a_layout_loads_or_raises_user_error(tmp_path_factory, raw, suffix):
    path = tmp_path_factory.mktemp("raw", numbered=True) / f"input{suffix}"
    path.write_bytes(raw)
    try:
        assert_valid_layout(load_layout(path))
    except UserError as e:
        assert path.name in str(e) and "\n" not in str(e)


# --- ASCII maps ----------------------------------------------------------------------------------
headers = st.one_of(st.none(), st.floats(0.5, 8).map(str), numbers.map(str), st.text(max_size=6),
                    st.sampled_from(["-4", "0", "nan", "1.2.3", "inf"]))


@st.composite
def maps(draw):
    rows = draw(st.integers(1, 7))
    width = draw(st.integers(1, 7))
    grid = [[draw(st.sampled_from("0001")) for _ in range(width)] for _ in range(rows)]
    marks = "S" * draw(st.sampled_from([1, 1, 1, 0, 2])) + "G" * draw(st.sampled_from([0, 1, 1, 2]))
    for mark in marks:
        grid[draw(st.integers(0, rows - 1))][draw(st.integers(0, width - 1))] = mark
    lines = ["".join(r) for r in grid]
    if draw(st.integers(0, 3)) == 0:                            # a stray character or a ragged row
        k = draw(st.integers(0, rows - 1))
        lines[k] = lines[k] + draw(st.sampled_from(["", "0", "x", " ", ","]))
    header = draw(headers)
    if header is not None:
        lines.insert(0, f"# {draw(st.sampled_from(['cell_size', 'CELL_SIZE', 'cell_size ']))}: {header}")
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), "# a comment: 4")
    return "\n".join(lines) + "\n"


@SETTINGS
@given(text=maps())
def test_a_random_map_loads_valid_or_raises_user_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("map", numbered=True) / "random.txt"
    path.write_text(text)
    try:
        layout = load_layout(path)
    except UserError as e:
        assert "random.txt" in str(e) and "\n" not in str(e)
        return
    assert_valid_layout(layout)
    rows, s = parse_map(text)
    # the start is the centre of the S block, on free floor
    i = next(k for k, r in enumerate(rows) if "S" in r)
    assert layout.start == ((rows[i].index("S") + 0.5) * s, (len(rows) - 1 - i + 0.5) * s)
    assert s > 0


@pytest.mark.parametrize("header", ["# cell_size: -4", "# cell_size: 0", "# cell_size: nan", "# cell_size: 1.2.3",
                                    "# cell_size: four", "# cell_size: 1e400", "#cell_size:-4"])
def test_a_map_header_with_a_bad_cell_size_is_refused_not_taken_for_a_comment(tmp_path, header):
    path = tmp_path / "m.txt"
    path.write_text(header + "\n111\n1S1\n101\n111\n")
    with pytest.raises(UserError, match=r"m.txt: line 1: cell_size must be a number of metres"):
        load_layout(path)
    # a comment that only mentions the header is a comment
    path.write_text("# the cell_size: header below sets the blocks' side\n# cell_size: 2\n111\n1S1\n101\n111\n")
    assert load_layout(path).high == (6.0, 8.0)


def test_a_map_that_is_not_text_or_too_large_is_refused(tmp_path):
    path = tmp_path / "binary.txt"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(UserError, match="map file '.*binary.txt' is not UTF-8 text"):
        load_layout(path)
    path = tmp_path / "wide.txt"
    path.write_text("1S" + "0" * 300 + "\n")
    with pytest.raises(UserError, match="at most 200"):
        load_layout(path)
    (tmp_path / "folder.txt").mkdir()
    with pytest.raises(UserError, match="is a folder"):
        load_layout(tmp_path / "folder.txt")


# --- plans ---------------------------------------------------------------------------------------
@SETTINGS
@given(data=st.data())
def test_a_mutated_plan_loads_valid_or_raises_user_error(data):
    plan = mutate(data, small_plan(), edits=2)
    try:
        layout = check_plan(plan, "plan 'mutated.json'")
    except UserError as e:
        assert "mutated.json" in str(e) and "\n" not in str(e)
        return
    assert_valid_layout(layout)
    for c in plan["cells"]:
        assert 0 <= c["index"][0] < layout.resolution[0] and 0 <= c["index"][1] < layout.resolution[1]
        path = np.asarray(c["path"], dtype=float).reshape(-1, 2)
        assert np.isfinite(path).all() and (len(path) or not c["reached"])
        assert c.get("frame") is None or c["frame"] in FRAME_NAMES
        assert np.isfinite(np.asarray(c.get("center", [0.0, 0.0]), dtype=float)).all()


def test_a_plan_is_refused_field_by_field(tmp_path):
    base = small_plan()
    reached = next(k for k, c in enumerate(base["cells"]) if c["reached"])

    def cell(**edit):
        cells = copy.deepcopy(base["cells"])
        cells[reached].update(edit)
        return {**base, "cells": cells}

    cases = [
        (cell(center=["a", 1.0]), f"cells[{reached}]: 'center' must be two finite numbers"),
        (cell(path=[[0.0, 0.0], [float("nan"), 1.0]]), f"cells[{reached}]: path[1] must be two finite numbers"),
        (cell(index=[99, 0]), "'index' must be two whole numbers [i, j] with 0 <= i < 32"),
        (cell(reached="yes"), "'reached' must be true or false"),
        (cell(path=[]), "a reached cell needs a 'path'"),
        (cell(frame="r45"), "'frame' must be one of r0"),
        (cell(corner_tolerance=-1), "'corner_tolerance' must be a number of metres, 0 or more"),
        ({**base, "env": 3}, "'env' must be a non-empty string"),
        ({**base, "layout": {**base["layout"], "start": [5.0, 0.0]}}, "layout: start (5.0, 0.0) lies inside walls[0]"),
        ({**base, "success_radius": -1}, "'success_radius' must be a number of metres above 0"),
        ({k: v for k, v in base.items() if k != "cells"}, "missing field 'cells'"),
        ([], "the top level must be a JSON object"),
    ]
    for doc, message in cases:
        path = tmp_path / "plan.json"
        path.write_text(json.dumps(doc))
        with pytest.raises(UserError) as err:
            read_plan(str(path))
        assert message in str(err.value) and "plan.json" in str(err.value), message
    path.write_bytes(b"\xff\xfe{}")
    with pytest.raises(UserError, match="is not UTF-8 text"):
        read_plan(str(path))


# --- archives ------------------------------------------------------------------------------------
def test_an_archive_whose_elites_do_not_fit_its_metadata_is_refused(tmp_path):
    import torch
    from safetensors.torch import save_file
    from baselines.elites import ARCHIVE_FORMAT, MLPPolicies, load_archive
    meta = {"format": ARCHIVE_FORMAT, "method": "MAP-Elites", "env": "ant_trap", "layout": load_layout("ant_trap").to_dict(),
            "obs_dim": 29, "act_dim": 8, "hidden": [4], "iteration": 1, "env_steps": 250, "wall_time_s": 1.0}
    dim = MLPPolicies(hidden=(4,)).dim
    good = {"solutions": torch.zeros(2, dim), "objectives": torch.zeros(2, dtype=torch.float64),
            "measures": torch.zeros(2, 2, dtype=torch.float64), "cells": torch.zeros(2, 2, dtype=torch.int64)}
    cases = [
        ({}, {}, None),
        ({"cells": torch.tensor([[0, 0], [32, 0]])}, {}, "'cells' must be whole cell indices within the 32x32 grid"),
        ({"solutions": torch.zeros(2, dim + 1)}, {}, "'solutions' has shape (2, 161), the archive's 2 elites need (2, 160)"),
        ({"measures": torch.tensor([[0.0, 0.0], [float("nan"), 0.0]], dtype=torch.float64)}, {}, "'measures' must hold finite"),
        ({}, {"hidden": [0]}, "'hidden' must be a list of layer sizes"),
        ({}, {"layout": {**meta["layout"], "resolution": [10**6, 10**6]}}, "metadata layout: 'resolution'"),
    ]
    for k, (tensors, meta_edit, message) in enumerate(cases):
        path = tmp_path / f"a{k}.safetensors"
        save_file({**good, **tensors}, str(path), metadata={"qd": json.dumps({**meta, **meta_edit})})
        if message is None:
            load_archive(path)
            continue
        with pytest.raises(UserError) as err:
            load_archive(path)
        assert message in str(err.value) and path.name in str(err.value), message


# --- command-line numbers ------------------------------------------------------------------------
def cli_modules() -> list[str]:
    """Every module with a tyro command line (an `Args` dataclass or the baselines' QDArgs)."""
    files = [*ROOT.glob("*.py"), *(ROOT / "baselines").glob("*.py"), *(ROOT / "bench").glob("*.py"),
             *(ROOT / "envs").glob("*.py"), *(ROOT / "planner").glob("*.py")]
    return sorted(".".join(f.relative_to(ROOT).with_suffix("").parts) for f in files
                  if ("tyro.cli(" in f.read_text() or "parse_qd_args(" in f.read_text())
                  and "@dataclass\nclass " in f.read_text())


def cli_arg_classes():
    for name in cli_modules():
        module = importlib.import_module(name)
        for cls in vars(module).values():
            if (isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == module.__name__
                    and cls.__name__.endswith("Args")):
                yield name, cls


def test_every_numeric_option_of_every_command_line_has_a_declared_range():
    undeclared = []
    for name, cls in cli_arg_classes():
        fields = {f.name for f in dataclasses.fields(cls)}
        try:
            args = cls()
        except TypeError:        # required options: give each a value of its type
            args = cls(**{f.name: () if "tuple" in str(f.type) else "" for f in dataclasses.fields(cls)
                          if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING})
        undeclared += [f"{name}.{option}" for option, _ in numeric_options(args) if option not in OPTION_RANGES]
        assert fields
        check_args(args)              # the defaults are accepted
    assert not undeclared, f"declare these options' ranges in envs.validation.OPTION_RANGES: {undeclared}"


def test_every_command_line_checks_its_options():
    for name in cli_modules():
        source = (ROOT / Path(*name.split("."))).with_suffix(".py").read_text()
        assert "check_args(" in source or "QDRun(" in source, f"{name} does not call envs.validation.check_args"


@SETTINGS
@given(data=st.data())
def test_any_value_of_a_training_option_is_taken_or_refused_with_user_error(data):
    import ppo_goal
    args = ppo_goal.Args()
    name, value = data.draw(st.sampled_from(list(numeric_options(args))))
    new = data.draw(numbers) if not isinstance(value, tuple) else tuple(data.draw(st.lists(numbers, min_size=1, max_size=3)))
    if "." in name:
        outer, inner = name.split(".")
        args = dataclasses.replace(args, **{outer: dataclasses.replace(getattr(args, outer), **{inner: new})})
    else:
        args = dataclasses.replace(args, **{name: new})
    rule = OPTION_RANGES[name]
    values = new if isinstance(new, tuple) else (new,)
    try:
        check_args(args)
    except UserError as e:
        flag = "--" + name.replace("_", "-")
        assert str(e).startswith(f"{flag} must be ") and not all(rule.accepts(v) for v in values)
        return
    assert all(rule.accepts(v) for v in values)


def test_range_words():
    assert Range(1, integer=True).refusal(0) == "at least 1"
    assert Range(0, low_open=True).refusal(-1.0) == "above 0"
    assert Range(0, 1).refusal(2.0) == "at most 1" and Range(0, 1).refusal(-1.0) == "0 or more"
    assert Range(0, 1).refusal(float("nan")) == "a finite number (within 0..1)"
    assert Range(0, 10, integer=True).refusal(1.5) == "a whole number (within 0..10)"
    assert not Range(0, 1).accepts(True) and not Range().accepts("1") and Range().accepts(-1e300)


# --- outputs never overwrite inputs --------------------------------------------------------------
def test_an_output_that_is_an_input_or_a_link_to_one_is_refused(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text("{}")
    (tmp_path / "soft.json").symlink_to(plan)
    os.link(plan, tmp_path / "hard.json")
    for out in (plan, tmp_path / "soft.json", tmp_path / "hard.json", tmp_path / "sub" / ".." / "plan.json"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        with pytest.raises(UserError, match="--out .* is --plan.*: writing it would destroy the input"):
            refuse_overwrite({"--plan": plan, "--env": "ant_trap"}, {"--out": out})
    with pytest.raises(UserError, match="--out and --episodes-out are both"):
        refuse_overwrite({"--plan": plan}, {"--out": tmp_path / "m.json", "--episodes-out": tmp_path / "m.json"})
    with pytest.raises(UserError, match="is a folder"):
        refuse_overwrite({}, {"--out": tmp_path})
    refuse_overwrite({"--plan": plan, "--env": "ant_trap", "--ckpt": None}, {"--out": tmp_path / "new.json"})


# --- the command lines: one line, exit status 2, before any simulation ---------------------------
def _bad_inputs(d: Path) -> dict[str, tuple[list[str], str]]:
    """(command, what stderr must say) per kind of bad input, their files written under `d`."""
    plan = json.loads(TRAP_PLAN.read_text())
    (d / "plan.json").write_text(json.dumps(plan))
    bad = copy.deepcopy(plan)
    next(c for c in bad["cells"] if c["reached"])["center"] = ["x", 0.25]
    (d / "centre.json").write_text(json.dumps(bad))
    trap = load_layout("ant_trap").to_dict()
    (d / "in_wall.json").write_text(json.dumps({**trap, "start": [5.0, 0.0]}))
    (d / "huge.json").write_text(json.dumps({**trap, "resolution": [500000, 500000]}))
    (d / "negative.txt").write_text("# cell_size: -4\n111\n1S1\n111\n")
    (d / "binary.txt").write_bytes(b"\x00\xff\xfe\x89 not text")
    (d / "corrected_archive_ant_trap.png").write_text(json.dumps(plan))     # a plan where a heatmap would go
    (d / "out").mkdir()
    return {
        "plan overwritten": (["eval_corrected.py", "--plan", str(d / "plan.json"), "--out", str(d / "plan.json")],
                             "is --plan: writing it would destroy the input"),
        "heatmaps beside --out": (["eval_corrected.py", "--plan", str(d / "corrected_archive_ant_trap.png"),
                                   "--out", str(d / "metrics.json")], "a heatmap"),
        "non-numeric centre": (["eval_corrected.py", "--plan", str(d / "centre.json"), "--out", str(d / "out" / "m.json")],
                               "'center' must be two finite numbers"),
        "start in a wall": (["goal_reaching.py", "--env", str(d / "in_wall.json")], "start (5.0, 0.0) lies inside walls[0]"),
        "negative cell size": (["dijkstra_planner.py", "--env", str(d / "negative.txt"), "--out", str(d / "out" / "p.json")],
                               "cell_size must be a number of metres"),
        "absurd resolution": (["ppo_goal.py", "--env", str(d / "huge.json"), "--runs-dir", str(d / "runs")], "'resolution'"),
        "map not text": (["goal_reaching.py", "--env", str(d / "binary.txt")], "is not UTF-8 text"),
        "learning rate nan": (["ppo_goal.py", "--learning-rate", "nan", "--runs-dir", str(d / "runs")],
                              "--learning-rate must be a finite number"),
    }


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every command of `_bad_inputs`, run side by side; name -> (CompletedProcess-like, message)."""
    d = tmp_path_factory.mktemp("bad")
    cases = _bad_inputs(d)
    before = {p: p.read_bytes() for p in (d / "plan.json", TRAP_PLAN, ROOT / "results" / "policy.safetensors")}
    env = {**os.environ, "MUJOCO_GL": "egl"}
    procs = {name: subprocess.Popen([sys.executable, *cmd], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, env=env) for name, (cmd, _) in cases.items()}
    results = {name: (p.wait(timeout=300), p.stderr.read(), cases[name][1]) for name, p in procs.items()}
    for p in procs.values():
        p.stdout.close()
        p.stderr.close()
    return results, before, d


@pytest.mark.parametrize("name", [
    "plan overwritten", "heatmaps beside --out", "non-numeric centre", "start in a wall", "negative cell size",
    "absurd resolution", "map not text", "learning rate nan"])
def test_bad_input_on_the_command_line_is_one_line_and_exit_status_2(bad_runs, name):
    results, before, d = bad_runs
    code, stderr, message = results[name]
    assert code == 2, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert stderr.startswith("error: ") and message in stderr, stderr
    for path, data in before.items():          # nothing read was written over
        assert path.read_bytes() == data
    assert not (d / "runs").exists() and not any((d / "out").iterdir())     # refused before any work


GOOD_PROBE = {"src": [0, 0], "dst": [0, 1], "success": False, "steps": 3, "trial_steps": [3],
              "trial_success": [False], "trial_contact": [False], "state": None}


@pytest.mark.parametrize("change, message", [
    ({"src": "ab"}, "src and dst must be cell indices"),
    ({"dst": [0, 1.5]}, "src and dst must be cell indices"),
    ({"success": "yes"}, "success must be true or false"),
    ({"trial_steps": ["3"]}, "trial_steps must be a list of step counts"),
    ({"trial_contact": [1]}, "trial_contact must be 1 true/false values"),
    ({"success": True, "trial_success": [True], "state": 7}, "needs its end state"),
    ({"trial_steps": [3, 3]}, "pass the same --trials"),
])
def test_a_probe_journal_line_that_is_not_a_probe_is_refused_by_line(tmp_path, change, message):
    from planner.probes import ProbeJournal
    path = tmp_path / "plan.journal.jsonl"
    bad = dict(GOOD_PROBE, **change)
    path.write_text(json.dumps(GOOD_PROBE) + "\n" + json.dumps(bad) + "\n" + '{"src": [0, ')   # last: cut short
    with pytest.raises(UserError, match=message) as e:
        ProbeJournal(path, resume=True).read(trials=1)
    assert "line 2" in str(e.value) or "--trials" in message
    path.write_text(json.dumps(GOOD_PROBE) + "\n" + '{"src": [0, ')
    known = ProbeJournal(path, resume=True).read(trials=1)
    assert list(known) == [((0, 0), (0, 1))] and known[((0, 0), (0, 1))].trial_steps == [3]
