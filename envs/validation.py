"""What a user hands the tools, checked once where it comes in: numbers on the command line, the
paths a run writes, and the text files it reads (layouts, maps, plans).

    args = check_args(tyro.cli(Args))                     # every numeric option against OPTION_RANGES
    refuse_overwrite({"--plan": args.plan}, {"--out": args.out})
    text = read_text(path, "layout file")                 # UTF-8 text of bounded size, or a UserError

Every problem is a `UserError` that names the file or the option, the field, and what would be
accepted; `envs.run_cli` prints it as one line. The layout loaders (`envs.layout.layout_from_dict`,
`envs.ascii_maze.parse_map`), the plan loader (`envs.plans.check_plan`) and the baselines' archive
loader (`baselines.elites.load_archive`) build on the helpers below. This module imports nothing of
the project but `envs.errors`, so any of them can import it.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from envs.errors import UserError

MAX_TEXT_BYTES = 64 * 2**20     # a layout, map or plan beyond this is not one (the shipped maze plan: 1.2 MB)
SEED_MAX = 2**31 - 1            # numpy and torch take seeds in 0..2**32 - 1; runs add offsets to theirs


# --- numbers -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """The numbers an option (or a file's field) accepts: finite, within [low, high] (either end
    open with `low_open` / `high_open`, None: unbounded), and whole numbers with `integer`."""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    infinite: bool = False
    """also accept -inf and inf where the bounds allow them (an option whose infinity means "no limit")"""

    def accepts(self, v) -> bool:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        if self.integer and not isinstance(v, int):
            return False
        if math.isnan(v) or (math.isinf(v) and not self.infinite):
            return False
        if self.low is not None and (v <= self.low if self.low_open else v < self.low):
            return False
        return self.high is None or (v < self.high if self.high_open else v <= self.high)

    def _low_text(self) -> str:
        if self.low_open:
            return f"above {_g(self.low)}"
        return "0 or more" if self.low == 0 else f"at least {_g(self.low)}"

    def _high_text(self) -> str:
        return f"below {_g(self.high)}" if self.high_open else f"at most {_g(self.high)}"

    def describe(self) -> str:
        """What is accepted, in words: "at least 1", "above 0", "within 0..1", ..."""
        lo, hi = self.low, self.high
        if lo is None and hi is None:
            return "a whole number" if self.integer else "a finite number"
        if hi is None:
            return self._low_text()
        if lo is None:
            return self._high_text()
        if not (self.low_open or self.high_open):
            return f"within {_g(lo)}..{_g(hi)}"
        return f"{self._low_text()} and {self._high_text()}"

    def refusal(self, v) -> str:
        """What is accepted, told to someone who gave `v`: the bound it broke first."""
        if not _is_number(v) or math.isnan(v) or (math.isinf(v) and not self.infinite):
            return f"a finite number ({self.describe()})"
        if self.integer and not isinstance(v, int):
            return f"a whole number ({self.describe()})"
        if self.low is not None and (v <= self.low if self.low_open else v < self.low):
            return self._low_text()
        if self.high is not None:
            return self._high_text()
        return self.describe()


def _g(x) -> str:
    if float(x).is_integer() and abs(x) < 1e15:
        return f"{int(x):,}" if abs(x) >= 10_000 else str(int(x))
    return f"{x:g}"


ANY = Range()                                   # any finite number
NON_NEGATIVE = Range(0)
POSITIVE = Range(0, low_open=True)
FRACTION = Range(0, 1)
COUNT = Range(1, 10**12, integer=True)          # a number of things: 1 or more
COUNT0 = Range(0, 10**12, integer=True)         # the same, 0 meaning none / off
SEED = Range(0, SEED_MAX, integer=True)
THREADS = Range(1, 256, integer=True)
SIMS = Range(1, 1_000_000, integer=True)        # sims or policies stepped together
STEPS = Range(1, 10_000_000, integer=True)      # steps of 0.05 s in one episode or walk
STEPS0 = Range(0, 10_000_000, integer=True)
DISTANCE = Range(0, 1000, low_open=True)        # m, above 0
DISTANCE0 = Range(0, 1000)                      # m, 0 allowed
COST = Range(0, 1e6)                            # an added or multiplied cost, 0: off
LEARNING_RATE = Range(0, 1, low_open=True)
PIXELS = Range(16, 8192, integer=True)

# Every numeric option of the command lines, by its field name ("reward.goal": a field of a nested
# dataclass). One name means one thing in every script; a script can declare its own with
# `check_args(args, ranges=...)`. tests/test_validation.py checks that every numeric option of every
# script is declared here or there.
OPTION_RANGES: dict[str, Range] = {
    # shared
    "seed": SEED, "nthread": THREADS, "torch_threads": THREADS, "update_threads": THREADS, "batch": SIMS, "batch_size": SIMS,
    "num_envs": SIMS, "envs": SIMS, "ants": SIMS, "slots": SIMS, "init_batch": SIMS,
    "success_radius": DISTANCE, "goal_radius": DISTANCE, "lookahead": DISTANCE, "lookaheads": DISTANCE,
    "pass_radius": DISTANCE, "hold_radius": DISTANCE0, "hold_clearance": DISTANCE,
    "corner_tolerance": DISTANCE0, "corner_tolerances": DISTANCE0, "route_corner_tolerances": DISTANCE0,
    "route_lookaheads": DISTANCE,
    "stall_steps": STEPS0, "episode_length": STEPS,
    "episode_lengths": STEPS, "max_steps": STEPS, "steps": STEPS, "probe_steps": STEPS,
    "hold_steps": STEPS0, "route_hold_steps": STEPS0,
    "distances": DISTANCE, "distance": DISTANCE, "milestone": DISTANCE,
    # evaluation (eval_corrected.py and the bench tools built on it)
    "num_evals": Range(1, 100_000, integer=True), "evals": Range(0, 100_000, integer=True),
    "first_evals": Range(1, 100_000, integer=True), "routes": COUNT, "min_cells": COUNT0, "top": COUNT,
    "every": COUNT, "walks": COUNT, "iterations": COUNT, "num_goals": COUNT, "goals": COUNT, "eval_goals": COUNT,
    # training (ppo_goal.py)
    "total_timesteps": Range(1, 10**12, integer=True), "learning_rate": LEARNING_RATE,
    "num_steps": STEPS, "gamma": FRACTION, "gae_lambda": FRACTION, "num_minibatches": COUNT,
    "update_epochs": Range(1, 10_000, integer=True), "clip_coef": Range(0, 100, low_open=True),
    "ent_coef": Range(-1e6, 1e6), "vf_coef": COST, "max_grad_norm": Range(0, 1e6, low_open=True),
    "target_kl": Range(0, 1e6, low_open=True), "hidden": Range(1, 65_536, integer=True),
    "init_action_std": POSITIVE, "route_cells": COUNT,
    "route_off_axis_cost": COST, "route_turn_cost": COST, "route_charged_fraction": FRACTION,
    "checkpoint_every": COUNT, "eval_every": COUNT,
    **{f"reward.{k}": ANY for k in ("goal", "ctrl", "orientation", "angvel", "alive", "progress",
                                                  "success", "wall_contact", "fall")},
    # planning (dijkstra_planner.py, route_pool.py)
    "band": Range(0, 1e6), "edge_speed": Range(0, 100), "contact_cost": COST, "off_axis_cost": COST,
    "turn_cost": COST, "route_trials": COUNT0, "runoff_routes": COUNT0, "runoff_trials": COUNT,
    "hazard_rounds": COUNT0, "hazard_walks": COUNT, "hazard_cost": COST,
    "start_seeds": Range(1, 10_000, integer=True),
    "margin": Range(0, 100, integer=True), "trials": Range(1, 1000, integer=True),
    "min_successes": Range(1, 1000, integer=True), "trial_noise": Range(0, 10), "trial_shift": DISTANCE0,
    # baselines (baselines/map_elites.py, pga_me.py, dcg_me.py, qdpg.py)
    "total_env_steps": Range(1, 10**12, integer=True), "snapshot_steps": Range(1, 10**12, integer=True),
    "iso_sigma": Range(0, 1e3), "line_sigma": Range(0, 1e3),
    "num_pg": COUNT, "critic_hidden": Range(1, 65_536, integer=True), "critic_lr": LEARNING_RATE,
    "actor_lr": LEARNING_RATE, "pg_lr": LEARNING_RATE, "discount": FRACTION, "tau": FRACTION,
    "policy_noise": Range(0, 100), "noise_clip": Range(0, 100), "policy_delay": COUNT, "td3_batch": SIMS,
    "replay_size": Range(1, 10**9, integer=True), "critic_steps": COUNT, "pg_steps": COUNT, "pg_batch": SIMS,
    "actor_batch": SIMS, "actor_hidden": Range(1, 65_536, integer=True), "lengthscale": Range(0, 1e6, low_open=True),
    "descriptor_sigma": Range(0, 1e3),
    "grad_threads": THREADS, "num_quality_pg": COUNT, "num_diversity_pg": COUNT, "quality_critic_steps": COUNT,
    "diversity_critic_steps": COUNT, "novelty_threshold": DISTANCE0, "novelty_archive_size": Range(1, 10**8, integer=True),
    "novelty_neighbours": Range(1, 10**6, integer=True), "novelty_scaling": Range(0, 1e6),
    # other tools
    "weights": Range(0, 1e6), "seconds": Range(0, 1e5, low_open=True), "width": PIXELS,
    "cell": Range(0, 10_000),     # a block's side (m), or a cell's index i j (render.py)
    "height": PIXELS, "fps": Range(1, 1000, integer=True), "arrival_steps": STEPS, "bins": Range(0, 1e6),
    "goal_bins": Range(0, 1e6), "inside_shares": FRACTION, "lengths": DISTANCE, "radii": DISTANCE,
    "offsets": DISTANCE0, "leg": DISTANCE, "legs": COUNT, "spacing": DISTANCE, "straight": DISTANCE0,
    "tolerance": DISTANCE0, "stall_move": DISTANCE0, "turn_degrees": Range(0, 180), "turn_window": DISTANCE0,
    "min_clearance": Range(high=1e3, infinite=True), "ours_iterations": COUNT, "physics_seconds": Range(0, 1e5, low_open=True),
    "sb3_steps": COUNT, "repeats": Range(1, 1000, integer=True), "sizes": SIMS, "waypoints": COUNT,
    "scale": Range(0, 1e3, low_open=True),     # policy_recipe.py: the stages' env steps multiplied by it
}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def numeric_options(args, prefix: str = "") -> Iterable[tuple[str, object]]:
    """(field name, value) of every numeric field of the dataclass `args`, nested dataclasses as
    "outer.inner"; a tuple or list of numbers is one field. None, bools and strings are left out."""
    for f in dataclasses.fields(args):
        v = getattr(args, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            yield from numeric_options(v, f"{prefix}{f.name}.")
        elif _is_number(v) or (isinstance(v, (tuple, list)) and v and all(_is_number(x) for x in v)):
            yield prefix + f.name, v


def check_args(args, ranges: Mapping[str, Range] | None = None, inputs: Iterable[str] = (),
               outputs: Iterable[str] = ()):
    """Refuse (UserError) any numeric option of the parsed Args dataclass `args` outside its declared
    Range (`ranges`, then OPTION_RANGES; undeclared ones must be finite), and any of the path options
    named in `outputs` that would write over one named in `inputs` (`refuse_overwrite`); returns `args`."""
    def flag(name: str) -> str:
        return "--" + name.replace("_", "-")
    table = {**OPTION_RANGES, **(ranges or {})}
    for name, value in numeric_options(args):
        rule = table.get(name, ANY)
        for v in value if isinstance(value, (tuple, list)) else (value,):
            if rule.accepts(v):
                continue
            several = isinstance(value, (tuple, list))
            raise UserError(f"{flag(name)} must be {'numbers ' if several else ''}{rule.refusal(v)}, "
                            f"got {list(value) if several else value}")
    refuse_overwrite({flag(n): getattr(args, n) for n in inputs}, {flag(n): getattr(args, n) for n in outputs})
    return args


# --- output paths ------------------------------------------------------------------------------

def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether paths `a` and `b` name one file: the same path, a symlink to it or a hard link."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _paths(named: Mapping[str, object]) -> list[tuple[str, Path]]:
    out = []
    for label, value in named.items():
        if value is None or value == "":
            continue
        for p in [value] if isinstance(value, (str, Path)) else value:
            out.append((label, Path(p)))
    return out


def refuse_overwrite(inputs: Mapping[str, object], outputs: Mapping[str, object]) -> None:
    """Refuse (UserError) before any work when an output would be written over an input, or two
    outputs onto one file. Both map a label ("--plan", "the heatmap") to a path, a list of paths or
    None. An input that a run reads and extends (the journal that `--resume` replays) is given as an
    output only; an input that is not a file (a layout's name) can be left in, it matches nothing."""
    ins, outs = _paths(inputs), _paths(outputs)
    for olabel, out in outs:
        if out.is_dir():
            raise UserError(f"{olabel} {out} is a folder; give a file path")
        for ilabel, inp in ins:
            if inp.is_file() and same_file(out, inp):
                also = "" if str(out) == str(inp) else f" ({out} and {inp} are one file)"
                raise UserError(f"{olabel} {out} is {ilabel}{also}: writing it would destroy the input; "
                                f"give {olabel} another path")
    for k, (alabel, a) in enumerate(outs):
        for blabel, b in outs[k + 1:]:
            if same_file(a, b):
                raise UserError(f"{alabel} and {blabel} are both {a}: give them different paths")


# --- text files --------------------------------------------------------------------------------

def read_text(path: str | Path, what: str, error: type[UserError] = UserError) -> str:
    """The contents of the UTF-8 text file `path`, or an `error` naming it as `what` ("layout file")."""
    p = Path(path)
    if not p.exists():
        raise error(f"{what} '{path}' does not exist")
    if p.is_dir():
        raise error(f"{what} '{path}' is a folder, not a file")
    try:
        size = p.stat().st_size
        if size > MAX_TEXT_BYTES:
            raise error(f"{what} '{path}' is {size / 2**20:.0f} MiB; a {what} is text of at most "
                        f"{MAX_TEXT_BYTES // 2**20} MiB")
        data = p.read_bytes()
    except OSError as e:
        raise error(f"{what} '{path}' cannot be read ({e.strerror or e})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{what} '{path}' is not UTF-8 text (byte {e.start}: {data[e.start:e.start + 1]!r})") from None


# --- fields of a parsed JSON document ----------------------------------------------------------

def number_field(d: Mapping, key: str, where: str, rule: Range = ANY, error: type[UserError] = UserError) -> float:
    """`d[key]` as a float if it is a number `rule` accepts, else an `error` naming `where` and `key`."""
    v = d.get(key) if isinstance(d, Mapping) else None
    if not rule.accepts(v):
        raise error(f"{where}: '{key}' must be {'a number ' if rule != ANY else ''}{rule.describe()}, got {v!r}")
    return float(v)


def integer_field(d: Mapping, key: str, where: str, rule: Range = Range(integer=True),
                  error: type[UserError] = UserError) -> int:
    v = d.get(key) if isinstance(d, Mapping) else None
    if not (isinstance(v, int) and rule.accepts(v)):
        raise error(f"{where}: '{key}' must be a whole number {rule.describe()}, got {v!r}")
    return int(v)


def is_pair(v, rule: Range = ANY) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 2 and all(rule.accepts(x) for x in v)


def pair_field(d: Mapping, key: str, where: str, rule: Range = ANY,
               error: type[UserError] = UserError) -> tuple[float, float]:
    """`d[key]` as two floats [x, y], each accepted by `rule`."""
    v = d.get(key) if isinstance(d, Mapping) else None
    if not is_pair(v, rule):
        accepted = "finite numbers" if rule == ANY else f"numbers {rule.describe()}"
        raise error(f"{where}: '{key}' must be a list of two {accepted}, got {v!r}")
    return float(v[0]), float(v[1])
