"""Episode journals: a stopped evaluation or planner walk resumes from its finished batches."""
import json

import numpy as np
import pytest
import torch

import route_following as rf
from envs import UserError, load_layout
from episode_journal import fingerprint
from policy import Agent, save_policy
from helpers import run_script


@pytest.fixture(scope="module")
def walk():
    """Three short routes on AntTrap walked by a random policy, 2 episodes each, in batches of 2."""
    layout = load_layout("ant_trap")
    torch.manual_seed(0)
    agent = Agent()
    routes = [rf.Route((i, 16), np.array([layout.cell_center((i, 16))])) for i in range(3)]

    def run(journal, resume=False, seed=0):
        return rf.evaluate_routes(agent, layout, routes, 2, success_radius=0.5, batch=2, progress=False,
                                  journal=journal, resume=resume, seed=seed)
    return run


def _same(a, b):
    for k in ("objective", "final_xy", "fell", "flipped", "arrival", "flip_step", "final_z"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["env_steps"] == b["env_steps"]


def test_a_resumed_evaluation_reads_back_its_batches_and_runs_only_the_rest(walk, tmp_path):
    path = tmp_path / "e.journal.jsonl"
    full = walk(path)
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + 3 and full["replayed_episodes"] == 0     # a header and 3 batches of 2 episodes
    assert walk(path, resume=True)["replayed_episodes"] == 6
    _same(walk(path, resume=True), full)
    # killed while writing the second batch: the first is kept, the cut line dropped, the rest rerun
    path.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    again = walk(path, resume=True)
    assert again["replayed_episodes"] == 2
    _same(again, full)
    assert len(path.read_text().splitlines()) == 4 and all(json.loads(x) for x in path.read_text().splitlines())


def test_a_resumed_evaluation_takes_its_batches_from_the_journal(walk, tmp_path):
    path = tmp_path / "e.journal.jsonl"
    full = walk(path)
    lines = path.read_text().splitlines()
    rec = json.loads(lines[1])
    rec["results"]["objective"] = [123.0, 456.0]                     # the first batch: unit 0, evals 0 and 1
    path.write_text("\n".join([lines[0], json.dumps(rec), *lines[2:]]) + "\n")
    res = walk(path, resume=True)
    np.testing.assert_array_equal(res["objective"][0], [123.0, 456.0])
    np.testing.assert_array_equal(res["objective"][1:], full["objective"][1:])


def test_a_journal_of_other_episodes_is_refused_and_a_fresh_run_overwrites_it(walk, tmp_path):
    path = tmp_path / "e.journal.jsonl"
    walk(path)
    with pytest.raises(UserError, match="other episodes"):
        walk(path, resume=True, seed=1)
    walk(path, seed=1)                                                  # without resume: started afresh
    assert walk(path, resume=True, seed=1)["replayed_episodes"] == 6


def test_fingerprint_tells_apart_what_decides_the_episodes():
    w = np.zeros((2, 2))
    assert fingerprint(w, 0.25) == fingerprint(w.copy(), 0.25)
    assert len({fingerprint(w, 0.25), fingerprint(w, 0.4), fingerprint(w.astype(np.float32), 0.25),
                fingerprint(w.reshape(4), 0.25), fingerprint(w + 1e-12, 0.25)}) == 5
    a = Agent()
    b = Agent()
    assert fingerprint(a.state_dict()) != fingerprint(b.state_dict())


def test_the_planner_resumes_its_walks_from_their_journals(tmp_path):
    ckpt = tmp_path / "p.safetensors"
    torch.manual_seed(0)
    save_policy(ckpt, Agent(), {"env": "ant_open", "goal_radius": 3.0, "success_radius": 0.5})
    args = ["dijkstra_planner.py", "--ckpt", str(ckpt), "--env", "ant_trap", "--probe-steps", "3", "--frames", "r0",
            "mr90", "--route-trials", "1", "--runoff-routes", "2", "--runoff-trials", "1",
            "--out", str(tmp_path / "plan.json"), "--journal", str(tmp_path / "j.journal.jsonl")]
    r = run_script(*args)
    assert r.returncode == 0, r.stderr
    first = json.loads((tmp_path / "plan.json").read_text())
    walks = tmp_path / "j.walks.jsonl"
    assert walks.exists() and (tmp_path / "j.runoff.jsonl").exists()
    trials, runoff = first["route_trials"], first["route_trials"]["runoff"]
    assert trials["episodes"] > 0                # a walk runs to the episode's end unless the ant falls
    for part in (trials, runoff):
        assert 0 < part["env_steps"] <= part["episodes"] * 250 or part["episodes"] == part["env_steps"] == 0
    r = run_script("bench/search_cost.py", "--plans", str(tmp_path / "plan.json"), "--training-logs",
                   "results/policy_metrics.mcap", "--out", str(tmp_path / "cost.json"))
    assert r.returncode == 0, r.stderr
    cost = json.loads((tmp_path / "cost.json").read_text())["gcrl"]["planning"]["ant_trap"]
    assert cost["walk_env_steps_exact"] and cost["walk_env_steps"] == trials["env_steps"] + runoff["env_steps"]
    assert cost["walks"] == trials["episodes"] + runoff["episodes"]
    # every walk recorded as ending far outside: the resumed plan must show those, not fresh walks
    lines = walks.read_text().splitlines()
    recs = [json.loads(x) for x in lines[1:]]
    for rec in recs:
        rec["results"]["final_xy"] = [[30.0, 30.0]] * len(rec["results"]["final_xy"])
    walks.write_text("\n".join([lines[0], *map(json.dumps, recs)]) + "\n")
    (tmp_path / "j.runoff.jsonl").unlink()                           # stopped before the runoff
    r = run_script(*args, "--resume")
    assert r.returncode == 0, r.stderr
    resumed = json.loads((tmp_path / "plan.json").read_text())
    reached = [c for c in resumed["cells"] if c["reached"]]
    assert len(reached) == sum(c["reached"] for c in first["cells"]) >= 1
    assert all(c["route_trials"]["in_cell"] == 0 for c in reached)    # no walk ended inside any more
    assert resumed["route_trials"]["runoff"]["cells"] == 0             # so no cell has finalists to run off


def test_hazard_rounds_replan_from_journals_and_resume_to_the_same_plan(tmp_path):
    ckpt = tmp_path / "p.safetensors"
    torch.manual_seed(0)
    save_policy(ckpt, Agent(), {"env": "ant_open", "goal_radius": 3.0, "success_radius": 0.5})
    args = ["dijkstra_planner.py", "--ckpt", str(ckpt), "--env", "ant_trap", "--probe-steps", "3",
            "--hazard-rounds", "2", "--hazard-walks", "2",
            "--out", str(tmp_path / "plan.json"), "--journal", str(tmp_path / "j.journal.jsonl")]
    r = run_script(*args)
    assert r.returncode == 0, r.stderr
    for name in ("j.journal.jsonl", "j.hazard1.journal.jsonl", "j.hazard2.journal.jsonl",
                 "j.hazard0.walks.jsonl", "j.hazard1.walks.jsonl"):       # each round's probes, and the walks between
        assert (tmp_path / name).exists(), name
    first = json.loads((tmp_path / "plan.json").read_text())
    h = first["hazard"]
    assert h["rounds"] == 2 and len(h["walks_upset"]["r0"]) == 2 and all(0 <= u <= 1 for u in h["walks_upset"]["r0"])
    assert h["episodes"] >= 2 * 2          # every reached cell of each of the two walked rounds, twice
    r = run_script(*args, "--resume")
    assert r.returncode == 0, r.stderr
    resumed = json.loads((tmp_path / "plan.json").read_text())
    assert [c["path"] for c in resumed["cells"]] == [c["path"] for c in first["cells"]]
    assert resumed["hazard"]["walks_upset"] == h["walks_upset"]
    assert resumed["env_steps"] == first["env_steps"] > 0      # every probe replayed, each counting its steps
    assert 0 < h["env_steps"] <= h["episodes"] * 250 and resumed["hazard"]["env_steps"] == h["env_steps"]
    # the first round's walks recorded as all falling: a resumed run reads them back, not walks afresh
    walks = tmp_path / "j.hazard0.walks.jsonl"
    lines = walks.read_text().splitlines()
    recs = [json.loads(x) for x in lines[1:]]
    for rec in recs:
        rec["results"]["fell"] = [True] * len(rec["results"]["fell"])
    walks.write_text("\n".join([lines[0], *map(json.dumps, recs)]) + "\n")
    r = run_script(*args, "--resume")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "plan.json").read_text())["hazard"]["walks_upset"]["r0"][0] == 1.0
