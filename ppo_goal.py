"""Goal-conditioned PPO for the ant, in the manner of CleanRL's ppo_continuous_action.

    python ppo_goal.py --env ant_open                     # train the shipped policy's recipe
    python ppo_goal.py --env ant_maze --total-timesteps 2000000
    python ppo_goal.py --run-name my_run --resume         # continue runs/my_run after a stop

Goals are drawn uniformly in a disc of `goal_radius` around the ant, a new one each time one is
reached; the reward is the paper's Eq. 1 plus a progress and a success term (envs/reward.py).
Writes runs/<run-name>/: policy.safetensors (weights only), trainer_state.pt (optimiser, RNG,
reward normaliser; for --resume), metrics.mcap (episodes, losses, goal-reaching evaluations).
"""
from __future__ import annotations

import json
import math
import random
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.nn as nn
import tyro
from tqdm import tqdm

from envs import AntGoalVectorEnv, RewardConfig, UserError, load_layout, run_cli
from envs.errors import interrupts_deferred
from envs.progress import progress_bar
from envs.routes import CORNER_TOLERANCE, LOOKAHEAD, RouteGoals, corner_tolerances
from envs.validation import check_args, refuse_overwrite
from goal_reaching import evaluate_goal_reaching
from mcap_log import McapLogger
from policy import Agent, atomic_write, load_policy, read_policy_meta, save_policy, widen


@dataclass
class Args:
    env: str = "ant_open"
    """layout to train on: ant_open, ant_trap, ant_maze or a layout .json path"""
    run_name: str | None = None
    """folder under runs_dir; default <env>__<seed>__<time>"""
    runs_dir: str = "runs"
    """folder of the runs"""
    seed: int = 1
    """seed of python, numpy, torch and the envs"""
    torch_deterministic: bool = True
    """torch.backends.cudnn.deterministic"""
    resume: bool = False
    """continue runs/<run-name> from its last checkpoint (step count, optimiser, RNG)"""
    init_from: str | None = None
    """start a new run from this policy's weights and normaliser (fresh optimiser, steps and schedule)"""
    init_action_std: float | None = None
    """the policy's action std (all 8 joints) at the start of a new run; default 1.0, or the source's"""

    # Algorithm (CleanRL's names and defaults, except where a comment says why)
    total_timesteps: int = 30_000_000
    """total env steps of the run"""
    learning_rate: float = 3e-4
    """Adam's learning rate"""
    anneal_lr: bool = True
    """anneal the learning rate linearly to 0"""
    num_envs: int = 128
    """parallel sims"""
    num_steps: int = 64
    """rollout length per env (batch = num_envs x num_steps)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """lambda of the generalised advantage estimate"""
    num_minibatches: int = 8
    """minibatches per epoch (CleanRL: 32)"""
    update_epochs: int = 4
    """epochs per update (CleanRL: 10)"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    clip_coef: float = 0.2
    """PPO's surrogate clipping coefficient"""
    clip_vloss: bool = True
    """clip the value loss as PPO's paper does"""
    ent_coef: float = 0.0
    """entropy coefficient"""
    vf_coef: float = 0.5
    """value-loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient clipping norm"""
    target_kl: float | None = None
    """stop an update's epochs early beyond this approximate KL; default: never"""
    hidden: tuple[int, ...] = (64, 64)
    """hidden layer sizes of both MLPs; with --init-from, wider sizes widen the source (policy.widen)"""
    obs_frame: Literal["world", "heading"] = "world"
    """the policy's observation frame: world axes, or the torso's heading (policy.heading_frame)"""

    # Task
    goal_radius: float = 3.0
    """m: training goals uniform in a disc of this radius around the ant"""
    success_radius: float = 0.5
    """m: a goal is reached within this distance"""
    episode_length: int = 1000
    """training episode length (steps of 0.05 s); goals are chained within an episode"""
    resample_goal_on_success: bool = True
    """draw a new goal as soon as one is reached"""
    terminate_on_flip: bool = False
    """end an episode when the ant turns onto its back"""
    random_starts: bool = False
    """start each episode at a random wall-free point of the layout's bounds"""
    goals_in_sight: bool = False
    """draw only goals with a straight path clear of walls from the ant"""
    route_goals: bool = False
    """train on routes (envs/routes.py): goals handed on along shortest paths of the layout's cell graph"""
    route_cells: int = 12
    """with --route-goals: a route leads to a random cell up to this many steps away"""
    route_hold_steps: int = 0
    """with --route-goals: steps a route's final cell is held before the next route starts"""
    route_corner_tolerances: tuple[float, ...] = (CORNER_TOLERANCE,)
    """with --route-goals, m: the look-ahead's corner tolerances; each route draws one"""
    route_lookaheads: tuple[float, ...] = (LOOKAHEAD,)
    """with --route-goals, m: how far ahead the goal is handed; each route draws one (0.3: waypoint by waypoint)"""
    route_off_axis_cost: float = 0.0
    """with --route-goals: the planner's --off-axis-cost on the routes' paths; 0: the shortest paths"""
    route_turn_cost: float = 0.0
    """with --route-goals, m per 90 degrees: the planner's --turn-cost on the routes' paths"""
    route_charged_fraction: float = 1.0
    """with a route charge above 0: the share of routes that are charged, the rest shortest paths"""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """the training reward's coefficients (envs/reward.py)"""
    nthread: int = 2
    """threads stepping the sims"""
    torch_threads: int = 1
    """torch intra-op threads while collecting (the sims' threads already fill the cores)"""
    update_threads: int = 2
    """torch intra-op threads during the update, when the sims stand idle"""

    # Bookkeeping
    checkpoint_every: int = 10
    """iterations between checkpoints"""
    eval_every: int = 2_000_000
    """env steps between goal-reaching evaluations (mean action)"""
    eval_goals: int = 64
    """goals per distance in those evaluations"""


def compute_gae(rewards, values, next_value, terminated, dones, gamma, lam):
    """GAE over (T, N) arrays; values[t] = V(obs[t]), next_value = V(obs after the last step).

    Bootstrapping is cut by `terminated` only (a truncated episode bootstraps from the value of its
    final observation, which NEXT_STEP autoreset hands us as the next observation); the advantage
    chain is cut by `dones` (terminated or truncated).
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nv = next_value if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * nv * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - dones[t]) * last
        adv[t] = last
    return adv, adv + values


def env_parts(num_envs: int) -> list[slice]:
    """The envs' two halves, stepped in turn so that the policy acts for one while the other's physics
    runs (one part for a single env)."""
    half = num_envs // 2
    return [slice(0, half), slice(half, num_envs)] if half else [slice(0, num_envs)]


class RewardNormalizer:
    """CleanRL/Gymnasium NormalizeReward: scale by the std of the discounted return, clip to +-10."""

    def __init__(self, num_envs: int, gamma: float):
        self.gamma, self.ret = gamma, np.zeros(num_envs)
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def __call__(self, reward: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        self.ret = self.ret * self.gamma * (1.0 - terminated) + reward
        b_mean, b_var, b_count = self.ret.mean(), self.ret.var(), len(self.ret)
        delta, tot = b_mean - self.mean, self.count + b_count
        self.var = (self.var * self.count + b_var * b_count + delta ** 2 * self.count * b_count / tot) / tot
        self.mean, self.count = self.mean + delta * b_count / tot, tot
        return np.clip(reward / np.sqrt(self.var + 1e-8), -10.0, 10.0)

    def state(self) -> dict:
        return {"ret": torch.as_tensor(self.ret), "stats": torch.tensor([self.mean, self.var, self.count])}

    def load(self, state: dict) -> None:
        self.ret = state["ret"].numpy().copy()
        self.mean, self.var, self.count = (float(x) for x in state["stats"])


def parse_args() -> Args:
    """The command line; with --resume, the run's own arguments (stored in its checkpoint) are the
    defaults, so `--run-name R --resume` continues R as it was started and a flag given now overrides."""
    args = tyro.cli(Args)
    policy_path = Path(args.runs_dir) / (args.run_name or "") / "policy.safetensors"
    if not (args.resume and args.run_name and policy_path.exists()):
        return args
    defaults = Args()
    stored = known_options(Args, read_policy_meta(policy_path).get("args", {}), str(policy_path))
    stored = {k: tuple(v) if isinstance(getattr(defaults, k), tuple) else v    # JSON stored the tuples as lists
              for k, v in stored.items()}
    stored.update(resume=True, run_name=args.run_name, runs_dir=args.runs_dir,
                  reward=RewardConfig(**known_options(RewardConfig, stored.get("reward", {}), str(policy_path),
                                                      "--reward.")))
    return tyro.cli(Args, default=replace(defaults, **stored))


def known_options(cls, stored: dict, where: str, prefix: str = "--") -> dict:
    """The entries of `stored` (options a run was started with) that the dataclass `cls` still has;
    the rest, options this version no longer has, are left out with a one-line warning."""
    names = {f.name for f in fields(cls)}
    gone = sorted(k for k in stored if k not in names)
    if gone:
        flags = ", ".join(prefix + k.replace("_", "-") for k in gone)
        print(f"warning: {where} was made with options that no longer exist, ignored: {flags}", file=sys.stderr)
    return {k: v for k, v in stored.items() if k in names}


def main() -> None:
    args = check_args(parse_args())
    layout = load_layout(args.env)
    for name in ("total_timesteps", "num_envs", "num_steps", "num_minibatches", "update_epochs", "checkpoint_every",
                 "route_cells", "eval_every", "eval_goals", "episode_length", "nthread"):
        if getattr(args, name) < 1:   # 0 would divide by zero or never step, after minutes of setup
            raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    for name in ("route_hold_steps",):
        if getattr(args, name) < 0:
            raise UserError(f"--{name.replace('_', '-')} must be 0 or more, got {getattr(args, name)}")
    if args.init_action_std is not None and not args.init_action_std > 0:
        raise UserError(f"--init-action-std must be above 0, got {args.init_action_std}")
    corner_tolerances(args.route_corner_tolerances, "--route-corner-tolerances")
    if not args.route_lookaheads:
        raise UserError("--route-lookaheads needs one distance or more (m), e.g. --route-lookaheads 2.0 0.3")
    if min(args.route_off_axis_cost, args.route_turn_cost) < 0 or not 0 <= args.route_charged_fraction <= 1:
        raise UserError("--route-off-axis-cost and --route-turn-cost must be 0 or more, "
                        f"--route-charged-fraction within 0..1, got {args.route_off_axis_cost}, "
                        f"{args.route_turn_cost}, {args.route_charged_fraction}")
    if (args.route_off_axis_cost or args.route_turn_cost) and not args.route_goals:
        raise UserError("--route-off-axis-cost and --route-turn-cost need --route-goals: they shape the routes")
    if args.num_envs * args.num_steps < args.num_minibatches:
        raise UserError("--num-envs x --num-steps must be at least --num-minibatches")
    batch_size = args.num_envs * args.num_steps
    num_iterations = max(1, args.total_timesteps // batch_size)
    run_name = args.run_name or f"{layout.name}__{args.seed}__{int(time.time())}"
    run_dir = Path(args.runs_dir) / run_name
    policy_path, state_path = run_dir / "policy.safetensors", run_dir / "trainer_state.pt"
    # --resume reads and extends the run's own files; anything else it reads must not be among them
    refuse_overwrite({"--init-from": None if args.resume else args.init_from, "--env": args.env},
                     {"the run's policy": policy_path, "its trainer state": state_path,
                      "its metrics log": run_dir / "metrics.mcap", "its arguments": run_dir / "args.json"})
    if args.resume and not state_path.exists():
        raise UserError(f"--resume: no checkpoint in {run_dir} (give the --run-name of an earlier run)")
    if not args.resume and state_path.exists():
        raise UserError(f"{run_dir} already holds a run: pass --resume to continue it or choose another --run-name")
    state = torch.load(state_path, weights_only=True) if args.resume else None
    # The reward normaliser keeps one discounted return per env: another --num-envs cannot continue it.
    if state is not None and len(state["reward_norm"]["ret"]) != args.num_envs:
        raise UserError(f"--resume: {run_dir} was trained with --num-envs {len(state['reward_norm']['ret'])}, "
                        f"not {args.num_envs}; resume with the same --num-envs")

    torch.set_num_threads(args.torch_threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    envs = AntGoalVectorEnv(args.num_envs, layout, nthread=args.nthread, goal_radius=args.goal_radius,
                            success_radius=args.success_radius,
                            resample_goal_on_success=args.resample_goal_on_success and not args.route_goals,
                            max_episode_steps=args.episode_length,
                            reward_config=args.reward, flip_terminates=args.terminate_on_flip,
                            random_starts=args.random_starts, goals_in_sight=args.goals_in_sight)
    if args.route_goals:
        envs = RouteGoals(envs, max_route_cells=args.route_cells, hold_steps=args.route_hold_steps, seed=args.seed,
                          corner_tolerances=args.route_corner_tolerances, lookaheads=args.route_lookaheads,
                          off_axis_cost=args.route_off_axis_cost, turn_cost=args.route_turn_cost,
                          charged_fraction=args.route_charged_fraction)
    agent = Agent(envs.single_observation_space.shape[0], hidden=args.hidden, obs_frame=args.obs_frame)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    reward_norm = RewardNormalizer(args.num_envs, args.gamma)
    global_step, start_iteration, next_eval = 0, 1, 0
    if args.init_from and not args.resume:
        source, _ = load_policy(args.init_from)
        if source.preview:
            raise UserError(f"--init-from {args.init_from} takes the route preview, which training no longer offers")
        if source.obs_frame != args.obs_frame:
            raise UserError(f"--init-from {args.init_from} sees its observation in the {source.obs_frame} frame; "
                            f"pass --obs-frame {source.obs_frame}")
        try:    # a wider --hidden than the source's widens it without changing what it computes
            agent.load_state_dict(widen(source, agent.hidden, seed=args.seed, preview=agent.preview).state_dict())
        except UserError as e:
            keep = " ".join(str(h) for h in source.hidden)
            raise UserError(f"--init-from {args.init_from}: {e} (pass --hidden {keep} to keep the source's sizes)") from None
    if args.init_action_std is not None and not args.resume:
        with torch.no_grad():
            agent.actor_logstd.fill_(math.log(args.init_action_std))

    if args.resume:
        agent, _ = load_policy(policy_path)
        agent.train()
        optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
        optimizer.load_state_dict(state["optimizer"])
        reward_norm.load(state["reward_norm"])
        torch.set_rng_state(state["torch_rng"])
        global_step, start_iteration = int(state["global_step"]), int(state["iteration"]) + 1
        next_eval = int(state["next_eval"])
        np.random.seed(int(state["np_seed"]))
        print(f"resuming {run_dir} at step {global_step:,} (iteration {start_iteration})")

    def save_checkpoint(iteration: int, global_step: int) -> None:
        log.flush()           # the log holds every update the checkpoint counts
        save_policy(policy_path, agent, {
            "env": layout.name, "goal_radius": args.goal_radius, "success_radius": args.success_radius,
            "global_step": global_step, "reward_config": args.reward.to_dict(),
            "args": json.loads(json.dumps(asdict(args), default=str))})
        state = {"optimizer": optimizer.state_dict(), "reward_norm": reward_norm.state(),
                 "torch_rng": torch.get_rng_state(), "global_step": global_step, "iteration": iteration,
                 "next_eval": next_eval, "np_seed": int(np.random.randint(2**31))}
        atomic_write(state_path, lambda tmp: torch.save(state, tmp))

    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "args.json").write_text(json.dumps(asdict(args), indent=2, default=str) + "\n")
    log = McapLogger(run_dir / "metrics.mcap", resume=args.resume)

    # Rollout storage; `valid` is False for the NEXT_STEP autoreset steps (action ignored, reward 0).
    obs = torch.zeros((args.num_steps, args.num_envs, envs.single_observation_space.shape[0]), dtype=torch.float64)
    actions = torch.zeros((args.num_steps, args.num_envs, envs.single_action_space.shape[0]))
    logprobs = torch.zeros((args.num_steps, args.num_envs))
    rewards = torch.zeros((args.num_steps, args.num_envs))
    terminateds = torch.zeros((args.num_steps, args.num_envs))
    dones = torch.zeros((args.num_steps, args.num_envs))
    values = torch.zeros((args.num_steps, args.num_envs))
    valid = torch.zeros((args.num_steps, args.num_envs), dtype=torch.bool)

    next_obs_np, _ = envs.reset(seed=args.seed + 1000 * (start_iteration - 1))
    next_obs = torch.as_tensor(next_obs_np)
    next_autoreset = np.zeros(args.num_envs, dtype=bool)
    ep_return = np.zeros(args.num_envs)
    ep_len = np.zeros(args.num_envs, dtype=int)
    ep_goals = np.zeros(args.num_envs, dtype=int)
    ep_walls = np.zeros(args.num_envs, dtype=int)    # steps touching a wall (seen when --reward.wall-contact is set)
    recent = {"return": [], "length": [], "goals": [], "walls": []}
    last_eval = {}
    parts = env_parts(args.num_envs)
    pending = [None] * len(parts)     # each part's step in flight (a Future)
    step_reward, step_term, step_trunc = np.zeros(args.num_envs), np.zeros(args.num_envs, dtype=bool), \
        np.zeros(args.num_envs, dtype=bool)
    step_goals, step_walls = np.zeros(args.num_envs, dtype=int), np.zeros(args.num_envs, dtype=int)

    def receive(part: int, rows: slice) -> None:
        """Take a part's step results once its physics has run."""
        with interrupts_deferred():
            obs_np, reward, term, trunc, info = pending[part].result()
        pending[part] = None
        next_obs[rows] = torch.as_tensor(obs_np)
        step_reward[rows], step_term[rows], step_trunc[rows] = reward, term, trunc
        step_goals[rows], step_walls[rows] = info["goal_reached"], info["wall_contact"]
        next_autoreset[rows] = term | trunc

    def record(step: int, global_step: int) -> None:
        """Store step `step` of the rollout once all its parts arrived: normalised rewards, episodes."""
        rewards[step] = torch.as_tensor(reward_norm(step_reward, step_term.astype(float)), dtype=torch.float32)
        terminateds[step] = torch.as_tensor(step_term, dtype=torch.float32)
        dones[step] = torch.as_tensor(step_term | step_trunc, dtype=torch.float32)
        live = valid[step].numpy()
        ep_return[live] += step_reward[live]
        ep_len[live] += 1
        ep_goals[live] += step_goals[live]
        ep_walls[live] += step_walls[live]
        for i in np.flatnonzero(step_term | step_trunc):
            recent["return"].append(ep_return[i]); recent["length"].append(ep_len[i])
            recent["goals"].append(ep_goals[i]); recent["walls"].append(ep_walls[i] / max(ep_len[i], 1))
            log.log("train/episode", {"global_step": global_step, "episodic_return": float(ep_return[i]),
                                      "episodic_length": int(ep_len[i]), "goals_reached": int(ep_goals[i]),
                                      "fell": bool(step_term[i]), "wall_contact_steps": int(ep_walls[i])})
            ep_return[i], ep_len[i], ep_goals[i], ep_walls[i] = 0.0, 0, 0, 0
    done_iteration, done_step = start_iteration - 1, global_step

    bar = progress_bar(total=num_iterations * batch_size, initial=global_step, unit="step", unit_scale=True,
                       desc=run_name)
    try:
        for iteration in range(start_iteration, num_iterations + 1):
            t0 = time.time()
            if args.anneal_lr:
                optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate

            # The two halves of the envs take turns: while one half's physics runs on the env's
            # worker thread, the policy acts for the other, and the step's bookkeeping is done
            # while the next step's physics runs. Every number is that of stepping all envs at once
            # (tests/test_ppo.py): the reward normaliser still sees a whole step's rewards together.
            for step in range(args.num_steps):
                global_step += args.num_envs
                for part, rows in enumerate(parts):
                    if pending[part] is not None:
                        receive(part, rows)
                    obs[step, rows] = next_obs[rows]
                    valid[step, rows] = torch.as_tensor(~next_autoreset[rows])
                    with torch.no_grad():
                        action, logprob, _, value = agent.get_action_and_value(next_obs[rows])
                        values[step, rows] = value.flatten()
                    actions[step, rows], logprobs[step, rows] = action, logprob
                    pending[part] = envs.step_async(action.numpy(), np.arange(rows.start, rows.stop))
                if step > 0:
                    record(step - 1, global_step - args.num_envs)
            for part, rows in enumerate(parts):
                receive(part, rows)
            record(args.num_steps - 1, global_step)
            t_collect = time.time() - t0

            with torch.no_grad():
                next_value = agent.get_value(next_obs).flatten()
            advantages, returns = compute_gae(rewards, values, next_value, terminateds, dones, args.gamma,
                                              args.gae_lambda)

            keep = valid.reshape(-1)
            b_obs = obs.reshape(-1, obs.shape[-1])[keep]
            b_actions = actions.reshape(-1, actions.shape[-1])[keep]
            b_logprobs, b_advantages = logprobs.reshape(-1)[keep], advantages.reshape(-1)[keep]
            b_returns, b_values = returns.reshape(-1)[keep], values.reshape(-1)[keep]
            n = b_obs.shape[0]
            minibatch_size = max(1, n // args.num_minibatches)

            clipfracs = []
            torch.set_num_threads(args.update_threads)
            for epoch in range(args.update_epochs):
                perm = torch.randperm(n)
                for start in range(0, n - minibatch_size + 1, minibatch_size):
                    mb = perm[start:start + minibatch_size]
                    _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                    logratio = newlogprob - b_logprobs[mb]
                    ratio = logratio.exp()
                    with torch.no_grad():
                        old_approx_kl = (-logratio).mean()
                        approx_kl = ((ratio - 1) - logratio).mean()
                        clipfracs.append(((ratio - 1.0).abs() > args.clip_coef).float().mean().item())
                    mb_adv = b_advantages[mb]
                    if args.norm_adv:
                        mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                    pg_loss = torch.max(-mb_adv * ratio,
                                        -mb_adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                    newvalue = newvalue.view(-1)
                    if args.clip_vloss:
                        v_unclipped = (newvalue - b_returns[mb]) ** 2
                        v_clipped = b_values[mb] + torch.clamp(newvalue - b_values[mb], -args.clip_coef, args.clip_coef)
                        v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - b_returns[mb]) ** 2).mean()
                    else:
                        v_loss = 0.5 * ((newvalue - b_returns[mb]) ** 2).mean()
                    entropy_loss = entropy.mean()
                    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
                    if not torch.isfinite(loss):
                        kept = (f"the last good checkpoint in {run_dir} is kept" if state_path.exists()
                                else "no checkpoint had been written yet")
                        raise UserError(f"NaN/inf in the PPO loss at step {global_step:,} (iteration {iteration}); "
                                        f"stopped without saving, {kept}. "
                                        "Try a lower --learning-rate or smaller reward coefficients")
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                    optimizer.step()
                if args.target_kl is not None and approx_kl > args.target_kl:
                    break

            torch.set_num_threads(args.torch_threads)
            # The normaliser moves once per iteration, after the update, so that the log-probs of a
            # rollout are recomputed under the statistics they were sampled with.
            agent.update_obs_stats(obs.reshape(-1, obs.shape[-1]))

            y_pred, y_true = b_values.numpy(), b_returns.numpy()
            var_y = np.var(y_true)
            sps = batch_size / (time.time() - t0)
            log.log("train/update", {
                "global_step": global_step, "learning_rate": optimizer.param_groups[0]["lr"],
                "value_loss": v_loss.item(), "policy_loss": pg_loss.item(), "entropy": entropy_loss.item(),
                "old_approx_kl": old_approx_kl.item(), "approx_kl": approx_kl.item(),
                "clipfrac": float(np.mean(clipfracs)), "explained_variance": float(1 - np.var(y_true - y_pred) / var_y)
                if var_y > 0 else 0.0, "steps_per_second": sps, "collect_fraction": t_collect / (time.time() - t0)})

            if global_step >= next_eval or iteration == num_iterations:
                next_eval = global_step + args.eval_every
                res = evaluate_goal_reaching(agent, "ant_open", (0.75, 1.5, 2.5, args.goal_radius), args.eval_goals,
                                             success_radius=args.success_radius, seed=iteration, nthread=args.nthread)
                last_eval = res
                flat = {"global_step": global_step}
                for d, r in res.items():
                    for k, v in r.items():
                        flat[f"d{d}/{k}"] = -1.0 if v is None else float(v)
                log.log("eval/goal_reaching", flat)
                tqdm.write(f"step {global_step:>11,}  goal reaching " + "  ".join(
                    f"{d}m: {r['success_rate']:.0%} {r['mean_speed_mps'] or 0:.2f}m/s" for d, r in res.items()))

            done_iteration, done_step = iteration, global_step
            if iteration % args.checkpoint_every == 0 or iteration == num_iterations:
                save_checkpoint(iteration, global_step)
            bar.update(batch_size)
            if recent["return"]:
                bar.set_postfix(sps=f"{sps:,.0f}", ret=f"{np.mean(recent['return']):.0f}",
                                goals=f"{np.mean(recent['goals']):.1f}",
                                **({"walls": f"{np.mean(recent['walls']):.1%}"} if args.reward.wall_contact else {}),
                                succ=f"{last_eval.get(f'{args.goal_radius:g}', {}).get('success_rate', 0):.0%}")
                recent = {k: v[-50:] for k, v in recent.items()}
    except KeyboardInterrupt:
        tqdm.write(f"interrupted: saving {run_dir} at step {global_step:,}; continue with --resume")
        save_checkpoint(done_iteration, done_step)
    finally:
        bar.close()
        log.close()
        envs.close()
    print(f"policy: {policy_path}")


if __name__ == "__main__":
    run_cli(main)
