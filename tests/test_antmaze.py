"""Ant Maze on MJX: merged wall boxes, collision bits, walls that stop the torso (and nothing without them),
reward = -distance, the goal terminating the episode and a fall not (unless asked), reset/step under jit and
vmap."""
import json
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.antmaze import ANT_UMAZE, merged_boxes
from envs.maze import parse_layout

OPEN = """
#####
#OOG#
#OOO#
#OOS#
#####
"""


def test_merged_boxes_cover_every_wall_cell_once():
    walls = parse_layout(ANT_UMAZE).walls
    boxes = merged_boxes(walls)
    assert len(boxes) == 6
    cover = np.zeros(walls.shape, int)
    for r0, r1, c0, c1 in boxes:
        cover[r0:r1 + 1, c0:c1 + 1] += 1
    np.testing.assert_array_equal(cover, walls.astype(int))
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.random((7, 9)) < 0.4
        cover = np.zeros(w.shape, int)
        for r0, r1, c0, c1 in merged_boxes(w):
            assert w[r0:r1 + 1, c0:c1 + 1].all()
            cover[r0:r1 + 1, c0:c1 + 1] += 1
        np.testing.assert_array_equal(cover, w.astype(int))


def fly(env, state, y0, vy, steps):
    """Place the torso at (0, y0) and throw it toward +y (the feet's friction soon stops it); return the last
    state and the torso's y after each step (jitted, vmapped)."""
    d = state.inner
    qpos = d.qpos.at[..., 1].set(y0).at[..., 2].set(0.6)
    qvel = jnp.zeros_like(d.qvel).at[..., 1].set(vy)
    state = state.replace(inner=d.replace(qpos=qpos, qvel=qvel))
    step = jax.jit(jax.vmap(env.step))
    ys, s = [], state
    for _ in range(steps):
        s = step(s, jnp.zeros((state.obs.shape[0], env.spec.action_size)))
        ys.append(np.asarray(s.obs[:, 1]))
    return s, np.stack(ys)


@pytest.fixture(scope="module")
def maze():
    return envs.make("ant-maze")


def test_collision_bits_and_shapes(maze):
    root = ET.fromstring(maze.xml())
    geoms = {g.get("name"): g for g in root.iter("geom")}
    assert geoms["torso_geom"].get("contype") == "3"
    assert {m.get("gear") for m in root.iter("motor")} == {"30.0"} and len(list(root.iter("motor"))) == 8
    assert all(geoms[f"{n}_foot_geom"].get("contype") == "3" for n in ("left", "right", "third", "fourth"))
    walls = [g for n, g in geoms.items() if (n or "").startswith("wall_")]
    assert {g.get("size").split()[2] for g in walls} == {"1.0"}                  # half-heights: walls 2 m tall
    assert len(walls) == 6 and all(g.get("contype") == "0" and g.get("conaffinity") == "2" for g in walls)
    assert maze.spec.observation_shape == (29,) and maze.spec.action_size == 8
    np.testing.assert_allclose(maze.goal, [0.0, 8.0])


def test_walls_stop_the_torso_the_goal_ends_the_episode_and_reward_is_minus_distance(maze):
    s = jax.jit(jax.vmap(maze.reset))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert s.obs.shape == (2, 29)
    s, ys = fly(maze, s, 1.3, 12.0, 12)
    # the middle wall's lower face is at y = 2 (cells of 4 m, the start cell centred at the origin)
    assert ys.max() < 2.0 - 0.25 + 0.1, ys.max(axis=0)
    xy = np.asarray(s.obs[:, :2])
    np.testing.assert_allclose(np.asarray(s.reward), -np.linalg.norm(xy - [0.0, 8.0], axis=1), rtol=1e-5)
    # at the goal: terminated (not truncated) on the first step
    d = s.inner
    at_goal = s.replace(inner=d.replace(qpos=d.qpos.at[:, 0].set(0.0).at[:, 1].set(8.0).at[:, 2].set(0.6)))
    out = jax.jit(jax.vmap(maze.step))(at_goal, jnp.zeros((2, 8)))
    assert np.asarray(out.terminated).all() and not np.asarray(out.truncated).any()
    assert (np.asarray(out.info["reached"]) == 1.0).all()
    np.testing.assert_array_equal(out.info["success"], out.info["reached"])


def bang_bang(env, n=16, steps=200, hold=10):
    """Torso positions [steps, n, 3] of n ants playing random sign vectors, each held for ``hold`` steps."""
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(jax.vmap(env.step))
    rng = np.random.default_rng(0)
    out = []
    for t in range(steps):
        if t % hold == 0:
            a = jnp.asarray(np.sign(rng.standard_normal((n, env.spec.action_size))), jnp.float32)
        s = step(s, a)
        out.append(np.asarray(s.inner.qpos[:, :3]))
    return np.stack(out)


def test_the_ant_cannot_jump_the_walls_but_brax_locomotion_strength_could():
    """D4RL's ant has a fifth of Brax's torque (30, not 150) and D4RL's walls are 2 m tall. With Brax's gear
    the same bang-bang actions throw the torso above the walls and out of the maze (session 28: a 1M-frame
    EvoRainbow-Exp run spent 1% of its stored steps inside the middle wall and 4% in or beyond the outer ones)."""
    def outside_free_cells(xyz):
        x, y = xyz[..., 0], xyz[..., 1]
        inner = (x > -6) & (x < 2) & (y > 2) & (y < 6)          # the wall between start and goal rows
        outer = (x > 2) | (x < -10) | (y < -2) | (y > 10)
        return (inner | outer).mean()

    d4rl = bang_bang(envs.make("ant-maze"))
    assert d4rl[..., 2].max() < 1.8 and outside_free_cells(d4rl) == 0.0, d4rl[..., 2].max()   # 1.60 measured
    assert d4rl[..., 2].min() > 0.2                               # the torso rests on the floor, not under it
    # With Brax's gear the torso goes well above the 2 m walls (5.7 m measured on an Intel family 6 CPU, 3.6 m on an
    # AMD family 26), so it could clear them. Where it then lands is chaos: on that Intel 4.4% of the steps were
    # outside the free cells, on that AMD none within these 200 steps, so only the height is held to.
    brax = bang_bang(envs.make("ant-maze", gear=150.0))
    assert brax[..., 2].max() > 2.5, brax[..., 2].max()


@pytest.mark.parametrize("bad", [0, -30.0, float("inf"), float("nan"), "30", True, None, 10 ** 400, np.bool_(True)])
def test_a_bad_gear_is_refused_naming_the_field(bad):
    from envs.antmaze import AntMaze
    with pytest.raises(ValueError, match=r"gear must be a positive finite number"):
        AntMaze(gear=bad)


def test_a_numpy_gear_is_taken():
    root = ET.fromstring(envs.make("ant-maze", gear=np.float32(60)).xml())
    assert {m.get("gear") for m in root.iter("motor")} == {"60.0"}


def test_without_the_wall_the_same_throw_goes_through():
    env = envs.make("ant-maze", layout=OPEN)
    assert env.n_wall_boxes == 4
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 1))
    _, ys = fly(env, s, 1.3, 12.0, 12)
    assert ys.max() > 2.1


def test_a_fall_does_not_end_the_episode_unless_a_healthy_range_is_asked_for(maze):
    """With a cost every step, an episode that a fall ends costs less than one that goes on: a fall test would
    teach learners to fall (see envs/antmaze.py)."""
    s = jax.vmap(maze.reset)(jax.random.split(jax.random.PRNGKey(1), 2))
    d = s.inner
    # in free fall, the first well above the 2 m walls: one step (0.05 s) moves the torso by about 1-3 cm, so the first
    # member stays above 2.9 and the second below 2.5
    thrown = s.replace(inner=d.replace(qpos=d.qpos.at[:, 2].set(jnp.array([3.0, 2.0]))))
    out = jax.jit(jax.vmap(maze.step))(thrown, jnp.zeros((2, 8)))
    assert not np.asarray(out.terminated).any()
    z = np.asarray(out.obs[:, 2])
    assert z[0] > 2.9 and 1.5 < z[1] < 2.5, z
    strict = envs.make("ant-maze", healthy_z_range=(2.5, 2.9))       # both bounds of the test
    out = jax.jit(jax.vmap(strict.step))(thrown, jnp.zeros((2, 8)))
    assert np.asarray(out.terminated).all() and not np.asarray(out.truncated).any()


@pytest.mark.parametrize("bad", [(1.0, 0.5), (-0.1, 1.0), (0.2, float("nan")), (0.2, float("inf")), (0.2, 1.0, 2.0),
                                 2.0, "12", "0.2,2.0", (True, 2.0), (10 ** 400, 1.0)])
def test_a_bad_healthy_range_is_refused_naming_the_field(bad):
    from envs.antmaze import AntMaze
    with pytest.raises(ValueError, match=r"healthy_z_range must be None .* \(low, high\) with 0 <= low < high"):
        AntMaze(healthy_z_range=bad)


def test_a_run_of_the_old_ant_maze_is_not_resumed_on_the_new_one():
    """Ant Maze is at version 2 (D4RL's gear and walls): its runs record it, and a run folder made before (no
    version) is refused with the field named; tasks that never changed keep their records as before."""
    from jerl import presets
    from jerl.train import _check_same_run, run_record
    import envs.registry
    assert envs.registry.version("ant-maze") == 2 and envs.registry.version("trap-maze") == 1
    config, hp = presets.make("td3", "ant-maze")
    now = run_record(config, [hp], [0])
    assert now["task_version"] == 2
    old = {k: v for k, v in json.loads(json.dumps(now)).items() if k != "task_version"}
    with pytest.raises(ValueError, match=r"task_version was None in the saved run, now 2: the folder was made on "
                       r"version 1 of task 'ant-maze' .* start a new run folder"):
        _check_same_run(old, now)
    _check_same_run(json.loads(json.dumps(now)), now)
    maze_config, maze_hp = presets.make("td3", "trap-maze")
    assert "task_version" not in run_record(maze_config, [maze_hp], [0])
