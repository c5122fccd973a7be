"""The goal-conditioned policy: network, observation normaliser and weights-only checkpoints.

Imported by ppo_goal.py (training), goal_reaching.py, dijkstra_planner.py and eval_corrected.py, so
that every tool computes exactly the actions the trained policy computes.

A checkpoint is one safetensors file: the tensors of `Agent.state_dict()` (the observation
normaliser's mean/var/count included) and a JSON string under metadata key "gcrl" with what is
needed to rebuild the policy (obs/action sizes, hidden sizes, goal and success radius, env, steps
trained, the training arguments). Loading executes no code.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from envs import ACT_DIM, OBS_DIM, UserError

CHECKPOINT_FORMAT = 1
OBS_CLIP = 10.0
# A route-preview policy (ppo_goal.py --route-preview) takes the env's observation followed by
# PREVIEW_DIM more inputs: the route's point after the goal, relative to the torso (m).
PREVIEW_DIM = 2


# The frame the policy sees its observation in (a named observation version; a checkpoint without one is
# "world"): "world" is the env's observation as it comes; "heading" turns the goal vector, the torso's
# quaternion and its linear velocity by minus the torso's yaw, so that the policy computes the same
# action whichever way the ant faces (the angular and joint velocities are in body coordinates already).
OBS_FRAMES = ("world", "heading")
GOAL, QUAT, LINVEL = slice(0, 2), slice(3, 7), slice(15, 17)   # columns of the env's observation


class CheckpointError(UserError):
    pass


def heading_frame(obs: torch.Tensor) -> torch.Tensor:
    """The observation (B, 29) in the torso's heading frame: the goal vector (m) and planar velocity
    (m/s) rotated by -yaw, and the quaternion (w, x, y, z) with its yaw removed (q_yaw^-1 q), its
    roll and pitch kept; the other columns unchanged. Columns past the env's 29 are left as they are."""
    w, x, y, z = obs[..., 3], obs[..., 4], obs[..., 5], obs[..., 6]
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c, s = torch.cos(yaw), torch.sin(yaw)
    ch, sh = torch.cos(0.5 * yaw), torch.sin(0.5 * yaw)
    out = obs.clone()
    for cols in (GOAL, LINVEL):
        u, v = obs[..., cols.start], obs[..., cols.start + 1]
        out[..., cols.start], out[..., cols.start + 1] = c * u + s * v, -s * u + c * v
    out[..., QUAT] = torch.stack([ch * w + sh * z, ch * x + sh * y, ch * y - sh * x, ch * z - sh * w], dim=-1)
    return out


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


def mlp(sizes: list[int], out_std: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        layers += [layer_init(nn.Linear(a, b)), nn.Tanh()]
    layers.append(layer_init(nn.Linear(sizes[-2], sizes[-1]), std=out_std))
    return nn.Sequential(*layers)


class Agent(nn.Module):
    """Separate actor and critic MLPs (Tanh, orthogonal init), state-independent log-std.

    Observations (B, obs_dim) are turned into `obs_frame` (`OBS_FRAMES`) and normalised inside the
    module with running statistics (`obs_mean`, `obs_var`, clipped to +-10) that are buffers, so they
    are saved with the weights.

    With obs_dim = OBS_DIM + PREVIEW_DIM (`preview`) the last two inputs are the route's next point
    after the goal (`envs.routes.preview_points`); given the env's OBS_DIM columns alone, the goal is
    taken as the route's end (preview = goal), which is what a single goal is.
    """

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, hidden: tuple[int, ...] = (64, 64),
                 obs_frame: str = "world"):
        super().__init__()
        if obs_frame not in OBS_FRAMES:
            raise UserError(f"unknown observation frame '{obs_frame}'; known: {', '.join(OBS_FRAMES)}")
        self.obs_dim, self.act_dim, self.hidden, self.obs_frame = obs_dim, act_dim, tuple(hidden), obs_frame
        self.critic = mlp([obs_dim, *hidden, 1], out_std=1.0)
        self.actor_mean = mlp([obs_dim, *hidden, act_dim], out_std=0.01)
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))
        self.register_buffer("obs_mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("obs_var", torch.ones(obs_dim, dtype=torch.float64))
        self.register_buffer("obs_count", torch.tensor(1e-4, dtype=torch.float64))

    @property
    def preview(self) -> bool:
        return self.obs_dim == OBS_DIM + PREVIEW_DIM

    def in_frame(self, obs: torch.Tensor) -> torch.Tensor:
        """The env's observations (B, obs_dim) as the network sees them, before normalising (float64)."""
        obs = obs.to(torch.float64)
        return heading_frame(obs) if self.obs_frame == "heading" else obs

    @torch.no_grad()
    def update_obs_stats(self, obs: torch.Tensor) -> None:
        """Parallel-variance update of the running mean/var with a batch (B, obs_dim)."""
        obs = self.in_frame(obs)
        b_mean, b_var, b_count = obs.mean(0), obs.var(0, unbiased=False), obs.shape[0]
        delta, tot = b_mean - self.obs_mean, self.obs_count + b_count
        m2 = self.obs_var * self.obs_count + b_var * b_count + delta ** 2 * self.obs_count * b_count / tot
        self.obs_mean += delta * b_count / tot
        self.obs_var.copy_(m2 / tot)
        self.obs_count.copy_(tot)

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        if self.preview and obs.shape[-1] == OBS_DIM:
            obs = torch.cat([obs, obs[..., :PREVIEW_DIM]], dim=-1)
        x = (self.in_frame(obs) - self.obs_mean) / torch.sqrt(self.obs_var + 1e-8)
        return x.clamp(-OBS_CLIP, OBS_CLIP).to(torch.float32)

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.normalize(obs))

    def get_action_and_value(self, obs: torch.Tensor, action: torch.Tensor | None = None):
        x = self.normalize(obs)
        mean = self.actor_mean(x)
        std = torch.exp(self.actor_logstd.expand_as(mean))
        dist = torch.distributions.Normal(mean, std)
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True, noise: np.ndarray | None = None) -> np.ndarray:
        """Actions (B, act_dim) in [-1, 1] for observations (B, obs_dim); the mean action by default.

        `noise` (B, act_dim), standard normal draws: the sampled action mean + std * noise, from
        the caller's own random streams (`deterministic=False` draws from torch's)."""
        x = self.normalize(torch.as_tensor(obs))
        mean = self.actor_mean(x)
        if noise is not None:
            mean = mean + torch.exp(self.actor_logstd) * torch.as_tensor(noise, dtype=mean.dtype)
        elif not deterministic:
            mean = mean + torch.exp(self.actor_logstd) * torch.randn_like(mean)
        return mean.clamp(-1.0, 1.0).numpy().astype(np.float64)


@torch.no_grad()
def widen(source: Agent, hidden: tuple[int, ...], seed: int = 0, preview: bool | None = None) -> Agent:
    """An Agent with wider hidden layers (same depth, each at least as wide) that computes exactly
    `source`'s actions and values (net2net-style: the new units get fresh orthogonal incoming weights
    and zero outgoing weights, so they change nothing until training moves those zeros).

    A fine-tune started from it keeps the source's gait and has room to learn another; the narrow
    net's action std had settled near 0.1 and no reward change moved its speed. `preview=True` on
    a source without the route preview adds its inputs the same way: zero weights into the old
    units, and the goal's observation statistics for them (the preview is a point like the goal)."""
    hidden = tuple(hidden)
    preview = source.preview if preview is None else preview
    if source.preview and not preview:
        raise UserError("cannot drop the route preview of a policy trained with it")
    if len(hidden) != len(source.hidden) or any(h < s for h, s in zip(hidden, source.hidden)):
        raise UserError(f"cannot widen hidden sizes {source.hidden} to {hidden}: give as many layers, each at least "
                        "as wide")
    torch.manual_seed(seed)
    wide = Agent(OBS_DIM + PREVIEW_DIM if preview else source.obs_dim, source.act_dim, hidden, source.obs_frame)
    for name in ("critic", "actor_mean"):
        old_layers = [m for m in getattr(source, name) if isinstance(m, nn.Linear)]
        new_layers = [m for m in getattr(wide, name) if isinstance(m, nn.Linear)]
        for i, (old, new) in enumerate(zip(old_layers, new_layers)):
            rows, cols = old.weight.shape
            if i > 0:
                new.weight[:, cols:] = 0.0      # the new units of the layer below feed nothing yet
            else:
                new.weight[:rows, cols:] = 0.0  # new inputs (the preview) do not reach the old units yet
            if i == len(old_layers) - 1:
                new.weight.zero_()              # the output layer: only the old units' weights
                new.bias.zero_()
            new.weight[:rows, :cols] = old.weight
            new.bias[:rows] = old.bias
    wide.actor_logstd.copy_(source.actor_logstd)
    n = source.obs_dim
    wide.obs_count.copy_(source.obs_count)
    for buf in ("obs_mean", "obs_var"):
        getattr(wide, buf)[:n] = getattr(source, buf)
        getattr(wide, buf)[n:] = getattr(source, buf)[:wide.obs_dim - n]
    return wide


def soup_weights(count: int, weights: list[float] | None = None) -> list[float]:
    """The weights of a soup of `count` policies, normalised to sum 1 (default: equal); refuses bad ones."""
    weights = [1.0] * count if weights is None else [float(w) for w in weights]
    if count < 2:
        raise UserError("averaging needs two or more policies")
    if len(weights) != count or min(weights) < 0 or sum(weights) <= 0:
        raise UserError(f"averaging {count} policies needs as many weights >= 0 with a positive sum, "
                        f"got {weights}")
    return [w / sum(weights) for w in weights]


def average(agents: list[Agent], weights: list[float] | None = None) -> Agent:
    """The weighted average of the agents' tensors ("model soup", Wortsman et al. 2022), as a new Agent.

    Meant for fine-tunes of one policy: started from the same weights they tend to stay in one basin
    of the loss, where the average of their weights is a policy too. Every tensor is averaged, the
    observation normaliser's running mean, variance and count included. `weights` (default equal)
    are normalised to sum 1 (`soup_weights`)."""
    weights = soup_weights(len(agents), weights)
    first = agents[0]
    for i, agent in enumerate(agents[1:], 1):
        if (agent.obs_dim, agent.act_dim, tuple(agent.hidden), agent.obs_frame) != \
                (first.obs_dim, first.act_dim, tuple(first.hidden), first.obs_frame):
            raise UserError(f"policy {i} has {agent.obs_dim} inputs in the {agent.obs_frame} frame and hidden sizes "
                            f"{list(agent.hidden)}, policy 0 {first.obs_dim} in the {first.obs_frame} frame and "
                            f"{list(first.hidden)}: only policies of one architecture average")
    states = [a.state_dict() for a in agents]
    mixed = {k: sum(w * s[k].double() for w, s in zip(weights, states)).to(states[0][k].dtype)
             for k in states[0]}
    soup = Agent(first.obs_dim, first.act_dim, tuple(first.hidden), first.obs_frame)
    soup.load_state_dict(mixed)
    return soup.eval()


def atomic_write(path: Path, write) -> None:
    """Write through `write(tmp_path)` to a temp file beside `path`, then rename over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)     # mkstemp creates 0600; results are shared files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_policy(path: str | Path, agent: Agent, meta: dict) -> None:
    """Write weights + normaliser (safetensors) with `meta` (JSON-serialisable) atomically."""
    meta = {"format": CHECKPOINT_FORMAT, "obs_dim": agent.obs_dim, "act_dim": agent.act_dim,
            "hidden": list(agent.hidden), "obs_frame": agent.obs_frame, **meta}
    tensors = {k: v.detach().contiguous().clone() for k, v in agent.state_dict().items()}
    atomic_write(Path(path), lambda tmp: save_file(tensors, tmp, metadata={"gcrl": json.dumps(meta)}))


def read_policy_meta(path: str | Path) -> dict:
    """The metadata of a policy checkpoint, without loading the weights."""
    return _load(path)[1]


def _load(path: str | Path) -> tuple[dict, dict]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint '{path}' does not exist (train one with `python ppo_goal.py`, "
                              "or use the shipped results/policy.safetensors)")
    if path.is_dir():
        raise CheckpointError(f"checkpoint '{path}' is a folder; give the policy.safetensors file inside it")
    with open(path, "rb") as f:
        head = f.read(9)
    # A safetensors file starts with its header size (u64, little endian) and then the JSON header.
    # Its first byte can be 0x80 (a header of 128 + 256k bytes), so test that before the pickle
    # (0x80 protocol byte) and torch.save zip ("PK") signatures, or a good checkpoint is refused.
    header_size = int.from_bytes(head[:8], "little")
    safetensors_like = len(head) == 9 and head[8:9] == b"{" and header_size <= path.stat().st_size - 8
    if not safetensors_like and (head[:1] == b"\x80" or head[:2] == b"PK"):
        raise CheckpointError(f"checkpoint '{path}' is a pickle/torch.save file; it is refused because "
                              "unpickling can run code. Policies are .safetensors files written by ppo_goal.py")
    try:
        tensors = load_file(str(path))
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("gcrl")
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint '{path}' is corrupt or not a safetensors file ({e})") from None
    if raw is None:
        raise CheckpointError(f"checkpoint '{path}' has no 'gcrl' metadata: it was not written by ppo_goal.py")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError:
        raise CheckpointError(f"checkpoint '{path}' has corrupt metadata") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint '{path}' has corrupt metadata (not a JSON object)")
    return tensors, meta


def load_policy(path: str | Path) -> tuple[Agent, dict]:
    """Rebuild the Agent of a checkpoint. Refuses missing, corrupt, pickled or mismatched files."""
    tensors, meta = _load(path)
    if meta.get("obs_dim") not in (OBS_DIM, OBS_DIM + PREVIEW_DIM) or meta.get("act_dim") != ACT_DIM:
        raise CheckpointError(f"checkpoint '{path}' is for observations of size {meta.get('obs_dim')} and "
                              f"actions of size {meta.get('act_dim')}; this env has {OBS_DIM} (or "
                              f"{OBS_DIM + PREVIEW_DIM} with the route preview) and {ACT_DIM}")
    hidden = meta.get("hidden")
    if not (isinstance(hidden, list) and hidden
            and all(isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= 65_536 for h in hidden)):
        raise CheckpointError(f"checkpoint '{path}': metadata 'hidden' must be a list of layer sizes "
                              f"(whole numbers 1..65,536), got {hidden!r}")
    obs_frame = meta.get("obs_frame", "world")
    if obs_frame not in OBS_FRAMES:
        raise CheckpointError(f"checkpoint '{path}': metadata 'obs_frame' must be one of {', '.join(OBS_FRAMES)}, "
                              f"got {obs_frame!r}")
    agent = Agent(meta["obs_dim"], meta["act_dim"], tuple(hidden), obs_frame)
    try:
        agent.load_state_dict(tensors)
    except RuntimeError as e:
        first = str(e).splitlines()[0] if str(e) else "tensor mismatch"
        raise CheckpointError(f"checkpoint '{path}' does not match its own metadata: {first}") from None
    agent.eval()
    return agent, meta
