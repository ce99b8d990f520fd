"""Point-mass mazes (``envs.maze``) and their pictures (``jerl.plots.heatmap``).

References are independent of the code under test: the one-step dynamics are written out by hand in NumPy, the
multi-step dynamics are checked against MuJoCo's own Euler integrator on an MJCF with D4RL's maze2d settings,
wall clearance is measured in float64 NumPy, and D4RL's LARGE layout is spelt here in D4RL's own notation.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs.maze as maze
from envs.base import EnvState
from envs.maze import PointMaze, distance_to_walls, make_task, parse_layout

M = 1000.0 * 4.0 / 3.0 * math.pi * 0.1 ** 3     # sphere of radius 0.1, density 1000
H, B, GEAR, R = 0.01, 1.0, 100.0, 0.1
TASK_NAMES = ("trap-maze", "wall-task", "large-maze")


def hand_step(p, v, a):
    """D4RL step by hand: clip velocity, implicit damping (MuJoCo Euler), semi-implicit position update."""
    p, v, a = (np.asarray(z, np.float64) for z in (p, v, a))
    v = np.clip(v, -5.0, 5.0)
    u = GEAR * np.clip(a, -1.0, 1.0)
    v1 = (M * v + H * u) / (M + H * B)
    return p + H * v1, v1


def set_state(env, state, p, v=(0.0, 0.0)):
    return state.replace(inner=jnp.asarray([*p, *v], jnp.float32))


ENVS = {name: make_task(name) for name in TASK_NAMES}   # construction is NumPy only: cheap


@pytest.fixture(scope="module")
def tasks():
    return ENVS


@functools.lru_cache(maxsize=None)
def jstep(name):
    return jax.jit(ENVS[name].step)


@functools.lru_cache(maxsize=None)
def jvstep(name):
    return jax.jit(jax.vmap(ENVS[name].step))


def clearance(layout, points):
    """Distance (float64) from each point to the nearest wall square, looking only at the 3 x 3 cells around it
    (written independently of ``envs.maze.distance_to_walls``; enough for points inside the maze, since a wall
    two cells away is at least 0.5 off)."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    n_rows, n_cols = layout.walls.shape
    col0, row0 = np.rint(p[:, 0]).astype(int), (n_rows - 1 - np.rint(p[:, 1])).astype(int)
    best = np.full(len(p), np.inf)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = np.clip(row0 + dr, 0, n_rows - 1), np.clip(col0 + dc, 0, n_cols - 1)
            cx, cy = c.astype(np.float64), (n_rows - 1 - r).astype(np.float64)
            dx = np.maximum(np.abs(p[:, 0] - cx) - 0.5, 0.0)
            dy = np.maximum(np.abs(p[:, 1] - cy) - 0.5, 0.0)
            best = np.where(layout.walls[r, c], np.minimum(best, np.hypot(dx, dy)), best)
    return best


# --- layouts and registration -------------------------------------------------------------------------------------

def test_large_maze_is_d4rl_large_exactly(tasks):
    d4rl_large = ("############\\#OOOO#OOOOO#\\#O##O#O#O#O#\\#OOOOOO#OOO#\\#O####O###O#\\"
                  "#OO#O#OOOOO#\\##O#O#O#O###\\#OO#OOO#OGO#\\############")
    ref = parse_layout(d4rl_large)
    env = tasks["large-maze"]
    np.testing.assert_array_equal(env.layout.walls, ref.walls)
    assert env.layout.goal_cell == ref.goal_cell == (7, 9)
    assert env.goal == (9.0, 1.0)                 # x = column, y = n_rows - 1 - row
    assert env.start == (1.0, 1.0) and env.layout.start_cell == (7, 1)
    assert env.reward_kind == "sparse" and env.episode_length == 800


def test_specs_and_registration(tasks):
    from envs.registry import _REGISTRY
    for name in TASK_NAMES:
        assert name in _REGISTRY
        env = _REGISTRY[name]()
        assert env.spec.name == name and env.spec.observation_shape == (4,) and env.action_size == 2
        assert not env.spec.discrete and (env.spec.action_low, env.spec.action_high) == (-1.0, 1.0)
    assert [tasks[n].episode_length for n in TASK_NAMES] == [600, 400, 800]
    assert [tasks[n].reward_kind for n in TASK_NAMES] == ["dense_exp", "dense_exp", "sparse"]
    trap = tasks["trap-maze"]
    n_rows, n_cols = trap.layout.shape
    # Top-left corner to top-right corner (the paper's Figure 4).
    assert trap.start == (1.0, n_rows - 2.0) and trap.goal == (n_cols - 2.0, n_rows - 2.0)
    assert make_task("wall-task", episode_length=7, reward="sparse").episode_length == 7


def test_layout_cells_and_boxes():
    lay = parse_layout("""
        #####
        #SOG#
        #####""")
    assert lay.shape == (3, 5) and lay.start == (1.0, 1.0) and lay.goal == (3.0, 1.0)
    assert lay.free_cells() == [(1, 1), (1, 2), (1, 3)]
    boxes = lay.wall_boxes()
    assert boxes.shape == (12, 4)                 # every wall of a 3-row maze touches a free cell
    np.testing.assert_array_equal(boxes[0], [-0.5, 0.5, 1.5, 2.5])   # cell (0, 0): top-left corner
    # A wall buried in a block of walls is never reachable and is skipped.
    thick = parse_layout("#######\n#######\n###O###\n#######\n#######")
    assert thick.wall_boxes().shape == (8, 4)
    assert maze.shortest_path(maze.TRAP_MAZE, (1, 1), (1, 7))[:3] == [(1, 1), (2, 1), (3, 1)]
    # The library's all-walls distance agrees with the test's 3 x 3-cell one.
    large = parse_layout(maze.LARGE_MAZE)
    pts = np.random.default_rng(0).uniform([0.0, 0.0], [11.0, 8.0], (2000, 2))
    np.testing.assert_allclose(distance_to_walls(large.wall_boxes(), pts), clearance(large, pts), atol=1e-12)


# --- protocol: jit, vmap, shapes ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", TASK_NAMES)
def test_reset_step_jit_vmap(tasks, name):
    env = tasks[name]
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    acts = jax.random.uniform(jax.random.PRNGKey(4), (8, 5, 2), minval=-2.0, maxval=2.0)

    def one(key, a):
        s0 = env.reset(key)
        def body(s, act):
            s = env.step(s, act)
            return s, (s.obs, s.reward, s.terminated, s.truncated, s.info)
        return s0, jax.lax.scan(body, s0, a)[1]

    program = jax.jit(jax.vmap(one))
    s0, (obs, rew, term, trunc, info) = program(keys, acts)
    assert s0.obs.shape == (8, 4) and s0.obs.dtype == jnp.float32
    assert obs.shape == (8, 5, 4) and rew.shape == (8, 5) and rew.dtype == jnp.float32
    assert set(info) == set(s0.info) == {"x", "y", "distance", "success"}
    for k in info:
        assert info[k].shape == (8, 5) and info[k].dtype == jnp.float32
    np.testing.assert_array_equal(info["x"], obs[..., 0])
    np.testing.assert_array_equal(info["y"], obs[..., 1])
    np.testing.assert_allclose(info["distance"], np.linalg.norm(np.asarray(obs[..., :2]) - np.asarray(env.goal),
                                                                axis=-1), rtol=1e-6)
    # Reset: the start plus U(-0.1, 0.1) per axis, velocity 0.1 * N(0, 1); keys matter.
    off = np.asarray(s0.obs[:, :2]) - np.asarray(env.start)
    assert np.abs(off).max() <= 0.1 and np.abs(off).max() > 0.02
    assert 0 < np.abs(np.asarray(s0.obs[:, 2:])).max() < 0.5
    assert not np.array_equal(s0.obs[0], s0.obs[1])
    assert not term.any() and not trunc.any()
    # Same key, same actions: same trajectory.
    again = program(keys, acts)[1][0]
    np.testing.assert_array_equal(again, obs)


# --- dynamics -------------------------------------------------------------------------------------------------------

def test_one_free_space_step_by_hand(tasks):
    env = tasks["wall-task"]                      # open room: (2.5, 5.3) is far from every wall
    s = env.reset(jax.random.PRNGKey(0))
    step = jstep("wall-task")
    cases = [((2.5, 5.3), (1.5, -2.0), (0.7, -0.4)),
             ((2.5, 5.3), (6.5, -7.0), (1.0, 1.0)),      # velocity clipped to [-5, 5] before the step
             ((2.5, 5.3), (-4.9, 0.0), (-3.0, 0.25)),    # action clipped to [-1, 1]
             ((7.2, 3.6), (0.0, 0.0), (0.0, 0.0))]
    for p, v, a in cases:
        nxt = step(set_state(env, s, p, v), jnp.asarray(a, jnp.float32))
        p1, v1 = hand_step(p, v, a)
        np.testing.assert_allclose(nxt.obs, np.concatenate([p1, v1]), rtol=0, atol=2e-6)
    # The numbers themselves, for case 1: m = 4.18879, v' = (m v + 0.01 * 100 a) / (m + 0.01).
    nxt = step(set_state(env, s, (2.5, 5.3), (1.5, -2.0)), jnp.asarray([0.7, -0.4], jnp.float32))
    np.testing.assert_allclose(nxt.obs, [2.5166314, 5.2790950, 1.6631422, -2.0905023], atol=2e-6)


def test_matches_mujoco_euler_in_free_space():
    mujoco = pytest.importorskip("mujoco")
    # D4RL maze2d's settings, written out: Euler, dt 0.01, no gravity, sphere r 0.1 density 1000 on two slide
    # joints with damping 1, motors of gear 100 and ctrlrange [-1, 1].  No walls: free space only.
    xml = """<mujoco><compiler inertiafromgeom="true"/>
      <option timestep="0.01" gravity="0 0 0" integrator="Euler"/>
      <worldbody><body pos="0 0 0"><geom type="sphere" size="0.1" density="1000" contype="0" conaffinity="0"/>
        <joint name="jx" type="slide" axis="1 0 0" damping="1"/><joint name="jy" type="slide" axis="0 1 0" damping="1"/>
      </body></worldbody>
      <actuator><motor joint="jx" gear="100" ctrlrange="-1 1" ctrllimited="true"/>
                <motor joint="jy" gear="100" ctrlrange="-1 1" ctrllimited="true"/></actuator></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    np.testing.assert_allclose(model.body_mass[1], M, rtol=1e-12)
    # A huge open room, so the walls never matter.
    room = "\n".join(["#" * 41] + ["#" + "O" * 39 + "#"] * 39 + ["#" * 41])
    env = PointMaze(room, goal=(20.0, 20.0), start=(20.0, 20.0), episode_length=1000)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.5, 1.5, (300, 2)).astype(np.float32)
    actions[100:160] = 1.0                        # long push: the velocity clip at 5 is reached
    data.qpos[:] = [20.0, 20.0]
    data.qvel[:] = [0.3, -0.2]
    ref = []
    for a in actions:
        data.qvel[:] = np.clip(data.qvel, -5.0, 5.0)      # D4RL's clip_velocity, then do_simulation
        data.ctrl[:] = a
        mujoco.mj_step(model, data)
        ref.append(np.concatenate([data.qpos, data.qvel]))
    ref = np.array(ref)

    def body(inner, a):
        inner = env.physics_step(inner, jnp.clip(a, -1.0, 1.0))
        return inner, inner
    ours = np.asarray(jax.jit(lambda a: jax.lax.scan(body, jnp.asarray([20.0, 20.0, 0.3, -0.2]), a)[1])(actions))
    assert np.abs(ref[:, 2:]).max() > 5.0         # the clip was exercised
    np.testing.assert_allclose(ours, ref, rtol=0, atol=2e-4)


def _random_free_states(env, n, rng):
    cells = np.array([env.layout.cell_center(r, c) for r, c in env.layout.free_cells()])
    p = cells[rng.integers(len(cells), size=n)] + rng.uniform(-0.39, 0.39, (n, 2))
    p = np.where(distance_to_walls(env.boxes, p)[:, None] > R + 1e-3, p, cells[rng.integers(len(cells), size=n)])
    v = rng.uniform(-5.0, 5.0, (n, 2))
    return np.concatenate([p, v], axis=1).astype(np.float32)


@pytest.mark.parametrize("name", ["trap-maze", "large-maze"])
def test_ball_never_overlaps_a_wall(tasks, name):
    """2000 steps x 128 balls from random states, under random and adversarial actions: bang-bang every step,
    random corners held for 40 steps, straight at the goal, and straight at the nearest wall cell."""
    env = tasks[name]
    rng = np.random.default_rng(1)
    n, steps = 128, 2000
    inner0 = jnp.asarray(_random_free_states(env, n, rng))
    boxes = jnp.asarray(env.boxes, jnp.float32)
    centers = jnp.stack([boxes[:, :2].mean(1), boxes[:, 2:].mean(1)], axis=1)
    goal = jnp.asarray(env.goal, jnp.float32)

    def run(inner, member, key):
        def body(carry, t):
            inner, key = carry
            key, k = jax.random.split(key)
            p = inner[:2]
            bang = jnp.sign(jax.random.normal(k, (2,)))
            held = jnp.sign(jax.random.normal(jax.random.fold_in(jax.random.PRNGKey(member), t // 40), (2,)))
            to_goal = jnp.clip(10.0 * (goal - p), -1.0, 1.0)
            near = centers[jnp.argmin(jnp.sum((centers - p) ** 2, axis=1))]
            to_wall = jnp.clip(10.0 * (near - p), -1.0, 1.0) + 0.3 * jax.random.normal(k, (2,))
            a = jnp.stack([bang, held, to_goal, to_wall])[member % 4]
            inner = env.physics_step(inner, jnp.clip(a, -1.0, 1.0))
            return (inner, key), inner
        return jax.lax.scan(body, (inner, key), jnp.arange(steps))[1]

    keys = jax.random.split(jax.random.PRNGKey(2), n)
    traj = np.asarray(jax.jit(jax.vmap(run))(inner0, jnp.arange(n), keys))     # [n, steps, 4]
    pos = traj[..., :2].reshape(-1, 2)
    gap = clearance(env.layout, pos)
    assert gap.min() >= R, f"the ball's circle overlapped a wall by {R - gap.min():.2e}"
    n_rows, n_cols = env.layout.shape
    assert (pos > -0.5).all() and (pos[:, 0] < n_cols - 0.5).all() and (pos[:, 1] < n_rows - 0.5).all()
    # The test must exercise contacts: many steps end touching a wall, and the balls really travel.
    assert (gap < R + 1e-3).mean() > 0.05
    assert np.abs(traj[:, -1, :2] - traj[:, 0, :2]).max() > 3.0
    assert np.isfinite(traj).all() and np.abs(traj[..., 2:]).max() <= 5.0 + 0.25


def test_large_displacements_cannot_tunnel(tasks):
    """``move`` sweeps against every reachable wall, so even a displacement of many cells stops at the first wall."""
    env = tasks["wall-task"]                       # wall column x in [4.5, 5.5], y in [1.5, 8.5]
    move = jax.jit(env.move)
    p, blocked = move(jnp.asarray([3.0, 5.0]), jnp.asarray([4.0, 0.0]))
    np.testing.assert_allclose(p, [4.5 - R - maze.CONTACT_SKIN, 5.0], atol=1e-6)
    assert blocked.tolist() == [True, False]
    p, blocked = move(jnp.asarray([3.0, 5.0]), jnp.asarray([-40.0, 30.0]))   # into the room's top-left corner
    np.testing.assert_allclose(p, [0.5 + R + maze.CONTACT_SKIN, 9.5 - R - maze.CONTACT_SKIN], atol=1e-6)
    assert blocked.tolist() == [True, True]
    # Random starts and random displacements of up to 12 cells: never inside a wall, never through one.
    rng = np.random.default_rng(5)
    p0 = _random_free_states(env, 4000, rng)[:, :2]
    d = rng.uniform(-12.0, 12.0, (4000, 2)).astype(np.float32)
    p1 = np.asarray(jax.jit(jax.vmap(env.move))(jnp.asarray(p0), jnp.asarray(d))[0])
    assert clearance(env.layout, p1).min() >= R
    crossed = (p0[:, 0] < 4.5) != (p1[:, 0] < 4.5)
    assert not (crossed & (p1[:, 1] > 1.4) & (p1[:, 1] < 8.6) & (p0[:, 1] > 1.4) & (p0[:, 1] < 8.6)).any()


def test_drive_into_wall_then_slide_then_away(tasks):
    env = tasks["wall-task"]
    s = set_state(env, env.reset(jax.random.PRNGKey(0)), (3.0, 5.0))
    step = jstep("wall-task")
    push = jnp.asarray([1.0, 0.0], jnp.float32)
    for _ in range(100):
        s = step(s, push)
    contact_x = 4.5 - R - maze.CONTACT_SKIN
    np.testing.assert_allclose(s.obs, [contact_x, 5.0, 0.0, 0.0], atol=1e-5)
    assert float(s.obs[2]) == 0.0                  # the blocked component is exactly zero
    # Pressing into the wall while pushing up: x stays, y moves exactly as in free space (no stickiness).
    v = np.zeros(2)
    p = np.asarray(s.obs[:2], np.float64)
    for _ in range(20):
        s = step(s, jnp.asarray([1.0, 1.0], jnp.float32))
        p_free, v = hand_step(p, v, (1.0, 1.0))
        p = np.array([contact_x, p_free[1]])
        v = np.array([0.0, v[1]])
        np.testing.assert_allclose(s.obs, [*p, *v], atol=2e-5)
    # Away from the wall: free-space motion from rest along x.
    s = s.replace(inner=s.inner.at[3].set(0.0))
    x0 = float(s.obs[0])
    p, v = np.array([x0, float(s.obs[1])]), np.zeros(2)
    for _ in range(10):
        s = step(s, jnp.asarray([-1.0, 0.0], jnp.float32))
        p, v = hand_step(p, v, (-1.0, 0.0))
    np.testing.assert_allclose(s.obs, [*p, *v], atol=2e-5)
    assert float(s.obs[0]) < x0 - 0.05


# --- rewards, success, time limit -----------------------------------------------------------------------------------

def test_sparse_reward_only_within_half_of_goal(tasks):
    env = tasks["large-maze"]                      # goal (9, 1); cells (8, 1) and (10, 1) are free
    s = env.reset(jax.random.PRNGKey(0))
    step = jstep("large-maze")
    zero = jnp.zeros(2, jnp.float32)
    for (x, y), expected in [((9.0, 1.0), 1.0), ((9.3, 1.2), 1.0), ((9.5, 1.0), 1.0), ((8.51, 1.0), 1.0),
                             ((9.52, 1.0), 0.0), ((8.45, 1.0), 0.0), ((9.36, 1.36), 0.0), ((1.0, 1.0), 0.0)]:
        nxt = step(set_state(env, s, (x, y)), zero)   # at rest with no force the ball stays put
        assert float(nxt.reward) == expected, (x, y)
        assert float(nxt.info["success"]) == expected, (x, y)
        assert not bool(nxt.terminated)            # D4RL never terminates


def test_dense_reward_is_exp_of_minus_distance(tasks):
    env = tasks["trap-maze"]
    rng = np.random.default_rng(3)
    inner = jnp.asarray(_random_free_states(env, 256, rng))
    p = inner[:, :2]
    info = {"x": p[:, 0], "y": p[:, 1], "success": jnp.zeros(256, jnp.float32)}
    s = EnvState(inner=inner, obs=inner, reward=jnp.zeros(256), terminated=jnp.zeros(256, bool),
                 truncated=jnp.zeros(256, bool), t=jnp.zeros(256, jnp.int32), info=info)
    nxt = jvstep("trap-maze")(s, jnp.asarray(rng.uniform(-1, 1, (256, 2)), jnp.float32))
    # The reward is computed on the position AFTER the step (as D4RL).
    dist = np.linalg.norm(np.asarray(nxt.obs[:, :2], np.float64) - np.asarray(env.goal), axis=1)
    np.testing.assert_allclose(nxt.reward, np.exp(-dist), rtol=2e-6)
    np.testing.assert_array_equal(nxt.info["success"], (dist <= 0.5).astype(np.float32))
    assert not np.allclose(nxt.reward, np.exp(-np.linalg.norm(np.asarray(inner[:, :2]) - env.goal, axis=1)))


def test_time_limit_truncates_and_success_does_not_terminate():
    env = make_task("large-maze", episode_length=5)
    step = jax.jit(env.step)
    s = set_state(env, jax.jit(env.reset)(jax.random.PRNGKey(0)), env.goal)
    flags = []
    for _ in range(5):
        s = step(s, jnp.zeros(2, jnp.float32))
        flags.append((bool(s.terminated), bool(s.truncated), float(s.reward)))
    assert flags == [(False, False, 1.0)] * 4 + [(False, True, 1.0)]
    ended = make_task("large-maze", episode_length=5, terminate_on_success=True)
    step = jax.jit(ended.step)
    s0 = jax.jit(ended.reset)(jax.random.PRNGKey(0))
    s = step(set_state(ended, s0, ended.goal), jnp.zeros(2))
    assert bool(s.terminated) and not bool(s.truncated) and float(s.reward) == 1.0
    s = step(set_state(ended, s0, (1.0, 1.0)), jnp.zeros(2))
    assert not bool(s.terminated)


# --- the tasks are what they claim: deceptive, and solvable in time -----------------------------------------------

WAYPOINTS = {   # a route through the corridors (cell centres), start to goal
    "trap-maze": [(1, 1), (7, 1), (7, 5)],
    "wall-task": [(4, 9), (6, 9), (9, 5)],
    "large-maze": [(2, 1), (2, 3), (1, 3), (1, 5), (6, 5), (6, 3), (8, 3), (8, 1), (9, 1)],
}


@pytest.mark.parametrize("name", TASK_NAMES)
def test_greedy_is_trapped_and_a_route_succeeds_in_time(tasks, name):
    env = tasks[name]
    route = WAYPOINTS[name]
    assert route[-1] == env.goal
    pad = 10
    wps = np.array([[env.goal] * pad, route + [env.goal] * (pad - len(route))], np.float32)   # row 0: greedy
    n_wps = jnp.asarray([1, len(route)])

    def run(key, wp, n):
        def body(carry, _):
            s, i = carry
            p, v = s.obs[:2], s.obs[2:]
            a = jnp.clip(3.0 * (wp[i] - p) - 0.6 * v, -1.0, 1.0)     # PD controller toward the current waypoint
            i = jnp.where((jnp.linalg.norm(wp[i] - p) < 0.4) & (i < n - 1), i + 1, i)
            s = env.step(s, a)
            return (s, i), (s.reward, s.info["success"], s.obs[:2])
        return jax.lax.scan(body, (env.reset(key), 0), None, length=env.episode_length)[1]

    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    rew, success, pos = jax.jit(jax.vmap(run))(keys, jnp.asarray(wps), n_wps)
    rew, success, pos = map(np.asarray, (rew, success, pos))
    assert not success[0].any(), "straight-line motion toward the goal should be trapped"
    first = int(np.argmax(success[1]))
    assert success[1].any() and first < 0.6 * env.episode_length, first
    assert rew[1].sum() > 1.5 * rew[0].sum()
    if name == "trap-maze":                       # stuck at the end of the top corridor, 1.6 from the goal
        np.testing.assert_allclose(pos[0, -1], [5.5 - R - maze.CONTACT_SKIN, env.goal[1]], atol=0.05)


def test_random_start_spreads_over_free_cells():
    env = make_task("large-maze", random_start=True)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 512))
    pos = np.asarray(s.obs[:, :2])
    assert distance_to_walls(env.boxes, pos).min() >= 0.3
    cells = {env.layout.cell_of(x, y) for x, y in pos}
    assert cells <= set(env.layout.free_cells()) and len(cells) > 0.9 * len(env.layout.free_cells())


# --- clear errors ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    (dict(foo=1), "unknown option 'foo'"),
    (dict(goal=(1, 1)), "unknown option 'goal'"),
    (dict(reward="dense"), "reward must be one of dense_exp, sparse"),
    (dict(episode_length=0), "episode_length must be an integer >= 1"),
    (dict(episode_length=10.5), "episode_length"),
    (dict(random_start="yes"), "random_start must be True or False"),
    (dict(terminate_on_success=1), "terminate_on_success must be True or False"),
])
def test_task_options_give_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_task("trap-maze", **kwargs)


@pytest.mark.parametrize("layout, kwargs, match", [
    ("#####\n#SXG#\n#####", {}, r"unknown cell 'X' at row 1, column 2"),
    ("#####\n#SOG#\n####", {}, "same length"),
    ("#####\n#SOGO\n#####", {}, "border must be walls"),
    ("######\n#SGOG#\n######", {}, "2 goal cells"),
    ("#####\n#SOO#\n#####", {}, "goal is not set"),
    ("#####\n#OOG#\n#####", {}, "start is not set"),
    ("", {}, "layout is empty"),
    (42, {}, "layout must be a string"),
    ("#####\n#SOG#\n#####", dict(start=(0.7, 1.0)), "start .* to a wall"),
    ("#####\n#SOG#\n#####", dict(goal=(2.0, 0.0)), "goal .* lies in a wall"),
    ("#####\n#SOG#\n#####", dict(goal=(2.0,)), "goal must be a pair"),
    ("#####\n#SOG#\n#####", dict(reward="exp"), "reward must be one of"),
    ("#####\n#SOG#\n#####", dict(name=""), "name must be"),
])
def test_layout_and_constructor_errors(layout, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PointMaze(layout, **kwargs)


# --- pictures -------------------------------------------------------------------------------------------------------

def test_visitation_heatmap_writes_png(tmp_path, tasks):
    pytest.importorskip("matplotlib")
    from jerl.plots.heatmap import draw_layout, visitation_heatmap
    env = tasks["trap-maze"]
    rng = np.random.default_rng(0)
    pos = np.concatenate([rng.normal(env.start, 0.2, (3, 100, 2)), np.full((3, 5, 2), np.nan)], axis=1)
    out = visitation_heatmap(pos, env, tmp_path / "sub" / "heat.png", title="test")
    data = Path(out).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) < 60_000
    out2 = visitation_heatmap(pos.reshape(-1, 2), maze.TRAP_MAZE, tmp_path / "flat.png")
    assert Path(out2).stat().st_size > 5_000
    with pytest.raises(ValueError, match="positions must have shape"):
        visitation_heatmap(np.zeros((10, 3)), env, tmp_path / "bad.png")

    from matplotlib.figure import Figure
    ax = Figure().add_subplot(1, 1, 1)
    assert draw_layout(maze.TRAP_MAZE, ax) is ax
    n_rows, n_cols = env.layout.shape
    wall_img = ax.images[0].get_array()
    # Row 0 of the string is the top of the picture; walls are opaque, free cells transparent.
    np.testing.assert_array_equal(wall_img[..., 3] > 0, env.layout.walls)
    assert ax.images[0].get_extent() == [-0.5, n_cols - 0.5, -0.5, n_rows - 0.5]


def test_docs_pictures_exist_and_are_small():
    img = Path(__file__).resolve().parents[1] / "docs" / "img"
    for name in (*TASK_NAMES, "trap-maze-greedy-heatmap"):
        path = img / f"{name}.png"
        assert path.exists() and 0 < path.stat().st_size < 60_000, path
