"""Tests of the environment package `envs/`: checkers, walls, vector/single equality, state, rewards,
goals and bad input. Every test runs the simulator and asserts on what it produced; the file takes
well under a minute on 2 cores.
"""
from __future__ import annotations

import json
import warnings

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs import AntGoalEnv, AntGoalVectorEnv, LayoutError, load_layout, run_cli

ZERO = np.zeros(envs.ACT_DIM, dtype=np.float32)


def place_torso(env: AntGoalEnv, xy, z: float | None = None) -> None:
    """Move the torso of a single env to `xy` (m), keeping its orientation and joint angles."""
    qpos = env.sims.bind("qpos")
    qpos[0, :2] = xy
    if z is not None:
        qpos[0, 2] = z
    env.sims.forward([0])


# --- the checkers -------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", sorted(envs.ENV_IDS))
def test_gymnasium_env_checker(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # any other checker warning fails the test
        # Expected: the observation holds joint velocities, which MuJoCo does not bound, so its Box is
        # (-inf, inf) like Gymnasium's own Ant; the checker flags every infinite bound.
        warnings.filterwarnings("ignore", message=r".*A Box observation space (minimum|maximum) value is -?infinity")
        gym_check_env(gymnasium.make(env_id).unwrapped)  # renders rgb_array too (MUJOCO_GL=egl, conftest)


@pytest.mark.parametrize("env_id", sorted(envs.ENV_IDS))
def test_sb3_env_checker(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # it raises no warning on these envs: keep it so
        sb3_check_env(gymnasium.make(env_id))


# --- walls --------------------------------------------------------------------------------------
PUSH_N = 10.0          # REFERENCE: a 1 m wall stops a steady 10 N push on the torso, 20 N climbs it
PUSH_SECONDS = 3.0
OFFSET = 1.5           # torso centre to the wall's centre line at the start (m): legs reach ~0.9 m
CLEARANCE = 1.0        # free space the start needs from every other wall's surface (m)


def _segment_distance(p, a, b) -> float:
    """Distance (m) from point p to the segment a-b, all (2,)."""
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def wall_cases(name: str) -> list[tuple]:
    """One push per (wall, side) of layout `name`, placed from the layout's Wall geometry.

    Returns (layout, wall index, side, torso start (2,), point on the centre line (2,), unit normal
    (2,) pointing from the wall toward the start). A side is skipped when its start lies outside the
    archive bounds (the outer face of a boundary wall) or too close to another wall; along the wall
    the point nearest its middle that has room is used.
    """
    lay = load_layout(name)
    cases = []
    for k, w in enumerate(lay.walls):
        a, b = np.asarray(w.start), np.asarray(w.end)
        u = (b - a) / np.linalg.norm(b - a)
        for side in (1, -1):
            normal = side * np.array([-u[1], u[0]])
            for t in (0.5, 0.4, 0.6, 0.3, 0.7):
                on = a + t * (b - a)
                start = on + OFFSET * normal
                inside = np.all(start > np.asarray(lay.low)) and np.all(start < np.asarray(lay.high))
                room = all(_segment_distance(start, np.asarray(o.start), np.asarray(o.end)) - o.radius >= CLEARANCE
                           for j, o in enumerate(lay.walls) if j != k)
                if inside and room:
                    cases.append((name, k, side, start, on, normal))
                    break
    return cases


WALL_CASES = wall_cases("ant_trap") + wall_cases("ant_maze")


def push_torso(layout: str, start, force) -> np.ndarray:
    """Torso xy (steps, 2) while a steady horizontal `force` (2,) in N pushes it from `start`, zero actions."""
    env = AntGoalEnv(layout)
    env.reset(seed=0)
    place_torso(env, start)
    env.sims.bind("xfrc_applied")[0, env.model.body("torso").id, :2] = force
    xy = [env.step(ZERO)[4]["xy"] for _ in range(round(PUSH_SECONDS / env.sims.dt))]
    env.close()
    return np.asarray(xy)


def test_wall_cases_cover_every_wall():
    trap, maze = load_layout("ant_trap"), load_layout("ant_maze")
    covered = {(c[0], c[1]) for c in WALL_CASES}
    assert covered == ({("ant_trap", k) for k in range(len(trap.walls))}
                       | {("ant_maze", k) for k in range(len(maze.walls))})
    # Both faces of every wall inside the arena: the trap's three and the maze's three interior walls.
    sides = [(c[0], c[1]) for c in WALL_CASES]
    assert all(sides.count(("ant_trap", k)) == 2 for k in range(3))
    assert all(sides.count(("ant_maze", k)) == 2 for k in (4, 5, 6))


@pytest.mark.parametrize("case", WALL_CASES, ids=[f"{c[0]}-wall{c[1]}-side{c[2]:+d}" for c in WALL_CASES])
def test_wall_stops_a_push_that_crosses_open_floor(case):
    layout, k, _, start, on, normal = case
    radius = load_layout(layout).walls[k].radius
    force = -PUSH_N * normal                                  # toward the wall
    blocked = (push_torso(layout, start, force) - on) @ normal  # signed distance to the centre line (m)
    free = (push_torso("ant_open", start, force) - on) @ normal
    # The push does move the ant: on open floor it ends well past where the centre line would be.
    assert free[-1] < -1.0, f"the push moved the ant only to {free[-1]:.2f} m on open floor"
    # Against the wall the torso got close, yet never reached the wall's surface (let alone its centre).
    assert blocked.min() < OFFSET - 0.2, "the push never brought the ant to the wall"
    assert blocked.min() > radius, f"torso came within {blocked.min():.2f} m of the centre line of wall {k}"


# --- vector env == N single envs ----------------------------------------------------------------
def test_make_vec_returns_the_native_vector_env():
    vec = gymnasium.make_vec("AntTrap-v0", 3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, AntGoalVectorEnv) and vec.num_envs == 3
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, envs.OBS_DIM) and vec.action_space.shape == (3, envs.ACT_DIM)
    vec.close()


def test_vector_env_equals_single_envs_with_autoreset():
    n, seed, horizon = 6, 3, 20
    vec = AntGoalVectorEnv(n, "ant_trap", nthread=2, max_episode_steps=horizon)
    singles = [AntGoalEnv("ant_trap", max_episode_steps=horizon) for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]))
    start_z = singles[0].model.qpos0[2]
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    seen = {"terminated": 0, "truncated": 0, "autoreset": 0}
    for _ in range(3 * horizon):
        actions = rng.uniform(-1, 1, (n, envs.ACT_DIM)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                # NEXT_STEP autoreset: the action is ignored, the env resets (its RNG carries on,
                # as a single env's unseeded reset does) and the step reports reward 0, not done.
                want_obs, _ = env.reset()
                want = (0.0, False, False, 0.0)
                assert vinfo["autoreset"][i]
                assert vobs[i, 2] == start_z and np.linalg.norm(vobs[i, :2]) <= 3.0  # a fresh start
                seen["autoreset"] += 1
            else:
                want_obs, r, te, tr, info = env.step(actions[i])
                want = (r, te, tr, info["task_reward"])
            np.testing.assert_array_equal(vobs[i], want_obs)  # bit equality: both run AntGoalSims
            assert (vrew[i], vterm[i], vtrunc[i], vinfo["task_reward"][i]) == want
        done = vterm | vtrunc
        seen["terminated"] += int(vterm.sum())
        seen["truncated"] += int(vtrunc.sum())
    assert min(seen.values()) > 0, f"the run must cover every case: {seen}"
    vec.close()


def test_vector_env_info_keys_when_every_env_resets():
    vec = AntGoalVectorEnv(2, "ant_open", nthread=1, max_episode_steps=2)
    vec.reset(seed=0)
    keys = set(vec.step(np.zeros((2, 8)))[4])
    _, _, _, trunc, _ = vec.step(np.zeros((2, 8)))
    assert trunc.all()
    obs, rew, term, trunc, info = vec.step(np.zeros((2, 8)))   # both reset on this step
    assert set(info) == keys and info["autoreset"].all()
    assert not (rew.any() or term.any() or trunc.any() or info["task_reward"].any())
    np.testing.assert_array_equal(info["xy"], np.zeros((2, 2)))  # back at the start (0, 0)


# --- full simulator state -----------------------------------------------------------------------
def _rollout(env, actions) -> np.ndarray:
    return np.stack([env.step(a)[0] for a in actions])


def test_single_env_state_round_trip_and_transfer():
    rng = np.random.default_rng(1)
    env = AntGoalEnv("ant_maze")
    env.reset(seed=0)
    _rollout(env, rng.uniform(-1, 1, (10, 8)))        # leave the start: contacts, a non-zero warmstart
    state, goal = env.get_state(), env.goal
    actions = rng.uniform(-1, 1, (15, 8))
    first = _rollout(env, actions)
    env.set_state(state)
    np.testing.assert_array_equal(_rollout(env, actions), first)
    # The state is complete: another env given it (and the goal) follows the same trajectory.
    other = AntGoalEnv("ant_maze")
    other.reset(seed=123)
    other.set_state(state)
    other.set_goal(goal)
    np.testing.assert_array_equal(_rollout(other, actions), first)


def test_vector_env_state_round_trip_per_env():
    # ant_maze: healthy up to z = 5, so no episode ends (and autoresets) inside the window; a reset
    # would draw new noise and goals, which are not part of the simulator state.
    rng = np.random.default_rng(2)
    vec = AntGoalVectorEnv(3, "ant_maze", nthread=2)
    vec.reset(seed=0)
    for _ in range(5):
        vec.step(rng.uniform(-1, 1, (3, 8)))
    state = vec.get_state()
    actions = rng.uniform(-1, 1, (12, 3, 8))
    steps = [vec.step(a) for a in actions]
    assert not any(s[2].any() or s[3].any() for s in steps)
    first = np.stack([s[0] for s in steps])
    vec.set_state(state)
    np.testing.assert_array_equal(np.stack([vec.step(a)[0] for a in actions]), first)
    # Copy env 0's state and goal into env 2 only: env 2 then replays env 0's trajectory.
    vec.set_state(state)
    vec.set_state(state[0], env_idx=[2])
    vec.set_goal(vec.goals[0], env_idx=[2])
    same = actions.copy()
    same[:, 2] = same[:, 0]
    again = np.stack([vec.step(a)[0] for a in same])
    np.testing.assert_array_equal(again[:, 2], first[:, 0])
    np.testing.assert_array_equal(again[:, :2], first[:, :2])
    vec.close()


def test_jitter_perturbs_joints_and_shifts_the_torso_but_never_into_a_wall():
    """Torso next to AntTrap's closed end (x = 12.5 m face): a 1 m shift toward the wall must shrink."""
    layout = load_layout("ant_trap")
    sims = envs.AntGoalSims(layout, 64)
    sims.seed(range(64))
    sims.reset()
    face = min(w.start[0] for w in layout.walls if w.start[0] == w.end[0] and w.start[0] > 0) - \
        max(w.radius for w in layout.walls)
    q0 = sims.qpos()
    q0[:, 0] = face - 1.1          # legs just clear of the wall
    sims.bind("qpos")[:] = q0
    sims.forward()
    assert not sims.touching_walls().any()
    v0 = sims.qvel()
    sims.jitter(range(64), 0.1, np.random.default_rng(0), shift=1.0)
    q, v = sims.qpos(), sims.qvel()
    moved = np.linalg.norm(q[:, :2] - q0[:, :2], axis=1)
    assert (moved <= 1.0 + 1e-9).all() and (moved > 0).any()
    assert not sims.touching_walls().any()
    hinge = np.abs(q[:, 7:] - q0[:, 7:])
    assert (hinge <= 0.1 + 1e-9).all() and hinge.max() > 0.05
    assert (np.abs(v - v0) <= 0.1 + 1e-9).all() and np.abs(v - v0).max() > 0.05
    np.testing.assert_array_equal(q[:, 2:7], q0[:, 2:7])     # height and heading kept
    # toward the wall (x up) a 1 m shift would cross the face: those shifts were cut short
    assert (q[:, 0] < face - 0.2).all()
    sims.close()


# --- descriptor and task rewards ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["ant_trap", "ant_maze"])
def test_descriptor_is_torso_xy_clipped_to_bounds(name):
    env = AntGoalEnv(name)
    env.reset(seed=0)
    low, high = np.asarray(env.layout.low), np.asarray(env.layout.high)
    mid = 0.5 * (low + high)
    for xy in (low - 3.0, high + 3.0, [low[0] - 3.0, high[1] + 3.0], [mid[0], high[1] + 3.0], [high[0] + 3.0, mid[1]]):
        place_torso(env, xy)
        info = env.step(ZERO)[4]
        torso = env.sims.qpos()[0][:2]
        assert np.any((torso < low) | (torso > high))            # still outside after the step
        np.testing.assert_array_equal(info["descriptor"], np.clip(torso, low, high))
        np.testing.assert_array_equal(info["xy"], torso)
    _, info = env.reset(seed=0)                                   # inside the bounds: the xy itself
    np.testing.assert_array_equal(info["descriptor"], env.layout.start)


def test_trap_task_reward_is_forward_velocity_plus_healthy_minus_ctrl():
    env = AntGoalEnv("ant_trap")
    env.reset(seed=0)
    assert env.sims.dt == pytest.approx(0.05)
    rng = np.random.default_rng(3)
    _rollout(env, rng.uniform(-1, 1, (8, 8)))                    # a moving ant
    action = np.array([0.5, -0.25, 1.0, 0.0, -1.0, 0.75, 1.5, -2.0])  # the last two clip to +-1
    clipped = np.clip(action, -1, 1)
    x0 = env.sims.qpos()[0][0]
    _, _, term, _, info = env.step(action)
    assert not term
    assert info["task_reward"] == pytest.approx((env.sims.qpos()[0][0] - x0) / 0.05 + 1.0 - 0.5 * np.sum(clipped ** 2),
                                                abs=1e-9)
    # Unhealthy (torso above z = 1): terminated, and the healthy bonus is gone.
    place_torso(env, env.sims.qpos()[0][:2], z=3.0)
    x0 = env.sims.qpos()[0][0]
    _, _, term, _, info = env.step(action)
    assert term
    assert info["task_reward"] == pytest.approx((env.sims.qpos()[0][0] - x0) / 0.05 - 0.5 * np.sum(clipped ** 2), abs=1e-9)


def test_maze_task_reward_is_minus_distance_to_target():
    env = AntGoalEnv("ant_maze")
    env.reset(seed=0)
    place_torso(env, [30.0, 4.0])
    info = env.step(np.full(8, 0.3))[4]
    want = -np.hypot(35.0 - env.sims.qpos()[0][0], 0.0 - env.sims.qpos()[0][1])
    assert info["task_reward"] == pytest.approx(want, abs=1e-12)
    assert want == pytest.approx(-np.hypot(5.0, 4.0), abs=0.1)  # the ant barely moved in 0.05 s


# --- goals --------------------------------------------------------------------------------------
def test_reset_goal_option_sets_the_goal():
    env = AntGoalEnv("ant_open")
    goal = np.array([2.5, -1.0])
    obs, info = env.reset(seed=0, options={"goal": goal.tolist()})
    np.testing.assert_array_equal(env.goal, goal)
    np.testing.assert_array_equal(info["goal"], goal)
    np.testing.assert_array_equal(obs[:2], goal - env.sims.qpos()[0][:2])
    obs, _, _, _, info = env.step(ZERO)
    np.testing.assert_array_equal(obs[:2], goal - env.sims.qpos()[0][:2])
    assert info["distance"] == pytest.approx(np.linalg.norm(goal - env.sims.qpos()[0][:2]))
    # Without the option the goal is drawn within goal_radius (3 m) of the start.
    obs, _ = env.reset(seed=1)
    assert not np.array_equal(env.goal, goal) and np.linalg.norm(obs[:2]) <= 3.0

    vec = AntGoalVectorEnv(3, "ant_open", nthread=1)
    obs, _ = vec.reset(seed=0, options={"goal": [1.0, 2.0]})
    np.testing.assert_array_equal(vec.goals, np.tile([1.0, 2.0], (3, 1)))
    np.testing.assert_array_equal(obs[:, :2], vec.goals - vec.sims.xy())


@pytest.mark.parametrize("resample", [True, False])
def test_goal_resampled_on_success_only_when_asked(resample):
    env = AntGoalEnv("ant_open", resample_goal_on_success=resample)
    goal = np.array([1.5, 1.0])
    env.reset(seed=0, options={"goal": goal})
    place_torso(env, goal)                                      # on the goal
    obs, _, _, _, info = env.step(ZERO)
    xy = env.sims.qpos()[0][:2]
    assert info["success"] and info["distance"] < env.sims.success_radius
    np.testing.assert_array_equal(info["goal"], goal)           # the goal that was reached
    if resample:
        assert not np.array_equal(env.goal, goal)
        assert np.linalg.norm(env.goal - xy) <= env.sims.goal_radius  # drawn around the torso
    else:
        np.testing.assert_array_equal(env.goal, goal)
    np.testing.assert_array_equal(obs[:2], env.goal - xy)       # the observation shows the current goal



def test_reached_goal_is_held_for_goal_hold_steps_then_resampled():
    vec = AntGoalVectorEnv(2, "ant_open", nthread=1, resample_goal_on_success=True, goal_hold_steps=4)
    vec.reset(seed=0)
    goal = vec.sims.xy()
    vec.set_goal(goal)                                          # both ants start on their goal
    reached, kept = [], []
    for _ in range(6):
        _, _, _, _, info = vec.step(np.zeros((2, 8)))
        assert info["success"].all() or len(kept) == 5          # still on it while held
        reached.append(info["goal_reached"].copy())
        kept.append(np.array_equal(vec.goals, goal))
    assert [r.all() for r in reached] == [True, False, False, False, False, False]  # first arrival only
    assert kept == [True, True, True, True, False, False]       # 4 held steps after arrival, then a new goal



@pytest.mark.parametrize("flip_terminates", [False, True])
def test_an_ant_on_its_back_ends_the_episode_only_with_flip_terminates(flip_terminates):
    from envs.reward import RewardConfig
    vec = AntGoalVectorEnv(2, "ant_open", nthread=1, flip_terminates=flip_terminates,
                           reward_config=RewardConfig(fall=-7.0))
    vec.reset(seed=0)
    vec.sims.bind("qpos")[1, 2:7] = [0.4, 0.0, 1.0, 0.0, 0.0]   # upside down, torso height inside the healthy range
    vec.sims.forward([1])
    _, _, terminated, _, info = vec.step(np.zeros((2, 8)))
    assert list(terminated) == [False, flip_terminates]
    # the fall charge comes once, with the termination; an upright ant, or a flip that does not end
    # the episode, is not charged
    assert list(info["reward_fall"]) == [0.0, -7.0 if flip_terminates else 0.0]


def _corridor_layout(**fields) -> envs.Layout:
    """A 2 m wide corridor between two box walls along x (the walls' faces at y = +-1)."""
    d = json.loads((envs.layout.LAYOUT_DIR / "ant_open.json").read_text())
    d["boxes"] = [{"center": [0, 2], "half_size": [10, 1], "height": 1},
                  {"center": [0, -2], "half_size": [10, 1], "height": 1}]
    d["bounds"] = {"low": [-10, -3], "high": [10, 3]}
    return envs.layout.layout_from_dict({**d, **fields})


def test_random_starts_and_goals_in_sight_keep_clear_of_walls():
    from envs.ant_goal import SIGHT_CLEARANCE, START_CLEARANCE
    from envs.ground_truth import ANT_BODY_RADIUS, wall_clearance
    layout = _corridor_layout()
    sims = envs.AntGoalSims(layout, 200, random_starts=True, goals_in_sight=True)
    sims.seed(range(200))
    sims.reset()
    xy, goals = sims.xy(), sims.goals
    assert (np.abs(xy[:, 1]) < 1 - START_CLEARANCE + 0.1).all()   # in the corridor, legs clear (raster 0.1 m)
    assert np.ptp(xy[:, 0]) > 10                                       # spread along it, not at the start
    assert (wall_clearance(layout, goals) > ANT_BODY_RADIUS - 0.1).all()   # raster spacing 0.1 m
    path = xy[:, None] + np.linspace(0, 1, 50)[None, :, None] * (goals - xy)[:, None]
    assert (wall_clearance(layout, path.reshape(-1, 2)) > SIGHT_CLEARANCE - 0.1).all()
    # Without walls, goals in sight are the plain disc draws: same goals for the same seeds.
    plain, sight = (envs.AntGoalSims(load_layout("ant_open"), 5, goals_in_sight=g) for g in (False, True))
    for s in (plain, sight):
        s.seed(range(5))
        s.reset()
    np.testing.assert_array_equal(plain.goals, sight.goals)
    # Bounds that hug a wall (no point keeps START_CLEARANCE from it): no start to draw, one clear
    # message instead of a hang. The layout's own start (0, 0.5) is on free floor, 0.5 m from the face.
    walled_in = _corridor_layout(bounds={"low": [-1, 0.3], "high": [1, 2.8]}, start=[0, 0.5])
    with pytest.raises(envs.UserError, match="random starts: hardly any point"):
        envs.AntGoalSims(walled_in, 1, random_starts=True).reset()


def test_walls_meet_the_torso_and_shins_only_as_in_qdax():
    from envs.model import WALL_COLLIDERS
    sims = envs.AntGoalSims(_corridor_layout(start=[0, 0]), 1)
    sims.reset()
    m = sims.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
    met = set()
    for y in np.linspace(0.0, 1.0, 21):       # from the corridor's middle until the torso sinks into the wall
        sims.bind("qpos")[0, :2] = [0.0, y]
        sims.forward()
        d = sims.data(0)
        assert sims.touching_walls()[0] == any({names[c.geom1], names[c.geom2]} & {"box_0", "box_1"}
                                               for c in d.contact[:d.ncon])
        for c in d.contact[:d.ncon]:
            pair = {names[c.geom1], names[c.geom2]}
            if pair & {"box_0", "box_1"}:
                met |= pair - {"box_0", "box_1"}
    assert "torso_geom" in met and met & {"left_ankle_geom", "right_ankle_geom"}
    assert met <= set(WALL_COLLIDERS), f"thighs or hip stubs met a wall: {met - set(WALL_COLLIDERS)}"


@pytest.mark.parametrize("charge, track", [(-2.0, False), (0.0, False), (0.0, True)])
def test_wall_contact_is_charged_and_reported_only_while_the_ant_touches_a_wall(charge, track):
    """The charge falls exactly on the contact steps (off by default: always 0), and info["wall_contact"]
    marks them whenever contacts are computed: charged, or tracked for the planner's contact cost."""
    from envs.reward import RewardConfig
    layout = _corridor_layout(start=[0, 1.5], bounds={"low": [-10, -5], "high": [10, 5]},
                              boxes=[{"center": [0, 4], "half_size": [10, 1], "height": 1},
                                     {"center": [0, -4], "half_size": [10, 1], "height": 1}])   # faces at y = +-3
    sims = envs.AntGoalSims(layout, 2, reward_config=RewardConfig(wall_contact=charge), track_wall_contact=track)
    sims.seed([0, 1])
    sims.reset()
    sims.bind("xfrc_applied")[1, sims.model.body("torso").id, 1] = PUSH_N   # toward the wall 1.5 m away
    terms, reported, touching = [], [], []
    for _ in range(40):
        _, _, _, _, info = sims.step(np.zeros((2, 8)))
        terms.append(info["reward_wall_contact"])
        reported.append(info["wall_contact"])
        touching.append(sims.touching_walls())
    terms, reported, touching = np.array(terms), np.array(reported), np.array(touching)
    assert not touching[:, 0].any() and touching[:, 1].sum() >= 10   # the pushed ant leans on the wall
    np.testing.assert_array_equal(terms, charge * touching)
    np.testing.assert_array_equal(reported, touching if (charge or track) else np.zeros_like(touching))


# --- bad input ----------------------------------------------------------------------------------
def test_unknown_env_name_lists_the_known_ones(capsys):
    with pytest.raises(LayoutError) as err:
        load_layout("ant_mazee")
    msg = str(err.value)
    assert "unknown env 'ant_mazee'" in msg and all(n in msg for n in ("ant_maze", "ant_open", "ant_trap"))
    with pytest.raises(LayoutError, match="unknown env 'nowhere'"):
        AntGoalEnv("nowhere")
    # On the command line the same error is one line and exit code 2.
    with pytest.raises(SystemExit) as ex:
        run_cli(lambda: load_layout("ant_mazee"))
    assert ex.value.code == 2 and capsys.readouterr().err.startswith("error: unknown env 'ant_mazee'")


def _without(d: dict, key: str) -> dict:
    return {k: v for k, v in d.items() if k != key}


@pytest.mark.parametrize("edit, message", [
    (lambda d: _without(d, "bounds"), "missing field 'bounds'"),
    (lambda d: {**d, "resolution": [32.5, 32]}, "'resolution' must be two positive integers"),
    (lambda d: {**d, "resolution": "32x32"}, "'resolution' must be two positive integers"),
    (lambda d: {**d, "task_reward": {"kind": "speed"}}, "'task_reward' must be {\"kind\": one of ['forward_velocity'"),
    (lambda d: {**d, "task_reward": {"kind": "distance_to_target"}}, "task_reward: 'target' must be a list of two"),
    (lambda d: {**d, "start": [50, 0]}, "start (50.0, 0.0) lies outside the archive bounds"),
    (lambda d: {**d, "walls": [{"from": [0, 3], "to": [5, 3]}]}, "walls[0]: 'radius' must be a positive number"),
    (lambda d: "{ not json", "is not valid JSON"),
], ids=["missing-bounds", "resolution-float", "resolution-str", "task-kind", "no-target", "start-outside",
        "wall-radius", "invalid-json"])
def test_malformed_layout_names_the_field(tmp_path, edit, message):
    layout = edit(load_layout("ant_trap").to_dict())
    path = tmp_path / "broken.json"
    path.write_text(layout if isinstance(layout, str) else json.dumps(layout))
    with pytest.raises(LayoutError) as err:
        load_layout(path)
    assert message in str(err.value) and "broken.json" in str(err.value)


def test_layout_round_trips_through_json(tmp_path):
    lay = load_layout("ant_maze")
    path = tmp_path / "copy.json"
    path.write_text(json.dumps(lay.to_dict()))
    assert load_layout(path) == lay


def test_bad_actions_raise_value_error():
    env = AntGoalEnv("ant_open")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(8,\)"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.full(8, np.inf))
    vec = AntGoalVectorEnv(4, "ant_open", nthread=1)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(4, 8\)"):
        vec.step(np.zeros((4, 7)))
    with pytest.raises(ValueError, match=r"action must have shape \(4, 8\)"):
        vec.step(np.zeros((8, 4)))      # transposed: the same number of entries, the wrong layout
    with pytest.raises(ValueError, match="NaN or inf"):
        vec.step(np.full((4, 8), np.nan))
    vec.close()


def test_a_stop_during_a_wait_on_worker_threads_is_raised_after_the_wait():
    # an interrupt raised inside Condition.wait can break the pool's lock (a RuntimeError, no checkpoint):
    # inside `interrupts_deferred` the stop waits until the workers are done, then raises KeyboardInterrupt
    import os
    import signal
    import time
    from concurrent.futures import ThreadPoolExecutor

    from envs.errors import _interrupt, interrupts_deferred

    def work(k: int) -> int:
        if k == 0:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.3)                    # the main thread is waiting on the pool when the stop arrives
        return k

    finished = None
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_deferred(), ThreadPoolExecutor(2) as pool:
                finished = list(pool.map(work, range(2)))
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert finished == [0, 1]
    with pytest.raises(KeyboardInterrupt):  # outside the block a stop is raised at once
        _interrupt(signal.SIGTERM, None)
