"""Probing the graph's edges: batched rollouts of the policy (`ProbeRunner`), their journal
(`ProbeJournal`) and the rule for when Dijkstra may settle a node while probes still run (`Frontier`).

A probe is one edge (src, dst) of the archive grid: the policy, started from the simulator state
saved when `src` was reached, is handed `dst`'s centre as its goal for at most `probe_steps` steps.
"""
from __future__ import annotations

import base64
import heapq
import json
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs import AntGoalSims, Layout, UserError
from envs.validation import read_text

# The paper's graph: each cell joined to its neighbours along the axes and the diagonals.
NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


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
    def from_args(cls, agent, layout: Layout, args) -> ProbeRunner:
        """The runner the planner's `Args` describe (probe length, radius, batch, trials)."""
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



class ProbeJournal:
    """The probes of one plan, a JSON line each (src, dst, success, the steps, success and wall
    contact of each trial, the end state), appended as they end; `read` gives them back to a
    resumed plan as `known` probes, which replay their recorded steps without simulating."""

    def __init__(self, path: Path | None, resume: bool = False):
        self.path, self.resume = path, resume
        self.file = None

    def read(self, trials: int) -> dict[tuple, Probe]:
        """{(src, dst): Probe} of the journal's probes (none unless resuming); lines cut short by a
        kill are skipped. A journal of another number of trials per probe is refused."""
        known: dict[tuple, Probe] = {}
        if not (self.resume and self.path is not None and self.path.exists()):
            return known
        for n, line in enumerate(read_text(self.path, "--resume: the journal").splitlines(), 1):
            try:
                j = json.loads(line)
            except json.JSONDecodeError:     # a line cut short by the kill
                continue
            p = self._probe(j, trials, n)
            known[(p.src, p.dst)] = p
        return known

    def _probe(self, j, trials: int, n: int) -> Probe:
        """The probe of journal line `n`; a line that parses but is not a probe record is refused."""
        def bad(what: str) -> UserError:
            return UserError(f"--resume: line {n} of the journal {self.path} is not a probe record ({what}); "
                             "delete the journal to plan afresh")
        if not isinstance(j, dict):
            raise bad("not a JSON object")
        cells = [j.get("src"), j.get("dst")]
        if not all(isinstance(c, list) and len(c) == 2 and all(type(v) is int for v in c) for c in cells):
            raise bad(f"src and dst must be cell indices [i, j], got {cells[0]!r} and {cells[1]!r}")
        if not isinstance(j.get("success"), bool):
            raise bad(f"success must be true or false, got {j.get('success')!r}")
        trial_steps = j.get("trial_steps", [j.get("steps")])
        if not (isinstance(trial_steps, list) and all(type(v) is int and v >= 0 for v in trial_steps)):
            raise bad(f"trial_steps must be a list of step counts, got {trial_steps!r}")
        if len(trial_steps) != trials:
            raise UserError(f"--resume: the journal {self.path} was written with {len(trial_steps)} "
                            f"trial(s) per probe, this run asks for {trials}; pass the same --trials")
        flags = {k: j.get(k, [j["success"]] if k == "trial_success" else [False] * trials)
                 for k in ("trial_success", "trial_contact")}
        for k, v in flags.items():
            if not (isinstance(v, list) and len(v) == trials and all(isinstance(b, bool) for b in v)):
                raise bad(f"{k} must be {trials} true/false values, got {v!r}")
        state = None
        if j["success"]:
            try:
                state = _decode(j["state"])
            except (KeyError, TypeError, ValueError):
                raise bad("a successful probe needs its end state") from None
        return Probe(tuple(cells[0]), tuple(cells[1]), j["success"], state, trial_steps=trial_steps,
                     trial_success=flags["trial_success"], trial_contact=flags["trial_contact"], known=True)

    def __enter__(self) -> ProbeJournal:
        if self.path is not None:
            self.file = open(self.path, "a" if self.resume else "w")
        return self

    def __exit__(self, *exc) -> None:
        if self.file is not None:
            self.file.close()

    def write(self, probes: list[Probe]) -> None:
        """Append the probes that were simulated (not replayed)."""
        if self.file is None or not probes:
            return
        for p in probes:
            self.file.write(json.dumps({"src": p.src, "dst": p.dst, "success": p.success,
                                        "steps": sum(p.trial_steps), "trial_steps": p.trial_steps,
                                        "trial_success": p.trial_success, "trial_contact": p.trial_contact,
                                        "state": _encode(p.end_state) if p.success else None}) + "\n")
        self.file.flush()


SETTLE_MODES = ("exact", "frontier", "async")


class Frontier:
    """Dijkstra's priority queue, with the rule for when its nodes are settled while probes run.

    `push(node, d)` offers a tentative distance; `probing(bound, seq)` records a probe started whose
    edge could bring its destination no nearer than `bound` m, and `ended(seq)` its end. `pop(busy)`
    settles and returns the nodes the mode allows now (`busy`: probes still queued or running):
    - exact: one node, the nearest, once every probe has ended (the paper's Dijkstra);
    - frontier: every node within `band` m of the nearest, once every probe has ended;
    - async: whenever some node's tentative distance is within `band` of L, the smallest distance any
      unsettled node can still get: L = min(nearest tentative distance, smallest bound of a running
      probe; an edge costs at least its lower bound). Probes of newly settled nodes start in the slots
      freed by ended ones, so the batch never drains between rounds. With band 0 the distances are
      exact Dijkstra's, computed in parallel.
    """

    def __init__(self, dist: np.ndarray, settled: np.ndarray, at, mode: str = "exact", band: float = 0.0):
        if mode not in SETTLE_MODES:
            raise ValueError(f"unknown mode '{mode}'")
        self.dist, self.settled, self.at, self.mode, self.band = dist, settled, at, mode, band
        self.heap: list[tuple[float, tuple]] = []
        self.pending: list[tuple[float, int]] = []      # (bound, seq) of the probes not yet ended
        self.done: set[int] = set()

    def push(self, node: tuple, d: float) -> None:
        heapq.heappush(self.heap, (d, node))

    def probing(self, bound: float, seq: int) -> None:
        heapq.heappush(self.pending, (bound, seq))

    def ended(self, seq: int) -> None:
        self.done.add(seq)

    def nearest(self) -> float:
        """Smallest valid tentative distance in the heap (stale entries dropped), inf if none."""
        heap = self.heap
        while heap and (self.settled[self.at(heap[0][1])] or heap[0][0] > self.dist[self.at(heap[0][1])]):
            heapq.heappop(heap)
        return heap[0][0] if heap else np.inf

    def pending_bound(self) -> float:
        """Smallest bound of a running probe, inf if none."""
        while self.pending and self.pending[0][1] in self.done:
            heapq.heappop(self.pending)
        return self.pending[0][0] if self.pending else np.inf

    def pop(self, busy: bool) -> list[tuple]:
        if self.mode != "async" and busy:
            return []
        limit = min(self.nearest(), self.pending_bound()) + (0.0 if self.mode == "exact" else self.band)
        popped = []
        while np.isfinite(self.nearest()) and self.nearest() <= limit and not (self.mode == "exact" and popped):
            _, u = heapq.heappop(self.heap)
            self.settled[self.at(u)] = True
            popped.append(u)
        return popped
