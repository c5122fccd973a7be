"""MuJoCo ports of QDax's AntTrap and AntMaze, goal-conditioned, registered with Gymnasium.

    import envs, gymnasium
    env = gymnasium.make("AntMaze-v0")
    vec = gymnasium.make_vec("AntMaze-v0", 256, vectorization_mode="vector_entry_point")
"""
import gymnasium

from envs.ant_goal import ACT_DIM, OBS_DIM, AntGoalEnv, AntGoalSims, AntGoalVectorEnv
from envs.errors import UserError, run_cli
from envs.layout import Layout, LayoutError, known_layouts, load_layout
from envs.reward import RewardConfig

ENV_IDS = {"AntTrap-v0": "ant_trap", "AntMaze-v0": "ant_maze", "AntOpen-v0": "ant_open"}

for _env_id, _layout in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point="envs.ant_goal:AntGoalEnv",
                           vector_entry_point="envs.ant_goal:AntGoalVectorEnv", kwargs={"layout": _layout})

__all__ = ["ACT_DIM", "OBS_DIM", "AntGoalEnv", "AntGoalSims", "AntGoalVectorEnv", "ENV_IDS", "Layout",
           "LayoutError", "RewardConfig", "UserError", "known_layouts", "load_layout", "run_cli"]
