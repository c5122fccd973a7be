"""Rewards: the paper's Eq. 1 (training) and the QDax task rewards (evaluation), batched.

Eq. 1 of the paper, with d = ||p_rel|| the distance to the goal:

    r = c_g * (1[d >= 1] d^2 + 1[d < 1] d) + c_a ||a||^2 + c_R (|R_x| + |R_y|) + c_w ||w|| + c_alive r_alive

The coefficients are not published; ours are in `RewardConfig` below (the one place they live).
Two shaping terms are added on top of Eq. 1 (README, "Training reward"): `progress`, the velocity toward the
goal (m/s), and `success`, a bonus on the step the goal is reached. Without them goal reaching did
not improve over a random policy in 12.5M steps (shared REFERENCE, section 2); set both
coefficients to 0 to train on Eq. 1 alone. A third, `wall_contact` (off by default), charges every
step that ends with the torso or a shin touching a wall: on the same routes the shipped policy
turned over in 22% of the episodes among a maze's walls and in 0.8% with the walls taken away
(BENCHMARKS.md, "Walls turn the ant over"). A fourth, `fall` (off by default), is a one-off charge on
the step an episode ends unhealthy (fallen, or turned over with `flip_terminates`): ending early
already forfeits the rest of the episode's reward, and this makes it cost more than a fast gait gains.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    goal: float = -0.02
    """c_g: distance penalty, d^2 beyond 1 m, d within"""
    ctrl: float = -0.05
    """c_a: on ||a||^2, a in [-1, 1]^8"""
    orientation: float = -0.05
    """c_R: on |roll| + |pitch| (rad)"""
    angvel: float = -0.01
    """c_w: on ||torso angular velocity|| (rad/s)"""
    alive: float = 1.0
    """c_alive * r_alive per healthy step"""
    progress: float = 2.0
    """shaping: per m/s of velocity toward the goal"""
    success: float = 5.0
    """shaping: bonus on a step that ends within the success radius"""
    wall_contact: float = 0.0
    """shaping: on a step that ends with the ant touching a wall or box (envs/model.py)"""
    fall: float = 0.0
    """shaping: once, on the step the ant falls or turns over (the episode's last)"""

    def to_dict(self) -> dict:
        return asdict(self)


def roll_pitch(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll R_x and pitch R_y (rad) of MuJoCo quaternions (..., 4) in (w, x, y, z) order."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch


def torso_up(quat: np.ndarray) -> np.ndarray:
    """z component (...) of the torso's up axis in the world frame, from quaternions (..., 4) in
    (w, x, y, z) order: 1 upright, below 0 on its back."""
    return 1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)


def goal_reward_terms(cfg: RewardConfig, dist: np.ndarray, dist_before: np.ndarray, action: np.ndarray,
                      quat: np.ndarray, angvel: np.ndarray, healthy: np.ndarray, success: np.ndarray,
                      dt: float, wall_contact: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Each term of the training reward, shape (n,). Their sum is the reward. `wall_contact` (n,)
    bool: the ant touches a wall (None: not computed, the term is 0)."""
    roll, pitch = roll_pitch(quat)
    return {
        "reward_goal": cfg.goal * np.where(dist >= 1.0, dist ** 2, dist),
        "reward_ctrl": cfg.ctrl * np.sum(action ** 2, axis=-1),
        "reward_orientation": cfg.orientation * (np.abs(roll) + np.abs(pitch)),
        "reward_angvel": cfg.angvel * np.linalg.norm(angvel, axis=-1),
        "reward_alive": cfg.alive * healthy.astype(float),
        "reward_progress": cfg.progress * (dist_before - dist) / dt,
        "reward_success": cfg.success * success.astype(float),
        "reward_wall_contact": cfg.wall_contact * (np.zeros(len(dist)) if wall_contact is None
                                                   else wall_contact.astype(float)),
        "reward_fall": cfg.fall * (~healthy).astype(float),
    }


def task_reward(kind: str, target, xy_before: np.ndarray, xy: np.ndarray, action: np.ndarray,
                healthy: np.ndarray, dt: float) -> np.ndarray:
    """The QDax task reward per step, shape (n,).

    forward_velocity (AntTrap, Brax v1 ant): dx/dt + healthy 1.0 - 0.5 ||a||^2. Brax's contact
    cost (5e-4 * clipped external forces) is left out: it needs cfrc_ext, which we do not compute.
    distance_to_target (AntMaze): -||target - torso xy||.
    """
    if kind == "forward_velocity":
        return (xy[:, 0] - xy_before[:, 0]) / dt + healthy.astype(float) - 0.5 * np.sum(action ** 2, axis=-1)
    if kind == "distance_to_target":
        return -np.linalg.norm(np.asarray(target)[None, :] - xy, axis=-1)
    raise ValueError(f"unknown task reward kind '{kind}'")
