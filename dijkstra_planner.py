"""Map an archive with Dijkstra's algorithm, probing edges with batched rollouts of one policy.

    python dijkstra_planner.py --ckpt results/policy.safetensors --env ant_trap
    python dijkstra_planner.py --env ant_maze --mode exact        # one node popped at a time

The graph is the layout's archive grid, each cell joined to its 8 neighbours (with
`--neighbour-radius`, also to the cells within that many metres); the source is the start cell. No
walls are given: an edge exists only if a probe succeeds. A probe restores the simulator state
saved when the current cell was reached, sets the goal to the neighbour's centre and rolls the
policy out for at most `probe_steps`; it succeeds if the torso comes within `success_radius` of the
centre. A probe that improves the neighbour's distance stores its end state
as the neighbour's saved state.

Three departures from the paper's plain rule, all measured on the generated mazes (README, "New
mazes"), make the plan one the ant can follow from any start:
- reliable edges: each probe runs `trials` times, the first from the saved state itself and the
  others from copies with the hinge angles and all velocities jittered by up to `trial_noise` and
  the torso shifted by up to `trial_shift` m, and succeeds if at least `min_successes` trials do;
- edge cost: the Euclidean distance between the cell centres (the paper's weight), raised to
  `edge_speed` times the probe's time where the ant walked slower than `edge_speed`. Shortest
  paths otherwise hug walls: among equally short paths the plan took waypoints 0.5 m from a wall
  that a probe reached slowly from its saved state and an ant arriving along the route did not;
- contact cost: `contact_cost` metres more for the fraction of the probe's trials in which the ant
  touched a wall. The ant turns over where its shins meet a wall at speed (BENCHMARKS.md, "Walls
  turn the ant over"); a touch in a probe marks an edge where that can happen, and the plan goes
  around it where a way keeps off the walls. The planner learns of a wall only by touching it.

The ant's symmetries (`--frames all`; the default, r0, is the policy as it is): the ant's body is
the same after a quarter turn or a mirror image, but the policy, which reads world-frame inputs,
walks some headings faster than others. Run through each symmetry (envs/symmetry.py) it is another
controller with the same network; the planner maps the archive with each and every cell keeps
the route, and the frame, of the plan that reaches it at the least cost, which the evaluator then
walks in that frame. It lifts AntTrap, whose cells count only if reached within 250 steps, and
lowers AntMaze, whose 3000-step episodes are mostly spent holding the final cell (README).
With `--route-trials K` the choice among the frames is made by walking instead: every cell's route
in every frame is walked K times from the start, as the evaluator walks it, and the cell keeps the
frame whose walks ended inside it most often, then arrived soonest. A route's edges are probed one
at a time, from states saved along the way; a walk measures the whole route within one episode.
`--start-seeds N` plans from N start states (reset noise) in every frame: each start's probes turn
out differently and give another tree of routes, and the walks choose among them all. With many
routes per cell and few walks each, the best-looking route is often a lucky one: `--runoff-routes M`
walks each cell's best M routes `--runoff-trials` times more and chooses among them by all their walks.
`route_pool.py` makes the same choice among the routes of plans made apart (`choose_routes`).

Walks feed back into the probes' graph with `--hazard-rounds R`: every plan's routes are walked
`--hazard-walks` times from the start, each walk that fell or turned over is put down to the edge of
its route nearest to where it went down, and the plan is made again, each edge charged for its share
of the walks that reached it and went down there (`tally_upsets`, `hazard_penalty`). A probe starts
from a state saved near its cell's centre, a walk arrives at speed and cuts corners: on AntTrap
some policies' probes round a wall's end so tightly that walks hop onto it (BENCHMARKS.md, "Walks
that go down re-price the edges"). The hazard is a place and the blame one edge, so the next plan
may pass the same place by the edge beside the priced one; each further round prices that one too
(BENCHMARKS.md, "More hazard rounds"). `--hazard-blame source` charges every edge out of the blamed
edge's cell instead, in one round, and a single upset in a thinly walked cell then prices the whole
cell (BENCHMARKS.md, "Blaming the place").

Probes run batched in the vector env. Async mode (default) settles a node as soon as no pending
probe can bring any node more than `band` metres below it, and starts its probes in the slots that
ended ones free, so hundreds of probes run together; frontier mode pops every node within `band`
of the smallest distance and waits for their probes; `--mode exact` pops one node at a time.
Probe results are journaled (runs/plan_<env>.journal.jsonl), and so are the walks of `--route-trials`
and of the runoff (runs/plan_<env>.walks.jsonl, .runoff.jsonl); `--resume` replays them and goes on.
"""
from __future__ import annotations

import base64
import heapq
import json
import time
from collections import Counter, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from envs import AntGoalSims, Layout, UserError, load_layout, run_cli
from envs.progress import progress_bar
from envs.routes import CORNER_TOLERANCE, corner_tolerances, heading_charge, segment_projection
from envs.symmetry import frame_names, in_frame
from envs.turns import load_turn_table, safest_frame
from envs.validation import check_args, refuse_overwrite
from policy import atomic_write, load_policy

WALK_STATS = ("in_cell", "arrival", "error", "upset", "walks")     # what `walk_frame_routes` measures per route
ROUTE_TRIAL_SEED = 1_000_003   # + the plan's seed: reset noise of the route trials (the evaluator's is its --seed, 0)
RUNOFF_SEED = 2_000_003        # + the plan's seed: that of the runoff's walks
HAZARD_SEED = 3_000_003        # + the plan's seed + the round: that of the walks of --hazard-rounds
NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


def neighbour_offsets(cell_size, radius: float = 0.0) -> list[tuple[int, int]]:
    """Grid offsets (di, dj) a cell is joined to: its 8 neighbours (`NEIGHBOURS`, the paper's graph)
    and, with `radius` > 0, every cell whose centre lies within `radius` m of its own (cells of
    `cell_size` (2,) m) and no other cell's centre lies between (di, dj coprime: an edge through a
    centre is two shorter edges already). 8-connected shortest paths zigzag wherever the way is not
    along a row, a column or a diagonal; the longer edges let a path run straight."""
    out = list(NEIGHBOURS)
    sx, sy = (float(c) for c in cell_size)
    ki, kj = int(radius // sx), int(radius // sy)
    for di in range(-ki, ki + 1):
        for dj in range(-kj, kj + 1):
            if (max(abs(di), abs(dj)) > 1 and np.gcd(di, dj) == 1
                    and np.hypot(di * sx, dj * sy) <= radius + 1e-9):
                out.append((di, dj))
    return out


@dataclass
class Args:
    ckpt: str = "results/policy.safetensors"
    """policy checkpoint written by ppo_goal.py"""
    env: str = "ant_trap"
    """layout name (ant_trap, ant_maze, ...) or a layout .json path"""
    out: str | None = None
    """plan JSON; default results/plan_<env>.json (a PNG is written beside it)"""
    mode: Literal["async", "frontier", "exact"] = "async"
    """when nodes are settled (see `plan`): async keeps the batch full, frontier waits for each
    round's probes, exact pops one node at a time"""
    band: float = 1.0
    """async and frontier modes: settle nodes up to this many metres beyond the smallest distance
    still possible; async with band 0 is exact Dijkstra"""
    edge_speed: float = 0.5
    """m/s. An edge costs max(its length, edge_speed * the time its probe's successful trials took on
    average), in metres: an edge the ant walks slower than edge_speed (pressed along a wall, around a
    corner it brushes) costs more than its length, so among equally short paths the plan takes the
    one the ant walks freely. 0: the length alone (the paper's weight)"""
    contact_cost: float = 2.0
    """metres added to an edge's cost for the fraction of its probe's trials in which the ant touched a
    wall (torso or shin, the QDax collision set): among ways through a corridor or around a corner
    the plan then takes the one that keeps off the walls, which is where the ant turns over. The
    planner sees only the contact, as a touch sensor would, not where the walls are. 0: off"""
    off_axis_cost: float = 0.0
    """an edge's cost is multiplied by 1 + off_axis_cost * |sin 2a|, a its heading: 1 along a row or
    column, 1 + off_axis_cost on a 45 degree diagonal. The shipped policy turns over almost three times
    as often per km on the maze's diagonal legs as on its row and column legs (bench/upset_places.py);
    where the episode leaves time to spare, a longer way along the axes is the safer one. 0: off"""
    turn_cost: float = 0.0
    """metres added to an edge for each 90 degrees it turns from the edge into its source cell: with
    --off-axis-cost, the ways along the axes are many and equally long, and this makes the plan take
    the ones with the fewest turns (an L, not a staircase the look-ahead would cut back to the
    diagonal). 0: off"""
    frames: tuple[str, ...] = ("r0",)
    """the ant's symmetries (envs/symmetry.py) to map the archive with: the policy is run through
    each in turn ("r0": as it is; "all": the 8), a plan is made per frame, and every cell keeps the
    route, and the frame, of the plan that reaches it at the least cost (ties: the frame whose plan
    costs least on average). The policy reads world-frame inputs, so it walks some headings faster
    than others, and each frame turns those fast headings elsewhere (bench/symmetry_speed.py).
    "all" lifts AntTrap (`make reproduce` uses it there) and costs AntMaze (README, "The planner")"""
    frame_risk: str | None = None
    """a table of the policy's upsets per turn and per km by heading (`bench/turn_stability.py --out`):
    walk every route through the frame in which its turns and legs risk the fewest upsets by the table
    (`envs.turns.safest_frame`), in the hazard walks, the route trials and the plan. The probes stay
    in --frames: a frame changes how the ant walks an edge, not whether the edge is walkable. On the
    open floor the shipped policy goes down four times as often turning right from heading E as from
    heading N; on the maze its safest frames made the walks go down more often, not less (BENCHMARKS.md,
    "Which turns, and standing still"). None: the planning frame's"""
    route_trials: int = 0
    """with several frames: walk every cell's route, in each frame whose plan reached the cell, this
    many times from the start by the evaluator's rule (`eval_corrected.evaluate_routes`, reset noise
    from a seed stream of the planner's own, never the evaluator's), and keep per cell the frame whose
    walks ended inside the cell most often, then arrived soonest (`choose_by_route_trials`). Edge costs
    add up a route's probes one edge at a time; these walks measure what a cell's score needs, the
    whole route within one episode, and they catch the routes where the ant turns over on the way.
    0: keep the cheapest frame's route (`merge_frame_plans`)"""
    runoff_routes: int = 0
    """with --route-trials: per cell, walk the best this many routes (among those whose walks ended
    inside the cell at least once, where two or more did) --runoff-trials times more, from starts of
    another seed stream, and choose among them by all their walks (`runoff_routes`). With 24 routes
    per cell and two walks each, the one that looks best is often a lucky one. 0: off"""
    runoff_trials: int = 6
    """walks per route in the runoff (--runoff-routes)"""
    route_score: Literal["walks", "pooled-upsets"] = "walks"
    """with --route-trials, what ranks a cell's routes (`route_scores`): "walks", the share of the
    route's own walks that ended inside the cell; "pooled-upsets", the share of its upright walks that
    did, times the chance of staying upright estimated from all the walks of the route's plan. The
    routes of one plan share its tree's trunk, where most upsets happen (on AntTrap, where the routes
    leave the U: bench/trap_failures.py), so a plan's thousands of walks measure that risk where a
    route's two cannot. On the trap it cut the falls and not the lost cells (BENCHMARKS.md, "Why the
    soup's own plan loses")"""
    hazard_rounds: int = 0
    """make each plan (every frame and start) again this many times, its edges charged for the walks that
    went down on them: after each round every route of the plan is walked --hazard-walks times (the
    evaluator's rule, the first of --corner-tolerances), a walk that fell or turned over counts
    against the edge of its route nearest to where it did, and an edge costs -hazard_cost * ln(1 - h)
    metres more, h its upsets over the walks that reached it (+1), pooled over the rounds. 0: off"""
    hazard_walks: int = 1
    """walks per route and round (--hazard-rounds)"""
    hazard_cost: float = 10.0
    """m (--hazard-rounds): what going down on an edge costs; an edge with upsets in 5% of the walks
    that reached it costs 0.5 m more"""
    hazard_blame: Literal["edge", "source"] = "edge"
    """what a walk's upset is charged to (--hazard-rounds): the edge nearest to where it went down, or
    every edge out of that edge's source cell, its upsets pooled over the walks that left the cell
    (`hazard_penalty`)"""
    hazard_prior: float = 0.0
    """walks (--hazard-rounds): how many walks' worth of the plan's mean upset rate each rate is shrunk
    toward, and an edge then costs only what it is riskier than the mean (`hazard_penalty`). 0: off"""
    corner_tolerances: tuple[float, ...] = (CORNER_TOLERANCE,)
    """m: how far off its straight line the look-ahead of a walk, and of the evaluation, may skip a
    waypoint (`envs.routes.follow_route`); recorded per cell. With several (and --route-trials), every
    plan's routes are walked with each, as further candidates, and each cell keeps the one that walks
    best: a looser tolerance lets the ant cut the zigzags of the grid's paths at speed, and makes it
    clip the walls it cuts toward (README, "The planner")"""
    start_seeds: int = 1
    """plan from this many start states, the reset noise of seeds --seed, --seed + 1, ...: each in
    every frame (plans `<frame>@seed<s>` beside the first start's `<frame>`), and every cell keeps the
    route of the plan that reaches it cheapest or, with --route-trials, that walks best. A probe runs
    from the state its source cell was reached in, so another start leads to other probe outcomes
    and another tree of routes: more routes to choose among by walking"""
    neighbour_radius: float = 0.0
    """m. 0: each cell is joined to its 8 neighbours (the paper's graph). > 0: also to every cell whose
    centre lies within this radius (`neighbour_offsets`), so that paths run straight instead of
    zigzagging along rows and diagonals; costs a probe per extra edge"""
    margin: int = 2
    """planning cells added outside the archive bounds on every side: the world goes on past the
    bounds (descriptors are clipped), and the trap's only exit lies at x < 0"""
    probe_steps: int = 100
    """T: steps (0.05 s each) a probe may take"""
    success_radius: float = 0.3
    """epsilon (m). 0.3 rather than the policy's training radius 0.5: with 0.5 a cell whose centre lies
    inside a wall still counts as reached from beside it, and plans hug walls (measured on AntTrap:
    48% of evaluation episodes ended stuck on a wall at 0.5, 4% at 0.3)"""
    trials: int = 3
    """rollouts per probe: the saved state and trials - 1 jittered copies of it"""
    min_successes: int = 2
    """trials that must reach the neighbour for the edge to exist"""
    trial_noise: float = 0.1
    """jitter of the extra trials: uniform in +-trial_noise on hinge angles (rad) and on all joint
    velocities (m/s, rad/s)"""
    trial_shift: float = 0.3
    """the extra trials also start with the torso moved by up to this many metres in xy (never into a
    wall): route following hands the ant on to the next waypoint before it stands on the centre"""
    batch: int = 256
    """sims stepped together (each trial takes one)"""
    nthread: int = 2
    seed: int = 0
    """seed of the start state's reset noise"""
    resume: bool = False
    """replay the journals of an interrupted run (probes, walks, runoff) and continue it"""
    journal: str | None = None
    """probe journal; default runs/plan_<env>.journal.jsonl. The walks' journals go beside it
    (<name>.walks.jsonl, <name>.runoff.jsonl)"""


@dataclass
class Probe:
    src: tuple[int, int]
    dst: tuple[int, int]
    success: bool = False
    end_state: np.ndarray | None = None
    """end state of the first successful trial, kept only if the probe succeeds"""
    trial_steps: list[int] = field(default_factory=list)
    trial_success: list[bool] = field(default_factory=list)
    trial_contact: list[bool] = field(default_factory=list)
    """whether the ant touched a wall (torso or shin) during each trial"""
    _left: int = field(default=0, repr=False)          # trials not yet ended
    _states: dict = field(default_factory=dict, repr=False)    # end states of successful trials
    known: bool = False
    """replayed from the journal: holds a slot per trial for its recorded steps without simulating"""
    seq: int = -1
    """submission number within a plan"""


def _encode(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.float64).tobytes()).decode()


def _decode(s: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=np.float64).copy()


class ProbeRunner:
    """Runs the trials of probes in `batch` slots of the vector env; a slot whose trial ends takes the
    next queued trial on the next step. `submit` queues probes, `step` advances every busy slot by
    one env step and returns the probes whose last trial ended, in slot order.

    A probe replayed from the journal (`known`) holds a slot per trial for its recorded number of
    steps without simulating, so a resumed plan schedules, and therefore settles, exactly as the
    interrupted one did. Every trial records whether the ant touched a wall, whatever the contact
    cost (tracking costs nothing measurable: BENCHMARKS.md), so a journal carries it either way.
    """

    def __init__(self, agent, layout: Layout, probe_steps: int, success_radius: float, batch: int, nthread: int,
                 trials: int = 1, min_successes: int = 1, trial_noise: float = 0.1, trial_shift: float = 0.0,
                 seed: int = 0):
        self.agent, self.layout, self.probe_steps = agent, layout, probe_steps
        self.trial_noise, self.trial_shift, self.seed = trial_noise, trial_shift, seed
        self.sims = AntGoalSims(layout, batch, success_radius=success_radius,
                                max_episode_steps=10**9, nthread=nthread, track_wall_contact=True)
        self._init_slots(batch, trials, min_successes)

    @classmethod
    def from_args(cls, agent, layout: Layout, args: Args) -> ProbeRunner:
        """The runner the command line's `Args` describe (probe length, radius, batch, trials)."""
        return cls(agent, layout, args.probe_steps, float(args.success_radius), args.batch, args.nthread,
                   trials=args.trials, min_successes=args.min_successes, trial_noise=args.trial_noise,
                   trial_shift=args.trial_shift, seed=args.seed)

    def _init_slots(self, batch: int, trials: int = 1, min_successes: int = 1) -> None:
        if not 1 <= min_successes <= trials:
            raise UserError(f"need 1 <= min_successes <= trials, got {min_successes} of {trials}")
        self.trials, self.min_successes = trials, min_successes
        self.batch, self.queue, self.states = batch, deque(), {}
        self.slot_probe: list[Probe | None] = [None] * batch
        self.slot_trial = np.zeros(batch, dtype=int)
        self.occupied = np.zeros(batch, dtype=bool)
        self.replaying = np.zeros(batch, dtype=bool)      # the slot holds a known probe
        self.replay_steps = np.zeros(batch, dtype=int)
        self.slot_t = np.zeros(batch, dtype=int)
        self.slot_contact = np.zeros(batch, dtype=bool)   # the slot's trial has touched a wall
        self.env_steps = self.step_calls = 0

    @property
    def busy(self) -> bool:
        return bool(self.queue) or bool(self.occupied.any())

    def submit(self, probes: list[Probe], states: dict) -> None:
        """Queue probes; `states[cell]` is the saved simulator state (state_size,) of each source."""
        self.states = states
        for p in probes:
            if not p.known:
                p.trial_steps, p.trial_success = [0] * self.trials, [False] * self.trials
                p.trial_contact = [False] * self.trials
            p._left = self.trials
            self.queue.extend((p, k) for k in range(self.trials))

    def step(self) -> list[Probe]:
        for s in np.flatnonzero(~self.occupied)[:len(self.queue)].tolist():
            p, k = self.queue.popleft()
            self.slot_probe[s], self.slot_trial[s], self.slot_t[s], self.occupied[s] = p, k, 0, True
            self.slot_contact[s] = False
            self.replaying[s] = p.known
            if p.known:
                self.replay_steps[s] = p.trial_steps[k]
            else:
                self._load(s, p, k)
        busy = np.flatnonzero(self.occupied)
        real = busy[~self.replaying[busy]]
        ended = self._simulate(real) if len(real) else {}
        self.step_calls += 1
        # a replayed probe's recorded steps count too, so a resumed plan reports all its probes
        self.env_steps += len(busy) - len(real)
        self.slot_t[busy] += 1
        replayed = busy[self.replaying[busy] & (self.slot_t[busy] >= self.replay_steps[busy])]
        done = []
        for s in sorted([*ended, *replayed.tolist()]):
            p, k = self.slot_probe[s], int(self.slot_trial[s])
            if not p.known:
                ok, state = ended[s]
                p.trial_success[k] = bool(ok)
                p.trial_steps[k] = int(self.slot_t[s])
                p.trial_contact[k] = bool(self.slot_contact[s])
                if state is not None:
                    p._states[k] = state
            self.slot_probe[s], self.occupied[s] = None, False
            p._left -= 1
            if p._left == 0:
                if not p.known:
                    p.success = sum(p.trial_success) >= self.min_successes
                    p.end_state = p._states[min(p._states)] if p.success else None
                    p._states = {}
                done.append(p)
        return done

    def _load(self, slot: int, p: Probe, trial: int) -> None:
        self.sims.set_state(self.states[p.src], [slot])
        if trial > 0:    # a fixed function of the edge and the trial, so that plans are reproducible
            rng = np.random.default_rng([self.seed, trial, *(c + 2**16 for c in (*p.src, *p.dst))])
            self.sims.jitter([slot], self.trial_noise, rng, self.trial_shift)
        self.sims.set_goal(self.layout.cell_center(p.dst), [slot])

    def _simulate(self, slots: np.ndarray) -> dict[int, tuple[bool, np.ndarray | None]]:
        """One env step of `slots`; {slot: (success, end state if success)} of the probes that ended."""
        sims = self.sims
        _, _, term, _, info = sims.step(self.agent.act(sims.observe(slots)), slots)
        self.env_steps += len(slots)
        self.slot_contact[slots] |= info["wall_contact"]
        ended = info["success"] | term | (self.slot_t[slots] + 1 >= self.probe_steps)
        return {int(s): (bool(ok), sims.get_state([s])[0] if ok else None)
                for s, ok in zip(slots[ended], info["success"][ended])}

    def close(self):
        self.sims.close()


def plan(layout: Layout, runner: ProbeRunner, start_state: np.ndarray, *, mode: str = "async",
         band: float = 1.0, margin: int = 0, edge_speed: float = 0.0, contact_cost: float = 0.0,
         step_dt: float = 0.05, neighbours: list[tuple[int, int]] = NEIGHBOURS,
         journal_path: Path | None = None, resume: bool = False, progress: bool = True, label: str = "",
         edge_penalty: dict | None = None, off_axis_cost: float = 0.0, turn_cost: float = 0.0) -> dict:
    """Dijkstra from the start cell over the archive grid grown by `margin` cells on every side, each
    cell joined to the cells at the grid offsets `neighbours` (default the 8 neighbours).

    Which nodes are settled (popped) when:
    - exact: one node, once every probe has ended;
    - frontier: every node within `band` m of the smallest tentative distance, once every probe has ended;
    - async: whenever some node's tentative distance is within `band` of L, the smallest distance any
      unsettled node can still get: L = min(smallest tentative distance, min over pending probes of
      dist[src] + edge length; an edge costs at least its length). Probes of newly settled nodes
      start in the slots freed by ended ones, so the batch never drains between rounds. With band 0
      this is exact Dijkstra, in parallel.
    `edge_speed` (m/s, 0: off) raises an edge's cost to edge_speed * its probe's time (steps of
    `step_dt` s) where that is more than its length; `contact_cost` (m, 0: off) adds that many metres
    times the fraction of the probe's trials that touched a wall; `edge_penalty` {(src, dst): m} adds its
    metres to those edges (`hazard_penalty`). `off_axis_cost` multiplies an edge's cost by
    1 + off_axis_cost * |sin 2a|, a its heading (0 along a row or column, the most on a 45 degree
    diagonal), and `turn_cost` adds that many metres per 90 degrees it turns from the edge its source
    was reached by (`heading_cost`); the turn is known once the source is settled, so a cell's label
    stays one number and the result is the cheapest path under this rule only where no cheaper way
    into a cell would have turned less. Cells are archive indices (i, j); margin cells
    have indices below 0 or from nx on. Returns `dist` (nx + 2m, ny + 2m; path cost in metres, the
    path's length where no edge was slow) and `parent` (nx + 2m, ny + 2m, 2) indexed by
    (i + m, j + m), the margin m, and probe counts.
    """
    if mode not in ("exact", "frontier", "async"):
        raise ValueError(f"unknown mode '{mode}'")
    nx, ny = layout.resolution
    m = int(margin)
    start = tuple(int(c) for c in layout.cell_of(layout.start))
    dist = np.full((nx + 2 * m, ny + 2 * m), np.inf)
    parent = np.full((nx + 2 * m, ny + 2 * m, 2), -(10**6), dtype=int)
    settled = np.zeros((nx + 2 * m, ny + 2 * m), dtype=bool)

    def at(c):
        return c[0] + m, c[1] + m

    start_xy = np.asarray(layout.start, dtype=float)

    def leaving(c) -> np.ndarray:
        """Where an edge out of cell `c` is measured from (m): its centre, or for the start cell the start
        itself, where its probes begin: on AntTrap the ant stands 0.53 m from that cell's centre, on its
        corner, and from the centre the ways out of the U tie, one of them a step back into the U first."""
        return start_xy if c == start else layout.cell_center(c)

    def weight(p: Probe) -> float:
        """The edge's length (m), charged for its heading (`heading_cost`): a lower bound of its cost,
        known before the probe runs."""
        return heading_cost(p, float(np.linalg.norm(layout.cell_center(p.dst) - leaving(p.src))))

    def heading_cost(p: Probe, c: float) -> float:
        """`c` (m) charged for the edge's heading and its turn (`off_axis_cost`, `turn_cost`)."""
        if off_axis_cost <= 0 and turn_cost <= 0:
            return c
        came = None if p.src == start else layout.cell_center(p.src) - leaving(tuple(parent[at(p.src)]))
        return heading_charge(c, layout.cell_center(p.dst) - leaving(p.src), came, off_axis_cost, turn_cost)

    def cost(p: Probe) -> float:
        """The edge's cost (m) once its probe succeeded: its length, or more if the ant was slow,
        turned off a row or column, touched a wall, or went down on walks along it."""
        c = weight(p)
        if edge_speed > 0:
            t = np.mean([n for n, ok in zip(p.trial_steps, p.trial_success) if ok]) * step_dt
            c = max(c, heading_cost(p, edge_speed * float(t)))
        if edge_penalty:
            c += edge_penalty.get((p.src, p.dst), 0.0)
        return c + contact_cost * float(np.mean(p.trial_contact)) if contact_cost > 0 else c

    states = {start: start_state}
    dist[at(start)] = 0.0
    heap = [(0.0, start)]
    pending: list[tuple[float, int]] = []      # (dist[src] + weight, seq) of the probes not yet ended
    ended: set[int] = set()

    known: dict[tuple, Probe] = {}
    if resume and journal_path is not None and journal_path.exists():
        for line in journal_path.read_text().splitlines():
            try:
                j = json.loads(line)
            except json.JSONDecodeError:     # a line cut short by the kill
                continue
            trial_steps = j.get("trial_steps", [j["steps"]])
            if len(trial_steps) != runner.trials:
                raise UserError(f"--resume: the journal {journal_path} was written with {len(trial_steps)} "
                                f"trial(s) per probe, this run asks for {runner.trials}; pass the same --trials")
            known[(tuple(j["src"]), tuple(j["dst"]))] = Probe(
                tuple(j["src"]), tuple(j["dst"]), j["success"],
                _decode(j["state"]) if j["success"] else None, trial_steps=trial_steps,
                trial_success=j.get("trial_success", [j["success"]]),
                trial_contact=j.get("trial_contact", [False] * len(trial_steps)), known=True)
    journal = open(journal_path, "a" if resume else "w") if journal_path is not None else None

    def top() -> float:
        """Smallest valid tentative distance in the heap (stale entries dropped), inf if none."""
        while heap and (settled[at(heap[0][1])] or heap[0][0] > dist[at(heap[0][1])]):
            heapq.heappop(heap)
        return heap[0][0] if heap else np.inf

    def pending_bound() -> float:
        while pending and pending[0][1] in ended:
            heapq.heappop(pending)
        return pending[0][0] if pending else np.inf

    def pop_ready() -> list:
        if mode != "async" and runner.busy:
            return []
        limit = min(top(), pending_bound()) + (0.0 if mode == "exact" else band)
        popped = []
        while np.isfinite(top()) and top() <= limit and not (mode == "exact" and popped):
            _, u = heapq.heappop(heap)
            settled[at(u)] = True
            popped.append(u)
        return popped

    probes_run = probes_replayed = n_submitted = 0
    t0 = time.time()
    bar = progress_bar(total=nx * ny, unit="cell", desc=f"plan {layout.name}{label}", disable=not progress)
    try:
        while True:
            popped = pop_ready()
            new = []
            for u in popped:
                for di, dj in neighbours:
                    v = (u[0] + di, u[1] + dj)
                    if -m <= v[0] < nx + m and -m <= v[1] < ny + m and not settled[at(v)]:
                        p = known.get((u, v)) or Probe(u, v)
                        if dist[at(u)] + weight(p) >= dist[at(v)] - 1e-12:
                            continue     # could not improve v even if it succeeded: not worth a rollout
                        p.seq = n_submitted = n_submitted + 1
                        heapq.heappush(pending, (dist[at(u)] + weight(p), p.seq))
                        new.append(p)
            runner.submit(new, states)
            bar.update(sum(0 <= u[0] < nx and 0 <= u[1] < ny for u in popped))
            if not runner.busy:
                if np.isfinite(top()):
                    continue
                break
            finished = runner.step()
            fresh = [p for p in finished if not p.known]
            probes_run += len(fresh)
            probes_replayed += len(finished) - len(fresh)
            if journal is not None and fresh:
                for p in fresh:
                    journal.write(json.dumps({"src": p.src, "dst": p.dst, "success": p.success,
                                              "steps": sum(p.trial_steps), "trial_steps": p.trial_steps,
                                              "trial_success": p.trial_success, "trial_contact": p.trial_contact,
                                              "state": _encode(p.end_state) if p.success else None}) + "\n")
                journal.flush()
            for p in finished:     # slot order: deterministic, so that a replay yields the same plan
                ended.add(p.seq)
                if not p.success or settled[at(p.dst)]:
                    continue
                nd = dist[at(p.src)] + cost(p)
                if nd < dist[at(p.dst)] - 1e-12:
                    dist[at(p.dst)], parent[at(p.dst)] = nd, p.src
                    states[p.dst] = p.end_state
                    heapq.heappush(heap, (nd, p.dst))
            if finished:
                bar.set_postfix(probes=probes_run, probes_s=f"{probes_run / max(time.time() - t0, 1e-9):.0f}")
    finally:
        bar.close()
        if journal is not None:
            journal.close()
    return {"dist": dist, "parent": parent, "margin": m, "start": start, "probes": probes_run + probes_replayed,
            "probes_run": probes_run, "probes_replayed": probes_replayed}


def tally_upsets(layout: Layout, cells: list[dict], res: dict, tally: dict) -> None:
    """Add walks to `tally` {(src, dst): [upsets, walks]}, keyed by the edges (cell indices) of a plan's
    paths. `res` is `evaluate_routes` of the routes to the plan cell records `cells`, in order. A walk
    counts on each edge of its path up to the one nearest to where it fell or turned over (its final
    position), and as an upset there; a walk that stayed upright counts on every edge."""
    for c, ends, upsets in zip(cells, res["final_xy"], res["fell"] | res["flipped"]):
        path = np.asarray(c["path"], dtype=float).reshape(-1, 2)
        if len(path) < 2:
            continue          # the start cell's route: no edge to blame
        index = [tuple(v) for v in layout.cell_of(path, clip=False).tolist()]      # margin cells keep theirs
        edges = list(zip(index[:-1], index[1:]))
        for xy, upset in zip(ends, upsets):
            last = int(np.argmin(segment_projection(xy, path[:-1], path[1:])[1])) if upset else len(edges) - 1
            for e in edges[:last + 1]:
                tally.setdefault(e, [0, 0])[1] += 1
            tally[edges[last]][0] += int(upset)


def hazard_penalty(tally: dict, cost: float, blame: str = "edge",
                   neighbours: list[tuple[int, int]] = NEIGHBOURS, prior: float = 0.0) -> dict:
    """{edge: m} for `plan`'s `edge_penalty`: -cost * ln(1 - h), h = upsets / (walks + 1) capped at 0.9.
    Summed along a path it is cost times minus the log of the chance to stay upright to its end.
    blame "edge": h per edge of the `tally_upsets` tally, for the edges with upsets. "source": h per
    cell, pooled over the tallied edges out of it (a walk leaves a cell by one edge, so their walks
    add up to those that reached it), charged to every edge out of the cell at the grid offsets
    `neighbours`, walked or not: the edge beside a blamed one passes the same place.
    `prior` > 0 (walks): h = (upsets + prior * h0) / (walks + prior), h0 the mean rate over all of
    them, and the charge -cost * ln((1 - h) / (1 - h0)), none where that is not positive, so that
    one upset in a few walks counts for less, and an edge as safe as the average costs nothing."""
    if blame == "edge":
        rates = tally
    elif blame == "source":
        rates = {}
        for (src, _), (u, n) in tally.items():
            pooled = rates.setdefault(src, [0, 0])
            pooled[0], pooled[1] = pooled[0] + u, pooled[1] + n
    else:
        raise ValueError(f"unknown blame '{blame}'")
    if prior <= 0:
        charge = {k: -cost * float(np.log1p(-min(u / (n + 1.0), 0.9))) for k, (u, n) in rates.items() if u}
    else:
        h0 = sum(u for u, _ in rates.values()) / max(sum(n for _, n in rates.values()), 1)
        excess = {k: -cost * float(np.log((1 - min((u + prior * h0) / (n + prior), 0.9)) / (1 - h0)))
                  for k, (u, n) in rates.items() if u}
        charge = {k: m for k, m in excess.items() if m > 0}
    if blame == "source":
        return {(src, (src[0] + di, src[1] + dj)): m for src, m in charge.items() for di, dj in neighbours}
    return charge


def merge_frame_plans(plans: dict[str, list[dict]]) -> tuple[list[dict], dict]:
    """Per cell, the cheapest of the plans {label: plan_to_json cells, each with its `frame`} (one per
    frame and start state): its cell record. Ties go to the plan with the lower mean cost over the
    cells it reached. Returns the cells (`frame` None where no plan reached one) and, per plan, its
    reached cells, mean cost and the cells it gave the merge."""
    def mean_cost(cells):
        d = [c["dist"] for c in cells if c["reached"]]
        return float(np.mean(d)) if d else float("inf")
    order = sorted(plans, key=lambda f: mean_cost(plans[f]))
    merged, chosen = [], dict.fromkeys(plans, 0)
    for i in range(len(plans[order[0]])):
        best = None
        for f in order:
            c = plans[f][i]
            if c["reached"] and (best is None or c["dist"] < best[1]["dist"] - 1e-9):
                best = (f, c)
        if best is None:
            merged.append(dict(plans[order[0]][i], frame=None))
            continue
        merged.append(best[1])
        chosen[best[0]] += 1
    summary = {f: {"reached_cells": sum(c["reached"] for c in plans[f]), "mean_cost": mean_cost(plans[f]),
                   "chosen_cells": chosen[f]} for f in order}
    return merged, summary


def with_safest_frames(layout: Layout, cells: list[dict], table: dict) -> list[dict]:
    """The cells with each reached one's `frame` the one its route, as the evaluator walks it from the
    layout's start, risks the fewest upsets in by `table` (`envs.turns.load_turn_table`, `safest_frame`)."""
    from eval_corrected import route_waypoints
    return [dict(c, frame=safest_frame(np.vstack([layout.start, route_waypoints(c["path"])]), table))
            if c["reached"] else c for c in cells]


def with_corner_tolerances(plans: dict[str, list[dict]], tolerances: list[float]) -> dict[str, list[dict]]:
    """The plans with each cell's `corner_tolerance` (m): unchanged for the default alone; every
    cell set to it for one other; for several, a copy of every plan per tolerance, `<label>~ct<t>`,
    for the walks to choose among."""
    if tolerances == [CORNER_TOLERANCE]:
        return plans
    if len(tolerances) == 1:
        return {label: [dict(c, corner_tolerance=tolerances[0]) for c in cells] for label, cells in plans.items()}
    return {f"{label}~ct{t:g}": [dict(c, corner_tolerance=t) for c in cells]
            for label, cells in plans.items() for t in tolerances}


def walk_frame_routes(agent, layout: Layout, plans: dict[str, list[dict]], trials: int, success_radius: float,
                      seed: int = ROUTE_TRIAL_SEED, progress: bool = True,
                      only: dict[str, list[int]] | None = None, journal: Path | None = None,
                      resume: bool = False) -> tuple[dict[str, dict], int]:
    """Walk each plan's route to each cell it reached (or, with `only`, to the cells {label: [cell
    index]} given) `trials` times from the start, in the plan's frame, as the evaluator does (its
    look-ahead, the final cell held to the episode's end), with the reset noise of seed stream `seed`.
    Returns {label: {stat: array (n_cells,)}} over the plan's cell list, the `WALK_STATS`: walks that
    ended inside the cell, the mean first step within `success_radius` of its centre (a walk that
    never got there counts the episode length), the mean final distance (m) to the centre, walks that
    fell or ended on the ant's back, and the number of walks; NaN where the cell was not walked; and
    the walks' env steps. With a `journal` the walks are journaled, and with `resume` read back
    (`evaluate_units`, whose env steps count the replayed ones too)."""
    from eval_corrected import evaluate_routes, route_of_cell
    units = [(f, i) for f, cells in plans.items() for i, c in enumerate(cells)
             if c["reached"] and (only is None or i in only.get(f, ()))]
    routes = [route_of_cell(plans[f][i]) for f, i in units]
    res = evaluate_routes(agent, layout, routes, trials, success_radius=success_radius, seed=seed, progress=progress,
                          journal=journal, resume=resume)
    T = layout.episode_length
    out = {f: {k: np.full(len(cells), np.nan) for k in WALK_STATS} for f, cells in plans.items()}
    upset = res["fell"] | res["flipped"]
    for u, ((f, i), r) in enumerate(zip(units, routes)):
        xy, cell = res["final_xy"][u], np.array(r.cell)
        out[f]["in_cell"][i] = sum(np.array_equal(layout.cell_of(p), cell) for p in xy)
        out[f]["arrival"][i] = np.where(res["arrival"][u] >= 0, res["arrival"][u], T).mean()
        out[f]["error"][i] = np.linalg.norm(xy - layout.cell_center(r.cell), axis=1).mean()
        out[f]["upset"][i] = upset[u].sum()
        out[f]["walks"][i] = trials
    return out, int(res["env_steps"])


def pool_walks(a: dict[str, dict], b: dict[str, dict]) -> dict[str, dict]:
    """The walks of two `walk_frame_routes` calls over the same plans, as if walked in one: counts
    add, means are weighted by the walks behind them; a cell walked in one call only keeps its stats."""
    out = {}
    for f in a:
        wa, wb = np.nan_to_num(a[f]["walks"]), np.nan_to_num(b[f]["walks"])
        n = wa + wb
        with np.errstate(invalid="ignore"):
            pooled = {k: np.nan_to_num(a[f][k]) + np.nan_to_num(b[f][k]) for k in ("in_cell", "upset", "walks")}
            for k in ("arrival", "error"):
                pooled[k] = (np.nan_to_num(a[f][k]) * wa + np.nan_to_num(b[f][k]) * wb) / n
        out[f] = {k: np.where(n > 0, pooled[k], np.nan) for k in WALK_STATS}
    return out


def plan_upset_rates(walks: dict[str, dict]) -> dict[str, float]:
    """Per plan, the share of all its routes' walks that fell or ended on the ant's back."""
    return {f: float(np.nansum(w["upset"]) / max(np.nansum(w["walks"]), 1)) for f, w in walks.items()}


def route_scores(walks: dict[str, dict], score: str = "walks") -> dict[str, np.ndarray]:
    """Per plan, each route's estimated chance (n_cells,) that a walk ends inside its cell (NaN where
    not walked), by --route-score: "walks", in_cell / walks; "pooled-upsets", (1 - the plan's
    `plan_upset_rates`) * in_cell / the route's upright walks (0 where every walk upset)."""
    if score == "walks":
        return {f: w["in_cell"] / w["walks"] for f, w in walks.items()}
    rates = plan_upset_rates(walks)
    out = {}
    for f, w in walks.items():
        upright = w["walks"] - w["upset"]
        with np.errstate(invalid="ignore", divide="ignore"):
            inside = np.where(upright > 0, np.minimum(w["in_cell"] / upright, 1.0), 0.0)
        out[f] = np.where(np.isnan(w["walks"]), np.nan, (1.0 - rates[f]) * inside)
    return out


def _walk_key(plans, walks, scores, f, i):
    """Order of a plan's route to cell i: the higher `route_scores` score, then the sooner mean
    arrival, then the smaller mean final distance, then the cheaper route."""
    w = walks[f]
    return (-scores[f][i], w["arrival"][i], w["error"][i], plans[f][i]["dist"])


def runoff_routes(plans: dict[str, list[dict]], walks: dict[str, dict], n: int,
                  score: str = "walks") -> dict[str, list[int]]:
    """Per cell, the best `n` plans' routes by `_walk_key` among those whose walks ended inside the
    cell at least once, where there are two such or more: {label: [cell index]}, the routes that more
    walks should choose between. The best of many routes on two walks each is often a lucky one."""
    scores = route_scores(walks, score)
    out = {f: [] for f in plans}
    for i in range(len(next(iter(plans.values())))):
        options = [f for f in plans if plans[f][i]["reached"] and walks[f]["in_cell"][i] > 0]
        if len(options) >= 2:
            for f in sorted(options, key=lambda f: _walk_key(plans, walks, scores, f, i))[:n]:
                out[f].append(i)
    return out


def choose_by_route_trials(plans: dict[str, list[dict]], walks: dict[str, dict],
                           merged: list[dict], score: str = "walks") -> tuple[list[dict], dict]:
    """Per cell, the route of the plan whose walks (`walk_frame_routes`, maybe pooled with a runoff's)
    rank first by `_walk_key` (`route_scores` by `score`), among the routes walked most often for that
    cell (after a runoff, its finalists). The cell record (with its plan's `frame`) gets `route_trials`
    (that plan's `WALK_STATS`); cells no plan reached keep their record in `merged` (`merge_frame_plans`)."""
    scores = route_scores(walks, score)
    merged = list(merged)
    chosen = dict.fromkeys(plans, 0)
    for i, cell in enumerate(merged):
        options = [f for f in plans if plans[f][i]["reached"]]
        if not options:
            continue
        most = max(walks[f]["walks"][i] for f in options)
        best = min((f for f in options if walks[f]["walks"][i] == most),
                   key=lambda f: _walk_key(plans, walks, scores, f, i))
        merged[i] = dict(plans[best][i], route_trials={k: float(walks[best][k][i]) for k in WALK_STATS})
        chosen[best] += 1
    return merged, chosen


def choose_routes(agent, layout: Layout, plans: dict[str, list[dict]], cells: list[dict], summary: dict,
                  trials: int, runoff: int, runoff_trials: int, success_radius: float, seed: int, runoff_seed: int,
                  journal_stem: Path, score: str = "walks", resume: bool = False) -> tuple[list[dict], dict]:
    """Per cell, the route among `plans` ({label: cell list, aligned}) that walks best: every route
    walked `trials` times (`walk_frame_routes`, reset noise of seed stream `seed`), then, with
    `runoff` > 0, each cell's best `runoff` routes `runoff_trials` times more (`runoff_seed`), and
    chosen by all their walks (`choose_by_route_trials`; cells no plan reached keep their record in
    `cells`). The walks are journaled at `<journal_stem>.walks.jsonl` and `.runoff.jsonl`. Returns the
    cells and a summary of the walks; `summary` ({label: dict}) gets each plan's chosen cells and upset
    rate."""
    t1 = time.time()
    walks, walk_steps = walk_frame_routes(agent, layout, plans, trials, success_radius, seed, resume=resume,
                                          journal=journal_stem.with_name(f"{journal_stem.name}.walks.jsonl"))
    walk_time, runoff_summary = time.time() - t1, None
    if runoff:
        t2 = time.time()
        finalists = runoff_routes(plans, walks, runoff, score)
        runoff_walks, runoff_steps = walk_frame_routes(
            agent, layout, plans, runoff_trials, success_radius, runoff_seed, only=finalists, resume=resume,
            journal=journal_stem.with_name(f"{journal_stem.name}.runoff.jsonl"))
        walks = pool_walks(walks, runoff_walks)
        runoff_summary = {"routes": runoff, "trials": runoff_trials, "seed": runoff_seed,
                          "cells": len(set().union(*finalists.values())),
                          "episodes": sum(map(len, finalists.values())) * runoff_trials, "env_steps": runoff_steps,
                          "wall_time_s": time.time() - t2}
    cells, chosen = choose_by_route_trials(plans, walks, cells, score)
    upset_rates = plan_upset_rates(walks)
    for f, n in chosen.items():
        summary.setdefault(f, {}).update(chosen_cells=n, walks_upset=upset_rates[f])
    walked = [c["route_trials"] for c in cells if c.get("route_trials")]
    return cells, {"trials": trials, "seed": seed,
                   "episodes": int(sum(np.isfinite(w["in_cell"]).sum() for w in walks.values())) * trials,
                   "env_steps": walk_steps,
                   "cells_ended_inside_every_walk": int(sum(w["in_cell"] == w["walks"] for w in walked)),
                   "wall_time_s": walk_time, **({"runoff": runoff_summary} if runoff_summary else {})}


def archive_view(result: dict, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """dist (nx, ny) and parent (nx, ny, 2) of the archive cells alone."""
    m, (nx, ny) = result["margin"], layout.resolution
    return result["dist"][m:m + nx, m:m + ny], result["parent"][m:m + nx, m:m + ny]


def tree_path(layout: Layout, result: dict, cell) -> list[list[float]]:
    """Cell centres (m) from the start cell to `cell` along the shortest-path tree."""
    m, path, c = result["margin"], [], tuple(cell)
    while c[0] > -(10**6):
        path.append(layout.cell_center(c).tolist())
        c = tuple(result["parent"][c[0] + m, c[1] + m])
    return path[::-1]


def plan_to_json(layout: Layout, result: dict) -> list[dict]:
    nx, ny = layout.resolution
    dist, parent = archive_view(result, layout)
    cells = []
    for i in range(nx):
        for j in range(ny):
            reached = bool(np.isfinite(dist[i, j]))
            par = parent[i, j]
            cells.append({"index": [i, j], "center": layout.cell_center((i, j)).tolist(), "reached": reached,
                          "dist": float(dist[i, j]) if reached else None,
                          "parent": [int(par[0]), int(par[1])] if reached and par[0] > -(10**6) else None,
                          "path": tree_path(layout, result, (i, j)) if reached else []})
    return cells


def draw_layout(ax, layout: Layout) -> None:
    """Walls (capsules as thick segments, boxes as rectangles) and the archive bounds, in metres."""
    import matplotlib.patches as mpatches
    lo, hi = np.asarray(layout.low), np.asarray(layout.high)
    ax.add_patch(mpatches.Rectangle(lo, *(hi - lo), fill=False, ls="--", lw=0.8, ec="grey"))
    for w in layout.walls:
        a, b = np.asarray(w.start), np.asarray(w.end)
        v = b - a
        n = np.array([-v[1], v[0]]) / (np.linalg.norm(v) + 1e-12) * w.radius
        corners = np.array([a + n, b + n, b - n, a - n])
        ax.fill(corners[:, 0], corners[:, 1], color="dimgray", zorder=3)
        for c in (a, b):
            ax.add_patch(mpatches.Circle(c, w.radius, color="dimgray", zorder=3))
    for b in layout.boxes:
        ax.add_patch(mpatches.Rectangle(np.asarray(b.center) - b.half_size, 2 * b.half_size[0],
                                        2 * b.half_size[1], color="dimgray", zorder=3))
    ax.set_xlim(lo[0] - 1, hi[0] + 1)
    ax.set_ylim(lo[1] - 1, hi[1] + 1)
    ax.set_aspect("equal")


def plot_plan(layout: Layout, cells: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    nx, ny = layout.resolution
    grid = np.full((ny, nx), np.nan)
    for c in cells:
        if c["reached"]:
            grid[c["index"][1], c["index"][0]] = c["dist"]
    fig, ax = plt.subplots(figsize=(7, 7 * (layout.high[1] - layout.low[1] + 2) / (layout.high[0] - layout.low[0] + 2)
                                    + 0.8))
    im = ax.imshow(grid, origin="lower", extent=(layout.low[0], layout.high[0], layout.low[1], layout.high[1]),
                   cmap="viridis", alpha=0.8, zorder=1)
    for c in cells:
        if c["reached"] and c["parent"] is not None:
            a, b = layout.cell_center(c["parent"]), np.asarray(c["center"])
            ax.plot([a[0], b[0]], [a[1], b[1]], color="white", lw=0.6, zorder=2)
    draw_layout(ax, layout)
    ax.plot(*layout.start, marker="*", color="red", ms=12, zorder=4)
    fig.colorbar(im, ax=ax, fraction=0.04, label="shortest-path distance (m)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main() -> None:
    args = check_args(tyro.cli(Args))
    torch.set_num_threads(1)   # the sims' threads fill the cores; small matmuls need no OpenMP team
    layout = load_layout(args.env)
    if args.probe_steps < 1 or args.batch < 1 or min(args.band, args.trial_noise, args.trial_shift,
                                                      args.edge_speed, args.contact_cost,
                                                      args.neighbour_radius, args.off_axis_cost,
                                                      args.turn_cost) < 0:
        raise UserError("--probe-steps and --batch must be positive; --band, --trial-noise, --trial-shift, "
                        "--edge-speed, --contact-cost, --neighbour-radius, --off-axis-cost and --turn-cost "
                        "non-negative")
    if args.route_trials < 0 or args.runoff_routes < 0 or args.runoff_trials < 1:
        raise UserError(f"--route-trials and --runoff-routes must be 0 or more and --runoff-trials at least 1, got "
                        f"{args.route_trials}, {args.runoff_routes} and {args.runoff_trials}")
    if args.hazard_rounds < 0 or args.hazard_walks < 1 or args.hazard_cost < 0 or args.hazard_prior < 0:
        raise UserError(f"--hazard-rounds must be 0 or more, --hazard-walks at least 1 and --hazard-cost and "
                        f"--hazard-prior non-negative, got {args.hazard_rounds}, {args.hazard_walks}, "
                        f"{args.hazard_cost} and {args.hazard_prior}")
    if args.runoff_routes and not args.route_trials:
        raise UserError("--runoff-routes walks the best routes of --route-trials again: give --route-trials too")
    tolerances = corner_tolerances(args.corner_tolerances, "--corner-tolerances")
    if len(tolerances) > 1 and not args.route_trials:
        raise UserError("several --corner-tolerances are chosen among by walking: give --route-trials too")
    frames = frame_names(args.frames)
    if args.start_seeds < 1:
        raise UserError(f"--start-seeds must be at least 1, got {args.start_seeds}")
    if args.route_trials and len(frames) * args.start_seeds * len(tolerances) < 2:
        raise UserError("--route-trials chooses among several plans' routes: give two frames or more (--frames all), "
                        "--start-seeds 2 or more, or two --corner-tolerances")
    risk_table = load_turn_table(args.frame_risk) if args.frame_risk else None
    agent, _ = load_policy(args.ckpt)
    if args.success_radius <= 0:
        raise UserError("--success-radius must be positive")
    success_radius = float(args.success_radius)
    out = Path(args.out or f"results/plan_{layout.name}.json")
    journal = Path(args.journal or f"runs/plan_{layout.name}.journal.jsonl")
    refuse_overwrite({"--ckpt": args.ckpt, "--env": args.env, "--frame-risk": args.frame_risk},
                     {"--out": out, "its drawing": out.with_suffix(".png"), "--journal": journal})
    journal.parent.mkdir(parents=True, exist_ok=True)

    seeds = [args.seed + k for k in range(args.start_seeds)]
    # one plan per (start state, frame); the first start's keep the names of a one-start plan
    plan_keys = [(s, name, name if s == args.seed else f"{name}@seed{s}") for s in seeds for name in frames]
    several = len(plan_keys) > 1
    stem = journal.name.replace(".journal.jsonl", "")
    journals = {label: journal if not several else
                journal.with_name(stem + ("" if s == args.seed else f".seed{s}") + f".{name}.journal.jsonl")
                for s, name, label in plan_keys}
    # a resumed run may have stopped before some plans began: those start afresh, but with no
    # journal at all the paths are wrong
    if args.resume and not any(path.exists() for path in journals.values()):
        raise UserError(f"--resume: no journal at {', '.join(map(str, journals.values()))}")
    start_sims = AntGoalSims(layout, len(seeds))     # every frame of a start plans from the same state
    start_sims.seed(seeds)
    start_sims.reset()
    start_states = dict(zip(seeds, start_sims.get_state()))
    start_sims.close()
    t0 = time.time()
    plans, probes, env_steps = {}, 0, 0
    hazard = {"rounds": args.hazard_rounds, "walks": args.hazard_walks, "cost": args.hazard_cost,
              "blame": args.hazard_blame, "prior": args.hazard_prior, "seed": HAZARD_SEED + args.seed,
              "corner_tolerance": tolerances[0], "episodes": 0, "env_steps": 0, "wall_time_s": 0.0, "walks_upset": {}}
    neighbours = neighbour_offsets(layout.cell_size, args.neighbour_radius)
    for s, name, label in plan_keys:
        tally, penalty = {}, {}
        base = journals[label].name.replace(".journal.jsonl", "")
        for r in range(args.hazard_rounds + 1):
            path = journals[label].with_name(f"{base}.hazard{r}.journal.jsonl") if r else journals[label]
            runner = ProbeRunner.from_args(in_frame(agent, name), layout, args)
            try:
                result = plan(layout, runner, start_states[s], mode=args.mode, band=args.band, margin=args.margin,
                              edge_speed=args.edge_speed, contact_cost=args.contact_cost, step_dt=runner.sims.dt,
                              neighbours=neighbours, off_axis_cost=args.off_axis_cost, turn_cost=args.turn_cost,
                              journal_path=path, resume=args.resume, edge_penalty=penalty,
                              label=(f" {label}" if several else "") + (f" hazard round {r}" if r else ""))
            finally:
                runner.close()
            plans[label] = [dict(c, frame=name, **({"start_seed": s} if args.start_seeds > 1 else {}))
                            for c in plan_to_json(layout, result)]
            if risk_table is not None:
                plans[label] = with_safest_frames(layout, plans[label], risk_table)
            probes, env_steps = probes + result["probes"], env_steps + runner.env_steps
            reached = [c for c in plans[label] if c["reached"]]
            if r == args.hazard_rounds or not reached:
                break
            from eval_corrected import evaluate_routes, route_of_cell
            t1 = time.time()
            res = evaluate_routes(agent, layout, [route_of_cell(dict(c, corner_tolerance=tolerances[0])) for c in reached],
                                  args.hazard_walks, success_radius=success_radius, seed=HAZARD_SEED + args.seed + r,
                                  journal=journals[label].with_name(f"{base}.hazard{r}.walks.jsonl"), resume=args.resume)
            tally_upsets(layout, reached, res, tally)
            penalty = hazard_penalty(tally, args.hazard_cost, args.hazard_blame, neighbours, args.hazard_prior)
            hazard["walks_upset"].setdefault(label, []).append(float((res["fell"] | res["flipped"]).mean()))
            hazard["episodes"] += len(reached) * args.hazard_walks
            hazard["env_steps"] += int(res["env_steps"])
            hazard["wall_time_s"] += time.time() - t1
    plans = with_corner_tolerances(plans, tolerances)
    cells, frame_summary = merge_frame_plans(plans)
    route_trials = None
    if args.route_trials:
        cells, route_trials = choose_routes(agent, layout, plans, cells, frame_summary, args.route_trials,
                                            args.runoff_routes, args.runoff_trials, success_radius,
                                            ROUTE_TRIAL_SEED + args.seed, RUNOFF_SEED + args.seed,
                                            journal.with_name(stem), args.route_score, args.resume)
    wall = time.time() - t0
    n_reached = sum(c["reached"] for c in cells)
    doc = {"env": layout.name, "layout": layout.to_dict(), "ckpt": args.ckpt, "cells": cells,
           "probes": probes, "env_steps": env_steps, "wall_time_s": wall,
           "reached_cells": n_reached, "success_radius": success_radius, "frames": frame_summary,
           **({"route_trials": route_trials} if route_trials else {}),
           **({"hazard": hazard} if args.hazard_rounds else {}),
           **({"walked_frames": dict(Counter(c["frame"] for c in cells if c["reached"]))} if risk_table else {}),
           "args": asdict(args)}
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps(doc)))
    png = out.with_suffix(".png")
    plot_plan(layout, cells, png, f"{layout.name}: {n_reached}/{len(cells)} cells reached "
                                  f"({args.mode}, {len(frames)} frame(s) x {args.start_seeds} start(s), {probes} probes, {wall:.0f} s)")
    if several:
        print("plans: " + ", ".join(f"{f} {v['chosen_cells']} cells (mean cost {v['mean_cost']:.2f} m)"
                                     for f, v in frame_summary.items()))
    if route_trials:
        print(f"route trials: {route_trials['episodes']:,} walks in {route_trials['wall_time_s']:.0f} s; "
              f"{route_trials['cells_ended_inside_every_walk']} cells ended inside in all their walks; "
              "walks that fell or turned over: " + ", ".join(f"{f} {v['walks_upset']:.1%}" for f, v in frame_summary.items()))
    if args.hazard_rounds:
        print(f"hazard rounds: {hazard['episodes']:,} walks in {hazard['wall_time_s']:.0f} s; walks that fell or turned "
              "over, by round: " + ", ".join(f"{f} " + "/".join(f"{u:.1%}" for u in v) for f, v in hazard["walks_upset"].items()))
    if route_trials and "runoff" in route_trials:
        r = route_trials["runoff"]
        print(f"runoff: {r['episodes']:,} more walks of up to {r['routes']} routes in each of {r['cells']} cells "
              f"in {r['wall_time_s']:.0f} s")
    print(f"{layout.name}: reached {n_reached}/{len(cells)} cells with {probes} probes "
          f"({env_steps:,} env steps) in {wall:.0f} s -> {out}, {png}")


if __name__ == "__main__":
    run_cli(main)
