"""Meta-World (v3) tasks on MuJoCo MJX: a first port (issue 7), with only ``push-back`` so far.

Meta-World's tasks are a Sawyer arm driven by a mocap body welded to its hand: an action ``(dx, dy, dz, grip)``
moves the mocap target by ``action[:3] * action_scale`` (clipped to the task's hand box) and sets the two finger
position actuators to ``(grip, -grip)``; one env step is 5 MuJoCo steps of 2.5 ms; episodes are 500 steps and
never terminate. This module reads the task XMLs (and their meshes and textures) from the installed ``metaworld``
package, without importing it (``importlib.util.find_spec``), and reimplements the rest in JAX:

- the model: Meta-World's own XML, with its weld rewritten the way ``SawyerMocapBase.reset_mocap_welds`` does,
  and every contact switched off except those of the task's object with the few geoms it touches (for push-back
  the block with the table, the two finger pads, the two claws and the four retaining walls: 9 box-box pairs,
  36 MJX contact slots instead of 180). The Sawyer's other colliders never touch the block in push-back (its
  gripper-base mesh stays more than 4 cm above the table top, since the mocap keeps the hand at z >= 0.05).
  MJX's box-box collider keeps only penetrating points, so the fingers' 1 mm contact margin would never act:
  those boxes are inflated by their margin instead (``_inflate_margins``); without that the fingers land on the
  block differently and Meta-World's scripted policy solves 5 of 10 episodes instead of 10 of 10;
- reset: the hand's 50-step move to ``hand_init_pos`` always starts from ``mj_resetData``, so it is run once,
  on MJX, when the env is built (about 15 s of compiling; ``hand_reset="c"`` uses MuJoCo's C engine instead);
  each episode then samples Meta-World's random vector (object x-y and goal x-y, re-drawn while they are closer
  than 0.15) and places the block;
- the observation (39): hand position, gripper opening, object position and scipy-ordered (x, y, z, w) quaternion
  padded to 14, the same 18 numbers of the previous step, and the goal (zeros with ``goal_observable=False``),
  clipped as Meta-World clips it;
- the reward (Meta-World's "v2" reward of ``SawyerPushBackEnvV3.compute_reward``) and ``info["success"]``
  (object within 0.07 of the goal), in jnp, float32.

On a CPU, run with ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``: with jaxlib 0.10.2's CPU fusion emitters
one step of this model takes about 0.4 s instead of 2-4 ms (even ``mjx.kinematics`` alone takes 0.35 s).

One Meta-World quirk is kept on purpose: ``SawyerXYZEnv.__init__`` stores ``init_left_pad``/``init_right_pad`` as
views of ``data.xpos``, so the "initial" pad positions of the caging reward are in fact the current ones; this
port uses the current pad positions too, which is what Meta-World computes.

Not reproduced: ``info["grasp_success"]`` (it needs the contact forces between both pads and the block), and the
"v1" reward. Requires ``metaworld`` (3.1.1; it pins mujoco 3.3.0, so install it with ``--no-deps`` beside
mujoco-mjx) at construction time only; importing this module does not need it.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import Env, EnvSpec
from envs.classic import check_episode_length
from envs.registry import register

FRAME_SKIP = 5
ACTION_SCALE = 1.0 / 100
MOCAP_QUAT = (1.0, 0.0, 1.0, 0.0)            # set every step by SawyerXYZEnv.set_xyz_action (MJX normalises it)
WELD_DATA = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0)   # SawyerMocapBase.reset_mocap_welds
HAND_SPACE = ((-0.525, 0.348, -0.0525), (0.525, 1.025, 0.7))           # SawyerXYZEnv._HAND_SPACE (obs clipping)
OBS_OBJ_MAX_LEN = 14
OBJ_BIT, PARTNER_BIT = 1, 1


def metaworld_asset_dir() -> Path:
    """The ``assets`` folder of the installed metaworld package (found without importing metaworld)."""
    spec = importlib.util.find_spec("metaworld")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the Meta-World tasks need the metaworld package: pip install --no-deps metaworld==3.1.1 "
                          "(it pins mujoco==3.3.0; mujoco-mjx needs a newer mujoco, which works for the XMLs)")
    return Path(list(spec.submodule_search_locations)[0]) / "assets"


# ---- Meta-World's reward_utils, in jnp ------------------------------------------------------------------------
def tolerance_long_tail(x, lower, upper, margin, value_at_margin=0.1):
    """``reward_utils.tolerance(x, bounds=(lower, upper), margin=margin, sigmoid="long_tail")``."""
    in_bounds = (lower <= x) & (x <= upper)
    safe_margin = jnp.where(margin == 0, 1.0, margin)
    d = jnp.where(x < lower, lower - x, x - upper) / safe_margin
    scale = np.sqrt(1.0 / value_at_margin - 1.0)
    outside = jnp.where(margin == 0, 0.0, 1.0 / ((d * scale) ** 2 + 1.0))
    return jnp.where(in_bounds, 1.0, outside)


def hamacher_product(a, b):
    den = a + b - a * b
    return jnp.where(den > 0, a * b / jnp.where(den > 0, den, 1.0), 0.0)


def quat_from_matrix_xyzw(mat):
    """scipy's ``Rotation.from_matrix(mat).as_quat()`` (x, y, z, w; the same branch and so the same sign)."""
    tr = mat[0, 0] + mat[1, 1] + mat[2, 2]
    choice = jnp.argmax(jnp.stack([mat[0, 0], mat[1, 1], mat[2, 2], tr]))
    q0 = jnp.stack([1 - tr + 2 * mat[0, 0], mat[1, 0] + mat[0, 1], mat[2, 0] + mat[0, 2], mat[2, 1] - mat[1, 2]])
    q1 = jnp.stack([mat[1, 0] + mat[0, 1], 1 - tr + 2 * mat[1, 1], mat[2, 1] + mat[1, 2], mat[0, 2] - mat[2, 0]])
    q2 = jnp.stack([mat[2, 0] + mat[0, 2], mat[2, 1] + mat[1, 2], 1 - tr + 2 * mat[2, 2], mat[1, 0] - mat[0, 1]])
    q3 = jnp.stack([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1], 1 + tr])
    q = jnp.stack([q0, q1, q2, q3])[choice]
    return q / jnp.linalg.norm(q)


@struct.dataclass
class MetaWorldState:
    data: object             # mjx.Data
    prev_obs: jax.Array      # (18,) the previous step's hand/gripper/object block (frame stacking)
    obj_init_pos: jax.Array  # (3,)
    target_pos: jax.Array    # (3,)


class SawyerMJX(Env):
    """What every Meta-World task shares: the model, mocap control, the observation. Subclasses give the XML, the
    object geoms and their contact partners, the reset randomisation and the reward."""

    xml: str
    name: str
    hand_low: tuple
    hand_high: tuple
    hand_init_pos: tuple
    object_geoms: tuple = ()       # geoms that keep their contacts ...
    partner_geoms: tuple = ()      # ... with these (named geoms, or ``body:NAME`` for a body's unnamed geoms)
    goal_low: tuple
    goal_high: tuple

    def __init__(self, episode_length: int = 500, goal_observable: bool = True, solver_iterations: int | None = None,
                 ls_iterations: int | None = None, hand_reset: str = "mjx"):
        import mujoco
        from mujoco import mjx

        self._mujoco, self._mjx = mujoco, mjx
        episode_length = check_episode_length(episode_length)
        self.goal_observable = bool(goal_observable)
        if hand_reset not in ("mjx", "c"):
            raise ValueError(f"hand_reset must be 'mjx' or 'c', got {hand_reset!r}")
        path = metaworld_asset_dir() / self.xml
        # Meta-World's XML with its weld patched, the contact filter and optional solver settings.
        mj_model = mujoco.MjModel.from_xml_path(str(path))
        self._patch_welds(mj_model)
        self._filter_contacts(mj_model)
        if solver_iterations is not None:
            mj_model.opt.iterations = int(solver_iterations)
        if ls_iterations is not None:
            mj_model.opt.ls_iterations = int(ls_iterations)
        self.mj_model = mj_model
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model)
        if hand_reset == "mjx":
            self._reset_state = self._hand_reset_mjx()
        else:   # MuJoCo's C engine on Meta-World's unfiltered model: fast to build, but MuJoCo >= 4 moves the arm
            ref = mujoco.MjModel.from_xml_path(str(path))   # differently from Meta-World's pinned 3.3.0 (see notes)
            self._patch_welds(ref)
            self._reset_state = self._hand_reset(ref)
        ids = lambda kind, names: np.array([mujoco.mj_name2id(mj_model, kind, n) for n in names])
        B, G, S = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE
        self._hand, self._rclaw, self._lclaw, self._rpad, self._lpad = ids(
            B, ["hand", "rightclaw", "leftclaw", "rightpad", "leftpad"])
        self._ree, self._lee = ids(S, ["rightEndEffector", "leftEndEffector"])
        self._obj_geom = int(ids(G, ["objGeom"])[0])
        lo = np.concatenate([HAND_SPACE[0], [-1.0], np.full(OBS_OBJ_MAX_LEN, -np.inf)])
        hi = np.concatenate([HAND_SPACE[1], [1.0], np.full(OBS_OBJ_MAX_LEN, np.inf)])
        glo, ghi = (self.goal_low, self.goal_high) if self.goal_observable else ((0.0,) * 3, (0.0,) * 3)
        self._obs_low = jnp.asarray(np.concatenate([lo, lo, glo]), jnp.float32)
        self._obs_high = jnp.asarray(np.concatenate([hi, hi, ghi]), jnp.float32)
        self._mocap_low = jnp.asarray(self.hand_low, jnp.float32)
        self._mocap_high = jnp.asarray(self.hand_high, jnp.float32)
        self.spec = EnvSpec(self.name, (39,), 4, episode_length)

    # ---- model ------------------------------------------------------------------------------------------------
    def _patch_welds(self, m):
        for i in range(m.neq):
            if m.eq_type[i] == self._mujoco.mjtEq.mjEQ_WELD:
                m.eq_data[i, :len(WELD_DATA)] = WELD_DATA   # MuJoCo >= 3.4 has 12 eq_data fields, Meta-World sets 11

    def _geom_ids(self, m, names):
        mujoco, out = self._mujoco, []
        for n in names:
            if n.startswith("body:"):
                b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n[5:])
                out += [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and (m.geom_contype[g] or m.geom_conaffinity[g])]
            else:
                g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
                if g < 0:
                    raise ValueError(f"{self.name}: no geom {n!r} in {self.xml}")
                out.append(g)
        return out

    def _filter_contacts(self, m):
        """Only object-partner pairs stay candidates: objects collide on OBJ_BIT, partners accept it, and nothing
        else has a bit (MJX evaluates every candidate pair every step)."""
        obj, partners = self._geom_ids(m, self.object_geoms), self._geom_ids(m, self.partner_geoms)
        m.geom_contype[:] = 0
        m.geom_conaffinity[:] = 0
        m.geom_contype[obj] = OBJ_BIT
        m.geom_conaffinity[partners] = PARTNER_BIT
        self._inflate_margins(m, obj + partners)

    def _inflate_margins(self, m, geoms):
        """MJX's box-box (face clipping) keeps only penetrating points, so a contact margin never acts; MuJoCo
        treats a contact within the margin as if the surface were ``margin`` further out. Boxes get that margin as
        size instead (sharp instead of rounded corners; the compiled masses and inertias are kept)."""
        for g in geoms:
            if m.geom_margin[g] > 0 and m.geom_type[g] == self._mujoco.mjtGeom.mjGEOM_BOX:
                if m.geom_gap[g] != 0:
                    raise NotImplementedError(f"{self.name}: geom {g} has a contact gap")
                m.geom_size[g] += m.geom_margin[g]
                m.geom_aabb[g, 3:] += m.geom_margin[g]
                m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))
                m.geom_margin[g] = 0.0

    def _hand_reset(self, m):
        """``SawyerXYZEnv._reset_hand`` from ``mj_resetData``: 50 times (mocap at hand_init_pos, ctrl (-1, 1), 5 steps).
        Deterministic, so done once here with MuJoCo's C engine."""
        mujoco = self._mujoco
        d = mujoco.MjData(m)
        mujoco.mj_resetData(m, d)
        for _ in range(50):
            d.mocap_pos[0] = self.hand_init_pos
            d.mocap_quat[0] = MOCAP_QUAT
            d.ctrl[:] = (-1.0, 1.0)
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
            mujoco.mj_rnePostConstraint(m, d)
        tcp = (d.site("rightEndEffector").xpos + d.site("leftEndEffector").xpos) / 2
        self.init_tcp = jnp.asarray(tcp, jnp.float32)
        return {
            "qpos": np.array(d.qpos), "qvel": np.array(d.qvel), "mocap_pos": np.array(d.mocap_pos),
            "mocap_quat": np.array(d.mocap_quat), "ctrl": np.array(d.ctrl),
            "qacc_warmstart": np.array(d.qacc_warmstart), "obj_geom_pos": np.array(d.geom("objGeom").xpos),
            "obj_body_pos": np.array(d.body("obj").xpos),
        }

    def _hand_reset_mjx(self):
        """The same hand reset on MJX (once, jitted): MJX's arm dynamics match MuJoCo 3.3.0's, which Meta-World
        pins, to float32 precision, while MuJoCo 4's C engine ends the reset with the arm joints 7e-3 rad away."""
        mjx, model = self._mjx, self.model
        hand = jnp.asarray(self.hand_init_pos, jnp.float32)[None]
        quat = jnp.asarray(MOCAP_QUAT, jnp.float32)[None]

        def one(d, _):
            d = d.replace(mocap_pos=hand, mocap_quat=quat, ctrl=jnp.array([-1.0, 1.0]))
            return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None, FRAME_SKIP)[0], None

        d = jax.jit(lambda d: jax.lax.scan(one, d, None, 50)[0])(self._data0)
        # Read without a forward, as Meta-World reads them right after do_simulation.
        obj_body = self._mujoco.mj_name2id(self.mj_model, self._mujoco.mjtObj.mjOBJ_BODY, "obj")
        obj_geom = self._mujoco.mj_name2id(self.mj_model, self._mujoco.mjtObj.mjOBJ_GEOM, "objGeom")
        ree, lee = (self._mujoco.mj_name2id(self.mj_model, self._mujoco.mjtObj.mjOBJ_SITE, n)
                    for n in ("rightEndEffector", "leftEndEffector"))
        self.init_tcp = (d.site_xpos[ree] + d.site_xpos[lee]) / 2
        f = lambda x: np.asarray(x, np.float64)
        return {"qpos": f(d.qpos), "qvel": f(d.qvel), "mocap_pos": f(d.mocap_pos), "mocap_quat": f(d.mocap_quat),
                "ctrl": f(d.ctrl), "qacc_warmstart": f(d.qacc_warmstart), "obj_geom_pos": f(d.geom_xpos[obj_geom]),
                "obj_body_pos": f(d.xpos[obj_body])}

    def data_from(self, qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart):
        """An ``mjx.Data`` at this physics state, forwarded (Meta-World's ``set_state`` ends with ``mj_forward``)."""
        f = lambda x: jnp.asarray(x, jnp.float32)
        d = self._data0.replace(qpos=f(qpos), qvel=f(qvel), mocap_pos=f(mocap_pos), mocap_quat=f(mocap_quat),
                                ctrl=f(ctrl), qacc_warmstart=f(qacc_warmstart))
        return self._mjx.forward(self.model, d)

    # ---- control and observation ------------------------------------------------------------------------------
    def _simulate(self, d, action):
        """``set_xyz_action`` + ``do_simulation([a3, -a3], 5)`` + the ``mj_forward`` before the observation."""
        mocap = jnp.clip(d.mocap_pos + action[:3] * ACTION_SCALE, self._mocap_low, self._mocap_high)
        quat = jnp.broadcast_to(jnp.asarray(MOCAP_QUAT, jnp.float32), d.mocap_quat.shape)
        d = d.replace(mocap_pos=mocap, mocap_quat=quat, ctrl=jnp.stack([action[3], -action[3]]))
        d = jax.lax.scan(lambda d, _: (self._mjx.step(self.model, d), None), d, None, FRAME_SKIP)[0]
        # mjx.step leaves positions computed from the qpos before integration; Meta-World reads them after an
        # mj_forward, and positions are all its observation and reward use.
        return self._mjx.kinematics(self.model, d)

    def tcp_center(self, d):
        return (d.site_xpos[self._ree] + d.site_xpos[self._lee]) / 2

    def _curr_obs(self, d):
        hand = d.xpos[self._hand]
        grip = jnp.clip(jnp.linalg.norm(d.xpos[self._rclaw] - d.xpos[self._lclaw]) / 0.1, 0.0, 1.0)
        obj = d.geom_xpos[self._obj_geom]
        quat = quat_from_matrix_xyzw(d.geom_xmat[self._obj_geom].reshape(3, 3))
        pad = jnp.zeros(OBS_OBJ_MAX_LEN - 7)
        return jnp.concatenate([hand, grip[None], obj, quat, pad])

    def _goal_obs(self, target):
        return target if self.goal_observable else jnp.zeros(3)


class PushBack(SawyerMJX):
    """``push-back-v3``: push (or carry) the block from the far side of the table back to a goal near the robot."""

    name = "metaworld-push-back"
    xml = "sawyer_xyz/sawyer_push_back_v3.xml"
    hand_low, hand_high = (-0.5, 0.40, 0.05), (0.5, 1.0, 0.5)
    hand_init_pos = (0.0, 0.6, 0.2)
    obj_low, obj_high = (-0.1, 0.8, 0.02), (0.1, 0.85, 0.02)
    goal_low, goal_high = (-0.1, 0.6, 0.0199), (0.1, 0.7, 0.0201)
    object_geoms = ("objGeom",)
    partner_geoms = ("body:tablelink", "body:RetainingWall", "rightpad_geom", "leftpad_geom", "rightclaw_it",
                     "leftclaw_it")
    OBJ_RADIUS = 0.007
    TARGET_RADIUS = 0.05
    INIT_OBJ = (0.0, 0.8, 0.02)

    def __init__(self, *args, walls: bool = True, **kwargs):
        if not walls:
            self.partner_geoms = tuple(p for p in self.partner_geoms if p != "body:RetainingWall")
        super().__init__(*args, **kwargs)
        r = self._reset_state
        # adjust_initObjPos: x-y offset of body com and geom (zero here), z of the block after the hand reset.
        self._obj_z = float(r["obj_geom_pos"][2])
        self._obj_xy_offset = r["obj_body_pos"][:2] - r["obj_geom_pos"][:2]
        self._rand_low = jnp.asarray(self.obj_low + self.goal_low, jnp.float32)
        self._rand_high = jnp.asarray(self.obj_high + self.goal_high, jnp.float32)

    # ---- reset ------------------------------------------------------------------------------------------------
    def sample_rand_vec(self, key):
        """``_get_state_rand_vec`` re-drawn while the object and the goal are closer than 0.15 in x-y."""
        draw = lambda k: jax.random.uniform(k, (6,), minval=self._rand_low, maxval=self._rand_high)
        too_close = lambda v: jnp.linalg.norm(v[:2] - v[3:5]) < 0.15

        def body(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, draw(sub)

        key, sub = jax.random.split(key)
        return jax.lax.while_loop(lambda c: too_close(c[1]), body, (key, draw(sub)))[1]

    def reset_to(self, rand_vec):
        """The state ``reset_model`` builds from a random vector (object x, y, z, goal x, y, z)."""
        r = self._reset_state
        obj_init = jnp.concatenate([rand_vec[:2], jnp.array([self._obj_z])])
        target = jnp.concatenate([rand_vec[3:5], jnp.array([self._obj_z])])
        qpos = jnp.asarray(r["qpos"], jnp.float32).at[9:12].set(obj_init)      # _set_obj_xyz
        qvel = jnp.asarray(r["qvel"], jnp.float32).at[9:15].set(0.0)
        d = self.data_from(qpos, qvel, r["mocap_pos"], r["mocap_quat"], r["ctrl"], r["qacc_warmstart"])
        return self.state_from(d, obj_init, target)

    def state_from(self, d, obj_init, target):
        curr = self._curr_obs(d)
        obs = jnp.concatenate([curr, curr, self._goal_obs(target)])    # reset: obs[18:36] = obs[:18], not clipped
        state = MetaWorldState(data=d, prev_obs=curr, obj_init_pos=jnp.asarray(obj_init, jnp.float32),
                               target_pos=jnp.asarray(target, jnp.float32))
        return state, obs

    def with_physics(self, state, qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart):
        """``state`` (from ``reset_to``) moved to another physics state, e.g. CPU Meta-World's (the fidelity check)."""
        d = self.data_from(qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart)
        return self.state_from(d, state.obj_init_pos, state.target_pos)

    info_keys = ("success", "near_object", "grasp_reward", "in_place_reward", "obj_to_target", "tcp_to_obj")

    def _reset(self, key):
        state, obs = self.reset_to(self.sample_rand_vec(key))
        zero = jnp.zeros((), jnp.float32)
        return state, obs, {k: zero for k in self.info_keys}

    # ---- step -------------------------------------------------------------------------------------------------
    def _step(self, state, action):
        d = self._simulate(state.data, action)
        curr = self._curr_obs(d)
        obs = jnp.clip(jnp.concatenate([curr, state.prev_obs, self._goal_obs(state.target_pos)]),
                       self._obs_low, self._obs_high)
        reward, parts = self.compute_reward(d, action, obs, state)
        info = {"success": (parts["obj_to_target"] <= 0.07).astype(jnp.float32),
                "near_object": (parts["tcp_to_obj"] <= 0.03).astype(jnp.float32), **parts}
        new = state.replace(data=d, prev_obs=curr)
        return new, obs, reward, False, info

    def caging_reward(self, d, obj_pos, obj_init_pos):
        """``SawyerPushBackEnvV3._gripper_caging_reward`` (its own override, not the base class's)."""
        obj_radius = self.OBJ_RADIUS
        pad_success_margin, grip_success_margin, x_z_success_margin = 0.05, obj_radius + 0.003, 0.01
        tcp = self.tcp_center(d)
        left_pad, right_pad = d.xpos[self._lpad], d.xpos[self._rpad]
        # init_left_pad / init_right_pad are views of data.xpos in Meta-World: the current pads.
        init_left_pad, init_right_pad = left_pad, right_pad
        dy_left = left_pad[1] - obj_pos[1]
        dy_right = obj_pos[1] - right_pad[1]
        right_margin = jnp.abs(jnp.abs(obj_pos[1] - init_right_pad[1]) - pad_success_margin)
        left_margin = jnp.abs(jnp.abs(obj_pos[1] - init_left_pad[1]) - pad_success_margin)
        right_caging = tolerance_long_tail(dy_right, obj_radius, pad_success_margin, right_margin)
        left_caging = tolerance_long_tail(dy_left, obj_radius, pad_success_margin, left_margin)
        right_gripping = tolerance_long_tail(dy_right, obj_radius, grip_success_margin, right_margin)
        left_gripping = tolerance_long_tail(dy_left, obj_radius, grip_success_margin, left_margin)
        y_caging = hamacher_product(right_caging, left_caging)
        y_gripping = hamacher_product(right_gripping, left_gripping)
        xz = jnp.array([0, 2])
        tcp_obj_xz = jnp.linalg.norm(tcp[xz] - obj_pos[xz])
        xz_margin = jnp.linalg.norm(obj_init_pos[xz] - self.init_tcp[xz]) - x_z_success_margin
        x_z_caging = tolerance_long_tail(tcp_obj_xz, 0.0, x_z_success_margin, xz_margin)
        caging = hamacher_product(y_caging, x_z_caging)
        gripping = jnp.where(caging > 0.95, y_gripping, 0.0)
        return (caging + gripping) / 2

    def compute_reward(self, d, action, obs, state):
        """``SawyerPushBackEnvV3.compute_reward``, reward_function_version "v2"."""
        obj, tcp_opened = obs[4:7], obs[3]
        target, obj_init = state.target_pos, state.obj_init_pos
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        target_to_obj = jnp.linalg.norm(obj - target)
        target_to_obj_init = jnp.linalg.norm(obj_init - target)
        in_place = tolerance_long_tail(target_to_obj, 0.0, self.TARGET_RADIUS, target_to_obj_init)
        object_grasped = self.caging_reward(d, obj, obj_init)
        reward = hamacher_product(object_grasped, in_place)
        bonus = (tcp_to_obj < 0.01) & (0 < tcp_opened) & (tcp_opened < 0.55) & (
            target_to_obj_init - target_to_obj > 0.01)
        reward = jnp.where(bonus, reward + 1.0 + 5.0 * in_place, reward)
        reward = jnp.where(target_to_obj < self.TARGET_RADIUS, 10.0, reward)
        parts = {"grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": target_to_obj,
                 "tcp_to_obj": tcp_to_obj}
        return reward, {k: jnp.asarray(v, jnp.float32) for k, v in parts.items()}


TASKS = {"push-back": PushBack}


def make(task: str, **options) -> SawyerMJX:
    """``make("push-back", episode_length=500, goal_observable=True, walls=True)``; the same task is
    ``envs.make("metaworld-push-back", ...)``."""
    if task not in TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}: ported so far: {', '.join(sorted(TASKS))}")
    return TASKS[task](**options)


def _factory(task: str):
    def factory(**options) -> SawyerMJX:
        return make(task, **options)
    return factory


# Listed by ``envs.names()`` whether or not metaworld is installed; building one without it raises ImportError.
for _task in TASKS:
    register(f"metaworld-{_task}")(_factory(_task))
