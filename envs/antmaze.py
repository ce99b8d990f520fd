"""Ant Maze: Brax's ant (its MJCF, loaded from the installed brax package) walking through maze walls on MJX.

The ant starts in the lower right corridor of a U-maze and must reach the upper right corner, behind the wall
that separates them (the paper's Ant Maze: "the target point in the upper right corner"; its layout was not
released, so jerl's is D4RL's U-maze, mirrored so the goal is upper right, with D4RL's 4 m cells):

    #####
    #OOG#
    #O###
    #OOS#
    #####

Reward: minus the Euclidean distance from the torso to the goal, every step (deceptive: it pulls the ant into
the wall below the goal). Observation: the full qpos (torso x, y included, unlike the locomotion Ant) and qvel:
15 + 14 = 29 numbers. An episode terminates when the torso comes within ``goal_radius`` of the goal, so that
reaching it stops the cost. Leaving a height range (a fall or a jump) does not end it: D4RL's maze
environments never end an episode on a fall (their goal-reaching wrapper discards the Ant's own test), and with
a cost every step an episode that a fall ends costs less than one that goes on, so learners learn to fall.
Under the former default test (torso height outside (0.2, 2.0), the locomotion Ant's (0.2, 1.0) relaxed for
climbing the then 1 m walls), with the then ant (Brax's gear 150; see below), 16 random sign vectors held as actions (numpy seed 0) ended 5 of their 16 episodes within 300
steps, 4 of them within 18-53 steps at returns of about -140 to -420, where standing at the start scores about
-8000. In a 12k-frame CPU smoke run of td3-8-ant-maze with that test, TD3's greedy return went from -7908 to
-306 in its first 400 updates; without it, the same run's returns stayed at -7564 to -9031 (full episodes).
``healthy_z_range=(low, high)`` (through ``envs.make`` or ``Config.env_options``) turns the test back on.

``info["reached"]`` flags the goal; the paper counts a run successful when its score reaches -20000 on its own
layout and horizon, which jerl cannot reproduce, so use ``reached`` (or ``success_return`` on ``info``-less
analyses) and say which.

The ant's strength and the walls' height are D4RL's, not Brax's: D4RL's ant drives each joint with at most 30
units of torque (motors of ``ctrlrange`` +-30 and gear 1, reached from actions in [-1, 1] by its NormalizedBoxEnv),
which jerl writes as ``gear=30`` on actions in [-1, 1]; Brax's ant, written for forward running, has gear 150. Its
walls are ``maze_height`` 0.5 x ``maze_size_scaling`` 4 = 2 m tall. With Brax's gear, random bang-bang actions
throw the torso up to 6 m high (no fall test stops it here), over any wall: jerl's first 1M-frame EvoRainbow-Exp
run on the task (session 28, 1 m walls and gear 150) spent 1% of its population's stored steps inside the middle
wall and about 4% (1.4-5.4% by seed) in or beyond the outer ones. ``gear=150.0`` brings Brax's strength back (the
tests use it to show the jump); the walls stay 2 m tall and the torso on the floor, so it is not the old task.
Physics stay Brax's MJX settings (0.01 s x 5 substeps, Euler, Newton with 1 iteration), where D4RL steps
0.02 s x 5 with RK4: an env step here is 0.05 s of motion, not 0.1 s.

Walls are MuJoCo boxes on their own collision bit: walls have ``contype=0, conaffinity=2``, the torso and the
four feet ``contype=3`` (the floor bit 1 plus the wall bit), so only the torso and the feet test against walls,
and walls never against the floor. The torso also rests on the floor (in Brax's ant only the feet touch it, and
without a fall test a flipped torso sank below it). D4RL lets every geom of the ant touch walls and floor; the
legs' 12 capsules (hip, thigh and shin of each leg) are left out here: they would add 84 candidate pairs, which
MJX evaluates every step. Adjacent wall cells are merged into rectangles (``merged_boxes``: six boxes for the
U-maze) to keep the wall pairs few (5 x 6 = 30).
"""
from __future__ import annotations

import numbers
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env, EnvSpec
from envs.options import check_backend, check_episode_length
from envs.maze import parse_layout
from envs.registry import register

ANT_UMAZE = """
#####
#OOG#
#O###
#OOS#
#####
"""
CELL = 4.0            # metres per maze cell (D4RL's maze_size_scaling for the ant mazes)
WALL_HEIGHT = 2.0     # D4RL's maze_height 0.5 x maze_size_scaling 4
GEAR = 30.0           # D4RL's ant: motors of ctrlrange +-30 and gear 1, driven from [-1, 1] by NormalizedBoxEnv
FRAME_SKIP = 5        # Brax's ant: 5 MuJoCo steps of 0.01 s per env step
WALL_BIT, FLOOR_BIT = 2, 1


def merged_boxes(walls: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Wall cells merged into rectangles ``(row0, row1, col0, col1)`` (inclusive): runs along each row, then runs
    with the same columns in consecutive rows. Every wall cell is in exactly one rectangle."""
    runs = []
    for r, row in enumerate(walls):
        c = 0
        while c < len(row):
            if row[c]:
                c0 = c
                while c < len(row) and row[c]:
                    c += 1
                runs.append([r, r, c0, c - 1])
            else:
                c += 1
    merged: list[list[int]] = []
    for run in runs:
        for m in merged:
            if m[1] == run[0] - 1 and m[2:] == run[2:]:
                m[1] = run[0]
                break
        else:
            merged.append(run)
    return [tuple(m) for m in merged]


def _ant_xml() -> ET.ElementTree:
    from etils import epath
    return ET.parse(str(epath.resource_path("brax") / "envs/assets/ant.xml"))


class AntMaze(Env):
    """``inner`` is the ``mjx.Data``."""

    ends_at_goal = True       # reaching the goal's radius ends the episode (experiments/maze_heatmaps.py reads it)

    def __init__(self, layout: str = ANT_UMAZE, episode_length: int = 1000, backend: str = "mjx",
                 goal_radius: float = 1.0, healthy_z_range: tuple[float, float] | None = None,
                 reset_noise_scale: float = 0.1, cell: float = CELL, gear: float = GEAR):
        import mujoco
        from mujoco import mjx

        check_backend(backend, allowed=("mjx",))
        episode_length = check_episode_length(episode_length)
        self.layout = parse_layout(layout)
        if self.layout.start_cell is None or self.layout.goal_cell is None:
            raise ValueError("layout needs a start 'S' and a goal 'G' cell")
        if not (goal_radius > 0):
            raise ValueError(f"goal_radius must be > 0, got {goal_radius!r}")
        if healthy_z_range is not None:
            pair = isinstance(healthy_z_range, (tuple, list)) and len(healthy_z_range) == 2 and not any(
                isinstance(v, (bool, str, bytes)) for v in healthy_z_range)
            try:
                lo, hi = (float(v) for v in healthy_z_range) if pair else (float("nan"),) * 2
            except (TypeError, ValueError, OverflowError):
                lo = hi = float("nan")
            if not 0 <= lo < hi < float("inf"):
                raise ValueError("healthy_z_range must be None (a fall does not end the episode) or (low, high) "
                                 f"with 0 <= low < high, got {healthy_z_range!r}")
            healthy_z_range = (lo, hi)
        self.cell, self.goal_radius, self.healthy_z_range = float(cell), float(goal_radius), healthy_z_range
        self.reset_noise_scale = float(reset_noise_scale)
        try:
            g = float(gear) if isinstance(gear, numbers.Real) and not isinstance(gear, (bool, np.bool_)) else -1.0
        except OverflowError:
            g = -1.0
        if not 0 < g < float("inf"):
            raise ValueError(f"gear must be a positive finite number (torque per unit of action), got {gear!r}")
        self.gear = g
        (rs, cs), (rg, cg) = self.layout.start_cell, self.layout.goal_cell
        self.to_xy = lambda r, c: ((c - cs) * self.cell, (rs - r) * self.cell)   # the start cell is the origin
        self.goal = jnp.asarray(self.to_xy(rg, cg), jnp.float32)

        mj_model = mujoco.MjModel.from_xml_string(self.xml())
        mj_model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON      # Brax's MJX settings for its ant
        mj_model.opt.disableflags = mj_model.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        mj_model.opt.iterations, mj_model.opt.ls_iterations = 1, 4
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model)
        self._mjx = mjx
        self._init_q = jnp.asarray(self._init_qpos, jnp.float32)
        self.dt = mj_model.opt.timestep * FRAME_SKIP
        self.n_wall_boxes = len(self.boxes)
        self.spec = EnvSpec("ant-maze", (mj_model.nq + mj_model.nv,), mj_model.nu, episode_length)

    @property
    def boxes(self):
        return merged_boxes(self.layout.walls)

    def xml(self) -> str:
        tree = _ant_xml()
        root = tree.getroot()
        data = root.find(".//numeric[@name='init_qpos']").get("data")
        self._init_qpos = np.array([float(v) for v in data.split()])
        for geom in root.iter("geom"):
            name = geom.get("name", "")
            if name == "torso_geom" or name.endswith("foot_geom"):
                geom.set("contype", str(FLOOR_BIT | WALL_BIT))
        for motor in root.iter("motor"):
            motor.set("gear", repr(self.gear))
        world = root.find("worldbody")
        for i, (r0, r1, c0, c1) in enumerate(self.boxes):
            (x0, y0), (x1, y1) = self.to_xy(r1, c0), self.to_xy(r0, c1)      # lower left, upper right centres
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            hx, hy = (x1 - x0 + self.cell) / 2, (y1 - y0 + self.cell) / 2
            ET.SubElement(world, "geom", name=f"wall_{i}", type="box", pos=f"{cx} {cy} {WALL_HEIGHT / 2}",
                          size=f"{hx} {hy} {WALL_HEIGHT / 2}", contype="0", conaffinity=str(WALL_BIT),
                          rgba="0.7 0.5 0.3 1")
        return ET.tostring(root, encoding="unicode")

    # ---- jerl's Env ---------------------------------------------------------------------------------------
    def position(self, obs):
        """Torso (x, y) of observations [..., 29] (the visitation heatmaps' coordinates)."""
        return obs[..., :2]

    @property
    def position_extent(self) -> tuple[float, float, float, float]:
        rows, cols = self.layout.walls.shape
        (x0, y1), (x1, y0) = self.to_xy(0, 0), self.to_xy(rows - 1, cols - 1)
        h = self.cell / 2
        return x0 - h, x1 + h, y0 - h, y1 + h

    def _obs(self, d):
        return jnp.concatenate([d.qpos, d.qvel])

    def _info(self, d):
        dist = jnp.linalg.norm(d.qpos[:2] - self.goal)
        reached = (dist < self.goal_radius).astype(jnp.float32)
        # "success" is the key jerl's rollouts and test metrics read on every goal-reaching task.
        return {"x_position": d.qpos[0], "y_position": d.qpos[1], "distance": dist, "reached": reached,
                "success": reached}

    def _reset(self, key):
        kq, kv = jax.random.split(key)
        s = self.reset_noise_scale
        qpos = self._init_q + jax.random.uniform(kq, (self.model.nq,), minval=-s, maxval=s)
        qvel = s * jax.random.normal(kv, (self.model.nv,))
        d = self._mjx.forward(self.model, self._data0.replace(qpos=qpos, qvel=qvel))
        return d, self._obs(d), self._info(d)

    def _step(self, d, action):
        d = jax.lax.scan(lambda d, _: (self._mjx.step(self.model, d), None), d.replace(ctrl=action), None,
                         FRAME_SKIP)[0]
        info = self._info(d)
        terminated = info["reached"] > 0
        if self.healthy_z_range is not None:
            z = d.qpos[2]
            terminated = terminated | (z < self.healthy_z_range[0]) | (z > self.healthy_z_range[1])
        return d, self._obs(d), -info["distance"], terminated, info


# Version 2 (2026-12-23, session 28): D4RL's gear 30 and 2 m walls, the torso on the floor (version 1: Brax's gear
# 150, 1 m walls; its ant jumped the walls).
@register("ant-maze", version=2)
def _ant_maze(**options) -> Env:
    return AntMaze(**options)
