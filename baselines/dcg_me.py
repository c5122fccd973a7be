"""DCG-ME (Faldor et al., GECCO 2023, "MAP-Elites with Descriptor-Conditioned Gradients and Archive
Distillation into a Single Policy"): PGA-ME whose critic Q(s | d', a) and actor pi(s | d') are
conditioned on a target descriptor d', so that each policy-gradient offspring climbs toward its own
parent's descriptor instead of toward one global optimum.

    python baselines/dcg_me.py --env ant_trap --total-env-steps 10000000
    python baselines/dcg_me.py --env ant_trap --run-name dcg_me_ant_trap_0 --resume
    python eval_corrected.py --archive runs/dcg_me_ant_trap_0/archive.safetensors          # DCG-ME (Archive)
    python eval_corrected.py --archive runs/dcg_me_ant_trap_0/policy_archive.safetensors   # DCG-ME (Policy)

Each iteration (after the first, which evaluates `init_batch` random networks):
1. actor evaluation: the actor is rolled out conditioned on `actor_batch` target descriptors d',
   elites' descriptors drawn uniformly from the archive plus N(0, (descriptor_sigma x range)^2);
   its transitions are stored with d = the rollout's final descriptor and that d';
2. `critic_steps` TD3 steps on minibatches of `td3_batch`: reward r' = exp(-||d - d'|| / l) x r with
   r = max(0, task reward + the layout's reward_offset) (the weighting needs r >= 0); target
   r' + discount (1 - terminated) min(Q1', Q2')(s' | d', clip(pi'(s' | d') + clip(N(0, 0.2^2), +-0.5), +-1));
   time-limit (truncated) transitions are left out of the critic loss; every `policy_delay` steps
   the actor takes a step on -Q1(s | d', pi(s | d')) against the critic before that step's update;
3. offspring: `batch_size - num_pg` from the IsoLineEmitter (iso sigma 0.005, line sigma 0.05) and
   `num_pg` elites drawn uniformly, each moved by `pg_steps` Adam steps (a fresh Adam each) on
   -Q1(s | d_elite, pi_theta(s)), d_elite = that elite's own descriptor, on a minibatch per step
   shared by all of them: one batched forward and backward per step for each group of at most 64
   (`baselines.pga_me.PG_GROUP`), the groups in parallel threads (`--grad-threads`);
4. the offspring are evaluated together, their transitions stored with d = d' = their final
   descriptor (weight 1), and inserted into the archive.
This is the order of the reference (emit, evaluate, insert, roll out the actor, train), cut at
another point so that a checkpoint falls between two iterations.

Descriptors given to the networks and in the weighting are scaled to [-1, 1] by the layout's bounds
(the reference divides by max_bd = 30 on its [-30, 30] tasks: the same map there). The archive's
fitness is the plain task return, as for the other baselines here (the reference's fitness sums its
offset reward). Rows: "DCG-ME (Archive)" = archive.safetensors, the elites; "DCG-ME (Policy)" =
policy_archive.safetensors, the actor conditioned on the centre of each filled cell: with the
descriptor a fixed input, its weights in the first layer fold into the bias (`fold_actor`), one
plain MLP per cell that eval_corrected.py runs as it runs the elites. Its objectives and
measures there are placeholders (0 and the cell centre): the corrected evaluation scores it.

Settings: the reference's GECCO 2023 code (adaptive-intelligent-robotics/DCG-MAP-Elites, first
commit 9c82c6e: `configs/dcg_me.yaml`, `main_dcg_me.py`, `qdax/core/emitters/dcg_me_emitter.py`,
`qdax/core/map_elites_dcg.py`, `qdax/core/neuroevolution/losses/td3_dcg_loss.py`,
`qdax/core/neuroevolution/networks/networks.py`, `qdax/environments/locomotion_wrappers.py`):

| setting | value | reference |
|---|---|---|
| offspring per iteration | 256 = 128 GA + 128 PG | env_batch_size 256, proportion_mutation_ga 0.5 (dcg_me.yaml) |
| actor rollouts per iteration | 256 | env_batch_size, one per offspring (map_elites_dcg.py `update`) |
| initial random networks | 256 | env_batch_size (main_dcg_me.py) |
| policies (archive) | 128-128 ReLU, tanh out, LeCun-uniform, zero bias | policy_hidden_layer_sizes, MLP defaults (networks.py) |
| actor pi(s, d') | 256-256 ReLU, tanh out | critic_hidden_layer_size for policy_dc_network (main_dcg_me.py) |
| twin critic Q(s, d', a) | 256-256 ReLU | critic_hidden_layer_size, QModule (networks.py) |
| critic / actor / PG lr | 3e-4 / 3e-4 / 5e-3 (Adam) | critic_, greedy_, policy_learning_rate (dcg_me.yaml) |
| critic steps per iteration | 300 | num_critic_training_steps |
| PG steps per offspring | 150 | num_pg_training_steps |
| minibatch (critic and PG) | 100 | transitions_batch_size |
| replay buffer | 1,000,000 | replay_buffer_size |
| TD3 | discount 0.99, tau 0.005, noise 0.2 clip 0.5, delay 2 | dcg_me.yaml |
| lengthscale l | 0.48 on descriptors in [-1, 1] | 0.008 x (max_bd - min_bd) = 0.48 (main_dcg_me.py), on descriptors / max_bd (dcg_me_emitter.py) |
| target-descriptor noise | 0.0004 x range per axis | descriptor_sigma 0.0004 x (max_bd - min_bd) (main_dcg_me.py) |
| GA | iso sigma 0.005, line sigma 0.05 | dcg_me.yaml |
| critic reward | max(0, r + offset) | AntTrapOmniDCGWrapper: clip(r + 3.03, 0) (locomotion_wrappers.py) |

Where this code follows the reference's code over its likely intent: the PG offspring of one
iteration share each step's minibatch (the reference vmaps them over one random key), and the
lengthscale is the reference's number on the scaled descriptors. The later repository version
(`configs/algo/dcg_me_gecco.yaml`: 3000 critic steps, l = 0.1, 64 actor rollouts) is a re-run, not
followed here.

Writes runs/<run-name>/: archive.safetensors, policy_archive.safetensors, state.pt, metrics.mcap.
"""
from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.nn as nn
from safetensors.torch import save_file

from baselines.elites import ARCHIVE_FORMAT, POLICY_OBS_DIM, MLPPolicies, QDArgs, QDRun, parse_qd_args
from baselines.pga_me import PG_GROUP, ReplayBuffer, TD3State, run_threads
from envs import ACT_DIM, Layout, UserError, run_cli
from envs.validation import check_args
from policy import atomic_write

METHOD = "DCG-ME"
ARCHIVE_ROW, POLICY_ROW = "DCG-ME (Archive)", "DCG-ME (Policy)"
DESC_DIM = 2


@dataclass
class Args(QDArgs):
    total_env_steps: int = 10_000_000
    """evaluation budget in env steps, the actor's rollouts included"""
    batch_size: int = 256
    """offspring evaluated per iteration (GA + PG)"""
    num_pg: int = 128
    """offspring per iteration from descriptor-conditioned policy gradients"""
    actor_batch: int = 256
    """rollouts of the actor per iteration, on target descriptors drawn from the archive"""
    activation: Literal["tanh", "relu"] = "relu"
    """hidden activation of the archive's policies (the reference's MLP default)"""
    actor_hidden: tuple[int, ...] = (256, 256)
    """the descriptor-conditioned actor's hidden layers (ReLU, tanh output)"""
    critic_hidden: tuple[int, ...] = (256, 256)
    """each twin critic's hidden layers (ReLU)"""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic"""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor"""
    pg_lr: float = 5e-3
    """Adam learning rate of the policy-gradient variation"""
    discount: float = 0.99
    """TD3 discount"""
    tau: float = 0.005
    """soft update rate of the target critic and actor"""
    policy_noise: float = 0.2
    """std of the target policy smoothing noise"""
    noise_clip: float = 0.5
    """the smoothing noise is clipped to +- this"""
    policy_delay: int = 2
    """critic steps per actor step"""
    td3_batch: int = 100
    """transitions per critic step"""
    pg_batch: int = 100
    """transitions per policy-gradient step (shared by the offspring of an iteration)"""
    replay_size: int = 1_000_000
    """replay buffer capacity in transitions"""
    critic_steps: int = 300
    """critic steps per iteration"""
    pg_steps: int = 150
    """policy-gradient steps per offspring"""
    grad_threads: int | None = None
    """threads the policy-gradient steps are split over (`run_threads`); default: one per core"""
    lengthscale: float = 0.48
    """l of the reward weight exp(-||d - d'|| / l), descriptors scaled to [-1, 1]"""
    descriptor_sigma: float = 0.0004
    """std of the noise on the actor's target descriptors, as a fraction of each axis' range"""


# --- descriptors and transitions -------------------------------------------------------------------

def scale_descriptors(layout: Layout, d: np.ndarray) -> np.ndarray:
    """Descriptors (n, 2) in metres -> [-1, 1] over the layout's bounds (what the networks see)."""
    low, high = np.asarray(layout.low), np.asarray(layout.high)
    return 2.0 * (np.asarray(d, dtype=float) - low) / (high - low) - 1.0


def similarity(desc: torch.Tensor, desc_prime: torch.Tensor, lengthscale: float) -> torch.Tensor:
    """exp(-||d - d'|| / l) (n,): how much of a transition's reward counts toward target d'."""
    return torch.exp(-torch.linalg.vector_norm(desc - desc_prime, dim=-1) / lengthscale)


def episode_lengths(terminated: np.ndarray, episode_length: int, episodes: int) -> np.ndarray:
    """Lengths (episodes,) of the episodes whose transitions `evaluate_policies` returns one after
    another (ordered by policy, then step): each ends at its first terminated step or after
    `episode_length` steps."""
    falls = np.flatnonzero(terminated)
    lengths, start = np.zeros(episodes, dtype=np.int64), 0
    for e in range(episodes):
        k = np.searchsorted(falls, start)
        end = min(start + episode_length, falls[k] + 1 if k < len(falls) else start + episode_length)
        lengths[e], start = end - start, end
    if start != len(terminated):
        raise AssertionError(f"{episodes} episodes cover {start} transitions, not {len(terminated)}")
    return lengths


def label_transitions(res: dict, layout: Layout, targets: np.ndarray | None = None) -> dict:
    """The transitions of an `evaluate_policies` result as the buffer stores them: desc = each
    episode's final descriptor, desc_prime = its target (scaled, (P, 2)), or desc itself for the
    archive's offspring (`targets` None); truncated = the last step of an episode that did not fall;
    reward = max(0, task reward + reward_offset)."""
    lengths = episode_lengths(res["terminated"], layout.episode_length, len(res["descriptor"]))
    desc = np.repeat(scale_descriptors(layout, res["descriptor"]), lengths, axis=0)
    desc_prime = desc if targets is None else np.repeat(np.asarray(targets), lengths, axis=0)
    terminated = np.asarray(res["terminated"], dtype=bool)
    truncated = np.zeros(len(terminated), dtype=bool)
    last = np.cumsum(lengths) - 1
    truncated[last] = ~terminated[last]
    return {"obs": res["obs"], "action": res["action"], "next_obs": res["next_obs"],
            "reward": np.maximum(0.0, np.asarray(res["reward"]) + layout.reward_offset),
            "terminated": terminated, "truncated": truncated, "desc": desc, "desc_prime": desc_prime}


class DCReplayBuffer(ReplayBuffer):
    """PGA-ME's ring buffer of transitions (float32), each also with its descriptor d, target d' and
    time-limit flag."""

    FIELDS = {**ReplayBuffer.FIELDS, "truncated": 1, "desc": DESC_DIM, "desc_prime": DESC_DIM}


# --- networks ----------------------------------------------------------------------------------------

def lecun_linear(i: int, o: int) -> nn.Linear:
    """nn.Linear with LeCun-uniform weights and zero bias (flax Dense as the reference uses it)."""
    layer = nn.Linear(i, o)
    nn.init.uniform_(layer.weight, -np.sqrt(3.0 / i), np.sqrt(3.0 / i))
    nn.init.zeros_(layer.bias)
    return layer


class DCCritic(nn.Module):
    """Twin Q1, Q2 (...) of (obs (..., 29), desc_prime (..., 2), action (..., 8)): ReLU MLPs on their concatenation."""

    def __init__(self, hidden: tuple[int, ...]):
        super().__init__()

        def q() -> nn.Sequential:
            sizes, layers = [POLICY_OBS_DIM + DESC_DIM + ACT_DIM, *hidden], []
            for i, o in zip(sizes[:-1], sizes[1:]):
                layers += [lecun_linear(i, o), nn.ReLU()]
            return nn.Sequential(*layers, lecun_linear(sizes[-1], 1))

        self.q1, self.q2 = q(), q()

    def forward(self, obs, desc_prime, action) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, desc_prime, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)

    def first(self, obs, desc_prime, action) -> torch.Tensor:
        """Q1 alone: what the actor and the PG variation climb."""
        return self.q1(torch.cat([obs, desc_prime, action], dim=-1)).squeeze(-1)

    def first_shared(self, obs: torch.Tensor, desc_prime: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q1 (P, B) of P policies' actions (P, B, 8) in the states obs (B, 29) they share, policy p
        under its own target desc_prime[p] (P, 2): the first layer's state part is computed once for
        all P, its descriptor part once per policy (the PG step's critic pass)."""
        first = self.q1[0]
        w = first.weight
        w_obs, w_desc, w_act = w[:, :POLICY_OBS_DIM], w[:, POLICY_OBS_DIM:POLICY_OBS_DIM + DESC_DIM], w[:, POLICY_OBS_DIM + DESC_DIM:]
        h = torch.addmm(first.bias, obs, w_obs.t()) + (desc_prime @ w_desc.t())[:, None, :] + action @ w_act.t()
        return self.q1[1:](h).squeeze(-1)


def actor_network(hidden: tuple[int, ...]) -> MLPPolicies:
    """The actor's layout: an MLPPolicies vector whose input is [obs (29), d' (2)]."""
    return MLPPolicies(POLICY_OBS_DIM + DESC_DIM, ACT_DIM, hidden, activation="relu")


def fold_actor(actor: MLPPolicies, params: torch.Tensor, targets) -> np.ndarray:
    """One plain policy per target (n, D) of `MLPPolicies(29, 8, actor.hidden, "relu")`: the actor
    (1, D') with d' fixed to targets[k] (n, 2, scaled). The first layer's d' rows times d' are added
    to its bias, so policy k's actions on obs equal the actor's on [obs, targets[k]]."""
    p = params.detach().reshape(-1).float()
    i, o = actor.layers[0]
    w, b = p[:i * o].reshape(i, o), p[i * o:i * o + o]
    t = torch.as_tensor(np.asarray(targets), dtype=torch.float32).reshape(-1, DESC_DIM)
    n = len(t)
    return torch.cat([w[:-DESC_DIM].reshape(1, -1).expand(n, -1), b + t @ w[-DESC_DIM:],
                      p[i * o + o:].reshape(1, -1).expand(n, -1)], dim=1).numpy()


class ConditionedActor:
    """The actor as `evaluate_policies` runs policies: policy e's "parameters" are its target d'
    (scaled, (2,)) and the actor's weights are shared, so a step is one forward of the whole batch."""

    def __init__(self, actor: MLPPolicies, params: torch.Tensor):
        self.actor, self.params = actor, params.detach().clone()

    def act(self, targets: torch.Tensor, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.cat([torch.as_tensor(obs, dtype=torch.float32), targets.float()], dim=1)
            return self.actor.forward(self.params, x[None])[0].double().numpy()


# --- the learner ---------------------------------------------------------------------------------------

def td3_targets(critic_target, actor_target, batch: dict, std_normal: torch.Tensor, args: Args) -> torch.Tensor:
    """TD3 targets (n,) of a minibatch: the descriptor-weighted reward plus the discounted minimum of
    the target twins at the target actor's smoothed action; 0 future after a fall. `std_normal`
    (n, 8): the standard normal draws of the smoothing noise. `actor_target` maps [s', d'] -> action."""
    noise = (std_normal * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
    next_a = (actor_target(torch.cat([batch["next_obs"], batch["desc_prime"]], dim=-1)) + noise).clamp(-1.0, 1.0)
    tq1, tq2 = critic_target(batch["next_obs"], batch["desc_prime"], next_a)
    reward = similarity(batch["desc"], batch["desc_prime"], args.lengthscale) * batch["reward"][:, 0]
    return reward + args.discount * (1.0 - batch["terminated"][:, 0]) * torch.minimum(tq1, tq2)


def critic_loss(critic: DCCritic, batch: dict, target: torch.Tensor) -> torch.Tensor:
    """Sum over the twins of the mean squared TD error, time-limit transitions counted as 0 error."""
    keep = 1.0 - batch["truncated"][:, 0]
    q1, q2 = critic(batch["obs"], batch["desc_prime"], batch["action"])
    return (((q1 - target) * keep) ** 2).mean() + (((q2 - target) * keep) ** 2).mean()


class DCGLearner(TD3State):
    """The descriptor-conditioned twin critic and actor, their targets and optimisers; the PG variation."""

    def __init__(self, policies: MLPPolicies, args: Args):
        self.policies, self.args = policies, args
        # its own generators, so that a resumed run draws what an uninterrupted one would
        rng = np.random.default_rng(args.seed + 3)
        self.actor_net = actor_network(args.actor_hidden)
        self.critic = DCCritic(args.critic_hidden)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor = nn.Parameter(torch.as_tensor(self.actor_net.init(1, rng)))
        self.actor_target = self.actor.detach().clone()
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=args.critic_lr)
        self.actor_opt = torch.optim.Adam([self.actor], lr=args.actor_lr)
        self.gen = torch.Generator().manual_seed(args.seed + 2)
        self.steps = 0

    def pi(self, params: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Actions (n, 8) of the actor `params` (1, D) on inputs [obs, d'] (n, 31)."""
        return self.actor_net.forward(params, x[None])[0]

    def train(self, buffer: DCReplayBuffer) -> dict:
        """`critic_steps` TD3 steps; the actor and the target actor every `policy_delay` of them."""
        a = self.args
        losses_c, losses_a = [], []
        for _ in range(a.critic_steps):
            b = buffer.sample(a.td3_batch, self.gen)
            with torch.no_grad():
                y = td3_targets(self.critic_target, lambda x: self.pi(self.actor_target, x), b,
                                torch.randn(b["action"].shape, generator=self.gen), a)
            loss_c = critic_loss(self.critic, b, y)
            self.critic_opt.zero_grad()
            loss_c.backward()
            update_actor = self.steps % a.policy_delay == 0
            if update_actor:
                # against the critic before this step's update, as in the reference
                x = torch.cat([b["obs"], b["desc_prime"]], dim=-1)
                loss_a = -self.critic.first(b["obs"], b["desc_prime"], self.pi(self.actor, x)).mean()
                (grad,) = torch.autograd.grad(loss_a, [self.actor])
                losses_a.append(loss_a.item())
            self.critic_opt.step()
            with torch.no_grad():
                for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                    tp.lerp_(p, a.tau)
            if update_actor:
                self.actor_opt.zero_grad()
                self.actor.grad = grad
                self.actor_opt.step()
                with torch.no_grad():
                    self.actor_target.lerp_(self.actor, a.tau)
            losses_c.append(loss_c.item())
            self.steps += 1
        return {"loss/critic": float(np.mean(losses_c)) if losses_c else 0.0,
                "loss/actor": float(np.mean(losses_a)) if losses_a else 0.0}

    def pg_variation(self, parents: np.ndarray, parent_desc: np.ndarray, buffer: DCReplayBuffer,
                     threads: int | None = 1) -> np.ndarray:
        """`pg_steps` Adam steps of every parent (P, D) on -Q1(s | d_parent, pi(s)), d_parent
        (P, 2, scaled) its own descriptor, each step's minibatch shared by all parents. The parents
        move in groups of at most PG_GROUP, at least `threads` of them, in parallel (`run_threads`),
        each group's step one batched pass; Adam is per parameter, so neither the groups nor the
        parents within one affect each other."""
        a = self.args
        parents = torch.as_tensor(np.asarray(parents, dtype=np.float32))
        desc = torch.as_tensor(np.asarray(parent_desc), dtype=torch.float32).reshape(-1, DESC_DIM)
        if not len(parents):
            return parents.numpy()
        # every step's states drawn at once, so that the groups need not wait for each other
        obs = buffer.sample(a.pg_steps * a.pg_batch, self.gen, ["obs"])["obs"].reshape(a.pg_steps, a.pg_batch, -1)
        threads = threads or len(os.sched_getaffinity(0))
        n_groups = min(len(parents), max(threads, -(-len(parents) // PG_GROUP)))
        groups = zip(torch.tensor_split(parents, n_groups), torch.tensor_split(desc, n_groups))
        for p in self.critic.parameters():
            p.requires_grad_(False)
        try:
            moved = run_threads([lambda g=g, d=d: self._pg_steps(g, d, obs) for g, d in groups], threads)
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        return torch.cat(moved).numpy()

    def _pg_steps(self, start: torch.Tensor, desc: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The PG steps of one group of policies (G, D) under their targets desc (G, 2) on the states
        obs (pg_steps, B, 29)."""
        params = nn.Parameter(start.clone())   # its own storage: the groups are views of one tensor
        opt = torch.optim.Adam([params], lr=self.args.pg_lr)
        for states in obs:
            act = self.policies.forward(params, states.expand(len(params), -1, -1))
            # sum over policies of each one's mean: the gradient of policy p is that of its own loss
            loss = -self.critic.first_shared(states, desc, act).mean(dim=1).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return params.detach()


# --- the run: two archives ---------------------------------------------------------------------------

def save_policy_archive(path: Path, layout: Layout, cells: np.ndarray, learner: DCGLearner, meta: dict) -> None:
    """The actor conditioned on the centre of each of `cells` (n, 2), folded into one plain policy
    per cell, in the archive format of `baselines.elites.save_archive` (objective 0 and measures =
    the cell centre: placeholders, the corrected evaluation scores these policies)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    centres = np.array([layout.cell_center(c) for c in cells]).reshape(-1, 2)
    tensors = {"solutions": torch.as_tensor(fold_actor(learner.actor_net, learner.actor, scale_descriptors(layout, centres))),
               "objectives": torch.zeros(len(cells), dtype=torch.float64),
               "measures": torch.as_tensor(centres, dtype=torch.float64),
               "cells": torch.as_tensor(cells)}
    meta = {"format": ARCHIVE_FORMAT, **meta, "method": POLICY_ROW, "hidden": list(learner.actor_net.hidden),
            "activation": "relu", "conditioned_on": "cell centre, scaled to [-1, 1] by the bounds",
            "objectives": "placeholders (0); measures: the cell centres"}
    atomic_write(Path(path), lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, tmp,
                                                   metadata={"qd": json.dumps(meta)}))


class DCGRun(QDRun):
    """A QDRun whose archive is the "DCG-ME (Archive)" row and whose checkpoints also write the
    "DCG-ME (Policy)" row (policy_archive.safetensors) from the actor of that moment."""

    def __init__(self, args: Args):
        super().__init__(METHOD, args, emitter_batch=args.batch_size - args.num_pg)
        self.policy_archive_path = self.dir / "policy_archive.safetensors"
        self.learner: DCGLearner | None = None

    def meta(self) -> dict:
        return {**super().meta(), "method": ARCHIVE_ROW}

    def save(self) -> None:
        if self.learner is not None:
            d = self.archive.data()
            cells = self.archive.int_to_grid_index(d["index"]) if len(d["index"]) else np.zeros((0, 2), dtype=np.int64)
            save_policy_archive(self.policy_archive_path, self.layout, cells, self.learner, super().meta())
        super().save()


def check_dcg_args(args: Args) -> None:
    """What the option ranges (`envs.validation.OPTION_RANGES`, `check_args`) do not cover."""
    if not 1 <= args.num_pg < args.batch_size:
        raise UserError(f"--num-pg must be between 1 and --batch-size - 1 ({args.batch_size - 1}), got {args.num_pg}")


def main() -> None:
    args = parse_qd_args(Args, METHOD, __doc__.split("\n\n")[0])
    check_dcg_args(check_args(args))
    run = DCGRun(args)
    learner = DCGLearner(run.policies, args)
    buffer = DCReplayBuffer(args.replay_size)
    if args.resume:
        learner.load(run.state)
        buffer.load(run.state)
    run.learner = learner
    run.extra_state = lambda: learner.state() | buffer.state()
    layout = run.layout
    sigma = args.descriptor_sigma * (np.asarray(layout.high) - np.asarray(layout.low))

    def iterate() -> None:
        extra: dict = {}
        if run.archive.empty:
            offspring = run.emitter.ask()        # the random initial networks
        else:
            targets = run.archive.sample_elites(args.actor_batch)["measures"] + run.rng.normal(size=(args.actor_batch, 2)) * sigma
            scaled = scale_descriptors(layout, targets)
            actor_res = run.evaluate(scaled, transitions=True, policies=ConditionedActor(learner.actor_net, learner.actor))
            buffer.add(label_transitions(actor_res, layout, scaled))
            t0 = time.perf_counter()       # the actor's rollouts are counted in time/rollout_s
            extra = learner.train(buffer)
            t1 = time.perf_counter()
            parents = run.archive.sample_elites(args.num_pg)
            offspring = np.concatenate([run.emitter.ask(), learner.pg_variation(
                parents["solution"], scale_descriptors(layout, parents["measures"]), buffer, args.grad_threads)])
            extra.update({"actor/distance_to_target": float(np.linalg.norm(actor_res["descriptor"] - targets, axis=1).mean()),
                          "actor/fitness": float(actor_res["fitness"].mean()), "actor/env_steps": int(actor_res["env_steps"]),
                          "time/critic_s": t1 - t0, "time/gradient_s": time.perf_counter() - t0})
        res = run.evaluate(offspring, transitions=True)
        buffer.add(label_transitions(res, layout))
        run.tell(offspring, res, extra)
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
