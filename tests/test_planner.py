"""The planner against ground truth: with a stand-in probe that succeeds exactly when the straight
segment between two cell centres is free of walls, Dijkstra's distances must equal networkx's
shortest paths on the true free-cell graph, and no tree edge may cross a wall."""
import json

import networkx as nx
import numpy as np
import pytest

import dijkstra_planner as dp
import planner.route_choice as rc
from envs import UserError
from envs.layout import layout_from_dict
from planner.edge_costs import EdgeCosts, hazard_penalty, tally_upsets
from planner.probes import NEIGHBOURS, ProbeRunner
from plotting import plot_plan

BODY = 0.3   # clearance (m) the stand-in keeps from a wall's surface


def small_layout():
    return layout_from_dict({
        "name": "tiny", "walls": [{"from": [3.0, -0.2], "to": [3.0, 3.2], "radius": 0.25}],
        "start": [0.5, 0.5], "bounds": {"low": [0, 0], "high": [6, 6]}, "resolution": [6, 6],
        "episode_length": 100, "task_reward": {"kind": "forward_velocity"}, "reward_offset": 0.0})


def seg_dist(p, q, a, b):
    """Smallest distance between segments pq and ab (2-D)."""
    def pt_seg(x, a, b):
        t = np.clip(np.dot(x - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
        return np.linalg.norm(x - (a + t * (b - a)))
    d1, d2 = q - p, b - a
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) > 1e-12:
        t = ((a - p)[0] * d2[1] - (a - p)[1] * d2[0]) / den
        u = ((a - p)[0] * d1[1] - (a - p)[1] * d1[0]) / den
        if 0 <= t <= 1 and 0 <= u <= 1:
            return 0.0
    return min(pt_seg(p, a, b), pt_seg(q, a, b), pt_seg(a, p, q), pt_seg(b, p, q))


def free_edge(layout, u, v):
    p, q = layout.cell_center(u), layout.cell_center(v)
    return all(seg_dist(p, q, np.array(w.start), np.array(w.end)) > w.radius + BODY for w in layout.walls)


class StraightLineRunner(ProbeRunner):
    """Stand-in physics for ProbeRunner's slots: the torso moves straight to the goal unless a wall is
    in the way; a trial takes `steps(probe)` env steps (10 unless told). On a `fragile` edge only the
    first trial (the unjittered saved state) succeeds."""

    def __init__(self, layout, batch=64, steps=lambda p: 10, trials=1, min_successes=1, fragile=lambda p: False):
        self.layout, self.calls, self.probe_len, self.fragile = layout, 0, steps, fragile
        self._init_slots(batch, trials, min_successes)

    def _load(self, slot, p, trial):
        self.calls += 1

    def _simulate(self, slots):
        self.env_steps += len(slots)
        out = {}
        for s in slots.tolist():
            p = self.slot_probe[s]
            if self.slot_t[s] + 1 >= self.probe_len(p):
                ok = free_edge(self.layout, p.src, p.dst) and (self.slot_trial[s] == 0 or not self.fragile(p))
                out[s] = (ok, np.array([*self.layout.cell_center(p.dst)]) if ok else None)
        return out


def uneven(p):
    """Probe lengths from 3 to 17 steps, a fixed function of the edge."""
    return 3 + (7 * p.src[0] + 5 * p.src[1] + 3 * p.dst[0] + p.dst[1]) % 15


def truth_graph(layout, neighbours=NEIGHBOURS):
    g = nx.Graph()
    nxc, nyc = layout.resolution
    for i in range(nxc):
        for j in range(nyc):
            for di, dj in neighbours:
                v = (i + di, j + dj)
                if 0 <= v[0] < nxc and 0 <= v[1] < nyc and free_edge(layout, (i, j), v):
                    g.add_edge((i, j), v, weight=float(np.linalg.norm(
                        layout.cell_center((i, j)) - layout.cell_center(v))))
    return g


@pytest.mark.parametrize("mode, band", [("exact", 0.0), ("frontier", 1.0), ("async", 0.0)])
def test_distances_equal_networkx(mode, band):
    layout = small_layout()
    res = dp.plan(layout, StraightLineRunner(layout, steps=uneven), np.zeros(2), mode=mode, band=band,
                  progress=False)
    truth = nx.single_source_dijkstra_path_length(truth_graph(layout), (0, 0))
    nxc, nyc = layout.resolution
    for i in range(nxc):
        for j in range(nyc):
            if (i, j) in truth:
                assert res["dist"][i, j] == pytest.approx(truth[(i, j)], abs=1e-9), (i, j)
            else:
                assert not np.isfinite(res["dist"][i, j])
    # no shortest-path-tree edge crosses the wall
    for i in range(nxc):
        for j in range(nyc):
            par = res["parent"][i, j]
            if par[0] >= 0:
                assert free_edge(layout, tuple(par), (i, j))
    # cells on the far side of the wall are reached around its end, so further than straight line
    assert res["dist"][4, 0] > np.linalg.norm(layout.cell_center((4, 0)) - layout.cell_center((0, 0))) + 0.5


def test_edges_out_of_the_start_cell_are_measured_from_the_start():
    """The start (0.5, 0) lies on the corner of cells (0, 4) and (0, 5): the neighbours on its side
    cost their distance from the start itself, so a path from it does not step back across it."""
    d = small_layout().to_dict()
    d.update(start=[0.5, 0.0], bounds={"low": [0, -3], "high": [6, 3]})
    layout = layout_from_dict(d)
    start = tuple(layout.cell_of(layout.start))
    assert start == (0, 3)
    res = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), band=0.0, progress=False)
    assert res["dist"][0, 2] == pytest.approx(0.5)      # centre (0.5, -0.5), beside the start
    assert res["dist"][0, 4] == pytest.approx(1.5)      # centre (0.5, 1.5), behind the start cell
    assert res["dist"][1, 2] == pytest.approx(np.hypot(1, 0.5))
    assert tuple(res["parent"][0, 1]) == (0, 2)         # down, not through the start cell's centre


def test_async_band_settles_early_but_never_below_the_true_distance():
    layout = small_layout()
    truth = nx.single_source_dijkstra_path_length(truth_graph(layout), (0, 0))
    res = dp.plan(layout, StraightLineRunner(layout, steps=uneven), np.zeros(2), mode="async", band=1.0,
                  progress=False)
    reached = {(i, j) for i, j in zip(*np.nonzero(np.isfinite(res["dist"])))}
    assert reached == set(truth)
    excess = np.array([res["dist"][c] - truth[c] for c in truth])
    assert (excess >= -1e-9).all()          # every distance is the length of a walked path
    print(f"mean excess {excess.mean():.3f} m, max {excess.max():.3f} m")
    assert excess.mean() < 0.5 and excess.max() < 2.0   # band 1 m: about half a band on average


def test_frontier_mode_probes_in_large_batches_and_async_keeps_slots_busy():
    layout = small_layout()
    sizes = []

    class Counting(StraightLineRunner):
        def submit(self, probes, states):
            if probes:
                sizes.append(len(probes))
            super().submit(probes, states)

    runners = {}
    for mode in ("exact", "frontier", "async"):
        sizes.clear()
        runners[mode] = Counting(layout, steps=uneven)
        dp.plan(layout, runners[mode], np.zeros(2), mode=mode, band=1.0, progress=False)
        runners[mode].submits = len(sizes)
    assert runners["frontier"].submits < runners["exact"].submits
    # fewer steps of the batch: async starts probes while the slow ones of a round still run
    assert runners["async"].step_calls < runners["frontier"].step_calls < runners["exact"].step_calls


def test_edge_speed_costs_slow_edges_by_their_time():
    """With edge_speed, an edge costs max(length, edge_speed * probe time): exact Dijkstra's distances
    equal networkx's on the true graph with those costs, and routes bend around the slow edges."""
    layout = small_layout()

    def steps(p):       # edges into the column x in [2, 3) are walked at a crawl
        return 80 if p.dst[0] == 2 else 10
    res = dp.plan(layout, StraightLineRunner(layout, steps=steps), np.zeros(2), mode="async", band=0.0,
                  costs=EdgeCosts(layout, edge_speed=0.5, step_dt=0.05), progress=False)
    dg = nx.DiGraph()         # directed: an edge's cost depends on its destination
    for u, v in truth_graph(layout).edges():
        for a, b in ((u, v), (v, u)):
            length = float(np.linalg.norm(layout.cell_center(a) - layout.cell_center(b)))
            dg.add_edge(a, b, weight=max(length, 0.5 * (80 if b[0] == 2 else 10) * 0.05))
    truth = nx.single_source_dijkstra_path_length(dg, (0, 0))
    for c, d in truth.items():
        assert res["dist"][c] == pytest.approx(d, abs=1e-9), c
    plain = dp.plan(layout, StraightLineRunner(layout, steps=steps), np.zeros(2), band=0.0, progress=False)
    assert res["dist"][2, 4] > plain["dist"][2, 4] + 0.5      # only reached through the slow column
    assert (res["dist"][np.isfinite(plain["dist"])] >= plain["dist"][np.isfinite(plain["dist"])] - 1e-9).all()


class TouchingRunner(StraightLineRunner):
    """The stand-in with a touch sensor: every trial of an edge into the column x in [2, 3) touches a wall."""

    def _simulate(self, slots):
        for s in slots.tolist():
            self.slot_contact[s] |= self.slot_probe[s].dst[0] == 2
        return super()._simulate(slots)


def test_contact_cost_charges_edges_whose_trials_touch_a_wall(tmp_path):
    """With contact_cost c, an edge whose trials all touched a wall costs its length + c: exact
    Dijkstra's distances equal networkx's with those costs, and the journal records the contacts."""
    layout, c, journal = small_layout(), 2.0, tmp_path / "j.jsonl"
    res = dp.plan(layout, TouchingRunner(layout, trials=3, min_successes=2), np.zeros(2), mode="async", band=0.0,
                  costs=EdgeCosts(layout, contact_cost=c), journal_path=journal, progress=False)
    for line in journal.read_text().splitlines():
        j = json.loads(line)
        assert j["trial_contact"] == [j["dst"][0] == 2] * 3
    dg = nx.DiGraph()
    for u, v in truth_graph(layout).edges():
        for a, b in ((u, v), (v, u)):
            length = float(np.linalg.norm(layout.cell_center(a) - layout.cell_center(b)))
            dg.add_edge(a, b, weight=length + (c if b[0] == 2 else 0.0))
    truth = nx.single_source_dijkstra_path_length(dg, (0, 0))
    for cell, d in truth.items():
        assert res["dist"][cell] == pytest.approx(d, abs=1e-9), cell
    plain = dp.plan(layout, TouchingRunner(layout), np.zeros(2), band=0.0, progress=False)
    np.testing.assert_allclose(res["dist"][:2], plain["dist"][:2])       # the columns before it: as plain
    beyond = np.isfinite(plain["dist"][3:])      # every way past the wall crosses the touching column once
    assert (res["dist"][3:][beyond] >= plain["dist"][3:][beyond] + c - 1e-9).all()


def test_upsets_count_against_the_edge_nearest_to_where_the_walk_went_down():
    """A walk counts on its path's edges up to the one nearest its end, and as an upset there if it
    fell or turned over; the penalty is -cost * ln(1 - upsets / (walks + 1))."""
    layout = small_layout()
    cells = [{"path": [[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [3.5, 0.5]]}, {"path": [[0.5, 0.5]]}]
    res = {"final_xy": np.array([[[3.4, 0.6], [2.4, 0.9], [0.6, 0.4]], [[0.5, 0.5]] * 3]),
           "fell": np.array([[False, True, False], [True, False, False]]),
           "flipped": np.array([[False, False, True], [False] * 3])}
    tally = {}
    tally_upsets(layout, cells, res, tally)
    # upright to the end; fell beside the second edge; turned over on the first. The start cell's
    # route has no edge to blame
    assert tally == {((0, 0), (1, 0)): [1, 3], ((1, 0), (2, 0)): [1, 2], ((2, 0), (3, 0)): [0, 1]}
    penalty = hazard_penalty(tally, 10.0)
    assert set(penalty) == {((0, 0), (1, 0)), ((1, 0), (2, 0))}
    assert penalty[(0, 0), (1, 0)] == pytest.approx(-10 * np.log(1 - 1 / 4))
    assert penalty[(1, 0), (2, 0)] == pytest.approx(-10 * np.log(1 - 1 / 3))
    assert tuple(layout.cell_of([-0.5, 5.5], clip=False)) == (-1, 5)     # a margin cell, not clipped into the grid
    tally_upsets(layout, cells[:1], {k: v[:1] for k, v in res.items()}, tally)    # rounds pool
    assert tally[(0, 0), (1, 0)] == [2, 6]


def test_edge_penalties_add_to_the_edges_cost():
    """Exact Dijkstra with `edge_penalty` gives networkx's distances with the penalties added."""
    layout = small_layout()
    penalty = {((1, j - 1), (2, j)): 1.5 for j in range(1, 6)}      # north-east into the column x in [2, 3)
    res = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), costs=EdgeCosts(layout, penalty=penalty),
                  progress=False)
    dg = nx.DiGraph()
    for u, v in truth_graph(layout).edges():
        for a, b in ((u, v), (v, u)):
            length = float(np.linalg.norm(layout.cell_center(a) - layout.cell_center(b)))
            dg.add_edge(a, b, weight=length + penalty.get((a, b), 0.0))
    truth = nx.single_source_dijkstra_path_length(dg, (0, 0))
    for cell, d in truth.items():
        assert res["dist"][cell] == pytest.approx(d, abs=1e-9), cell
    plain = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), band=0.0, progress=False)
    # from (1, j - 1) an eastward step costs at most 2 m more, the charged diagonal 2.91
    column = [j for j in range(1, 6) if np.isfinite(res["dist"][2, j])]
    assert column and all(tuple(res["parent"][2, j]) != (1, j - 1) for j in column)
    assert all(tuple(plain["parent"][2, j]) == (1, j - 1) for j in column)


def test_off_axis_and_turn_costs_make_the_way_to_a_diagonal_cell_an_l():
    """On an open floor the way to (4, 4) is the diagonal; with the diagonals charged and turns
    priced it runs along a row and a column with one turn, and it costs what the rule says."""
    layout = layout_from_dict({
        "name": "open", "walls": [], "start": [0.5, 0.5], "bounds": {"low": [0, 0], "high": [6, 6]},
        "resolution": [6, 6], "episode_length": 100, "task_reward": {"kind": "forward_velocity"},
        "reward_offset": 0.0})

    def steps_taken(res, cell):
        path = [np.asarray(c) for c in dp.tree_path(layout, res, cell)]
        return [tuple(int(x) for x in b - a) for a, b in zip(path, path[1:])]

    plain = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), band=0.0, progress=False)
    assert set(steps_taken(plain, (4, 4))) == {(1, 1)}
    assert plain["dist"][4, 4] == pytest.approx(4 * np.sqrt(2))
    shaped = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), progress=False,
                     costs=EdgeCosts(layout, off_axis_cost=1.0, turn_cost=0.5))
    steps = steps_taken(shaped, (4, 4))
    assert sorted(set(steps)) == [(0, 1), (1, 0)] and len(steps) == 8
    assert sum(a != b for a, b in zip(steps, steps[1:])) == 1          # an L, not a staircase
    assert shaped["dist"][4, 4] == pytest.approx(8 + 0.5)
    assert shaped["dist"][1, 1] == pytest.approx(2 + 0.5)               # two sides and a turn beat 2 sqrt(2)
    assert shaped["dist"][0, 5] == pytest.approx(5)                     # straight up: no charge at all


def into_last_column(p):
    return p.dst[0] == 5


def test_an_edge_needs_min_successes_of_its_trials():
    """Edges into the last column succeed only from the unjittered saved state: one trial keeps them,
    two successes out of three drop them, and every other cell keeps its distance."""
    layout = small_layout()
    one = dp.plan(layout, StraightLineRunner(layout, fragile=into_last_column), np.zeros(2), progress=False)
    robust_runner = StraightLineRunner(layout, trials=3, min_successes=2, fragile=into_last_column)
    robust = dp.plan(layout, robust_runner, np.zeros(2), progress=False)
    lenient = dp.plan(layout, StraightLineRunner(layout, trials=3, min_successes=1, fragile=into_last_column),
                      np.zeros(2), progress=False)
    assert np.isfinite(one["dist"][5]).any() and np.isfinite(lenient["dist"][5]).any()
    assert not np.isfinite(robust["dist"][5]).any()
    np.testing.assert_array_equal(robust["dist"][:5], one["dist"][:5])
    assert robust_runner.calls == 3 * robust["probes"]      # every probe ran all its trials
    with pytest.raises(UserError, match="min_successes"):
        StraightLineRunner(layout, trials=2, min_successes=3)


@pytest.mark.parametrize("mode, trials", [("async", 1), ("frontier", 1), ("async", 3)])
def test_resume_replays_journal_and_yields_same_plan(tmp_path, mode, trials):
    layout = small_layout()
    journal = tmp_path / "j.jsonl"

    def runner_():
        return StraightLineRunner(layout, steps=uneven, trials=trials, min_successes=min(2, trials),
                                  fragile=into_last_column)
    full = dp.plan(layout, runner_(), np.zeros(2), mode=mode, journal_path=journal, progress=False)
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join(lines[: len(lines) // 2]) + "\n" + lines[len(lines) // 2][:17])  # cut mid-line
    runner = runner_()
    resumed = dp.plan(layout, runner, np.zeros(2), mode=mode, journal_path=journal, resume=True, progress=False)
    np.testing.assert_array_equal(full["dist"], resumed["dist"])
    np.testing.assert_array_equal(full["parent"], resumed["parent"])
    assert 0 < runner.calls < trials * full["probes"]
    assert resumed["probes_replayed"] > 0
    other = StraightLineRunner(layout, trials=trials + 1)
    with pytest.raises(dp.UserError, match="--trials"):
        dp.plan(layout, other, np.zeros(2), mode=mode, journal_path=journal, resume=True, progress=False)


def test_plan_json_lists_every_cell_with_paths():
    layout = small_layout()
    res = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), progress=False)
    cells = dp.plan_to_json(layout, res)
    assert len(cells) == 36
    json.dumps(cells)
    start = next(c for c in cells if c["index"] == [0, 0])
    assert start["reached"] and start["dist"] == 0.0 and start["parent"] is None
    for c in cells:
        if c["reached"]:
            assert c["path"][0] == start["center"] and c["path"][-1] == c["center"]
        else:
            assert c["dist"] is None and c["path"] == []


def test_margin_lets_plans_leave_the_bounds():
    """A U around the start whose mouth lies on the archive edge (as AntTrap's): the exit is outside."""
    layout = layout_from_dict({
        "name": "u", "walls": [{"from": [0.0, 2.0], "to": [3.0, 2.0], "radius": 0.25},
                               {"from": [0.0, -2.0], "to": [3.0, -2.0], "radius": 0.25},
                               {"from": [3.0, -2.0], "to": [3.0, 2.0], "radius": 0.25}],
        "start": [0.5, 0.0], "bounds": {"low": [0, -5], "high": [6, 5]}, "resolution": [6, 10],
        "episode_length": 100, "task_reward": {"kind": "forward_velocity"}, "reward_offset": 0.0})
    inside = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), margin=0, progress=False)
    outside = dp.plan(layout, StraightLineRunner(layout), np.zeros(2), margin=2, progress=False)
    d0, _ = dp.archive_view(inside, layout)
    d2, _ = dp.archive_view(outside, layout)
    assert not np.isfinite(d0[5, 5]) and np.isfinite(d2[5, 5])
    cells = dp.plan_to_json(layout, outside)
    far = next(c for c in cells if c["index"] == [5, 5])
    assert min(x for x, _ in far["path"]) < 0          # the route leaves the bounds and comes back
    from envs.ground_truth import reachable_cells
    assert not reachable_cells(layout, margin=0)[5, 5] and reachable_cells(layout, margin=2)[5, 5]


def test_shipped_policy_settles_cells_on_a_reduced_trap(tmp_path):
    """The real policy and the real batched probes, on AntTrap's walls with an 8 x 8 grid of 1 m cells."""
    from pathlib import Path

    from envs import AntGoalSims, load_layout
    from policy import load_policy
    ckpt = Path(__file__).resolve().parents[1] / "results" / "policy.safetensors"
    agent, _ = load_policy(ckpt)
    d = load_layout("ant_trap").to_dict()
    d.update(bounds={"low": [0, -4], "high": [8, 4]}, resolution=[8, 8])
    layout = layout_from_dict(d)
    sims = AntGoalSims(layout, 1)
    sims.seed([0])
    sims.reset()
    runner = ProbeRunner(agent, layout, 100, 0.3, 64, 2, trials=3, min_successes=2, trial_shift=0.3)
    res = dp.plan(layout, runner, sims.get_state()[0], margin=2, costs=EdgeCosts(layout, edge_speed=0.5),
                  mode="async", band=1.0, progress=False)
    runner.close()
    dist, _ = dp.archive_view(res, layout)
    assert np.isfinite(dist).sum() >= 30        # out of the U through x < 0 and around it
    assert np.isfinite(dist[7]).all()           # every cell of the column behind the closed end
    assert runner.env_steps > 0 and res["probes"] > 30
    cells = dp.plan_to_json(layout, res)
    plot_plan(layout, cells, tmp_path / "p.png", "test")
    assert (tmp_path / "p.png").stat().st_size > 5000


def frame_cells(dists, frame):
    """A plan's cell records along a row, as `dijkstra_planner.main` labels them: cost `dists[i]` (None: unreached)."""
    return [{"index": [i, 0], "reached": d is not None, "dist": d, "path": [[0.0, 0.0], [float(i), 0.0]] if d else [],
             "frame": frame} for i, d in enumerate(dists)]


def test_frames_merge_keeps_each_cells_cheapest_route():
    plans = {"r0": frame_cells([0.0, 2.0, 5.0, None, 3.0], "r0"), "r90": frame_cells([0.0, 1.0, 6.0, 4.0, 3.0], "r90"),
             "mr0": frame_cells([0.0, 9.0, 9.0, None, None], "mr0")}
    merged, summary = rc.merge_frame_plans(plans)
    # r0 costs 2.5 on average, r90 2.8: r0 wins the ties (cells 0 and 4)
    assert [c["frame"] for c in merged] == ["r0", "r90", "r0", "r90", "r0"]
    assert [c["dist"] for c in merged] == [0.0, 1.0, 5.0, 4.0, 3.0]
    assert summary["r0"]["chosen_cells"] == 3 and summary["r90"]["chosen_cells"] == 2
    assert summary["mr0"]["chosen_cells"] == 0 and summary["mr0"]["reached_cells"] == 3
    assert list(summary) == ["r0", "r90", "mr0"]      # ordered by mean cost
    nowhere = rc.merge_frame_plans({"r0": frame_cells([None], "r0"), "r90": frame_cells([None], "r90")})[0]
    assert not nowhere[0]["reached"] and nowhere[0]["frame"] is None


def test_route_trials_keep_the_frame_whose_walks_end_in_the_cell():
    # the second plan is frame r90 from another start (`--start-seeds`): its label is not its frame
    plans = {"r0": frame_cells([1.0, 1.0, 1.0, 1.0, None], "r0"), "r90@seed1": frame_cells([2.0, 2.0, 2.0, 2.0, 2.0], "r90")}
    nan = np.nan
    walks = {"r0": {"in_cell": np.array([2, 1, 2, 2, nan]), "arrival": np.array([90, 80, 120, 100, nan]),
                    "error": np.array([0.1, 0.1, 0.1, 0.3, nan]), "upset": np.array([0, 1, 0, 0, nan]),
                    "walks": np.array([2, 2, 2, 2, nan])},
             "r90@seed1": {"in_cell": np.array([1, 2, 2, 2, 0]), "arrival": np.array([50, 90, 100, 100, 250]),
                           "error": np.array([0.1, 0.1, 0.1, 0.2, 1.5]), "upset": np.array([1, 0, 0, 0, 2]),
                           "walks": np.array([2, 2, 2, 2, 2])}}
    merged, chosen = rc.choose_by_route_trials(plans, walks, rc.merge_frame_plans(plans)[0])
    # more walks inside the cell first (cells 0, 1), then the sooner arrival (2), then the smaller
    # final distance (3); a cell only one frame reached keeps that frame's route, however it walked (4)
    assert [c["frame"] for c in merged] == ["r0", "r90", "r90", "r90", "r90"]
    assert chosen == {"r0": 1, "r90@seed1": 4}
    assert merged[0]["dist"] == 1.0 and merged[1]["dist"] == 2.0
    assert merged[2]["route_trials"] == {"in_cell": 2.0, "arrival": 100.0, "error": 0.1, "upset": 0.0, "walks": 2.0}


def test_runoff_walks_the_best_routes_again_and_chooses_by_all_walks():
    plans = {"a": frame_cells([1.0, 1.0, 1.0, 1.0], "r0"), "b": frame_cells([1.0, 1.0, None, 1.0], "r90"),
             "c": frame_cells([1.0, 1.0, 1.0, 1.0], "mr0")}
    nan = np.nan

    def walks(in_cell, arrival, n):
        return {"in_cell": np.array(in_cell, float), "arrival": np.array(arrival, float),
                "error": np.zeros(4), "upset": np.zeros(4), "walks": np.array(n, float)}
    first = {"a": walks([2, 1, 2, 0], [80, 90, 100, 250], [2] * 4), "b": walks([2, 1, nan, 0], [90, 60, nan, 250], [2, 2, nan, 2]),
             "c": walks([1, 0, 2, 0], [70, 250, 110, 250], [2] * 4)}
    # cells 0-2: the best 2 routes that ended inside at least once; cell 2 has two (b did not reach
    # it); cell 3: none ended inside, so none is walked again
    assert rc.runoff_routes(plans, first, 2) == {"a": [0, 1, 2], "b": [0, 1], "c": [2]}
    second = {"a": walks([1, 5, 6, nan], [200, 80, 90, nan], [6, 6, 6, nan]),
              "b": walks([6, 1, nan, nan], [100, 80, nan, nan], [6, 6, nan, nan]),
              "c": walks([nan, nan, 2, nan], [nan, nan, 200, nan], [nan, nan, 6, nan])}
    pooled = rc.pool_walks(first, second)
    assert pooled["a"]["walks"].tolist() == [8, 8, 8, 2] and pooled["a"]["in_cell"].tolist() == [3, 6, 8, 0]
    assert pooled["a"]["arrival"][0] == (2 * 80 + 6 * 200) / 8 and pooled["c"]["arrival"][1] == 250
    assert np.isnan(pooled["b"]["walks"][2])
    merged, _ = rc.choose_by_route_trials(plans, pooled, rc.merge_frame_plans(plans)[0])
    # among the runoff's finalists by all 8 walks (c, 7/8 of cell 0 on two walks, is not one of them);
    # cell 3, walked twice each, by round 1 alone
    assert [c["frame"] for c in merged] == ["r90", "r0", "r0", "r0"]
    assert merged[1]["route_trials"]["walks"] == 8.0 and merged[3]["route_trials"]["walks"] == 2.0
