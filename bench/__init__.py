"""Benchmarks and analysis tools, each a script (`python bench/<tool>.py --help`) and an importable module.

Benchmarks (throughput against the physics ceiling; JSON in bench/results/):
    bench_env        env steps/s: raw MuJoCo, mujoco.rollout, the vector env, Gymnasium's SyncVectorEnv
    bench_ppo        PPO training: ppo_goal.py against stable-baselines3 and the ceiling
    bench_planner    the planner's full-map wall time, probes/s and env steps/s
    bench_eval       the evaluator's episodes/s and env steps/s
    bench_baselines  the baselines' batched multi-policy rollout
    bench_ray        the evaluator on 2 Ray workers against the local path; a cost model for 16-256 cores

Analysis of plans, evaluations and policies:
    search_cost       env steps and wall time each method spent on its archive (results/search_cost.*)
    generalization    new mazes mapped by re-planning only (results/generalization.*)
    episode_metrics   corrected metrics of saved episodes, of their first K evaluations, against K
    dem_frontier      coverage against DEM, the plan's cells kept by how well the planner's walks did
    compare_episodes  two evaluations of one layout, cell by cell (no simulation)
    compare_plans     two plans of one layout: route lengths and the cells each reaches
    coverage_losses   where corrected coverage of the reachable cells is lost, cell by cell
    upset_places      where along its routes the ant falls or turns over (no simulation)
    turn_stability    upsets per turn and heading on open-floor staircases
    carrot_speed      cruise speed against goal distance
    symmetry_speed    cruise speed per heading in each of the ant's 8 symmetries
    follow_sweep      one plan re-scored at other route-follower settings and episode lengths
    exact_gap         the parallel planner's distances against exact Dijkstra's
    wall_clearance    how close the torso gets to a wall: the body radius of envs.ground_truth
"""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The repository's root: the scripts' default inputs and outputs are named from it."""
