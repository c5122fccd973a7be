"""What the MAP-Elites-family baselines share: their policies, their rollouts and their archive on disk.

- `MLPPolicies`: P small deterministic MLPs (128-128, tanh or ReLU hidden layers, tanh output) stored
  as flat parameter vectors (P, D) and run with one batched matrix product per layer for all P at once.
- `policy_observation`: QDax's observation for these tasks, without contact forces: the torso xy
  normalised to [-1, 1] by the archive bounds (2), then qpos[2:] (13) and qvel (14): 29-d. The
  installed QDax also appends 6 x bodies contact forces; we leave them out, as the goal-conditioned
  policy does (envs/ant_goal.py).
- `evaluate_policies`: one episode per policy in `AntGoalSims` lanes (fitness = sum of the task reward,
  descriptor = final torso xy clipped to the bounds), optionally returning the transitions.
- `QDRun`: the run folder of a baseline (archive, iteration count, MCAP log, checkpoint, resume).
- `parse_qd_args`: a baseline's command line; with --resume, the run's stored arguments are the defaults.
- `save_archive` / `load_archive`: the archive as safetensors (weights only, no pickle).
"""
from __future__ import annotations

import itertools
import json
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from envs import ACT_DIM, AntGoalSims, Layout, UserError, load_layout
from envs.errors import interrupts_deferred
from envs.layout import layout_from_dict
from envs.progress import progress_bar
from envs.validation import COUNT, COUNT0, NON_NEGATIVE, check_args, refuse_overwrite
from mcap_log import McapLogger
from policy import atomic_write

ARCHIVE_FORMAT = "qd-archive-v1"
POLICY_OBS_DIM = 29


ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu}


class MLPPolicies:
    """Layout of a flat parameter vector for an MLP obs_dim -> hidden... -> act_dim: `activation`
    (tanh, or ReLU as in QDax's MLP) after each hidden layer, tanh after the last.

    A vector holds, layer by layer, the weight (in, out) row-major and then the bias (out,).
    """

    def __init__(self, obs_dim: int = POLICY_OBS_DIM, act_dim: int = ACT_DIM, hidden: tuple[int, ...] = (128, 128),
                 activation: str = "tanh"):
        if activation not in ACTIVATIONS:
            raise UserError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
        self.obs_dim, self.act_dim, self.hidden, self.activation = obs_dim, act_dim, tuple(hidden), activation
        sizes = [obs_dim, *self.hidden, act_dim]
        self.layers = list(zip(sizes[:-1], sizes[1:]))
        self.dim = sum(i * o + o for i, o in self.layers)

    def init(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n fresh parameter vectors (n, D): LeCun-uniform weights, zero biases (QDax's MLP init)."""
        out = np.zeros((n, self.dim), dtype=np.float32)
        off = 0
        for i, o in self.layers:
            lim = np.sqrt(3.0 / i)
            out[:, off:off + i * o] = rng.uniform(-lim, lim, (n, i * o))
            off += i * o + o
        return out

    def forward(self, params: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Actions (P, B, act_dim) in [-1, 1] of P policies (P, D) on their own observations (P, B, obs_dim).

        Differentiable in `params` (PGA-ME's policy-gradient variation trains P policies at once).
        """
        h, off, hidden_act = obs, 0, ACTIVATIONS[self.activation]
        for k, (i, o) in enumerate(self.layers):
            w = params[:, off:off + i * o].reshape(-1, i, o)
            b = params[:, off + i * o:off + i * o + o]
            h = (torch.tanh if k == len(self.layers) - 1 else hidden_act)(torch.baddbmm(b[:, None, :], h, w))
            off += i * o + o
        return h

    def act(self, params: torch.Tensor, obs: np.ndarray) -> np.ndarray:
        """One action (E, act_dim) for each of E envs, env e run by policy `params[e]` (E, D)."""
        with torch.no_grad():
            a = self.forward(params, torch.as_tensor(obs, dtype=params.dtype)[:, None, :])
        return a[:, 0].double().numpy()


def policy_observation(sims: AntGoalSims, idx, step_obs: np.ndarray | None = None,
                       xy: np.ndarray | None = None) -> np.ndarray:
    """(n, 29): torso xy scaled to [-1, 1] over the archive bounds, qpos[2:], qvel.

    After a step, pass its goal-relative observation `step_obs` (n, 29) and `info["xy"]` (n, 2):
    they hold the same qpos[2:] and qvel, so the sims' state is not read again."""
    if step_obs is None:
        qpos, qvel = sims.qpos(idx), sims.qvel(idx)
        xy, rest = qpos[:, :2], np.concatenate([qpos[:, 2:], qvel], axis=1)
    else:
        rest = step_obs[:, 2:]
    low, high = np.asarray(sims.layout.low), np.asarray(sims.layout.high)
    return np.concatenate([2.0 * (xy - low) / (high - low) - 1.0, rest], axis=1)


def evaluate_policies(sims: AntGoalSims | Sequence[AntGoalSims], policies: MLPPolicies, params: np.ndarray, seeds,
                      transitions: bool = False) -> dict:
    """One episode per policy (P of them, any number), run in the sims' slots, all stepped together.

    When a slot's episode ends (a fall, or the episode length), the slot starts the next policy's
    episode at once, so the batch stays full while policies fall at different times (random
    policies fall after ~70 of 250 steps). Each episode starts from `mj_resetData` with its own
    seed, so a policy's result does not depend on its slot, its lane or the order.

    `sims` may be a list of lanes (`make_lanes`): each lane steps its own slots in its own thread,
    from one shared queue of policies, with no barrier between lanes. While one lane runs Python
    (the forward pass, the step's bookkeeping) another runs `mj_step`, which releases the GIL: one
    set of sims stepped in lock-step leaves a core idle for that time, and in the drain at the end
    of a batch, when few ants are left, most of the time (bench/bench_baselines.py, BENCHMARKS.md).

    Returns fitness (P,) = sum of the task reward until the episode ends, descriptor (P, 2) =
    final torso xy clipped to the bounds, env_steps; with `transitions`, also obs, action, reward,
    next_obs (n, ...) and terminated (n,) of every step taken, ordered by policy and then by step.
    """
    lanes = [sims] if isinstance(sims, AntGoalSims) else list(sims)
    P = len(params)
    seeds = list(seeds)
    weights = torch.as_tensor(np.asarray(params, dtype=np.float32))
    fitness, descriptor = np.zeros(P), np.zeros((P, 2))
    queued, lock = iter(range(P)), threading.Lock()

    def take(n: int) -> list[int]:
        with lock:
            return list(itertools.islice(queued, n))

    def run(lane: AntGoalSims) -> tuple[int, dict]:
        return _run_lane(lane, policies, weights, seeds, take, fitness, descriptor, transitions)

    if len(lanes) == 1:
        done = [run(lanes[0])]
    else:
        with interrupts_deferred(), ThreadPoolExecutor(len(lanes)) as pool:
            done = list(pool.map(run, lanes))
    out = {"fitness": fitness, "descriptor": descriptor, "env_steps": sum(n for n, _ in done)}
    if transitions:
        buf = {k: np.concatenate([b[k] for _, b in done]) for k in done[0][1]}
        order = np.lexsort((buf.pop("t"), buf.pop("policy")))
        out.update({k: v[order] for k, v in buf.items()})
    return out


def _run_lane(sims: AntGoalSims, policies: MLPPolicies, weights: torch.Tensor, seeds: list, take,
              fitness: np.ndarray, descriptor: np.ndarray, transitions: bool) -> tuple[int, dict]:
    """One lane of `evaluate_policies`: its slots take policies from `take` until it is empty.
    Writes fitness and descriptor of the policies it ran; returns its env steps and transitions."""
    S = sims.num
    slot_policy = np.full(S, -1)             # -1: the slot is idle
    slot_t = np.zeros(S, dtype=np.int64)     # steps into the slot's episode
    # each slot's weights, copied in once per episode: gathering (S, D) rows on every step would copy
    # ~20 MB (256 policies of 21k parameters) per step, a quarter of the step's time
    slot_weights = torch.zeros(S, weights.shape[1])
    obs = np.zeros((S, POLICY_OBS_DIM))
    env_steps = 0
    buf: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated", "policy", "t")}
    live_weights: list = [None, None]        # (live slots, their weights): gathered again only when either changes

    def start(slots: np.ndarray) -> None:
        pols = take(len(slots))
        slots = slots[:len(pols)]
        if len(pols):
            live_weights[0] = None
            slot_policy[slots], slot_t[slots] = pols, 0
            slot_weights[torch.as_tensor(slots)] = weights[pols]
            sims.seed([seeds[p] for p in pols], slots)
            sims.reset(slots)
            obs[slots] = policy_observation(sims, slots)

    start(np.arange(S))
    while (slot_policy >= 0).any():
        a = np.flatnonzero(slot_policy >= 0)
        p = slot_policy[a]
        if len(a) == S:
            w = slot_weights
        else:     # the queue is empty and slots go idle: the live set changes only when an episode ends
            if live_weights[0] is None or not np.array_equal(live_weights[0], a):
                live_weights[:] = a, slot_weights[torch.as_tensor(a)]
            w = live_weights[1]
        action = policies.act(w, obs[a])
        step_obs, _, term, trunc, info = sims.step(action, a)
        next_obs = policy_observation(sims, a, step_obs, info["xy"])
        fitness[p] += info["task_reward"]
        env_steps += len(a)
        if transitions:
            for k, v in zip(buf, (obs[a], action, info["task_reward"], next_obs, term, p, slot_t[a])):
                buf[k].append(v)
        slot_t[a] += 1
        obs[a] = next_obs
        ended = term | trunc
        if ended.any():
            descriptor[p[ended]] = info["descriptor"][ended]
            slot_policy[a[ended]] = -1
            start(a[ended])
    empty = {"obs": (0, POLICY_OBS_DIM), "action": (0, ACT_DIM), "next_obs": (0, POLICY_OBS_DIM)}
    return env_steps, {k: np.concatenate(v) if v else np.zeros(empty.get(k, (0,))) for k, v in buf.items()}


def make_lanes(layout: Layout, slots: int, lanes: int) -> list[AntGoalSims]:
    """`slots` sims split into `lanes` lanes of one thread each, for `evaluate_policies`."""
    lanes = max(1, min(lanes, slots))
    return [AntGoalSims(layout, n, nthread=1) for n in np.diff(np.linspace(0, slots, lanes + 1).astype(int))]


# --- the archive on disk ---------------------------------------------------------------------------

def save_archive(path: str | Path, archive, meta: dict) -> None:
    """The elites of a pyribs GridArchive (solutions, objectives, measures, cells) + `meta`, atomically."""
    d = archive.data()
    cells = archive.int_to_grid_index(d["index"]) if len(d["index"]) else np.zeros((0, 2), dtype=np.int64)
    tensors = {"solutions": torch.as_tensor(np.asarray(d["solution"], dtype=np.float32)),
               "objectives": torch.as_tensor(np.asarray(d["objective"], dtype=np.float64)),
               "measures": torch.as_tensor(np.asarray(d["measures"], dtype=np.float64)),
               "cells": torch.as_tensor(np.asarray(cells, dtype=np.int64))}
    meta = {"format": ARCHIVE_FORMAT, **meta}
    atomic_write(Path(path), lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, tmp,
                                                   metadata={"qd": json.dumps(meta)}))


def load_archive(path: str | Path) -> tuple[dict, dict]:
    """(tensors as numpy, meta) of a saved archive; a clear UserError for anything else."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"archive '{path}' does not exist (make one with `python baselines/map_elites.py` "
                        "or `python baselines/pga_me.py`)")
    try:
        with safe_open(str(p), framework="numpy") as f:
            raw = (f.metadata() or {}).get("qd")
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as e:
        raise UserError(f"archive '{path}' is corrupt or not a safetensors file ({e})") from None
    try:
        meta = json.loads(raw) if raw else None
    except json.JSONDecodeError:
        meta = None
    if (not isinstance(meta, dict) or meta.get("format") != ARCHIVE_FORMAT
            or not {"solutions", "objectives", "measures", "cells"} <= set(tensors)):
        raise UserError(f"archive '{path}' is not a baseline archive (written by baselines/map_elites.py or pga_me.py)")
    check_archive(tensors, meta, f"archive '{path}'")
    return tensors, meta


def check_archive(tensors: dict, meta: dict, where: str) -> None:
    """Refuse (UserError naming `where` and the field) an archive whose metadata or elites do not fit
    together: the network's sizes, the layout, one cell, descriptor and objective per elite."""
    for key in ("method", "env"):
        if not isinstance(meta.get(key), str):
            raise UserError(f"{where}: metadata '{key}' must be a string, got {meta.get(key)!r}")
    if meta.get("obs_dim") != POLICY_OBS_DIM or meta.get("act_dim") != ACT_DIM:
        raise UserError(f"{where}: metadata 'obs_dim' and 'act_dim' must be {POLICY_OBS_DIM} and {ACT_DIM}, "
                        f"got {meta.get('obs_dim')!r} and {meta.get('act_dim')!r}")
    if meta.get("activation", "tanh") not in ACTIVATIONS:
        raise UserError(f"{where}: metadata 'activation' must be one of {', '.join(ACTIVATIONS)}, got {meta.get('activation')!r}")
    hidden = meta.get("hidden")
    if not (isinstance(hidden, list) and hidden and all(COUNT.accepts(h) and h <= 65_536 for h in hidden)):
        raise UserError(f"{where}: metadata 'hidden' must be a list of layer sizes (whole numbers 1..65,536), got {hidden!r}")
    for key in ("iteration", "env_steps"):
        if not (isinstance(meta.get(key), int) and COUNT0.accepts(meta[key])):
            raise UserError(f"{where}: metadata '{key}' must be a whole number, 0 or more, got {meta.get(key)!r}")
    if not NON_NEGATIVE.accepts(meta.get("wall_time_s")):
        raise UserError(f"{where}: metadata 'wall_time_s' must be a number of seconds, 0 or more, got {meta.get('wall_time_s')!r}")
    layout = layout_from_dict(meta.get("layout"), f"{where}: metadata layout")
    n = len(tensors["solutions"])
    shapes = {"solutions": (n, MLPPolicies(POLICY_OBS_DIM, ACT_DIM, tuple(hidden)).dim), "objectives": (n,),
              "measures": (n, 2), "cells": (n, 2)}
    for key, shape in shapes.items():
        t = np.asarray(tensors[key])
        if t.shape != shape:
            raise UserError(f"{where}: '{key}' has shape {t.shape}, the archive's {n} elites need {shape}")
        if key == "cells":
            if t.dtype.kind not in "iu" or (n and not ((t >= 0).all() and (t < np.asarray(layout.resolution)).all())):
                raise UserError(f"{where}: 'cells' must be whole cell indices within the {layout.resolution[0]}x"
                                f"{layout.resolution[1]} grid")
        elif t.dtype.kind != "f" or not np.isfinite(t).all():
            raise UserError(f"{where}: '{key}' must hold finite numbers")


def archive_policies(meta: dict) -> MLPPolicies:
    return MLPPolicies(meta["obs_dim"], meta["act_dim"], tuple(meta["hidden"]), meta.get("activation", "tanh"))


class EliteController:
    """Drives evaluation episodes with archive elites: episode e is run by elite `unit[e]`."""

    def __init__(self, policies: MLPPolicies, solutions: np.ndarray):
        self.policies, self.solutions = policies, torch.as_tensor(np.asarray(solutions, dtype=np.float32))

    def begin(self, sims: AntGoalSims, units: np.ndarray) -> None:
        self.weights = self.solutions[torch.as_tensor(units)]

    def act(self, sims: AntGoalSims, a: np.ndarray) -> np.ndarray:
        return self.policies.act(self.weights[torch.as_tensor(a)], policy_observation(sims, a))

    def journal_key(self) -> list:
        """What decides the actions: the network's shape and every elite's parameters."""
        key = [self.policies.obs_dim, self.policies.act_dim, self.policies.hidden, self.solutions]
        return key if self.policies.activation == "tanh" else [*key, self.policies.activation]


# --- a run: archive, checkpoint, resume, log -------------------------------------------------------

@dataclass
class QDArgs:
    """Arguments every baseline takes."""
    env: str = "ant_trap"
    """layout: ant_trap, ant_maze or a layout .json/.txt path"""
    run_name: str | None = None
    """folder under runs_dir; default <method>_<env>_<seed>"""
    runs_dir: str = "runs"
    seed: int = 0
    resume: bool = False
    """continue runs/<run-name> from its last checkpoint"""
    total_env_steps: int = 10_000_000
    """evaluation budget in env steps (AntTrap: 250 per episode, AntMaze: 3000)"""
    batch_size: int = 256
    """offspring evaluated per iteration, together in the vector env"""
    iso_sigma: float = 0.005
    line_sigma: float = 0.05
    hidden: tuple[int, ...] = (128, 128)
    activation: Literal["tanh", "relu"] = "tanh"
    """the policies' hidden-layer activation (their output is tanh)"""
    init_batch: int = 256
    """random policies evaluated first"""
    slots: int = 128
    """sims stepped together; a slot whose episode ends starts the next offspring's at once"""
    nthread: int = 2
    """the slots run in this many lanes, one thread each (`make_lanes`)"""
    torch_threads: int = 1
    checkpoint_every: int = 10
    """iterations between checkpoints (archive + trainer state)"""
    snapshot_steps: tuple[int, ...] = (1_000_000, 2_000_000, 5_000_000, 10_000_000, 20_000_000)
    """env-step counts at which the archive is also kept as snapshots/archive_<steps>.safetensors
    (the first iteration that reaches each), for coverage-against-steps curves"""


def run_folder(method: str, args: QDArgs, layout: Layout) -> Path:
    """runs_dir/run_name, by default runs_dir/<method>_<layout>_<seed>."""
    tag = method.lower().replace("-", "_").replace(" ", "_")
    return Path(args.runs_dir) / (args.run_name or f"{tag}_{layout.name}_{args.seed}")


# The value each option added since the first baseline runs had before it existed (what a stored
# args.json that lacks it means): the policies were tanh networks.
OPTIONS_BEFORE = {"activation": "tanh"}


def parse_qd_args(cls: type, method: str, description: str):
    """A baseline's command line; with --resume, the run's own arguments (its args.json) are the
    defaults, so a resumed run keeps the settings it was started with (a run started before a default
    changed keeps the old value) and a flag given now overrides. Stored options this version no longer
    has are left out with a one-line warning."""
    args = tyro.cli(cls, description=description)
    stored_path = run_folder(method, args, load_layout(args.env)) / "args.json"
    if not (args.resume and stored_path.is_file()):
        return args
    try:
        stored = json.loads(stored_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"--resume: {stored_path} is not a JSON file of arguments ({e})") from None
    if not isinstance(stored, dict):
        raise UserError(f"--resume: {stored_path} is not a JSON object of arguments")
    defaults, names = cls(), {f.name for f in fields(cls)}
    gone = sorted(k for k in stored if k not in names)
    if gone:
        flags = ", ".join("--" + k.replace("_", "-") for k in gone)
        print(f"warning: {stored_path} names options that no longer exist, ignored: {flags}", file=sys.stderr)
    kept = {k: tuple(v) if isinstance(getattr(defaults, k), tuple) and isinstance(v, list) else v   # JSON lists
            for k, v in stored.items() if k in names}
    # an option added since the run started: the run goes on as it was made, before the option existed
    kept = {k: v for k, v in OPTIONS_BEFORE.items() if k in names} | kept
    kept.update(resume=True, run_name=args.run_name, runs_dir=args.runs_dir)
    return tyro.cli(cls, description=description, default=replace(defaults, **kept))


class QDRun:
    """The run folder runs/<name>/ of a baseline: archive.safetensors (the elites, weights only),
    state.pt (iteration, env steps, RNG states, method extras; loaded with weights_only=True),
    metrics.mcap and snapshots/archive_<steps>.safetensors (the archive when the budget passed each of
    `snapshot_steps`). `resume` rebuilds the archive from its elites and continues the iteration count.
    """

    def __init__(self, method: str, args: QDArgs, emitter_batch: int | None = None):
        from ribs.archives import GridArchive
        from ribs.emitters import IsoLineEmitter
        check_args(args)
        self.method, self.args = method, args
        self.layout: Layout = load_layout(args.env)
        self.dir = run_folder(method, args, self.layout)
        self.archive_path, self.state_path = self.dir / "archive.safetensors", self.dir / "state.pt"
        refuse_overwrite({"--env": args.env}, {"the run's archive": self.archive_path, "its state": self.state_path,
                                               "its metrics log": self.dir / "metrics.mcap",
                                               "its arguments": self.dir / "args.json"})
        if args.resume and not self.state_path.exists():
            raise UserError(f"--resume: no checkpoint in {self.dir} (give the --run-name of an earlier run)")
        if not args.resume and self.state_path.exists():
            raise UserError(f"{self.dir} already holds a run: pass --resume to continue it or choose another --run-name")
        torch.set_num_threads(args.torch_threads)
        torch.manual_seed(args.seed)
        self.policies = MLPPolicies(hidden=args.hidden, activation=args.activation)
        L = self.layout
        self.offset = L.reward_offset * L.episode_length
        self.archive = GridArchive(solution_dim=self.policies.dim, dims=list(L.resolution),
                                   ranges=list(zip(L.low, L.high)), qd_score_offset=-self.offset,
                                   seed=args.seed, solution_dtype=np.float32)
        self.rng = np.random.default_rng(args.seed)
        self.emitter = IsoLineEmitter(self.archive, iso_sigma=args.iso_sigma, line_sigma=args.line_sigma,
                                      initial_solutions=self.policies.init(args.init_batch, self.rng),
                                      batch_size=emitter_batch or args.batch_size, seed=args.seed + 1)
        self.lanes = make_lanes(L, min(args.slots, max(args.batch_size, args.init_batch)), args.nthread)
        self.iteration, self.env_steps, self.wall = 0, 0, 0.0
        self.snapshot_dir = self.dir / "snapshots"
        self.state: dict = {}   # method extras (PGA-ME: critic, actor, replay buffer), from `extra_state()`
        self.extra_state = None
        if args.resume:
            self._load()
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "args.json").write_text(json.dumps(asdict(args), indent=2, default=str) + "\n")
        self.log = McapLogger(self.dir / "metrics.mcap", resume=args.resume)
        self._steps_at_last_tell, self._rollout_s = self.env_steps, 0.0
        self._t0 = time.time() - self.wall
        self.bar = progress_bar(total=args.total_env_steps, initial=min(self.env_steps, args.total_env_steps),
                                unit="step", unit_scale=True, desc=f"{method} {L.name}")

    def _load(self) -> None:
        tensors, meta = load_archive(self.archive_path)
        if (meta["layout"] != json.loads(json.dumps(self.layout.to_dict())) or meta["hidden"] != list(self.args.hidden)
                or meta.get("activation", "tanh") != self.args.activation):
            raise UserError(f"--resume: {self.dir} was run on another layout or network; resume with the same --env, "
                            "--hidden and --activation")
        # one at a time, in the saved order (save_archive writes pyribs' order of occupied cells): pyribs
        # draws parents by position in that list, which one batch add would rebuild in cell order, so a
        # resumed run would draw other parents than an uninterrupted one
        for sol, obj, meas in zip(tensors["solutions"], tensors["objectives"], tensors["measures"]):
            self.archive.add(sol[None], obj[None], meas[None])
        self.state = torch.load(self.state_path, weights_only=True)
        self.iteration, self.env_steps, self.wall = (int(self.state["iteration"]), int(self.state["env_steps"]),
                                                     float(self.state["wall_time_s"]))
        rngs = json.loads(self.state["rng_json"])
        self.rng.bit_generator.state = rngs["run"]
        self.emitter._rng.bit_generator.state = rngs["emitter"]
        self.archive._rng.bit_generator.state = rngs["archive"]
        print(f"resuming {self.dir} at iteration {self.iteration} ({self.env_steps:,} env steps)")

    @property
    def done(self) -> bool:
        return self.env_steps >= self.args.total_env_steps

    def evaluate(self, params: np.ndarray, transitions: bool = False, policies=None) -> dict:
        """Evaluate offspring (n, D), one episode each; adds their env steps to the budget. `policies`:
        what runs them, if not the archive's MLPs (anything with MLPPolicies' `act`)."""
        t0 = time.perf_counter()
        res = evaluate_policies(self.lanes, policies or self.policies, params, self.rng.integers(2**31, size=len(params)),
                                transitions)
        self._rollout_s += time.perf_counter() - t0
        self.env_steps += res["env_steps"]
        self.bar.update(res["env_steps"])
        return res

    def tell(self, params: np.ndarray, res: dict, extra: dict | None = None) -> None:
        """Insert evaluated offspring, count the iteration, log, and checkpoint when due. The log row
        holds `extra` (a method's own numbers, its gradient work's seconds as time/gradient_s) and
        time/rollout_s, the seconds of every `evaluate` of the iteration."""
        add_info = self.archive.add(params, res["fitness"], res["descriptor"])
        self.emitter.tell(params, res["fitness"], res["descriptor"], add_info)
        self.iteration += 1
        s = self.archive.stats
        row = {"iteration": self.iteration, "env_steps": self.env_steps, "wall_time_s": time.time() - self._t0,
               "coverage": float(s.coverage), "num_elites": int(s.num_elites),
               "qd_score": float(s.qd_score) if s.num_elites else 0.0,
               "best": float(s.obj_max + self.offset) if s.num_elites else 0.0,
               "new_cells": int((add_info["status"] == 2).sum()), "improved": int((add_info["status"] == 1).sum()),
               "time/rollout_s": self._rollout_s, **(extra or {})}
        self._rollout_s = 0.0
        self.log.log("qd/iteration", row)
        self.bar.set_postfix(cov=f"{100 * row['coverage']:.1f}%", elites=row["num_elites"], it=self.iteration)
        # a milestone passed after the last checkpoint is passed again by the resumed run, which
        # replays the same iterations, so its snapshot is the same archive
        for m in self.args.snapshot_steps:
            if self._steps_at_last_tell < m <= self.env_steps:
                self.snapshot_dir.mkdir(exist_ok=True)
                save_archive(self.snapshot_dir / f"archive_{m}.safetensors", self.archive, self.meta())
        self._steps_at_last_tell = self.env_steps
        if self.iteration % self.args.checkpoint_every == 0 or self.done:
            self.save()

    def meta(self) -> dict:
        return {"method": self.method, "env": self.layout.name, "layout": self.layout.to_dict(),
                "obs_dim": self.policies.obs_dim, "act_dim": self.policies.act_dim, "hidden": list(self.policies.hidden),
                "activation": self.policies.activation,
                "observation": "xy scaled to [-1, 1] by the bounds, qpos[2:], qvel (29-d)",
                "iteration": self.iteration, "env_steps": self.env_steps, "wall_time_s": time.time() - self._t0,
                "args": json.loads(json.dumps(asdict(self.args), default=str))}

    def save(self) -> None:
        """Archive first, then the state that points past it: a kill between the two resumes the
        previous iteration's state with a newer archive, which only loses offspring bookkeeping."""
        self.log.flush()      # the log holds every iteration the checkpoint counts
        if self.extra_state is not None:
            self.state.update(self.extra_state())
        save_archive(self.archive_path, self.archive, self.meta())
        rngs = {"run": self.rng.bit_generator.state, "emitter": self.emitter._rng.bit_generator.state,
                "archive": self.archive._rng.bit_generator.state}
        state = {**self.state, "iteration": self.iteration, "env_steps": self.env_steps,
                 "wall_time_s": time.time() - self._t0, "rng_json": json.dumps(rngs)}
        atomic_write(self.state_path, lambda tmp: torch.save(state, tmp))

    def loop(self, iterate) -> None:
        """Call `iterate()` (one ask-evaluate-tell iteration) until the env-step budget is spent, then
        save; Ctrl-C saves too, and the run goes on with --resume."""
        try:
            while not self.done:
                iterate()
            self.save()
        except KeyboardInterrupt:
            self.save()
            print(f"\ninterrupted: checkpoint saved, continue with --run-name {self.dir.name} --resume")
        finally:
            self.close()
        s = self.archive.stats
        print(f"{self.method} on {self.layout.name}: {self.iteration} iterations, {self.env_steps:,} env steps, "
              f"coverage {100 * float(s.coverage):.2f}% ({s.num_elites} elites) -> {self.archive_path}")

    def close(self) -> None:
        self.bar.close()
        self.log.close()
        for lane in self.lanes:
            lane.close()

