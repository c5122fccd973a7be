"""PGA-ME (Nilsson & Cully, GECCO 2021): MAP-Elites whose offspring are half GA (iso+line-DD), half
policy-gradient steps on a TD3 critic trained on the transitions of every evaluation.

    python baselines/pga_me.py --env ant_trap --total-env-steps 5000000
    python baselines/pga_me.py --env ant_trap --run-name pga_me_ant_trap_0 --resume
    python eval_corrected.py --archive runs/pga_me_ant_trap_0/archive.safetensors

Each iteration (the order of QDax's `qpg_emitter.py`):
1. TD3 training, `critic_steps` steps: each critic step on its own minibatch of `td3_batch`
   transitions, the target critic soft-updated after every one; after every `policy_delay` critic
   steps one step of the greedy actor on a fresh minibatch, then its target;
2. offspring: `batch_size - num_pg` from the IsoLineEmitter, `num_pg - 1` elites drawn uniformly
   from the archive and moved by `pg_steps` Adam steps on -mean Q1(s, pi(s)) over a minibatch of
   `pg_batch` states drawn once per step for all of them (QDax vmaps the step over the offspring with
   one shared minibatch), and the greedy actor itself. All offspring take each step together: one
   batched forward and backward per step (split over `grad_threads` threads, one batched pass each);
   Adam is per-parameter, so this equals separate optimisers;
3. evaluate all offspring together in the vector env, store their transitions, insert them.
The critic is trained before the PG step of the same iteration, so no offspring comes from an
untrained critic (QDax emits its first PG batch before the first training). Transitions cut by the
episode length bootstrap from their next state (QDax masks them out of the critic loss instead).

Settings, as QDax's `PGAMEConfig` defaults (`qdax/core/emitters/pga_me_emitter.py`, also its
`examples/pgame.ipynb`) unless said; [the DCG-ME repository's `configs/algo/pga_me.yaml`, the same
lab's ant runs, where it differs]:
| setting | value | source |
|---|---|---|
| offspring per iteration | 256 | DCG-ME repo `configs/pga_me.yaml` batch_size [QDax notebook: 100] |
| PG share (`num_pg`) | 0.5: 128 = 127 PG + the greedy actor | QDax proportion_mutation_ga 0.5 [0.5] |
| critic | twin 256-256 ReLU (LeCun-uniform init), lr 3e-4 | QDax [same] |
| critic steps per iteration | 300 | QDax num_critic_training_steps [3000] |
| PG steps per offspring | 100 | QDax num_pg_training_steps [150] |
| TD3 and PG minibatch | 256 | QDax batch_size [100] |
| PG (mutation) lr, greedy actor lr | 1e-3, 3e-4 | QDax policy_learning_rate, greedy_learning_rate [5e-3, 3e-4] |
| discount, tau, policy noise, noise clip, delay | 0.99, 0.005, 0.2, 0.5, 2 | QDax [same] |
| replay buffer, reward scaling | 1M transitions, 1 | QDax [same] |
| GA iso / line sigma | 0.005 / 0.05 | QDax notebook [same] |
| policy | 128-128, ReLU hidden, tanh output (QDax's MLP) | DCG-ME repo `configs/pga_me.yaml` [QDax notebook: 256-256] |
A run resumed with --resume keeps the settings it was started with (its args.json); runs started
before these defaults used batch 128, 100 critic steps, 10 PG steps, a PG minibatch of 64 and tanh
hidden layers. Each iteration's log row holds the seconds spent on gradients (time/gradient_s, of
which time/critic_s training the critic) and on rollouts (time/rollout_s).
"""
from __future__ import annotations

import copy
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn as nn

from baselines.elites import POLICY_OBS_DIM, MLPPolicies, QDArgs, QDRun, parse_qd_args
from envs import ACT_DIM, UserError, run_cli
from envs.errors import interrupts_deferred

METHOD = "PGA-ME"
# Policies per batched PG pass: 128 at once took about 1.5x the CPU time of two passes of 64 (measured
# on this project's 2-core machine), whose (64 x 256, 256) critic activations sit better in cache.
PG_GROUP = 64


@dataclass
class TD3Args:
    """The TD3 and policy-gradient settings PGA-ME and QDPG share (QDax's QualityPGConfig)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """hidden layers of each of the twin critics"""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics"""
    actor_lr: float = 3e-4
    """Adam learning rate of the greedy actor"""
    pg_lr: float = 1e-3
    """Adam learning rate of the policy-gradient variation of each offspring"""
    discount: float = 0.99
    """TD3 discount"""
    tau: float = 0.005
    """soft update rate of the target critic and actor"""
    policy_noise: float = 0.2
    """std of the target policy smoothing noise"""
    noise_clip: float = 0.5
    """clip of the target policy smoothing noise"""
    policy_delay: int = 2
    """critic steps per greedy-actor step"""
    td3_batch: int = 256
    """transitions per critic or actor step"""
    replay_size: int = 1_000_000
    """replay buffer capacity (transitions)"""
    pg_steps: int = 100
    """policy-gradient steps per PG offspring"""
    pg_batch: int = 256
    """states per policy-gradient step, shared by all offspring"""
    grad_threads: int | None = None
    """threads the policy-gradient steps are split over (`run_threads`); default: one per core"""


@dataclass
class Args(TD3Args, QDArgs):
    total_env_steps: int = 5_000_000
    batch_size: int = 256
    activation: Literal["tanh", "relu"] = "relu"
    """the policies' hidden-layer activation (QDax's MLP: ReLU; the output is tanh)"""
    num_pg: int = 128
    """offspring per iteration from policy gradients (the greedy actor included)"""
    critic_steps: int = 300
    """critic steps per iteration"""


class TwinCritic(nn.Module):
    """Q1, Q2 (n,) of (obs (n, 29), action (n, 8)): two ReLU MLPs, LeCun-uniform weights and zero
    biases (QDax's QModule)."""

    def __init__(self, hidden: tuple[int, ...]):
        super().__init__()

        def q() -> nn.Sequential:
            sizes, layers = [POLICY_OBS_DIM + ACT_DIM, *hidden], []
            for i, o in zip(sizes[:-1], sizes[1:]):
                layers += [nn.Linear(i, o), nn.ReLU()]
            return nn.Sequential(*layers, nn.Linear(sizes[-1], 1))

        self.q1, self.q2 = q(), q()
        for layer in self.modules():
            if isinstance(layer, nn.Linear):
                limit = (3.0 / layer.in_features) ** 0.5
                nn.init.uniform_(layer.weight, -limit, limit)
                nn.init.zeros_(layer.bias)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)

    def q1_shared_obs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q1 (P, B) of P policies' actions (P, B, 8) in the states obs (B, 29) they share: the first
        layer's state part is computed once for all P (the PG step's critic pass)."""
        first = self.q1[0]
        w_obs, w_act = first.weight[:, :POLICY_OBS_DIM], first.weight[:, POLICY_OBS_DIM:]
        h = torch.addmm(first.bias, obs, w_obs.t()) + action @ w_act.t()
        return self.q1[1:](h).squeeze(-1)


class ReplayBuffer:
    """Ring buffer of transitions (float32): obs, action, reward, next_obs, terminated."""

    FIELDS = {"obs": POLICY_OBS_DIM, "action": ACT_DIM, "reward": 1, "next_obs": POLICY_OBS_DIM, "terminated": 1}

    def __init__(self, capacity: int):
        self.capacity, self.size, self.ptr = capacity, 0, 0
        self.data = {k: torch.zeros((capacity, d)) for k, d in self.FIELDS.items()}

    def add(self, batch: dict) -> None:
        n = len(batch["obs"])
        rows = (self.ptr + np.arange(n)) % self.capacity
        for k in self.FIELDS:
            self.data[k][rows] = torch.as_tensor(np.asarray(batch[k], dtype=np.float32)).reshape(n, -1)
        self.ptr, self.size = int((self.ptr + n) % self.capacity), min(self.capacity, self.size + n)

    def sample(self, n: int, gen: torch.Generator, keys=None) -> dict:
        """n transitions drawn uniformly with replacement; only the fields `keys` if given."""
        rows = torch.randint(self.size, (n,), generator=gen)
        return {k: self.data[k][rows] for k in (keys or self.FIELDS)}

    def state(self) -> dict:
        return {"buffer_" + k: v[:self.size].clone() for k, v in self.data.items()} | {
            "buffer_ptr": self.ptr, "buffer_size": self.size}

    def load(self, state: dict) -> None:
        self.size, self.ptr = int(state["buffer_size"]), int(state["buffer_ptr"])
        for k in self.FIELDS:
            self.data[k][:self.size] = state["buffer_" + k]


def run_threads(tasks: list, threads: int | None) -> list:
    """Results of the callables `tasks`, run in up to `threads` Python threads (None: one per core this
    process may use). torch's ops release the GIL and, with its intra-op threads at 1 (QDRun sets
    --torch-threads), run in their caller's thread: two tasks use two cores, and a core taken by
    another process delays one task, where torch's own threads would all stall at their barriers
    (measured once on 2 busy cores: ten small critic steps took 10 s on 2 torch threads, 0.1 s on 1)."""
    threads = min(len(tasks), threads or len(os.sched_getaffinity(0)))
    if threads <= 1:
        return [task() for task in tasks]
    with interrupts_deferred(), ThreadPoolExecutor(threads) as pool:
        return list(pool.map(lambda task: task(), tasks))


class TD3State:
    """What a TD3 learner saves for `--resume`: its critic and actor, their targets and optimisers, its step
    count and generator (the attributes `TD3.__init__` sets; DCG-ME's learner has the same ones)."""

    def state(self) -> dict:
        return {"critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor": self.actor.detach().clone(), "actor_target": self.actor_target.clone(),
                "critic_opt": self.critic_opt.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "td3_steps": self.steps, "td3_gen": self.gen.get_state()}

    def load(self, s: dict) -> None:
        self.critic.load_state_dict(s["critic"])
        self.critic_target.load_state_dict(s["critic_target"])
        with torch.no_grad():
            self.actor.copy_(s["actor"])
        self.actor_target = s["actor_target"].clone()
        self.critic_opt.load_state_dict(s["critic_opt"])
        self.actor_opt.load_state_dict(s["actor_opt"])
        self.steps = int(s["td3_steps"])
        self.gen.set_state(s["td3_gen"])


class TD3(TD3State):
    """The twin critic and the greedy actor (a flat parameter vector of the archive's MLP).

    `args` holds the `TD3Args` fields and `seed`; `seed` here seeds the minibatch and noise generator
    (default: args.seed + 2; QDPG's two critics take two)."""

    def __init__(self, policies: MLPPolicies, args, rng: np.random.Generator, seed: int | None = None):
        self.policies, self.args = policies, args
        self.critic = TwinCritic(args.critic_hidden)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor = nn.Parameter(torch.as_tensor(policies.init(1, rng)))
        self.actor_target = self.actor.detach().clone()
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=args.critic_lr)
        self.actor_opt = torch.optim.Adam([self.actor], lr=args.actor_lr)
        self.gen = torch.Generator().manual_seed(args.seed + 2 if seed is None else seed)
        self.steps = 0

    def _pi(self, params: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Actions (n, 8) of the single policy `params` (1, D) on obs (n, 29)."""
        return self.policies.forward(params, obs[None])[0]

    def critic_target_values(self, b: dict, reward: torch.Tensor) -> torch.Tensor:
        """The TD3 target (n,): r + discount (1 - terminated) min(Q1', Q2')(s', pi'(s') + clipped noise)."""
        a = self.args
        with torch.no_grad():
            noise = torch.randn(b["action"].shape, generator=self.gen) * a.policy_noise
            noise = noise.clamp(-a.noise_clip, a.noise_clip)
            next_a = (self._pi(self.actor_target, b["next_obs"]) + noise).clamp(-1.0, 1.0)
            tq1, tq2 = self.critic_target(b["next_obs"], next_a)
            return reward + a.discount * (1.0 - b["terminated"][:, 0]) * torch.minimum(tq1, tq2)

    def train(self, buffer: ReplayBuffer, reward_fn=None, steps: int | None = None) -> dict:
        """`steps` (default `args.critic_steps`) TD3 critic steps; `reward_fn(batch) -> (n,)` replaces the
        stored task reward (QDPG's diversity critic scores novelty)."""
        a = self.args
        losses_c, losses_a = [], []
        critic_params, target_params = list(self.critic.parameters()), list(self.critic_target.parameters())
        for _ in range(a.critic_steps if steps is None else steps):
            b = buffer.sample(a.td3_batch, self.gen)
            reward = b["reward"][:, 0] if reward_fn is None else reward_fn(b)
            target = self.critic_target_values(b, reward)
            q1, q2 = self.critic(b["obs"], b["action"])
            loss_c = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
            self.critic_opt.zero_grad()
            loss_c.backward()
            self.critic_opt.step()
            with torch.no_grad():    # QDax soft-updates the target critic after every critic step
                torch._foreach_lerp_(target_params, critic_params, a.tau)
            losses_c.append(loss_c.detach())
            self.steps += 1
            if self.steps % a.policy_delay == 0:
                obs = buffer.sample(a.td3_batch, self.gen, keys=("obs",))["obs"]
                loss_a = -self.critic.q1(torch.cat([obs, self._pi(self.actor, obs)], dim=-1)).mean()
                self.actor_opt.zero_grad()
                loss_a.backward()
                self.actor_opt.step()
                losses_a.append(loss_a.detach())
                with torch.no_grad():
                    self.actor_target.lerp_(self.actor, a.tau)
        return {"loss/critic": float(torch.stack(losses_c).mean()),
                "loss/actor": float(torch.stack(losses_a).mean()) if losses_a else 0.0}

    def pg_variation(self, parents: np.ndarray, buffer: ReplayBuffer, threads: int | None = 1) -> np.ndarray:
        """`pg_steps` Adam steps of every parent (P, D) on -mean Q1(s, pi(s)), on one minibatch of states
        per step shared by all of them. The parents are split into groups of at most PG_GROUP, at least
        `threads` of them, that take their steps in parallel (`run_threads`), each group's step one
        batched pass; Adam is per-parameter, so the groups, like the parents within a group, do not
        affect each other."""
        a = self.args
        parents = torch.as_tensor(np.asarray(parents, dtype=np.float32))
        if not len(parents):
            return parents.numpy()
        # every step's states drawn at once, so the groups run without waiting for each other
        obs = buffer.sample(a.pg_steps * a.pg_batch, self.gen, keys=("obs",))["obs"].reshape(a.pg_steps, a.pg_batch, -1)
        threads = threads or len(os.sched_getaffinity(0))
        groups = torch.tensor_split(parents, min(len(parents), max(threads, -(-len(parents) // PG_GROUP))))
        for p in self.critic.parameters():
            p.requires_grad_(False)
        try:
            moved = run_threads([lambda g=g: self._pg_steps(g, obs) for g in groups], threads)
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        return torch.cat(moved).numpy()

    def _pg_steps(self, start: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The PG steps of one group of policies (G, D) on the states obs (pg_steps, B, 29)."""
        params = nn.Parameter(start.clone())   # its own storage: the groups are views of one tensor
        opt = torch.optim.Adam([params], lr=self.args.pg_lr)
        for states in obs:
            act = self.policies.forward(params, states.expand(len(params), -1, -1))
            # sum over policies of each one's mean: the gradient of policy p is that of its own loss
            loss = -self.critic.q1_shared_obs(states, act).mean(dim=1).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return params.detach()


def check_td3_args(args) -> None:
    """Refuse (UserError) TD3 counts below 1: they would divide by zero or never train."""
    for name in ("pg_steps", "pg_batch", "td3_batch", "replay_size", "policy_delay"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")


def main() -> None:
    args = parse_qd_args(Args, METHOD, __doc__.split("\n\n")[0])
    check_td3_args(args)
    if args.critic_steps < 1:
        raise UserError(f"--critic-steps must be at least 1, got {args.critic_steps}")
    if not 1 <= args.num_pg < args.batch_size:
        raise UserError(f"--num-pg must be between 1 and --batch-size - 1 ({args.batch_size - 1}), got {args.num_pg}")
    run = QDRun(METHOD, args, emitter_batch=args.batch_size - args.num_pg)
    td3 = TD3(run.policies, args, run.rng)
    buffer = ReplayBuffer(args.replay_size)
    if args.resume:
        td3.load(run.state)
        buffer.load(run.state)
    run.extra_state = lambda: td3.state() | buffer.state()

    def iterate() -> None:
        extra, t0 = {}, time.perf_counter()
        if run.archive.empty:
            offspring = run.emitter.ask()        # the random initial networks
        else:
            extra = td3.train(buffer)
            extra["time/critic_s"] = time.perf_counter() - t0
            parents = run.archive.sample_elites(args.num_pg - 1)["solution"]
            offspring = np.concatenate([run.emitter.ask(), td3.pg_variation(parents, buffer, args.grad_threads),
                                        td3.actor.detach().numpy()])
        extra["time/gradient_s"] = time.perf_counter() - t0
        res = run.evaluate(offspring, transitions=True)
        buffer.add(res)
        run.tell(offspring, res, extra)
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
