"""PGA-ME (Nilsson & Cully 2021): MAP-Elites whose offspring are half GA (iso+line-DD), half
policy-gradient steps on a TD3 critic trained on the transitions of every evaluation.

    python baselines/pga_me.py --env ant_trap --total-env-steps 5000000
    python baselines/pga_me.py --env ant_trap --run-name pga_me_ant_trap_0 --resume
    python eval_corrected.py --archive runs/pga_me_ant_trap_0/archive.safetensors

Each iteration:
1. train the twin critic (and every `policy_delay` steps the greedy actor) for `critic_steps` TD3
   steps on minibatches of the replay buffer;
2. offspring: `batch_size - num_pg` from the IsoLineEmitter, `num_pg - 1` elites drawn uniformly
   from the archive and moved by `pg_steps` Adam steps on -Q1(s, pi(s)) (all of them at once: one
   batched forward per step, Adam is per-parameter so this equals separate optimisers), and the
   greedy actor itself;
3. evaluate all offspring together in the vector env, store their transitions, insert them.

Settings (QDax's PGA-ME defaults in brackets, where ours are smaller so an iteration fits 2 cores):
critic 256-256 ReLU, critic lr 3e-4, greedy actor lr 3e-4, policy-gradient lr 1e-3, discount
0.99, soft update tau 0.005, policy noise 0.2 clipped at 0.5, policy delay 2, TD3 minibatch 256,
replay buffer 1M, proportion of PG offspring 0.5; critic steps per iteration 100 [300], PG steps
per offspring 10 [100], PG minibatch 64 [256], offspring per iteration 128 [100-256].
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import tyro

from baselines.elites import POLICY_OBS_DIM, MLPPolicies, QDArgs, QDRun
from envs import ACT_DIM, UserError, run_cli

METHOD = "PGA-ME"


@dataclass
class Args(QDArgs):
    total_env_steps: int = 5_000_000
    batch_size: int = 128
    num_pg: int = 64
    """offspring per iteration from policy gradients (the greedy actor included)"""
    critic_hidden: tuple[int, ...] = (256, 256)
    critic_lr: float = 3e-4
    actor_lr: float = 3e-4
    pg_lr: float = 1e-3
    discount: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    td3_batch: int = 256
    replay_size: int = 1_000_000
    critic_steps: int = 100
    pg_steps: int = 10
    pg_batch: int = 64


class TwinCritic(nn.Module):
    """Q1, Q2 (n,) of (obs (n, 29), action (n, 8))."""

    def __init__(self, hidden: tuple[int, ...]):
        super().__init__()

        def q() -> nn.Sequential:
            sizes, layers = [POLICY_OBS_DIM + ACT_DIM, *hidden], []
            for i, o in zip(sizes[:-1], sizes[1:]):
                layers += [nn.Linear(i, o), nn.ReLU()]
            return nn.Sequential(*layers, nn.Linear(sizes[-1], 1))

        self.q1, self.q2 = q(), q()

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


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

    def sample(self, n: int, gen: torch.Generator) -> dict:
        rows = torch.randint(self.size, (n,), generator=gen)
        return {k: v[rows] for k, v in self.data.items()}

    def state(self) -> dict:
        return {"buffer_" + k: v[:self.size].clone() for k, v in self.data.items()} | {
            "buffer_ptr": self.ptr, "buffer_size": self.size}

    def load(self, state: dict) -> None:
        self.size, self.ptr = int(state["buffer_size"]), int(state["buffer_ptr"])
        for k in self.FIELDS:
            self.data[k][:self.size] = state["buffer_" + k]


class TD3:
    """The twin critic and the greedy actor (a flat parameter vector of the archive's MLP)."""

    def __init__(self, policies: MLPPolicies, args: Args, rng: np.random.Generator):
        self.policies, self.args = policies, args
        self.critic = TwinCritic(args.critic_hidden)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor = nn.Parameter(torch.as_tensor(policies.init(1, rng)))
        self.actor_target = self.actor.detach().clone()
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=args.critic_lr)
        self.actor_opt = torch.optim.Adam([self.actor], lr=args.actor_lr)
        self.gen = torch.Generator().manual_seed(args.seed + 2)
        self.steps = 0

    def _pi(self, params: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Actions (n, 8) of the single policy `params` (1, D) on obs (n, 29)."""
        return self.policies.forward(params, obs[None])[0]

    def train(self, buffer: ReplayBuffer) -> dict:
        a = self.args
        losses_c, losses_a = [], []
        for _ in range(a.critic_steps):
            b = buffer.sample(a.td3_batch, self.gen)
            with torch.no_grad():
                noise = (torch.randn(b["action"].shape, generator=self.gen) * a.policy_noise).clamp(-a.noise_clip, a.noise_clip)
                next_a = (self._pi(self.actor_target, b["next_obs"]) + noise).clamp(-1.0, 1.0)
                tq1, tq2 = self.critic_target(b["next_obs"], next_a)
                target = b["reward"][:, 0] + a.discount * (1.0 - b["terminated"][:, 0]) * torch.minimum(tq1, tq2)
            q1, q2 = self.critic(b["obs"], b["action"])
            loss_c = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
            self.critic_opt.zero_grad()
            loss_c.backward()
            self.critic_opt.step()
            losses_c.append(loss_c.item())
            self.steps += 1
            if self.steps % a.policy_delay == 0:
                loss_a = -self.critic(b["obs"], self._pi(self.actor, b["obs"]))[0].mean()
                self.actor_opt.zero_grad()
                loss_a.backward()
                self.actor_opt.step()
                losses_a.append(loss_a.item())
                with torch.no_grad():
                    for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                        tp.lerp_(p, a.tau)
                    self.actor_target.lerp_(self.actor, a.tau)
        return {"loss/critic": float(np.mean(losses_c)), "loss/actor": float(np.mean(losses_a)) if losses_a else 0.0}

    def pg_variation(self, parents: np.ndarray, buffer: ReplayBuffer) -> np.ndarray:
        """`pg_steps` Adam steps of every parent (P, D) on -Q1(s, pi(s)), all parents at once."""
        a = self.args
        params = nn.Parameter(torch.tensor(np.asarray(parents, dtype=np.float32)))   # a copy: parents stay
        opt = torch.optim.Adam([params], lr=a.pg_lr)
        for p in self.critic.parameters():
            p.requires_grad_(False)
        for _ in range(a.pg_steps):
            obs = buffer.sample(len(parents) * a.pg_batch, self.gen)["obs"].reshape(len(parents), a.pg_batch, -1)
            act = self.policies.forward(params, obs)
            # sum over policies of each one's mean: the gradient of policy p is that of its own loss
            loss = -self.critic(obs, act)[0].mean(dim=1).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        for p in self.critic.parameters():
            p.requires_grad_(True)
        return params.detach().numpy()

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


def main() -> None:
    args = tyro.cli(Args, description=__doc__.split("\n\n")[0])
    for name in ("critic_steps", "pg_steps", "pg_batch", "td3_batch", "replay_size", "policy_delay"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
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
        extra = {}
        if run.archive.empty:
            offspring = run.emitter.ask()        # the random initial networks
        else:
            extra = td3.train(buffer)
            parents = run.archive.sample_elites(args.num_pg - 1)["solution"]
            offspring = np.concatenate([run.emitter.ask(), td3.pg_variation(parents, buffer),
                                        td3.actor.detach().numpy()])
        res = run.evaluate(offspring, transitions=True)
        buffer.add(res)
        run.tell(offspring, res, extra)
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
