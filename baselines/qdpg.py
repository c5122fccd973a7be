"""QDPG (Pierrot et al., "Diversity Policy Gradient for Sample Efficient Quality-Diversity
Optimization", GECCO 2022) as QDax implements it (`qdax/core/emitters/qdpg_emitter.py`, with
`qpg_emitter.py`, `dpg_emitter.py` and the novelty archive of `qdax/core/containers/archive.py`):
MAP-Elites whose offspring come from three emitters, a quality policy gradient, a diversity policy
gradient and the GA.

    python baselines/qdpg.py --env ant_trap --total-env-steps 5000000
    python baselines/qdpg.py --env ant_trap --run-name qdpg_ant_trap_0 --resume
    python eval_corrected.py --archive runs/qdpg_ant_trap_0/archive.safetensors

Each iteration:
1. train two TD3 critics, each with its own greedy actor, on the replay buffer of every evaluated
   transition (as in PGA-ME, `baselines/pga_me.py`): the quality critic on the task reward for
   `quality_critic_steps`, the diversity critic for `diversity_critic_steps` on the novelty reward:
   each sampled transition's reward is replaced by `novelty_scaling` x the mean, over the
   `novelty_neighbours` nearest points of the novelty archive, of the squared distance from its
   state descriptor (QDax's `score_euclidean_novelty`: the mean of squared distances, not of
   distances). A transition's state descriptor is the torso xy, clipped to the bounds, of the state
   its action was taken in (QDax's `state_desc`);
2. offspring, in QDax's order: `num_quality_pg - 1` elites moved by `pg_steps` PG steps on the
   quality critic and the quality actor; `num_diversity_pg - 1` elites moved on the diversity critic
   and the diversity actor; the rest from the IsoLineEmitter. The offspring of one critic take each
   PG step together (one batched forward and backward on a minibatch shared by all of them). The two
   critics train in two threads, then their offspring move in two threads (`run_threads`);
3. evaluate all offspring together, store their transitions, add their state descriptors to the
   novelty archive, insert the offspring into the grid archive.

The novelty archive (QDax's `Archive`): at most `novelty_archive_size` points, first in first out.
A batch of state descriptors, taken in order (offspring, then step), is inserted one by one: a point
joins if its nearest point in the archive as it was before the batch, and its nearest point among
those of the batch already joined, are both farther than `novelty_threshold`. The first batch (the
random policies) fills it before any critic trains.

Settings, as QDax's defaults (`QualityPGConfig`, `DiversityPGConfig`) and its `examples/qdpg.ipynb`
unless said; [the DCG-ME repository's `configs/algo/qd_pg.yaml`, the same lab's ant runs, where it
differs]:
| setting | value | source |
|---|---|---|
| offspring per iteration | 256 = 85 quality PG + 85 diversity PG + 86 GA | DCG-ME repo `configs/qd_pg.yaml` |
|   (each PG share includes its greedy actor) | | [QDax notebook: 34 + 33 + 33] |
| critics | twin 256-256 ReLU (LeCun-uniform init), lr 3e-4, one per reward | QDax [same] |
| critic steps per iteration, quality / diversity | 300 / 300 | QDax num_critic_training_steps [3000 / 300] |
| PG steps per offspring | 100 | QDax num_pg_training_steps [150] |
| TD3 and PG minibatch | 256 | QDax batch_size [100] |
| PG (mutation) lr, greedy actor lr | 1e-3, 3e-4 | QDax policy_learning_rate, actor_learning_rate [5e-3, 3e-4] |
| discount, tau, policy noise, noise clip, delay | 0.99, 0.005, 0.2, 0.5, 2 | QDax [same] |
| replay buffer, reward scaling | 1M transitions, 1 | QDax [same] |
| novelty archive threshold, size | 0.1 m, 10,000 points | QDax archive_acceptance_threshold, archive_max_size [same] |
| novelty neighbours, scaling | 5, 1.0 | QDax notebook num_nearest_neighb, novelty_scaling_ratio [same] |
| GA iso / line sigma | 0.005 / 0.05 | QDax notebook [same] |
| policy | 128-128, ReLU hidden, tanh output (QDax's MLP) | DCG-ME repo `configs/qd_pg.yaml` [QDax notebook: 256-256] |
Departures: one replay buffer serves both critics (QDax keeps two with the same transitions), and
an archive holding fewer than `novelty_neighbours` points scores over the points it has (QDax's
would give infinity; it never happens after the first batch). Each iteration's log row holds both
critics' losses, the novelty archive's size and how many points joined it, and the seconds spent on
gradients (time/gradient_s, of which time/critic_s training the critics) and on rollouts
(time/rollout_s).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from scipy.spatial import cKDTree

from baselines.elites import QDArgs, QDRun, parse_qd_args
from baselines.pga_me import TD3, ReplayBuffer, TD3Args, check_td3_args, run_threads
from envs import Layout, UserError, run_cli

METHOD = "QDPG"


@dataclass
class Args(TD3Args, QDArgs):
    total_env_steps: int = 5_000_000
    batch_size: int = 256
    activation: Literal["tanh", "relu"] = "relu"
    """the policies' hidden-layer activation (QDax's MLP: ReLU; the output is tanh)"""
    num_quality_pg: int = 85
    """offspring per iteration from the quality critic's policy gradients (its greedy actor included)"""
    num_diversity_pg: int = 85
    """offspring per iteration from the diversity critic's policy gradients (its greedy actor included)"""
    quality_critic_steps: int = 300
    """quality critic steps per iteration"""
    diversity_critic_steps: int = 300
    """diversity critic steps per iteration"""
    novelty_threshold: float = 0.1
    """a state descriptor joins the novelty archive only farther than this (m) from its nearest point"""
    novelty_archive_size: int = 10_000
    """points the novelty archive holds (first in, first out)"""
    novelty_neighbours: int = 5
    """nearest archive points the novelty reward averages over"""
    novelty_scaling: float = 1.0
    """the novelty reward's factor"""


def state_descriptors(obs, layout: Layout) -> np.ndarray:
    """Torso xy (n, 2) of policy observations (n, 29), whose first two entries are xy scaled to
    [-1, 1] by the bounds; clipped to the bounds as QDax's state descriptor is."""
    obs = np.asarray(obs, dtype=np.float64)
    low, high = np.asarray(layout.low, dtype=np.float64), np.asarray(layout.high, dtype=np.float64)
    return np.clip(low + (obs[:, :2] + 1.0) / 2.0 * (high - low), low, high)


class NoveltyArchive:
    """QDax's archive of state descriptors: a ring of `max_size` points and the novelty they score."""

    def __init__(self, threshold: float, max_size: int, dim: int = 2):
        self.threshold, self.max_size = threshold, max_size
        self.data = np.full((max_size, dim), np.nan)
        self.inserted = 0          # points inserted so far; the next one goes to inserted % max_size
        self._tree = None          # a k-d tree of the stored points, rebuilt after an insertion

    @property
    def size(self) -> int:
        return min(self.inserted, self.max_size)

    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.data[:self.size])
        return self._tree

    def insert(self, points: np.ndarray) -> int:
        """Insert a batch in order, each point only if farther than the threshold from the archive
        before the batch and from the batch's points already inserted; returns how many joined."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, self.data.shape[1])
        if self.size:
            nearest_old = self.tree().query(points, k=1)[0]
            candidates = np.flatnonzero(nearest_old > self.threshold)
        else:
            candidates = np.arange(len(points))
        # The batch's own points, one at a time in order: a grid of side `threshold` holds the points
        # joined so far, so each candidate is compared with those of its 3 x 3 neighbouring squares only.
        grid: dict[tuple, list[np.ndarray]] = {}
        joined = []
        limit, side = self.threshold ** 2, self.threshold or 1.0     # threshold 0: only repeats are kept out
        for i in candidates:
            p = points[i]
            cx, cy = (int(c) for c in np.floor(p[:2] / side))
            if any(float(((p - q) ** 2).sum()) <= limit
                   for dx in (-1, 0, 1) for dy in (-1, 0, 1) for q in grid.get((cx + dx, cy + dy), ())):
                continue
            grid.setdefault((cx, cy), []).append(p)
            joined.append(i)
        for i in joined:       # first in, first out once full
            self.data[self.inserted % self.max_size] = points[i]
            self.inserted += 1
        if joined:
            self._tree = None
        return len(joined)

    def novelty(self, points: np.ndarray, neighbours: int, scaling: float) -> np.ndarray:
        """scaling x mean squared distance (n,) of each point to its `neighbours` nearest archive points."""
        if not self.size:
            raise ValueError("the novelty archive is empty: insert the first batch before scoring")
        k = min(neighbours, self.size)
        dist = self.tree().query(np.asarray(points, dtype=np.float64), k=k)[0].reshape(len(points), k)
        return scaling * (dist ** 2).mean(axis=1)

    def state(self) -> dict:
        return {"novelty_data": torch.as_tensor(self.data.copy()), "novelty_inserted": self.inserted}

    def load(self, state: dict) -> None:
        data = np.asarray(state["novelty_data"], dtype=np.float64)
        if data.shape != self.data.shape:
            raise UserError(f"--resume: the run's novelty archive holds {len(data)} points, not "
                            f"--novelty-archive-size {self.max_size}; resume with the same size")
        self.data, self.inserted, self._tree = data.copy(), int(state["novelty_inserted"]), None


def main() -> None:
    args = parse_qd_args(Args, METHOD, __doc__.split("\n\n")[0])
    check_td3_args(args)
    for name in ("num_quality_pg", "num_diversity_pg", "quality_critic_steps", "diversity_critic_steps",
                 "novelty_archive_size", "novelty_neighbours"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    num_ga = args.batch_size - args.num_quality_pg - args.num_diversity_pg
    if num_ga < 1:
        raise UserError(f"--num-quality-pg + --num-diversity-pg must leave at least one GA offspring in "
                        f"--batch-size {args.batch_size}, got {args.num_quality_pg} + {args.num_diversity_pg}")
    run = QDRun(METHOD, args, emitter_batch=num_ga)
    quality = TD3(run.policies, args, run.rng, seed=args.seed + 2)
    diversity = TD3(run.policies, args, run.rng, seed=args.seed + 3)
    buffer = ReplayBuffer(args.replay_size)
    novelty = NoveltyArchive(args.novelty_threshold, args.novelty_archive_size)
    if args.resume:
        quality.load(run.state["quality"])
        diversity.load(run.state["diversity"])
        buffer.load(run.state)
        novelty.load(run.state)
    run.extra_state = lambda: ({"quality": quality.state(), "diversity": diversity.state()}
                               | buffer.state() | novelty.state())

    def diversity_reward(batch: dict) -> torch.Tensor:
        points = state_descriptors(batch["obs"].numpy(), run.layout)
        return torch.as_tensor(novelty.novelty(points, args.novelty_neighbours, args.novelty_scaling),
                               dtype=torch.float32)

    def parents(n: int) -> np.ndarray:
        return run.archive.sample_elites(n)["solution"] if n else np.zeros((0, run.policies.dim), np.float32)

    def iterate() -> None:
        extra, t0 = {}, time.perf_counter()
        if run.archive.empty:
            offspring = run.emitter.ask()        # the random initial networks
        else:
            # the two critics train side by side, then their PG offspring move side by side
            threads = args.grad_threads or len(os.sched_getaffinity(0))
            novelty.tree()                       # built once, before the diversity critic's thread reads it
            q, d = run_threads([lambda: quality.train(buffer, steps=args.quality_critic_steps),
                                lambda: diversity.train(buffer, reward_fn=diversity_reward,
                                                        steps=args.diversity_critic_steps)], threads)
            extra = {"quality/" + k: v for k, v in q.items()} | {"diversity/" + k: v for k, v in d.items()}
            extra["time/critic_s"] = time.perf_counter() - t0
            q_parents, d_parents = parents(args.num_quality_pg - 1), parents(args.num_diversity_pg - 1)
            each = max(1, threads // 2)
            q_moved, d_moved = run_threads([lambda: quality.pg_variation(q_parents, buffer, each),
                                            lambda: diversity.pg_variation(d_parents, buffer, each)], threads)
            offspring = np.concatenate([q_moved, quality.actor.detach().numpy(), d_moved,
                                        diversity.actor.detach().numpy(), run.emitter.ask()])
        extra["time/gradient_s"] = time.perf_counter() - t0
        res = run.evaluate(offspring, transitions=True)
        buffer.add(res)
        joined = novelty.insert(state_descriptors(res["obs"], run.layout))
        extra |= {"novelty/joined": joined, "novelty/size": novelty.size}
        run.tell(offspring, res, extra)
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
