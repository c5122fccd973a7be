"""The ant's eight symmetries, as maps of observations and actions.

The ant's body is symmetric under the dihedral group of the square: quarter turns about the torso's
z axis (leg k takes leg k+1's place) and the mirror y -> -y of the body frame (legs 1 <-> 4, 2 <-> 3).
The floor is the same in every direction, so turning the whole world by a quarter turn (or
mirroring it) and relabelling the legs to match maps every trajectory of the ant onto another one.
A policy that reads world-frame inputs (the goal offset and the torso velocity, as the paper's does)
need not be symmetric itself: toward a goal straight ahead it may walk at one speed, and toward a
goal to its left at another. Running it through a symmetry g, `a = g.action_back(pi(g.obs(s)))`,
gives another controller with the same network, which walks in direction theta as the policy walks
in g(theta) (`bench/symmetry_speed.py` measures each).

A symmetry `Frame(turns, mirror)` acts as: mirror first (if set), then `turns` quarter turns
counter-clockwise. On an observation (n, 29 or 31) of `AntGoalSims.observe`: the goal offset, the
linear velocity (world frame) and the body angular velocity are turned (angular velocity is a
pseudovector: a mirror flips its in-plane components, not its z); the torso quaternion is
conjugated; the joint angles and velocities are moved to the leg that takes their place, with the
sign each hinge's axis gives. Actions are mapped back the same way.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.errors import UserError

# qpos[7:] order (the body tree): hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4.
# Leg k points along 45 + 90 (k - 1) degrees. Each ankle axis is s_k times the leg's direction
# turned by +90 degrees, with s = (+1, -1, -1, +1) (ant.xml: axes (-1 1 0), (1 1 0), (-1 1 0),
# (1 1 0)); so the physical bend s_k * angle_k lies in [30, 70] degrees on every leg.
ANKLE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
# ant.xml's actuator order: hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3.
ACTUATED_LEG = np.array([3, 0, 1, 2])      # leg (0-based) of actuator pair j
OBS_JOINTS = slice(7, 15)                  # joint angles in the observation
OBS_LINVEL, OBS_ANGVEL, OBS_JOINTVEL = slice(15, 18), slice(18, 21), slice(21, 29)


@dataclass(frozen=True)
class Frame:
    """One of the ant's 8 symmetries: mirror y -> -y (if `mirror`), then `turns` quarter turns."""
    turns: int = 0
    mirror: bool = False

    @property
    def name(self) -> str:
        return f"{'m' if self.mirror else ''}r{90 * (self.turns % 4)}"

    def leg_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dest, hip_sign, ankle_sign) per source leg k: its joints go to leg dest[k], times the signs."""
        legs = np.arange(4)
        dest, hip, ankle = legs.copy(), np.ones(4), np.ones(4)
        if self.mirror:
            # Leg directions 45, 135, 225, 315 deg mirror to 315, 225, 135, 45: legs 0<->3, 1<->2.
            # A hip turns about z, a pseudovector the mirror flips; an ankle's bend keeps its sense.
            dest = 3 - dest
            hip = -hip
            ankle = ankle * ANKLE_SIGN[dest] * ANKLE_SIGN[legs]
        src = dest.copy()
        dest = (src + self.turns) % 4
        ankle = ankle * ANKLE_SIGN[dest] * ANKLE_SIGN[src]
        return dest, hip, ankle

    def _plane(self, v: np.ndarray, pseudo: bool = False) -> np.ndarray:
        """(n, 2) in-plane components under the frame; `pseudo` for a pseudovector's."""
        v = np.array(v, dtype=float)
        if self.mirror:
            v = v * (np.array([-1.0, 1.0]) if pseudo else np.array([1.0, -1.0]))
        return rotate(v, self.turns)

    def obs(self, obs: np.ndarray) -> np.ndarray:
        """The observation (n, d) as the transformed ant would see it."""
        obs = np.asarray(obs, dtype=float)
        out = obs.copy()
        out[:, 0:2] = self._plane(obs[:, 0:2])
        if obs.shape[1] > 29:          # the route preview's point, relative like the goal
            out[:, 29:31] = self._plane(obs[:, 29:31])
        out[:, 3:7] = self.quat(obs[:, 3:7])
        out[:, OBS_LINVEL.start:OBS_LINVEL.start + 2] = self._plane(obs[:, OBS_LINVEL][:, :2])
        w = obs[:, OBS_ANGVEL]
        out[:, OBS_ANGVEL.start:OBS_ANGVEL.start + 2] = self._plane(w[:, :2], pseudo=True)
        out[:, OBS_ANGVEL.start + 2] = -w[:, 2] if self.mirror else w[:, 2]
        out[:, OBS_JOINTS] = self.joints(obs[:, OBS_JOINTS])
        out[:, OBS_JOINTVEL] = self.joints(obs[:, OBS_JOINTVEL])
        return out

    def quat(self, q: np.ndarray) -> np.ndarray:
        """Torso quaternions (n, 4; w x y z) of the transformed ant: the world's change conjugates
        the body's rotation, and the legs' relabelling keeps the body frame aligned with them."""
        q = np.array(q, dtype=float)
        if self.mirror:                # M R M: the axis, a pseudovector, goes to -M axis
            q = q * np.array([1.0, -1.0, 1.0, -1.0])
        half = 0.25 * np.pi * self.turns
        c, s = np.cos(half), np.sin(half)
        # r q r^-1 with r = (c, 0, 0, s): the vector part turns about z, w stays.
        out = q.copy()
        out[:, 1] = (c * c - s * s) * q[:, 1] - 2 * c * s * q[:, 2]
        out[:, 2] = 2 * c * s * q[:, 1] + (c * c - s * s) * q[:, 2]
        return out

    def joints(self, j: np.ndarray) -> np.ndarray:
        """Joint values (n, 8) in qpos order, moved to the legs that take their place."""
        j = np.asarray(j, dtype=float)
        dest, hip, ankle = self.leg_map()
        out = np.empty_like(j)
        for k in range(4):
            out[:, 2 * dest[k]] = hip[k] * j[:, 2 * k]
            out[:, 2 * dest[k] + 1] = ankle[k] * j[:, 2 * k + 1]
        return out

    def action_back(self, a: np.ndarray) -> np.ndarray:
        """Actions (n, 8, actuator order) of the transformed ant mapped to the real one."""
        a = np.asarray(a, dtype=float)
        dest, hip, ankle = self.leg_map()
        leg_pos = {leg: j for j, leg in enumerate(ACTUATED_LEG)}     # leg -> actuator pair
        out = np.empty_like(a)
        for k in range(4):
            src, dst = leg_pos[k], leg_pos[dest[k]]
            out[:, 2 * src] = hip[k] * a[:, 2 * dst]
            out[:, 2 * src + 1] = ankle[k] * a[:, 2 * dst + 1]
        return out


def rotate(v: np.ndarray, turns: int) -> np.ndarray:
    """(n, 2) vectors turned by `turns` quarter turns counter-clockwise."""
    out = np.array(v, dtype=float)
    for _ in range(turns % 4):
        out = np.stack([-out[:, 1], out[:, 0]], axis=1)
    return out


FRAMES = tuple(Frame(t, m) for m in (False, True) for t in range(4))
IDENTITY = FRAMES[0].name     # "r0"


def frame_named(name: str) -> Frame:
    """The frame called `name` ("r0", "r90", "r180", "r270", "mr0", ..., "mr270")."""
    for f in FRAMES:
        if f.name == name:
            return f
    raise UserError(f"unknown frame '{name}': one of {', '.join(f.name for f in FRAMES)}")


def frame_names(names) -> list[str]:
    """The frames a `--frames` option names: all 8 where it says "all", else its names in order,
    each once; an unknown name raises `UserError`."""
    if "all" in names:
        return [f.name for f in FRAMES]
    names = list(dict.fromkeys(names))
    for name in names:
        frame_named(name)
    if not names:
        raise UserError("--frames needs at least one frame, or 'all'")
    return names


class FramedAgent:
    """A policy run through a symmetry: `act(obs) = frame.action_back(agent.act(frame.obs(obs)))`."""

    def __init__(self, agent, frame: Frame):
        self.agent, self.frame = agent, frame

    @property
    def preview(self) -> bool:
        return self.agent.preview

    def act(self, obs: np.ndarray, deterministic: bool = True, noise: np.ndarray | None = None) -> np.ndarray:
        return self.frame.action_back(self.agent.act(self.frame.obs(obs), deterministic, noise))


def in_frame(agent, name: str):
    """`agent` run through the frame called `name` (a `FramedAgent`); the agent itself for r0."""
    return agent if name == IDENTITY else FramedAgent(agent, frame_named(name))
