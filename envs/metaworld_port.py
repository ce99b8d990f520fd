"""Meta-World (v3) tasks on MuJoCo MJX (issue 7): the paper's eight, those checked against CPU Meta-World
registered as ``envs.make("metaworld-<task>")`` (``REGISTERED``; docs/metaworld-notes.md has the numbers).

Meta-World's tasks are a Sawyer arm driven by a mocap body welded to its hand: an action ``(dx, dy, dz, grip)``
moves the mocap target by ``action[:3] * action_scale`` (clipped to the task's hand box) and sets the two finger
position actuators to ``(grip, -grip)``; one env step is 5 MuJoCo steps of 2.5 ms; episodes are 500 steps and
never terminate. This module reads the task XMLs (and their meshes and textures) from the installed ``metaworld``
package, without importing it (``importlib.util.find_spec``), and reimplements the rest in JAX:

- the model: Meta-World's own XML, with its weld rewritten the way ``SawyerMocapBase.reset_mocap_welds`` does,
  and every contact switched off except the pairs that touch in CPU Meta-World (a census of scripted and random
  episodes, notes section 7): for push-back the block with the table, the pads, the claws and the four walls, 36
  MJX contact slots instead of 180. Three changes make the rest collide in MJX, each a deliberate difference:
  boxes with a contact margin (the fingers, 1 mm) are grown by it, since MJX's box-box collider keeps only
  penetrating points (without it push-back's scripted policy solves 5 of 10 instead of 10 of 10); the gripper-base
  mesh (6693 vertices) becomes its bounding box where it touches things; cylinders become 16-sided prisms, since
  MJX has no cylinder-box collider;
- reset: the hand's 50-step move to ``hand_init_pos`` always starts from ``mj_resetData``, so it is run once per
  task, on MJX, when the first env is built (about 15 s of compiling; ``hand_reset="c"`` uses MuJoCo's C engine
  instead); each episode then samples Meta-World's random vector (re-drawn under the task's own condition), places
  the object and moves the task's bodies (``model.body_pos``, carried in the state, so every vmapped episode has
  its own);
- the observation (39): hand position, gripper opening, object position and quaternion padded to 14, the same 18
  numbers of the previous step, and the goal (zeros with ``goal_observable=False``), clipped as Meta-World clips it;
- the reward (Meta-World's "v2" reward, each task's ``compute_reward`` and caging reward) and ``info["success"]``,
  in jnp, float32.

On a CPU, run with ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``: with jaxlib 0.10.2's CPU fusion emitters
one step of this model takes about 0.4 s instead of 2-4 ms (even ``mjx.kinematics`` alone takes 0.35 s).

Meta-World's quirks are kept on purpose, e.g.: ``SawyerXYZEnv.__init__`` stores ``init_left_pad``/``init_right_pad``
as views of ``data.xpos``, so the "initial" pad positions of the caging rewards are in fact the current ones.

Not reproduced: ``info["grasp_success"]`` where it needs contact forces, and the "v1" rewards. Requires
``metaworld`` (3.1.1; it pins mujoco 3.3.0, so install it with ``--no-deps`` beside mujoco-mjx) at construction
time only; importing this module does not need it.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import Env, EnvSpec
from envs.options import check_episode_length
from envs.registry import register

FRAME_SKIP = 5
ACTION_SCALE = 1.0 / 100
MOCAP_QUAT = (1.0, 0.0, 1.0, 0.0)            # set every step by SawyerXYZEnv.set_xyz_action (MJX normalises it)
WELD_DATA = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0)   # SawyerMocapBase.reset_mocap_welds
HAND_SPACE = ((-0.525, 0.348, -0.0525), (0.525, 1.025, 0.7))           # SawyerXYZEnv._HAND_SPACE (obs clipping)
OBS_OBJ_MAX_LEN = 14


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


def rect_prism_tolerance(curr, zero, one):
    """``reward_utils.rect_prism_tolerance``: 1 at corner ``one``, 0 at ``zero``, trilinear inside, 1 outside."""
    lo, hi = jnp.minimum(zero, one), jnp.maximum(zero, one)
    inside = jnp.all((lo <= curr) & (curr <= hi))
    diff = one - zero
    return jnp.where(inside, jnp.prod((curr - zero) / jnp.where(diff == 0, 1.0, diff)), 1.0)


@struct.dataclass
class MetaWorldState:
    data: object             # mjx.Data
    prev_obs: jax.Array      # (18,) the previous step's hand/gripper/object block (frame stacking)
    obj_init_pos: jax.Array  # (3,)
    target_pos: jax.Array    # (3,)
    body_pos: jax.Array      # (len(moved_bodies), 3): model.body_pos of the bodies the task moves at reset


_HAND_RESETS: dict = {}      # the deterministic hand reset, per task and model variant (it costs ~15 s to compile)


class SawyerMJX(Env):
    """What every Meta-World task shares: the model, mocap control, the observation, the time limit.

    A task gives, as class attributes: ``xml`` (under metaworld's ``assets``), the hand box and ``hand_init_pos``,
    ``goal_low``/``goal_high`` (the goal space the observation is clipped to), ``obj_low``/``obj_high`` (the random
    vector is U(obj_low + goal_low, obj_high + goal_high), as ``_random_reset_space``), ``obj_pos``/``obj_quat``
    (which frame Meta-World's ``_get_pos_objects``/``_get_quat_objects`` read: ``("geom"|"body"|"site", name)``),
    ``contacts`` (the geom pairs that may touch, see ``_filter_contacts``), ``boxes`` (mesh colliders replaced by
    their bounding box), ``moved_bodies`` (bodies whose ``body_pos`` the reset rewrites), and the methods
    ``reset_to(rand_vec)`` and ``evaluate(d, action, obs, state) -> (reward, info)``; optionally ``too_close``
    (Meta-World's re-draw condition on the random vector).

    Geom references: a geom name; ``"body:NAME"`` for every collidable geom in body NAME's subtree; ``"NAME#k"``
    for the k-th geom (in compiled order) of body NAME's subtree, for Meta-World's many unnamed geoms.
    """

    xml: str
    name: str
    hand_low: tuple = (-0.5, 0.40, 0.05)
    hand_high: tuple = (0.5, 1.0, 0.5)
    hand_init_pos: tuple = (0.0, 0.6, 0.2)
    obj_low: tuple
    obj_high: tuple
    goal_low: tuple
    goal_high: tuple
    obj_pos: tuple = ("geom", "objGeom")
    obj_quat: tuple = ("geom", "objGeom")
    contacts: tuple = ()
    boxes: tuple = ()
    moved_bodies: tuple = ()
    prisms: tuple = ()             # cylinder colliders to replace by prisms (``_load``)
    rand_space: tuple | None = None   # (low, high) of the random vector where it is not obj + goal
    info_keys = ("success", "near_object", "grasp_reward", "in_place_reward", "obj_to_target", "tcp_to_obj")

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
        mj_model = self._load(path)
        self._patch_welds(mj_model)
        self._filter_contacts(mj_model)
        if solver_iterations is not None:
            mj_model.opt.iterations = int(solver_iterations)
        if ls_iterations is not None:
            mj_model.opt.ls_iterations = int(ls_iterations)
        self.mj_model = mj_model
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model)
        self._id = lambda kind, n: self._name2id(mj_model, kind, n)
        self._hand, self._rclaw, self._lclaw, self._rpad, self._lpad = (
            self._id("body", n) for n in ("hand", "rightclaw", "leftclaw", "rightpad", "leftpad"))
        self._ree, self._lee = self._id("site", "rightEndEffector"), self._id("site", "leftEndEffector")
        self._moved = np.array([self._id("body", b) for b in self.moved_bodies], np.int32)
        key = (type(self), self.contacts, solver_iterations, ls_iterations, hand_reset)
        if key not in _HAND_RESETS:
            if hand_reset == "mjx":
                _HAND_RESETS[key] = self._hand_reset_mjx()
            else:   # MuJoCo's C engine on Meta-World's unfiltered model: fast to build, but MuJoCo >= 4 moves the
                ref = mujoco.MjModel.from_xml_path(str(path))   # arm differently from the pinned 3.3.0 (see notes)
                self._patch_welds(ref)
                _HAND_RESETS[key] = self._hand_reset_c(ref)
        self._reset_state = _HAND_RESETS[key]
        r = self._reset_state
        self.init_tcp = jnp.asarray((r["site_xpos"][self._ree] + r["site_xpos"][self._lee]) / 2, jnp.float32)
        lo = np.concatenate([HAND_SPACE[0], [-1.0], np.full(OBS_OBJ_MAX_LEN, -np.inf)])
        hi = np.concatenate([HAND_SPACE[1], [1.0], np.full(OBS_OBJ_MAX_LEN, np.inf)])
        glo, ghi = (self.goal_low, self.goal_high) if self.goal_observable else ((0.0,) * 3, (0.0,) * 3)
        self._obs_low = jnp.asarray(np.concatenate([lo, lo, glo]), jnp.float32)
        self._obs_high = jnp.asarray(np.concatenate([hi, hi, ghi]), jnp.float32)
        self._mocap_low = jnp.asarray(self.hand_low, jnp.float32)
        self._mocap_high = jnp.asarray(self.hand_high, jnp.float32)
        rand_low, rand_high = self.rand_space or (self.obj_low + self.goal_low, self.obj_high + self.goal_high)
        self._rand_low = jnp.asarray(rand_low, jnp.float32)
        self._rand_high = jnp.asarray(rand_high, jnp.float32)
        self.spec = EnvSpec(self.name, (39,), 4, episode_length)

    # ---- model ------------------------------------------------------------------------------------------------
    PRISM_SIDES = 16

    def _load(self, path):
        """Meta-World's XML. MJX has no cylinder-box or cylinder-mesh collider, so the cylinders in ``prisms``
        become 16-sided prism meshes (MjSpec), with vertices at 1.0097 r so that the faces lie at 0.99 r (at most
        0.3 mm off the cylinder for these radii); the compiled body masses and inertias are kept."""
        mujoco = self._mujoco
        ref = mujoco.MjModel.from_xml_path(str(path))
        if not self.prisms:
            return ref
        spec = mujoco.MjSpec.from_file(str(path))
        geoms = spec.geoms                       # in compiled order (checked below through the types)
        n = self.PRISM_SIDES
        angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
        for k, g in enumerate(self._geom_ids(ref, self.prisms)):
            if ref.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER:
                raise ValueError(f"{self.name}: geom {g} in ``prisms`` is not a cylinder")
            r, h = ref.geom_size[g, 0] * 2 / (1 + np.cos(np.pi / n)), ref.geom_size[g, 1]
            ring = np.stack([r * np.cos(angles), r * np.sin(angles)], 1)
            vert = np.concatenate([np.c_[ring, np.full(n, -h)], np.c_[ring, np.full(n, h)]])
            spec.add_mesh(name=f"jerl_prism{k}", uservert=vert.ravel().tolist())
            geoms[g].type = mujoco.mjtGeom.mjGEOM_MESH
            geoms[g].meshname = f"jerl_prism{k}"
        m = spec.compile()
        if m.ngeom != ref.ngeom or m.nbody != ref.nbody:
            raise RuntimeError(f"{self.name}: the prism model does not line up with Meta-World's")
        for f in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
            getattr(m, f)[:] = getattr(ref, f)
        mujoco.mj_setConst(m, mujoco.MjData(m))   # the derived constants (invweight0, subtree masses) again
        return m

    def _name2id(self, m, kind, name):
        obj = {"body": self._mujoco.mjtObj.mjOBJ_BODY, "geom": self._mujoco.mjtObj.mjOBJ_GEOM,
               "site": self._mujoco.mjtObj.mjOBJ_SITE, "joint": self._mujoco.mjtObj.mjOBJ_JOINT}[kind]
        i = self._mujoco.mj_name2id(m, obj, name)
        if i < 0:
            raise ValueError(f"{self.name}: no {kind} {name!r} in {self.xml}")
        return int(i)

    def _patch_welds(self, m):
        for i in range(m.neq):
            if m.eq_type[i] == self._mujoco.mjtEq.mjEQ_WELD:
                m.eq_data[i, :len(WELD_DATA)] = WELD_DATA   # MuJoCo >= 3.4 has 12 eq_data fields, Meta-World sets 11

    def _subtree_geoms(self, m, body_name):
        root = self._name2id(m, "body", body_name)

        def under(b):
            while b > 0 and b != root:
                b = m.body_parentid[b]
            return b == root
        return [g for g in range(m.ngeom) if under(m.geom_bodyid[g])]

    def _geom_ids(self, m, refs):
        out = []
        for ref in (refs,) if isinstance(refs, str) else refs:
            if ref.startswith("body:"):
                out += [g for g in self._subtree_geoms(m, ref[5:]) if m.geom_contype[g] or m.geom_conaffinity[g]]
            elif "#" in ref:
                body, k = ref.split("#")
                out.append(self._subtree_geoms(m, body)[int(k)])
            else:
                out.append(self._name2id(m, "geom", ref))
        return out

    def _filter_contacts(self, m):
        """Only the task's ``contacts`` stay candidate pairs (MJX evaluates every candidate pair every step). Each
        geom that takes part gets a bit of its own as contype and its partners' bits as conaffinity, so a pair
        collides iff it is listed (MuJoCo's test is ``ct1 & ca2 or ct2 & ca1``); friction, solref and solimp still
        mix from the two geoms as in Meta-World. At most 30 geoms."""
        partners: dict[int, set] = {}
        for a, b in self.contacts:
            for g in self._geom_ids(m, a):
                for h in self._geom_ids(m, b):
                    partners.setdefault(g, set()).add(h)
                    partners.setdefault(h, set()).add(g)
        if len(partners) > 30:
            raise ValueError(f"{self.name}: {len(partners)} geoms in contact pairs, at most 30 fit the bit masks")
        bit = {g: 1 << i for i, g in enumerate(sorted(partners))}
        m.geom_contype[:] = 0
        m.geom_conaffinity[:] = 0
        for g, ps in partners.items():
            m.geom_contype[g] = bit[g]
            m.geom_conaffinity[g] = sum(bit[h] for h in ps)
        self._inflate_margins(m, list(partners))
        self._boxify(m, [g for g in self._geom_ids(m, self.boxes) if g in partners])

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

    def _boxify(self, m, geoms):
        """Mesh colliders replaced by the box that bounds their vertices (in the geom frame). The Sawyer's
        gripper-base mesh has 6693 vertices, far too many for MJX's convex collider; its hull fills 0.63 of that
        box, so the box is a little fatter than the gripper (a deliberate difference; masses are kept)."""
        mujoco = self._mujoco
        for g in geoms:
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                raise ValueError(f"{self.name}: geom {g} in ``boxes`` is not a mesh")
            mesh = m.geom_dataid[g]
            a, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            vert = m.mesh_vert[a:a + n]
            lo, hi = vert.min(0), vert.max(0)
            center, half = (lo + hi) / 2, (hi - lo) / 2
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            m.geom_pos[g] += rot.reshape(3, 3) @ center
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_BOX
            m.geom_dataid[g] = -1
            m.geom_size[g] = half
            m.geom_aabb[g] = np.concatenate([np.zeros(3), half])
            m.geom_rbound[g] = float(np.linalg.norm(half))

    def _hand_reset_c(self, m):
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
        return {k: np.array(getattr(d, k), np.float64) for k in _RESET_FIELDS}

    def _hand_reset_mjx(self):
        """The same hand reset on MJX (once, jitted): MJX's arm dynamics match MuJoCo 3.3.0's, which Meta-World
        pins, to float32 precision, while MuJoCo 4's C engine ends the reset with the arm joints 7e-3 rad away.
        Positions are read without a forward, as Meta-World reads them right after do_simulation."""
        mjx, model = self._mjx, self.model
        hand = jnp.asarray(self.hand_init_pos, jnp.float32)[None]
        quat = jnp.asarray(MOCAP_QUAT, jnp.float32)[None]

        def one(d, _):
            d = d.replace(mocap_pos=hand, mocap_quat=quat, ctrl=jnp.array([-1.0, 1.0]))
            return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None, FRAME_SKIP)[0], None

        d = jax.jit(lambda d: jax.lax.scan(one, d, None, 50)[0])(self._data0)
        return {k: np.asarray(getattr(d, k), np.float64) for k in _RESET_FIELDS}

    def model_at(self, body_pos):
        """The MJX model with the task's moved bodies at ``body_pos`` (vmaps: each episode has its own)."""
        if len(self._moved) == 0:
            return self.model
        return self.model.replace(body_pos=self.model.body_pos.at[self._moved].set(body_pos))

    def data_from(self, qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart, body_pos=None):
        """An ``mjx.Data`` at this physics state, forwarded (Meta-World's ``set_state`` ends with ``mj_forward``)."""
        f = lambda x: jnp.asarray(x, jnp.float32)
        d = self._data0.replace(qpos=f(qpos), qvel=f(qvel), mocap_pos=f(mocap_pos), mocap_quat=f(mocap_quat),
                                ctrl=f(ctrl), qacc_warmstart=f(qacc_warmstart))
        return self._mjx.forward(self.model_at(self._body_pos(body_pos)), d)

    def _body_pos(self, body_pos):
        return jnp.zeros((0, 3), jnp.float32) if body_pos is None else jnp.asarray(body_pos, jnp.float32)

    # ---- reset ------------------------------------------------------------------------------------------------
    def too_close(self, rand_vec):
        """Meta-World's re-draw condition in ``reset_model`` (none by default)."""
        return jnp.zeros((), bool)

    def sample_rand_vec(self, key):
        """``_get_state_rand_vec`` (U(obj_low + goal_low, obj_high + goal_high)), re-drawn while ``too_close``."""
        n = self._rand_low.shape[0]
        draw = lambda k: jax.random.uniform(k, (n,), minval=self._rand_low, maxval=self._rand_high)

        def body(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, draw(sub)

        key, sub = jax.random.split(key)
        return jax.lax.while_loop(lambda c: self.too_close(c[1]), body, (key, draw(sub)))[1]

    def place(self, qpos_at: dict, obj_init, target, body_pos=None):
        """The hand-reset state with the object joints moved (``{qpos address: values}``; their velocities zeroed,
        as ``_set_obj_xyz`` does), the moved bodies at ``body_pos``, forwarded: ``reset_model``'s end state."""
        r = self._reset_state
        qpos = jnp.asarray(r["qpos"], jnp.float32)
        qvel = jnp.asarray(r["qvel"], jnp.float32)
        for adr, values in qpos_at.items():
            values = jnp.asarray(values, jnp.float32)
            qpos = qpos.at[adr:adr + values.shape[0]].set(values)
        for adr, n in self.object_dofs:
            qvel = qvel.at[adr:adr + n].set(0.0)
        d = self.data_from(qpos, qvel, r["mocap_pos"], r["mocap_quat"], r["ctrl"], r["qacc_warmstart"], body_pos)
        return self.state_from(d, obj_init, target, body_pos)

    object_dofs: tuple = ((9, 6),)   # (dof address, count) that _set_obj_xyz zeroes: qvel[9:15] by default

    def state_from(self, d, obj_init, target, body_pos=None):
        curr = self._curr_obs(d)
        obs = jnp.concatenate([curr, curr, self._goal_obs(target)])    # reset: obs[18:36] = obs[:18], not clipped
        state = MetaWorldState(data=d, prev_obs=curr, obj_init_pos=jnp.asarray(obj_init, jnp.float32),
                               target_pos=jnp.asarray(target, jnp.float32), body_pos=self._body_pos(body_pos))
        return state, obs

    def with_physics(self, state, qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart):
        """``state`` (from ``reset_to``) moved to another physics state, e.g. CPU Meta-World's (the fidelity check)."""
        d = self.data_from(qpos, qvel, mocap_pos, mocap_quat, ctrl, qacc_warmstart, state.body_pos)
        return self.state_from(d, state.obj_init_pos, state.target_pos, state.body_pos)

    def _reset(self, key):
        state, obs = self.reset_to(self.sample_rand_vec(key))
        zero = jnp.zeros((), jnp.float32)
        return state, obs, {k: zero for k in self.info_keys}

    # ---- step -------------------------------------------------------------------------------------------------
    def _simulate(self, model, d, action):
        """``set_xyz_action`` + ``do_simulation([a3, -a3], 5)`` + the ``mj_forward`` before the observation."""
        mocap = jnp.clip(d.mocap_pos + action[:3] * ACTION_SCALE, self._mocap_low, self._mocap_high)
        quat = jnp.broadcast_to(jnp.asarray(MOCAP_QUAT, jnp.float32), d.mocap_quat.shape)
        d = d.replace(mocap_pos=mocap, mocap_quat=quat, ctrl=jnp.stack([action[3], -action[3]]))
        d = jax.lax.scan(lambda d, _: (self._mjx.step(model, d), None), d, None, FRAME_SKIP)[0]
        # mjx.step leaves positions computed from the qpos before integration; Meta-World reads them after an
        # mj_forward, and positions are all its observation and reward use.
        return self._mjx.kinematics(model, d)

    def _step(self, state, action):
        d = self._simulate(self.model_at(state.body_pos), state.data, action)
        curr = self._curr_obs(d)
        obs = jnp.clip(jnp.concatenate([curr, state.prev_obs, self._goal_obs(state.target_pos)]),
                       self._obs_low, self._obs_high)
        reward, info = self.evaluate(d, action, obs, state)
        info = {k: jnp.asarray(info[k], jnp.float32) for k in self.info_keys}
        return state.replace(data=d, prev_obs=curr), obs, reward, False, info

    # ---- observation ------------------------------------------------------------------------------------------
    def tcp_center(self, d):
        return (d.site_xpos[self._ree] + d.site_xpos[self._lee]) / 2

    def _frame(self, d, ref):
        kind, name = ref
        i = self._id(kind, name)
        if kind == "geom":
            return d.geom_xpos[i], d.geom_xmat[i].reshape(3, 3)
        if kind == "site":
            return d.site_xpos[i], d.site_xmat[i].reshape(3, 3)
        return d.xpos[i], d.xmat[i].reshape(3, 3)

    def object_pos(self, d):
        """``_get_pos_objects``."""
        return self._frame(d, self.obj_pos)[0]

    def object_quat(self, d):
        """``_get_quat_objects``: scipy's (x, y, z, w) of the frame's matrix, or MuJoCo's (w, x, y, z) ``xquat`` of a
        body where Meta-World returns that (``("xquat", body)``)."""
        kind, name = self.obj_quat
        if kind == "xquat":
            return d.xquat[self._id("body", name)]
        return quat_from_matrix_xyzw(self._frame(d, self.obj_quat)[1])

    def _curr_obs(self, d):
        hand = d.xpos[self._hand]
        grip = jnp.clip(jnp.linalg.norm(d.xpos[self._rclaw] - d.xpos[self._lclaw]) / 0.1, 0.0, 1.0)
        obj, quat = self.object_pos(d), self.object_quat(d)
        pad = jnp.zeros(OBS_OBJ_MAX_LEN - 7)
        return jnp.concatenate([hand, grip[None], obj, quat, pad])

    def _goal_obs(self, target):
        return target if self.goal_observable else jnp.zeros(3)

    # ---- Meta-World's caging rewards --------------------------------------------------------------------------
    def y_caging_reward(self, d, obj_pos, obj_init_pos, obj_radius, grip_success_margin, x_z_success_margin):
        """The ``_gripper_caging_reward`` override that push-back (``sawyer_push_back_v3.py:160-254``), sweep-into
        (``sawyer_sweep_into_goal_v3.py:95-196``) and soccer (``sawyer_soccer_v3.py:131-225``) each carry, which
        differ only in ``grip_success_margin`` and ``x_z_success_margin``. ``init_left_pad``/``init_right_pad`` are
        views of ``data.xpos`` in Meta-World (module docstring): the current pads."""
        pad_success_margin = 0.05
        tcp = self.tcp_center(d)
        left_pad, right_pad = d.xpos[self._lpad], d.xpos[self._rpad]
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

    def base_caging_reward(self, d, action, obj_pos, obj_init_pos, obj_radius, pad_success_thresh,
                           object_reach_radius, xz_thresh, desired_gripper_effort=1.0, high_density=False,
                           medium_density=False):
        """``SawyerXYZEnv._gripper_caging_reward`` (``sawyer_xyz_env.py:721-857``)."""
        pad_y = jnp.stack([d.xpos[self._lpad][1], d.xpos[self._rpad][1]])
        pad_to_obj = jnp.abs(pad_y - obj_pos[1])
        pad_to_objinit = jnp.abs(pad_y - obj_init_pos[1])
        caging_margin = jnp.abs(pad_to_objinit - pad_success_thresh)
        caging_lr = tolerance_long_tail(pad_to_obj, obj_radius, pad_success_thresh, caging_margin)
        caging_y = hamacher_product(caging_lr[0], caging_lr[1])
        tcp = self.tcp_center(d)
        xz = jnp.array([0, 2])
        caging_xz_margin = jnp.linalg.norm(obj_init_pos[xz] - self.init_tcp[xz]) - xz_thresh
        caging_xz = tolerance_long_tail(jnp.linalg.norm(tcp[xz] - obj_pos[xz]), 0.0, xz_thresh, caging_xz_margin)
        gripper_closed = jnp.minimum(jnp.maximum(0.0, action[-1]), desired_gripper_effort) / desired_gripper_effort
        caging = hamacher_product(caging_y, caging_xz)
        gripping = jnp.where(caging > 0.97, gripper_closed, 0.0)
        out = hamacher_product(caging, gripping)
        if high_density:
            out = (out + caging) / 2
        if medium_density:
            tcp_to_obj = jnp.linalg.norm(obj_pos - tcp)
            tcp_to_obj_init = jnp.linalg.norm(obj_init_pos - self.init_tcp)
            reach_margin = jnp.abs(tcp_to_obj_init - object_reach_radius)
            reach = tolerance_long_tail(tcp_to_obj, 0.0, object_reach_radius, reach_margin)
            out = (out + reach) / 2
        return out


FINGERS = ("rightpad_geom", "leftpad_geom", "rightclaw_it", "leftclaw_it")   # the geoms that grip
_RESET_FIELDS = ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl", "qacc_warmstart", "xpos", "geom_xpos",
                 "site_xpos")


class PushBack(SawyerMJX):
    """``push-back-v3``: push (or carry) the block from the far side of the table back to a goal near the robot
    (``sawyer_push_back_v3.py``; reward "v2", lines 256-294)."""

    name = "metaworld-push-back"
    xml = "sawyer_xyz/sawyer_push_back_v3.xml"
    obj_low, obj_high = (-0.1, 0.8, 0.02), (0.1, 0.85, 0.02)
    goal_low, goal_high = (-0.1, 0.6, 0.0199), (0.1, 0.7, 0.0201)
    # The block with the table, the four retaining walls, both pads and both claws: in CPU Meta-World only the
    # pads, claws and table ever touch it (census, notes section 7). The gripper-base mesh stays more than 4 cm
    # above the table top (the mocap keeps the hand at z >= 0.05).
    contacts = (("objGeom", ("body:tablelink", "body:RetainingWall") + FINGERS),)
    OBJ_RADIUS = 0.007
    TARGET_RADIUS = 0.05

    def __init__(self, *args, walls: bool = True, **kwargs):
        if not walls:
            self.contacts = (("objGeom", ("body:tablelink",) + FINGERS),)
        super().__init__(*args, **kwargs)
        r = self._reset_state
        # adjust_initObjPos: x-y offset of body com and geom (zero here), z of the block after the hand reset.
        self._obj_z = float(r["geom_xpos"][self._id("geom", "objGeom"), 2])

    def too_close(self, rand_vec):
        return jnp.linalg.norm(rand_vec[:2] - rand_vec[3:5]) < 0.15            # reset_model, lines 129-133

    def reset_to(self, rand_vec):
        """The state ``reset_model`` builds from a random vector (object x, y, z, goal x, y, z)."""
        obj_init = jnp.concatenate([rand_vec[:2], jnp.array([self._obj_z])])
        target = jnp.concatenate([rand_vec[3:5], jnp.array([self._obj_z])])
        return self.place({9: obj_init}, obj_init, target)

    def evaluate(self, d, action, obs, state):
        """``SawyerPushBackEnvV3.compute_reward`` ("v2") and ``evaluate_state`` (success within 0.07)."""
        obj, tcp_opened = obs[4:7], obs[3]
        target, obj_init = state.target_pos, state.obj_init_pos
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        target_to_obj = jnp.linalg.norm(obj - target)
        target_to_obj_init = jnp.linalg.norm(obj_init - target)
        in_place = tolerance_long_tail(target_to_obj, 0.0, self.TARGET_RADIUS, target_to_obj_init)
        object_grasped = self.y_caging_reward(d, obj, obj_init, self.OBJ_RADIUS, self.OBJ_RADIUS + 0.003, 0.01)
        reward = hamacher_product(object_grasped, in_place)
        bonus = (tcp_to_obj < 0.01) & (0 < tcp_opened) & (tcp_opened < 0.55) & (
            target_to_obj_init - target_to_obj > 0.01)
        reward = jnp.where(bonus, reward + 1.0 + 5.0 * in_place, reward)
        reward = jnp.where(target_to_obj < self.TARGET_RADIUS, 10.0, reward)
        return reward, {"success": target_to_obj <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": target_to_obj,
                        "tcp_to_obj": tcp_to_obj}


class SweepInto(SawyerMJX):
    """``sweep-into-v3``: sweep the block into the hole in the table (``sawyer_sweep_into_goal_v3.py``; reward "v2",
    lines 198-236; success within 0.05, line 84). The goal is fixed; only the block's x-y is random."""

    name = "metaworld-sweep-into"
    xml = "sawyer_xyz/sawyer_table_with_hole.xml"
    obj_low, obj_high = (-0.1, 0.6, 0.02), (0.1, 0.7, 0.02)
    goal_low, goal_high = (-0.001, 0.8399, 0.0199), (0.001, 0.8401, 0.0201)
    obj_pos = ("body", "obj")
    GOAL = (0.0, 0.84, 0.02)
    # The census pairs (notes section 7): the block with the table's six colliders (the top plates around the hole,
    # tablelink#6-#11), the floor it drops onto through the hole and the fingers; the fingers with the top plates.
    TABLE = tuple(f"tablelink#{k}" for k in range(6, 12))
    contacts = (("objGeom", TABLE + ("floor",) + FINGERS), (FINGERS, TABLE[1:]))
    OBJ_RADIUS = 0.02
    TARGET_RADIUS = 0.05

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._obj_z = float(self._reset_state["xpos"][self._id("body", "obj"), 2])   # get_body_com("obj") z

    def too_close(self, rand_vec):
        return jnp.linalg.norm(rand_vec[:2] - jnp.asarray(self.GOAL[:2])) < 0.15   # reset_model, lines 107-109

    def reset_to(self, rand_vec):
        obj_init = jnp.concatenate([rand_vec[:2], jnp.array([self._obj_z])])
        return self.place({9: obj_init}, obj_init, jnp.asarray(self.GOAL, jnp.float32))

    def evaluate(self, d, action, obs, state):
        obj, obj_init = obs[4:7], state.obj_init_pos
        target = jnp.concatenate([state.target_pos[:2], obj[2:3]])      # the goal at the block's height
        obj_to_target = jnp.linalg.norm(obj - target)
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        in_place = tolerance_long_tail(obj_to_target, 0.0, self.TARGET_RADIUS, jnp.linalg.norm(obj_init - target))
        object_grasped = self.y_caging_reward(d, obj, obj_init, self.OBJ_RADIUS, self.OBJ_RADIUS + 0.005, 0.01)
        reward = 2 * object_grasped + 6 * hamacher_product(object_grasped, in_place)
        reward = jnp.where(obj_to_target < self.TARGET_RADIUS, 10.0, reward)
        return reward, {"success": obj_to_target <= 0.05, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj}


class PegInsertSide(SawyerMJX):
    """``peg-insert-side-v3``: pick up the peg and insert it sideways into the hole of the box
    (``sawyer_peg_insertion_side_v3.py``; reward "v2", lines 164-236; success within 0.07, line 115). The box
    is moved every episode (``model.body("box").pos``), so its position lives in the state."""

    name = "metaworld-peg-insert-side"
    xml = "sawyer_xyz/sawyer_peg_insertion_side.xml"
    obj_low, obj_high = (0.0, 0.5, 0.02), (0.2, 0.7, 0.02)
    goal_low, goal_high = (-0.35, 0.4, -0.001), (-0.25, 0.7, 0.001)
    obj_pos = ("site", "pegGrasp")
    obj_quat = ("site", "pegGrasp")
    moved_bodies = ("box",)
    # The census pairs: the peg with the fingers, the table and the box's colliders box#3 and box#5 (the walls
    # around the hole); the fingers with the base plate box#2 and the walls box#5, box#6; the gripper base (as a
    # box) with the base plate. box#3 (the wall below the hole) is kept for the peg too.
    HAND = "right_hand#0"
    contacts = (("peg", FINGERS + ("body:tablelink", "box#2", "box#3", "box#5", "box#6")),
                (FINGERS, ("box#2", "box#5", "box#6")), (HAND, ("box#2",)))
    boxes = (HAND,)
    TARGET_RADIUS = 0.07
    info_keys = SawyerMJX.info_keys + ("collision_boxes", "ip_orig")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # peg_head_pos_init is read after _reset_hand and before the peg is moved: the head where the hand reset
        # leaves the peg, the same every episode (a Meta-World quirk, kept).
        self._peg_head_init = jnp.asarray(self._reset_state["site_xpos"][self._id("site", "pegHead")], jnp.float32)
        self._head = self._id("site", "pegHead")
        self._corners = [self._id("site", f"{c}_corner_collision_box_{i}") for i in (1, 2)
                         for c in ("bottom_right", "top_left")]

    def too_close(self, rand_vec):
        return jnp.linalg.norm(rand_vec[:2] - rand_vec[3:5]) < 0.1               # reset_model, lines 139-140

    def reset_to(self, rand_vec):
        pos_peg, pos_box = rand_vec[:3], rand_vec[3:]
        target = pos_box + jnp.array([0.03, 0.0, 0.13])
        return self.place({9: pos_peg}, pos_peg, target, pos_box[None])

    def evaluate(self, d, action, obs, state):
        obj, tcp_opened, target, obj_init = obs[4:7], obs[3], state.target_pos, state.obj_init_pos
        obj_head = d.site_xpos[self._head]
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        scale = jnp.array([1.0, 2.0, 2.0])
        obj_to_target = jnp.linalg.norm((obj_head - target) * scale)
        in_place_margin = jnp.linalg.norm((self._peg_head_init - target) * scale)
        in_place = tolerance_long_tail(obj_to_target, 0.0, self.TARGET_RADIUS, in_place_margin)
        ip_orig = in_place
        brc1, tlc1, brc2, tlc2 = (d.site_xpos[i] for i in self._corners)
        collision_boxes = hamacher_product(rect_prism_tolerance(obj_head, brc2, tlc2),
                                           rect_prism_tolerance(obj_head, brc1, tlc1))
        in_place = hamacher_product(in_place, collision_boxes)
        object_grasped = self.base_caging_reward(d, action, obj, obj_init, obj_radius=0.0075,
                                                 pad_success_thresh=0.03, object_reach_radius=0.01, xz_thresh=0.005,
                                                 high_density=True)
        lifted = (tcp_to_obj < 0.08) & (tcp_opened > 0) & (obj[2] - 0.01 > obj_init[2])
        object_grasped = jnp.where(lifted, 1.0, object_grasped)
        reward = hamacher_product(object_grasped, in_place)
        reward = jnp.where(lifted, reward + 1.0 + 5 * in_place, reward)
        reward = jnp.where(obj_to_target <= 0.07, 10.0, reward)
        return reward, {"success": obj_to_target <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj, "collision_boxes": collision_boxes, "ip_orig": ip_orig}


class PlateSlide(SawyerMJX):
    """``plate-slide-v3``: slide the puck (on two slide joints, x and y) into the net (``sawyer_plate_slide_v3.py``;
    reward "v2", lines 127-169; success within 0.07, line 80). The net (``puck_goal``) is moved every episode."""

    name = "metaworld-plate-slide"
    xml = "sawyer_xyz/sawyer_plate_slide.xml"
    obj_low, obj_high = (0.0, 0.6, 0.0), (0.0, 0.6, 0.0)
    goal_low, goal_high = (-0.1, 0.85, 0.0), (0.1, 0.9, 0.0)
    obj_pos = obj_quat = ("geom", "puck")
    moved_bodies = ("puck_goal",)
    object_dofs = ()          # plate-slide's own _set_obj_xyz (lines 101-105) sets qpos[9:11] and keeps qvel
    # The census pairs: the puck with the fingers, the net's side mesh puck_goal#2 and its capsule #11; a claw with
    # that mesh; the gripper base (as a box) with the meshes #2 and #4 and the capsule #10.
    HAND = "right_hand#0"
    contacts = (("puck", FINGERS + ("puck_goal#2", "puck_goal#11")), (FINGERS, ("puck_goal#2",)),
                (HAND, ("puck_goal#2", "puck_goal#4", "puck_goal#10")))
    boxes = (HAND,)
    TARGET_RADIUS = 0.05

    def reset_to(self, rand_vec):
        obj_init, target = rand_vec[:3], rand_vec[3:]
        return self.place({9: jnp.zeros(2)}, obj_init, target, target[None])

    def evaluate(self, d, action, obs, state):
        obj, target, obj_init = obs[4:7], state.target_pos, state.obj_init_pos
        obj_to_target = jnp.linalg.norm(obj - target)
        in_place = tolerance_long_tail(obj_to_target, 0.0, self.TARGET_RADIUS, jnp.linalg.norm(obj_init - target))
        tcp_to_obj = jnp.linalg.norm(self.tcp_center(d) - obj)
        object_grasped = tolerance_long_tail(tcp_to_obj, 0.0, self.TARGET_RADIUS,
                                             jnp.linalg.norm(self.init_tcp - obj_init))
        reward = 8 * hamacher_product(object_grasped, in_place)
        reward = jnp.where(obj_to_target < self.TARGET_RADIUS, 10.0, reward)
        return reward, {"success": obj_to_target <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj}


class Soccer(SawyerMJX):
    """``soccer-v3``: push the ball into the goal (``sawyer_soccer_v3.py``; reward "v2", lines 227-266; success:
    the unscaled ball-goal distance within 0.07, lines 71-82, while the reward's 10 uses the x-scaled one). The goal
    (``goal_whole``) is moved every episode."""

    name = "metaworld-soccer"
    xml = "sawyer_xyz/sawyer_soccer.xml"
    obj_low, obj_high = (-0.1, 0.6, 0.03), (0.1, 0.7, 0.03)
    goal_low, goal_high = (-0.1, 0.8, 0.0), (0.1, 0.9, 0.0)
    obj_pos = obj_quat = ("body", "soccer_ball")
    moved_bodies = ("goal_whole",)
    # The census pairs: the ball with the table, the fingers and the goal's meshes; the fingers with the table
    # (they drag on it, every step) and the goal meshes; the gripper base (as a box) with the goal meshes and ball.
    HAND = "right_hand#0"
    GOAL_MESHES = ("goal_whole#3", "goal_whole#4", "goal_whole#5")
    contacts = (("objGeom", ("body:tablelink",) + FINGERS + GOAL_MESHES), (FINGERS, ("body:tablelink",) + GOAL_MESHES),
                (HAND, GOAL_MESHES + ("objGeom",)))
    boxes = (HAND,)
    OBJ_RADIUS = 0.013
    TARGET_RADIUS = 0.07
    OBJ_Z = 0.03              # init_config["obj_init_pos"][2]: the ball is dropped from there

    def too_close(self, rand_vec):
        return jnp.linalg.norm(rand_vec[:2] - rand_vec[3:5]) < 0.15             # reset_model, lines 115-118

    def reset_to(self, rand_vec):
        obj_init = jnp.concatenate([rand_vec[:2], jnp.array([self.OBJ_Z])])
        target = rand_vec[3:]
        return self.place({9: obj_init}, obj_init, target, target[None])

    def evaluate(self, d, action, obs, state):
        obj, target, obj_init = obs[4:7], state.target_pos, state.obj_init_pos
        x_scaling = jnp.array([3.0, 1.0, 1.0])
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        target_to_obj = jnp.linalg.norm((obj - target) * x_scaling)
        target_to_obj_init = jnp.linalg.norm((obj - obj_init) * x_scaling)     # sic: the ball, not the goal
        in_place = tolerance_long_tail(target_to_obj, 0.0, self.TARGET_RADIUS, target_to_obj_init)
        goal_line = target[1] - 0.1
        off_side = (obj[1] > goal_line) & (jnp.abs(obj[0] - target[0]) > 0.10)
        in_place = jnp.where(off_side, jnp.clip(in_place - 2 * ((obj[1] - goal_line) / (1 - goal_line)), 0.0, 1.0),
                             in_place)
        object_grasped = self.y_caging_reward(d, obj, obj_init, self.OBJ_RADIUS, self.OBJ_RADIUS + 0.01, 0.005)
        reward = 3 * object_grasped + 6.5 * in_place
        reward = jnp.where(target_to_obj < self.TARGET_RADIUS, 10.0, reward)
        obj_to_target = jnp.linalg.norm(obj - target)
        return reward, {"success": obj_to_target <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj}


class PegUnplugSide(SawyerMJX):
    """``peg-unplug-side-v3``: pull the plug sideways out of its socket (``sawyer_peg_unplug_side_v3.py``; reward
    "v2", lines 118-170; success within 0.07, line 75). The socket box is moved every episode and the plug put in
    it; the plug's cylinder collider becomes a prism."""

    name = "metaworld-peg-unplug-side"
    xml = "sawyer_xyz/sawyer_peg_unplug_side.xml"
    obj_low, obj_high = (-0.25, 0.6, -0.001), (-0.15, 0.8, 0.001)
    goal_low, goal_high = (-0.056, 0.6, 0.13), (0.044, 0.8, 0.132)      # obj_low/high + (0.194, 0, 0.131)
    rand_space = (obj_low, obj_high)                                    # the box position only
    obj_pos = ("site", "pegEnd")
    obj_quat = ("xquat", "plug1")
    moved_bodies = ("box",)
    object_dofs = ((9, 3),)   # its _set_obj_xyz (lines 97-103) zeroes qvel[9:12] only and resets the quaternion
    # The census pairs: the plug's box plug1#7 with the fingers; its outer sphere plug1#6 with the fingers; its
    # inner sphere plug1#4 and its disc plug1#5 (the prism) with the socket's walls box#2-#6; the disc with the
    # fingers; the gripper base (as a box) with the disc and the plug's box.
    HAND = "right_hand#0"
    WALLS = tuple(f"box#{k}" for k in range(2, 7))
    contacts = (("plug1#7", FINGERS), ("plug1#6", FINGERS), ("plug1#4", WALLS), ("plug1#5", WALLS + FINGERS),
                (HAND, ("plug1#5", "plug1#7")))
    boxes = (HAND,)
    prisms = ("plug1#5",)
    info_keys = SawyerMJX.info_keys + ("grasp_success",)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._peg_end = self._id("site", "pegEnd")

    def reset_to(self, rand_vec):
        pos_box = rand_vec
        pos_plug = pos_box + jnp.array([0.044, 0.0, 0.131])
        target = pos_plug + jnp.array([0.15, 0.0, 0.0])
        qpos_at = {9: jnp.concatenate([pos_plug, jnp.array([1.0, 0.0, 0.0, 0.0])])}
        state, obs = self.place(qpos_at, jnp.zeros(3), target, pos_box[None])
        # obj_init_pos is the pegEnd site once the plug is in place (reset_model, line 112).
        return state.replace(obj_init_pos=state.data.site_xpos[self._peg_end]), obs

    def evaluate(self, d, action, obs, state):
        obj, tcp_opened, target, obj_init = obs[4:7], obs[3], state.target_pos, state.obj_init_pos
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        obj_to_target = jnp.linalg.norm(obj - target)
        object_grasped = self.base_caging_reward(d, action, obj, obj_init, obj_radius=0.025, pad_success_thresh=0.05,
                                                 object_reach_radius=0.01, xz_thresh=0.005,
                                                 desired_gripper_effort=0.8, high_density=True)
        in_place = tolerance_long_tail(obj_to_target, 0.0, 0.05, jnp.linalg.norm(obj_init - target))
        grasp_success = (tcp_opened > 0.5) & (obj[0] - obj_init[0] > 0.015)
        reward = 2 * object_grasped
        reward = jnp.where(grasp_success & (tcp_to_obj < 0.035), 1 + 2 * object_grasped + 5 * in_place, reward)
        reward = jnp.where(obj_to_target <= 0.05, 10.0, reward)
        return reward, {"success": obj_to_target <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj, "grasp_success": grasp_success}


class CoffeePush(SawyerMJX):
    """``coffee-push-v3``: push the mug under the coffee machine's spout (``sawyer_coffee_push_v3.py``; reward
    "v2", lines 130-178; success within 0.07, line 77). The machine is moved every episode; the mug's two
    cylinders become prisms."""

    name = "metaworld-coffee-push"
    xml = "sawyer_xyz/sawyer_coffee.xml"
    hand_init_pos = (0.0, 0.4, 0.2)
    obj_low, obj_high = (-0.1, 0.55, -0.001), (0.1, 0.65, 0.001)
    goal_low, goal_high = (-0.05, 0.7, -0.001), (0.05, 0.75, 0.001)
    obj_pos = ("body", "obj")
    obj_quat = ("geom", "mug")
    moved_bodies = ("coffee_machine",)
    # The mug's free joint is qpos[0:7] here; its _set_obj_xyz (lines 101-106) sets qpos[0:3] and zeroes
    # qvel[9:15], which are arm and finger velocities, not the mug's (a Meta-World quirk, kept).
    object_dofs = ((9, 6),)
    # The census pairs: the mug's cylinders obj#2, obj#3 (prisms) with the table and the fingers; also with the
    # machine's base box coffee_machine#10, which a random policy can push the mug into (the spout and the
    # machine's other colliders are above the mug).
    MUG = ("obj#2", "obj#3")
    contacts = ((MUG, ("body:tablelink",) + FINGERS + ("coffee_machine#10",)),)
    prisms = MUG
    info_keys = SawyerMJX.info_keys

    def too_close(self, rand_vec):
        return jnp.linalg.norm(rand_vec[:2] - rand_vec[3:5]) < 0.15             # reset_model, lines 111-112

    def reset_to(self, rand_vec):
        pos_mug, goal = rand_vec[:3], rand_vec[3:]
        return self.place({0: pos_mug}, pos_mug, goal, (goal + jnp.array([0.0, 0.22, 0.0]))[None])

    def evaluate(self, d, action, obs, state):
        obj, tcp_opened, target, obj_init = obs[4:7], obs[3], state.target_pos, state.obj_init_pos
        scale = jnp.array([2.0, 2.0, 1.0])
        target_to_obj = jnp.linalg.norm((obj - target) * scale)
        in_place = tolerance_long_tail(target_to_obj, 0.0, 0.05, jnp.linalg.norm((obj_init - target) * scale))
        tcp_to_obj = jnp.linalg.norm(obj - self.tcp_center(d))
        object_grasped = self.base_caging_reward(d, action, obj, obj_init, obj_radius=0.02, pad_success_thresh=0.05,
                                                 object_reach_radius=0.04, xz_thresh=0.05,
                                                 desired_gripper_effort=0.7, medium_density=True)
        reward = hamacher_product(object_grasped, in_place)
        reward = jnp.where((tcp_to_obj < 0.04) & (tcp_opened > 0), reward + 1.0 + 5.0 * in_place, reward)
        reward = jnp.where(target_to_obj < 0.05, 10.0, reward)
        obj_to_target = jnp.linalg.norm(obj - target)
        return reward, {"success": obj_to_target <= 0.07, "near_object": tcp_to_obj <= 0.03,
                        "grasp_reward": object_grasped, "in_place_reward": in_place, "obj_to_target": obj_to_target,
                        "tcp_to_obj": tcp_to_obj}


class ButtonPressTopdown(SawyerMJX):
    """``button-press-topdown-v3``: press the button down from above (``sawyer_button_press_topdown_v3.py``;
    reward "v2", lines 122-160; success: the button within 0.024 of the hole's height, line 75). The button box is
    moved every episode; the button's two collidable cylinders become prisms."""

    name = "metaworld-button-press-topdown"
    xml = "sawyer_xyz/sawyer_button_press_topdown.xml"
    hand_init_pos = (0.0, 0.4, 0.2)
    obj_low, obj_high = (-0.1, 0.8, 0.115), (0.1, 0.9, 0.115)
    goal_low, goal_high = SawyerMJX.hand_low, SawyerMJX.hand_high          # its goal space is the hand box
    rand_space = (obj_low, obj_high)
    obj_quat = ("xquat", "button")
    moved_bodies = ("box",)
    object_dofs = ()          # reset_model does not call _set_obj_xyz: the button stays where the hand reset left it
    # The census pairs: the button's cylinders box#10, box#11 (prisms; box#9 never touches) with the button box's
    # colliders box#3-#6 (resting contacts, every step) and the fingers; the fingers with the box's top box#3.
    BUTTON = ("box#10", "box#11")
    contacts = ((BUTTON, ("box#3", "box#4", "box#5", "box#6") + FINGERS), (FINGERS, ("box#3",)))
    prisms = BUTTON
    BUTTON_OFFSET = (0.0, 0.0, 0.193)                                    # _get_pos_objects, line 92

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._button, self._hole = self._id("body", "button"), self._id("site", "hole")
        self._start = self._id("site", "buttonStart")
        # _obj_to_target_init = |hole z - buttonStart z| after reset_model's forward. Both sites are fixed in the
        # box and the box's z is the same every episode, so it is a constant: computed once, on MuJoCo's C engine.
        mujoco, m = self._mujoco, self.mj_model
        d = mujoco.MjData(m)
        d.qpos[:] = self._reset_state["qpos"]
        saved = m.body_pos[self._moved].copy()
        m.body_pos[self._moved] = self.obj_low
        mujoco.mj_forward(m, d)
        m.body_pos[self._moved] = saved
        self._obj_to_target_init = float(abs(d.site_xpos[self._hole][2] - d.site_xpos[self._start][2]))

    def object_pos(self, d):
        return d.xpos[self._button] + jnp.asarray(self.BUTTON_OFFSET)

    def reset_to(self, rand_vec):
        state, obs = self.place({}, rand_vec, jnp.zeros(3), rand_vec[None])
        target = state.data.site_xpos[self._hole]                       # after the forward with the moved box
        return state.replace(target_pos=target), obs.at[36:].set(self._goal_obs(target))   # reset obs: unclipped

    def evaluate(self, d, action, obs, state):
        obj, target = obs[4:7], state.target_pos
        tcp = self.tcp_center(d)
        tcp_to_obj = jnp.linalg.norm(obj - tcp)
        tcp_to_obj_init = jnp.linalg.norm(obj - self.init_tcp)              # sic: the current button
        obj_to_target = jnp.abs(target[2] - obj[2])
        # _obj_to_target_init = |hole z - buttonStart z| at reset: both are fixed in the box, whose z never changes.
        near_button = tolerance_long_tail(tcp_to_obj, 0.0, 0.01, tcp_to_obj_init)
        button_pressed = tolerance_long_tail(obj_to_target, 0.0, 0.005, self._obj_to_target_init)
        reward = 5 * hamacher_product(1 - obs[3], near_button)
        reward = jnp.where(tcp_to_obj <= 0.03, reward + 5 * button_pressed, reward)
        return reward, {"success": obj_to_target <= 0.024, "near_object": tcp_to_obj <= 0.05,
                        "grasp_reward": near_button, "in_place_reward": button_pressed,
                        "obj_to_target": obj_to_target, "tcp_to_obj": tcp_to_obj}


# Every task class; ``REGISTERED`` are the ones checked against CPU Meta-World (their scripted policy solves them
# in the port about as often as on CPU; docs/metaworld-notes.md, section 8): only those are in ``envs.make``.
TASKS = {"push-back": PushBack, "sweep-into": SweepInto, "peg-insert-side": PegInsertSide, "plate-slide": PlateSlide,
         "soccer": Soccer, "peg-unplug-side": PegUnplugSide, "coffee-push": CoffeePush,
         "button-press-topdown": ButtonPressTopdown}
REGISTERED = ("push-back", "sweep-into", "peg-insert-side", "plate-slide", "soccer", "peg-unplug-side", "coffee-push",
              "button-press-topdown")


def make(task: str, **options) -> SawyerMJX:
    """``make("push-back", episode_length=500, goal_observable=True)``; a registered task is also
    ``envs.make("metaworld-push-back", ...)``."""
    if task not in TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}: ported so far: {', '.join(sorted(TASKS))}")
    return TASKS[task](**options)


def _factory(task: str):
    def factory(**options) -> SawyerMJX:
        return make(task, **options)
    return factory


# Listed by ``envs.names()`` whether or not metaworld is installed; building one without it raises ImportError.
for _task in REGISTERED:
    register(f"metaworld-{_task}")(_factory(_task))
