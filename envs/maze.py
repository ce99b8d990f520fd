"""Point-mass mazes (the paper's Trap Maze, Wall Task and Large Maze) in pure JAX, with D4RL maze2d dynamics.

Layouts are data: a maze is a string with one line per row, ``#`` a wall cell, ``O`` a free cell, ``S`` the
start cell and ``G`` the goal cell (both free).  A new maze is a new string, not new code::

    PointMaze(\"\"\"
        #####
        #SOG#
        #####\"\"\", reward="dense_exp", episode_length=100)

Coordinates.  Every cell is a unit square centred on integer coordinates: the cell in row ``r`` (counted from the
top line) and column ``c`` has its centre at ``x = c``, ``y = n_rows - 1 - r``.  So ``x`` points right and ``y``
points up, and a picture of the maze (``jerl.plots.heatmap.draw_layout``) looks like its string.

The physics is D4RL's maze2d MJCF (``d4rl/pointmaze/maze_model.py``): a sphere of radius 0.1 and density 1000
(mass ``m = 1000 * 4/3 * pi * 0.1**3 = 4.18879``) on two slide joints with damping ``b = 1``, two motors of gear
100 whose controls are clipped to [-1, 1], zero gravity, ``timestep h = 0.01``, MuJoCo's ``Euler`` integrator,
one physics step per env step.  Before every step the velocity is clipped to [-5, 5] (D4RL's ``clip_velocity``,
which runs before ``do_simulation``; the velocity returned after a step can therefore exceed 5 by one step's
change, at most about 0.24).  See ``PointMaze`` for the equations and ``docs/mazes.md`` for the differences from
D4RL.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env, EnvSpec
from envs.options import check_episode_length
from envs.registry import register

# --- D4RL maze2d constants (MJCF of d4rl/pointmaze/maze_model.py) ------------------------------------------------
TIMESTEP = 0.01                                     # <option timestep="0.01" integrator="Euler" gravity="0 0 0">
BALL_RADIUS = 0.1                                   # particle_geom: sphere, size 0.1
DENSITY = 1000.0                                    # <default><geom density="1000">
MASS = DENSITY * 4.0 / 3.0 * math.pi * BALL_RADIUS ** 3   # = 4.18879..., what MuJoCo's inertiafromgeom computes
DAMPING = 1.0                                       # <default><joint damping="1">
GEAR = 100.0                                        # <motor gear="100" ctrlrange="-1 1" ctrllimited="true">
MAX_SPEED = 5.0                                     # MazeEnv.clip_velocity: qvel clipped to [-5, 5]
RESET_POS_NOISE = 0.1                               # reset: qpos = location + U(-0.1, 0.1)
RESET_VEL_NOISE = 0.1                               # reset: qvel = 0.1 * N(0, 1)
GOAL_RADIUS = 0.5                                   # sparse reward / success: distance <= 0.5
CONTACT_SKIN = 1e-4                                 # gap jerl leaves between the ball and a wall it is stopped by

REWARD_KINDS = ("dense_exp", "sparse")

WALL, FREE, START, GOAL = "#", "O", "S", "G"
_CELL_CHARS = (WALL, FREE, START, GOAL)


# --- layouts ------------------------------------------------------------------------------------------------------

# Trap Maze (the paper's Figure 4: from the top-left corner to the top-right corner).  The reward exp(-|p - g|)
# pulls straight right along the top corridor, which ends against the wall in column 6, 1.6 from the goal: the
# strongest trap.  The only way to the goal goes DOWN the left column, away from the goal (the reward falls from
# exp(-6) to exp(-7.2)), along the bottom row and up the right column.  The branch in row 3 is a second dead end
# that points at the goal and ends 2.6 from it, so an agent that has learned to go down is pulled into it.
TRAP_MAZE = """
#########
#SOOOO#G#
#O#####O#
#OOOOO#O#
#O#####O#
#OOOOOOO#
#########
"""

# Wall Task: an open room with a wall between the start and the goal.  Straight-line motion hits the middle of the
# wall 4.6 from the goal and stays there: moving along the wall, toward either gap, first takes the ball farther
# from the goal (the corner of a gap is 5.4 from it), so the foot of the wall is a local optimum.
WALL_TASK = """
###########
#OOOOOOOOO#
#OOOO#OOOO#
#OOOO#OOOO#
#OOOO#OOOO#
#SOOO#OOOG#
#OOOO#OOOO#
#OOOO#OOOO#
#OOOO#OOOO#
#OOOOOOOOO#
###########
"""

# D4RL's LARGE_MAZE, wall for wall, with its goal cell.  D4RL has no start mark (maze2d-large resets uniformly over
# the free cells); jerl starts in the bottom-left cell, the free cell farthest from the goal along the corridors
# (18 cells), whose straight line to the goal runs into the wall next to it.
LARGE_MAZE = """
############
#OOOO#OOOOO#
#O##O#O#O#O#
#OOOOOO#OOO#
#O####O###O#
#OO#O#OOOOO#
##O#O#O#O###
#SO#OOO#OGO#
############
"""

LAYOUTS = {"trap-maze": TRAP_MAZE, "wall-task": WALL_TASK, "large-maze": LARGE_MAZE}


@dataclasses.dataclass(frozen=True, eq=False)
class MazeLayout:
    """A parsed layout: ``walls[r, c]`` is True for a wall cell (row ``r`` from the top, column ``c``)."""
    text: str
    walls: np.ndarray                  # bool [n_rows, n_cols]
    start_cell: tuple[int, int] | None  # (row, col) of 'S', if marked
    goal_cell: tuple[int, int] | None   # (row, col) of 'G', if marked

    @property
    def shape(self) -> tuple[int, int]:
        return self.walls.shape

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        return float(col), float(self.walls.shape[0] - 1 - row)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        return int(self.walls.shape[0] - 1 - round(y)), int(round(x))

    @property
    def start(self) -> tuple[float, float] | None:
        return None if self.start_cell is None else self.cell_center(*self.start_cell)

    @property
    def goal(self) -> tuple[float, float] | None:
        return None if self.goal_cell is None else self.cell_center(*self.goal_cell)

    def free_cells(self) -> list[tuple[int, int]]:
        return [(int(r), int(c)) for r, c in zip(*np.nonzero(~self.walls))]

    def wall_boxes(self) -> np.ndarray:
        """``[K, 4]`` float64 rows ``(x_lo, x_hi, y_lo, y_hi)`` of the wall cells that touch a free cell (8-neighbours);
        walls buried inside a block of walls can never be reached, so the physics skips them."""
        w = self.walls
        padded = np.pad(~w, 1, constant_values=False)
        touches_free = np.zeros_like(w)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                touches_free |= padded[1 + dr:1 + dr + w.shape[0], 1 + dc:1 + dc + w.shape[1]]
        rows, cols = np.nonzero(w & touches_free)
        x = cols.astype(np.float64)
        y = (w.shape[0] - 1 - rows).astype(np.float64)
        return np.stack([x - 0.5, x + 0.5, y - 0.5, y + 0.5], axis=1)


def parse_layout(text: str) -> MazeLayout:
    """Parse a layout string: lines of ``#``/``O``/``S``/``G`` (D4RL's ``\\\\`` row separator is accepted too).

    Leading/trailing blank lines and indentation are ignored; every row must have the same length, the border must
    be walls (the ball must not leave the grid), and there is at most one ``S`` and one ``G``."""
    if isinstance(text, MazeLayout):
        return text
    if not isinstance(text, str):
        raise ValueError(f"layout must be a string of '#', 'O', 'S', 'G' rows, got {type(text).__name__}")
    rows = [line.strip() for line in text.replace("\\", "\n").splitlines()]
    rows = [line for line in rows if line]
    if not rows:
        raise ValueError("layout is empty: it needs rows of '#' (wall), 'O' (free), 'S' (start), 'G' (goal)")
    width = len(rows[0])
    for r, line in enumerate(rows):
        if len(line) != width:
            raise ValueError(f"layout rows must all have the same length: row 0 has {width}, row {r} has {len(line)}")
        for c, ch in enumerate(line):
            if ch not in _CELL_CHARS:
                raise ValueError(f"layout has unknown cell {ch!r} at row {r}, column {c}: "
                                 f"cells must be '#' (wall), 'O' (free), 'S' (start) or 'G' (goal)")
    grid = np.array([list(line) for line in rows])
    walls = grid == WALL
    if not (walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()):
        raise ValueError("layout border must be walls ('#') all round, so the ball cannot leave the maze")
    marks = {}
    for mark, what in ((START, "start"), (GOAL, "goal")):
        where = list(zip(*np.nonzero(grid == mark)))
        if len(where) > 1:
            raise ValueError(f"layout has {len(where)} {what} cells {mark!r}; at most one is allowed")
        marks[mark] = (int(where[0][0]), int(where[0][1])) if where else None
    return MazeLayout(text=text, walls=walls, start_cell=marks[START], goal_cell=marks[GOAL])


def shortest_path(layout, start_cell, goal_cell) -> list[tuple[int, int]]:
    """Cells (row, col) of a shortest 4-connected path through free cells, both ends included (BFS)."""
    layout = parse_layout(layout)
    free = ~layout.walls
    prev = {tuple(start_cell): None}
    queue = deque([tuple(start_cell)])
    while queue:
        cell = queue.popleft()
        if cell == tuple(goal_cell):
            path = []
            while cell is not None:
                path.append(cell)
                cell = prev[cell]
            return path[::-1]
        r, c = cell
        for nxt in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if free[nxt] and nxt not in prev:
                prev[nxt] = cell
                queue.append(nxt)
    raise ValueError(f"no path from cell {tuple(start_cell)} to cell {tuple(goal_cell)}")


def distance_to_walls(boxes: np.ndarray, points) -> np.ndarray:
    """Euclidean distance from each point ``[..., 2]`` to the nearest wall box (0 inside a wall), in float64."""
    p = np.asarray(points, np.float64)[..., None, :]
    dx = np.maximum(np.maximum(boxes[:, 0] - p[..., 0], p[..., 0] - boxes[:, 1]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 2] - p[..., 1], p[..., 1] - boxes[:, 3]), 0.0)
    return np.sqrt(dx ** 2 + dy ** 2).min(axis=-1)


# --- option checks --------------------------------------------------------------------------------------------------

def check_reward(reward) -> str:
    if reward not in REWARD_KINDS:
        raise ValueError(f"reward must be one of {', '.join(REWARD_KINDS)}, got {reward!r}")
    return reward


def check_bool(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_point(name: str, value) -> tuple[float, float]:
    ok = (isinstance(value, (tuple, list, np.ndarray)) and len(value) == 2
          and all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in value))
    if not ok:
        raise ValueError(f"{name} must be a pair of finite numbers (x, y), got {value!r}")
    return float(value[0]), float(value[1])


# --- the env --------------------------------------------------------------------------------------------------------

class PointMaze(Env):
    """D4RL maze2d's point mass in a maze given as a layout string.

    Observation ``[x, y, vx, vy]`` (float32; ``inner`` is the same vector).  Action ``[ax, ay]`` in [-1, 1]
    (clipped).  ``info``: ``x``, ``y``, ``distance`` (to the goal) and ``success`` (1.0 when the ball is within 0.5
    of the goal), float32.
    Reward after each step, on the new position ``p`` (as D4RL): ``dense_exp``: ``exp(-|p - goal|)``;
    ``sparse``: 1 if ``|p - goal| <= 0.5`` else 0.  The episode never terminates (D4RL's ``done`` is always False)
    unless ``terminate_on_success``; the time limit truncates it.

    One step, exactly MuJoCo's Euler integrator on this model (checked against MuJoCo in ``tests/test_mazes.py``).
    MuJoCo's Euler treats joint damping implicitly: it solves ``(M + h B) qacc = f_ctrl - B v`` and then
    integrates semi-implicitly, velocity first and position with the new velocity.  With ``M = m I`` and
    ``B = b I`` (the mass matrix of a body on two orthogonal slide joints) this is, per axis::

        v   = clip(v, -5, 5)                       # D4RL's clip_velocity, before the physics step
        u   = 100 * clip(a, -1, 1)                 # motor force
        v'  = (m v + h u) / (m + h b)              # = v + h (u - b v) / (m + h b)
        p'  = p + h v'                             # semi-implicit: the new velocity moves the ball

    Walls replace MuJoCo's soft contacts by an exact hard constraint: the displacement ``h v'`` is resolved against
    the wall squares first along x (at the old y), then along y (at the new x).  Along each axis the ball moves
    until its circle would touch a wall square (computed exactly, corners included, as a sweep over EVERY reachable
    wall cell, so no displacement can tunnel through a wall), stops ``CONTACT_SKIN`` (1e-4) short of it, and the
    velocity component along that axis is set to 0 (a perfectly inelastic, frictionless contact, like MuJoCo's
    condim-1 contact without its softness).  A ball touching a wall is never stuck: only motion INTO the wall is
    blocked, motion along it or away from it is free.
    """

    success_radius = GOAL_RADIUS     # info["success"] within this distance (experiments/maze_heatmaps.py reads it)

    @property
    def ends_at_goal(self) -> bool:
        """Whether entering the success radius ends the episode (experiments/maze_heatmaps.py reads it)."""
        return bool(self.terminate_on_success)

    def __init__(self, layout, reward: str = "dense_exp", episode_length: int = 800, start=None, goal=None,
                 random_start: bool = False, terminate_on_success: bool = False, name: str = "point-maze"):
        self.layout = parse_layout(layout)
        self.reward_kind = check_reward(reward)
        self.random_start = check_bool("random_start", random_start)
        self.terminate_on_success = check_bool("terminate_on_success", terminate_on_success)
        if not isinstance(name, str) or not name:
            raise ValueError(f"name must be a non-empty string, got {name!r}")
        self.spec = EnvSpec(name, (4,), 2, check_episode_length(episode_length))
        self.boxes = self.layout.wall_boxes()

        if goal is None:
            if self.layout.goal is None:
                raise ValueError("goal is not set: mark a 'G' cell in the layout or pass goal=(x, y)")
            goal = self.layout.goal
        self.goal = _check_point("goal", goal)
        if distance_to_walls(self.boxes, self.goal) <= 0.0 or self._outside(self.goal):
            raise ValueError(f"goal {self.goal} lies in a wall")

        if start is None:
            if self.layout.start is None and not self.random_start:
                raise ValueError("start is not set: mark an 'S' cell in the layout, pass start=(x, y) "
                                 "or random_start=True")
            start = self.layout.start
        self.start = None if start is None else _check_point("start", start)
        # The reset noise moves the start up to 0.1 along each axis; the ball must still be clear of every wall.
        clearance = BALL_RADIUS + RESET_POS_NOISE * math.sqrt(2.0) + CONTACT_SKIN
        if self.start is not None and (self._outside(self.start)
                                       or distance_to_walls(self.boxes, self.start) < clearance):
            raise ValueError(f"start {self.start} is closer than {clearance:.3f} (ball radius + reset noise) "
                             f"to a wall")
        # D4RL's maze2d resets uniformly over the free cells (its 'empty and goal locations').
        self._reset_cells = np.array([self.layout.cell_center(r, c) for r, c in self.layout.free_cells()],
                                     np.float32)

    def _outside(self, p) -> bool:
        n_rows, n_cols = self.layout.shape
        return not (-0.5 < p[0] < n_cols - 0.5 and -0.5 < p[1] < n_rows - 0.5)

    # -- physics --

    @staticmethod
    def _sweep(p_along, p_across, d, lo_along, hi_along, lo_across, hi_across):
        """Move coordinate ``p_along`` by ``d`` at fixed ``p_across``; return (new coordinate, blocked)."""
        r = BALL_RADIUS
        gap = jnp.maximum(jnp.maximum(lo_across - p_across, p_across - hi_across), 0.0)
        near = gap < r                                      # boxes the circle can hit moving along this axis
        half = jnp.sqrt(jnp.maximum(r * r - gap * gap, 0.0))  # the circle overlaps a box iff along-distance < half
        mid = 0.5 * (lo_along + hi_along)
        stop_up = jnp.min(jnp.where(near & (mid > p_along), lo_along - half - CONTACT_SKIN, jnp.inf))
        stop_down = jnp.max(jnp.where(near & (mid < p_along), hi_along + half + CONTACT_SKIN, -jnp.inf))
        target = p_along + d
        # Never move backward: a ball that (through rounding) already sits past a stop just stays put.
        up = jnp.maximum(jnp.minimum(target, stop_up), p_along)
        down = jnp.minimum(jnp.maximum(target, stop_down), p_along)
        new = jnp.where(d > 0, up, jnp.where(d < 0, down, p_along))
        blocked = jnp.where(d > 0, target > stop_up, jnp.where(d < 0, target < stop_down, False))
        return new, blocked

    def move(self, pos, disp):
        """Resolve a displacement against the walls: x first, then y.  Returns (new position, blocked [2] bool)."""
        b = jnp.asarray(self.boxes, jnp.float32)
        x, bx = self._sweep(pos[0], pos[1], disp[0], b[:, 0], b[:, 1], b[:, 2], b[:, 3])
        y, by = self._sweep(pos[1], x, disp[1], b[:, 2], b[:, 3], b[:, 0], b[:, 1])
        return jnp.stack([x, y]), jnp.stack([bx, by])

    def physics_step(self, inner, action):
        """One D4RL step on ``inner = [x, y, vx, vy]`` with an already clipped action."""
        pos, vel = inner[:2], inner[2:]
        vel = jnp.clip(vel, -MAX_SPEED, MAX_SPEED)
        force = GEAR * jnp.clip(action, -1.0, 1.0)
        vel = (MASS * vel + TIMESTEP * force) / (MASS + TIMESTEP * DAMPING)
        pos, blocked = self.move(pos, TIMESTEP * vel)
        vel = jnp.where(blocked, 0.0, vel)
        return jnp.concatenate([pos, vel])

    # -- where the agent is, for visitation maps (jerl.algorithm's ``visit_bins``) --

    def position(self, obs):
        """(x, y) from an observation [..., 4]."""
        return obs[..., :2]

    @property
    def position_extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1): the maze's bounding box, cell edges included."""
        n_rows, n_cols = self.layout.shape
        return (-0.5, n_cols - 0.5, -0.5, n_rows - 0.5)

    # -- protocol --

    def _info(self, pos):
        dist = jnp.linalg.norm(pos - jnp.asarray(self.goal, jnp.float32))
        success = dist <= GOAL_RADIUS
        return dist, {"x": pos[0], "y": pos[1], "distance": dist, "success": success.astype(jnp.float32)}

    def _reset(self, key):
        k_cell, k_pos, k_vel = jax.random.split(key, 3)
        if self.random_start:
            cells = jnp.asarray(self._reset_cells)
            base = cells[jax.random.randint(k_cell, (), 0, cells.shape[0])]
        else:
            base = jnp.asarray(self.start, jnp.float32)
        pos = base + jax.random.uniform(k_pos, (2,), jnp.float32, -RESET_POS_NOISE, RESET_POS_NOISE)
        vel = RESET_VEL_NOISE * jax.random.normal(k_vel, (2,), jnp.float32)
        inner = jnp.concatenate([pos, vel]).astype(jnp.float32)
        return inner, inner, self._info(pos)[1]

    def _step(self, inner, action):
        inner = self.physics_step(inner, action)
        dist, info = self._info(inner[:2])
        if self.reward_kind == "sparse":
            reward = (dist <= GOAL_RADIUS).astype(jnp.float32)
        else:
            reward = jnp.exp(-dist)
        terminated = jnp.logical_and(self.terminate_on_success, dist <= GOAL_RADIUS)
        return inner, inner, reward, terminated, info


# --- registered tasks ---------------------------------------------------------------------------------------------

# name -> (layout, reward kind, default episode length); the reasons for the lengths are in docs/mazes.md.
TASKS = {
    "trap-maze": (TRAP_MAZE, "dense_exp", 600),
    "wall-task": (WALL_TASK, "dense_exp", 400),
    "large-maze": (LARGE_MAZE, "sparse", 800),
}
TASK_OPTIONS = ("episode_length", "reward", "random_start", "terminate_on_success")


def make_task(name: str, **options) -> PointMaze:
    if name not in TASKS:
        raise ValueError(f"unknown maze task {name!r}: must be one of {', '.join(TASKS)}")
    unknown = sorted(set(options) - set(TASK_OPTIONS))
    if unknown:
        raise ValueError(f"unknown option {unknown[0]!r} for env {name!r}: options are {', '.join(TASK_OPTIONS)}")
    layout, reward, episode_length = TASKS[name]
    kwargs = dict(reward=reward, episode_length=episode_length)
    kwargs.update(options)
    return PointMaze(layout, name=name, **kwargs)


def _task_factory(name: str):
    def factory(**options) -> Env:
        return make_task(name, **options)
    return factory


for _name in TASKS:
    register(_name)(_task_factory(_name))
