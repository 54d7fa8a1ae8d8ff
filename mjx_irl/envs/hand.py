"""The shared Adroit hand base: model loading, the MJX edits every task needs, and the env step.

The models are the ones shipped inside the ``gymnasium-robotics`` wheel (the reference CPU envs
``AdroitHand*-v1``). Every change MJX needs is made here in code with ``mujoco.MjSpec``; nothing is copied.

Edits common to all tasks (each changes what is said, nothing else):
- Collisions only through explicit contact pairs (every geom's contype/conaffinity set to 0). The shipped model
  collides everything with everything that has conaffinity 1, which MJX turns into hundreds of contact slots
  (computed every substep, whether touching or not). The pairs each task lists keep the contacts its behaviour needs:
  hand against the object, the object against the world, the hand against table/board/door. Each pair carries the
  contact parameters MuJoCo would have mixed for that geom pair (condim max, friction max, solref/solimp averaged,
  margins and gaps summed as MuJoCo 4 does), so a contact that exists in both models behaves the same.
- The table box becomes a plane at the table top (z = 0). Above the 0.9 m x 0.9 m table top nothing changes; beyond
  its edge, things rest at z = 0 instead of falling to the floor. Planes collide cheaply with every primitive,
  cylinders included, which boxes do not in MJX.
- Margins of pairs that MJX handles with its convex (GJK/EPA) path are set to 0: MJX registers those contacts only on
  penetration, so a margin there would make CPU MuJoCo and MJX disagree (findings note: ~0.7 mm in resting height).
- ``noslip_iterations = 0``: MJX ignores noslip; setting it to 0 makes CPU MuJoCo simulate the same thing.
- Newton solver iterations and line-search iterations from ``SimConfig`` (findings note: the shipped 20/50 cost 3-5x more).
- Sensors the envs do not read are removed (only hammer reads its nail touch sensor).
- A contact cap (``SimConfig.max_contact_points``): MJX gives every pair its fixed contact slots and the solver
  works on all of them, touching or not (hammer: 171 slots, 934 constraint rows). The cap keeps, per contact
  dimension, only the deepest ``max_contact_points`` slots for the solver. While fewer contacts than that are
  active, nothing changes (an inactive slot exerts no force); ``metrics["contact_cap_reached"]`` says when a
  capped group was full, i.e. when a contact may have been dropped.
- An optional pair cull (``SimConfig.max_geom_pairs``, off by default): MJX's broad phase, which passes only the
  pairs with the nearest bounding spheres of each larger collision group to the narrow phase (hammer's capsule-box
  group has 19 pairs, door's 26, pen's capsule-mesh 15). The same flag says when a culled pair could have touched.

Task parameters that the reference reset writes into the *model* (board height, door frame position, pen target
orientation, relocate object start and target) stay model fields: each env carries its values in ``State.info``
and ``task_model(params)`` writes them into its own copy of those few model arrays (``body_pos``, ``body_quat``,
``site_pos``) inside the vmapped step. That is exactly what the reference does, for every env of a batch. Mocap
bodies would be cheaper to write, but MJX 3.17's kinematics places a mocap body's *children* from the model's
``body_pos`` (the nail would stay behind its board, the door behind its frame).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path
from types import MappingProxyType
from typing import Any, Iterable, Mapping, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):  # MJX prints that its optional Warp backend is absent; we use jax
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver  # its grouping of pairs, which the pair cull works on

from mjx_irl.envs.types import State

FRAME_SKIP = 5  # reference envs: frame_skip=5 with timestep 0.002 s (10 ms per env step)

FINGERTIPS = ("C_ffdistal", "C_mfdistal", "C_rfdistal", "C_lfdistal", "C_thdistal")
MIDDLES = ("C_ffmiddle", "C_mfmiddle", "C_rfmiddle", "C_lfmiddle", "C_thmiddle")
PROXIMALS = ("C_ffproximal", "C_mfproximal", "C_rfproximal", "C_lfproximal", "C_thproximal")
PALM = ("C_palm0", "C_palm1", "C_lfmetacarpal")
ARM = ("C_forearm1", "C_wrist")
HAND = FINGERTIPS + MIDDLES + PROXIMALS + PALM
TABLE = "table_top"  # the table geom is unnamed as shipped; build_model names it
# Every hand geom against the table top (planes are the cheapest pairs). Findings: door and relocate change without
# hand-table contacts; the one-step parity test found middle phalanges on the table in relocate.
WORLD_PAIRS = [(g, TABLE) for g in HAND + ARM]

# MuJoCo's least friction coefficient (mjMINMU): a condim-3 stand-in for the frictionless condim-1 self-collisions.
SELF_COLLISION_FRICTION = 1e-5

# Types whose pairs MJX collides analytically or by signed distance (cylinders: SDF), which honours margins; a pair
# with any other type goes through MJX's convex path, which does not.
_PRIMITIVES = {int(t) for t in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                                mujoco.mjtGeom.mjGEOM_CYLINDER)}


def asset_dir() -> Path:
    """The Adroit models inside the installed gymnasium-robotics wheel (found without importing the package, whose
    import needs rendering and multi-agent dependencies that a GPU box may lack)."""
    import importlib.util

    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or spec.origin is None:
        raise ImportError("gymnasium-robotics is not installed; it ships the Adroit models (pip install gymnasium-robotics)")
    return Path(spec.origin).parent / "envs" / "assets" / "adroit_hand"


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Solver settings. Defaults come from ../shared/notes/mjx-adroit-findings.md and experiments/RESULTS.md."""

    # findings: 4 Newton iterations suffice for all DAPG experts (shipped: 20); hammer's default is 3 (HammerEnv)
    solver_iterations: int = 4
    # RESULTS.md "Fewer line-search iterations" and "Line search 4": in MJX, 6 gives the results of 12 and 4 those
    # of 6 (the one-step parity tests unchanged; the released experts and our relocate and pen policies keep their
    # success; CPU MuJoCo's line search differs: there 8 broke the hammer expert). MJX runs every one of them under
    # vmap (a fixed-length scan), so fewer is less work. (Shipped: 50; findings note: 12; 6 until 2026-12-24.)
    ls_iterations: int = 4
    hand_self_collisions: bool = True  # the 19 finger-finger pairs the shipped model lists explicitly
    # ours (RESULTS.md, "contact cap" and "Contact cap 16"): at most this many contacts of each condim reach the
    # solver, the deepest first (MJX's ``max_contact_points``); the most ever active at once was 15 (hammer expert).
    # At 16 the released experts and our policies keep their MJX success (the cap reached on 0.06 % of the hammer
    # expert's steps), and hammer's constraint rows go from 444 to 280: +31 % env steps/s at 8192 envs, +10 % at
    # 200, on an H100. (32 until 2026-12-24, thirty-first session.) -1: no cap.
    max_contact_points: int = 16
    # MJX's broad phase (its ``max_geom_pairs``): in each collision group (one geom-type pair and condim) of more
    # pairs than this, planes excepted, only this many pairs, those whose bounding spheres are nearest, reach the
    # narrow phase, so its per-env work shrinks. A culled pair cannot touch while the flag below stays False.
    # -1: off (the default: its GPU gain is unmeasured; the findings note timed 8 only together with a contact cap
    # of 24, on the shipped contact set).
    max_geom_pairs: int = -1
    # "pyramidal" (shipped) or "elliptic": a candidate stand-in for the reference's noslip, which MJX lacks
    # (RESULTS.md, "The gap is mostly noslip"). MJX has no condim-1 contacts under elliptic cones, so there the
    # hand self-collision pairs (condim 1, frictionless, as shipped) become condim 3 with MuJoCo's least friction
    # (RESULTS.md: dropping them instead took hammer's one-step parity from 1.5e-3 to 2.0e-2; this keeps 1.4e-3).
    cone: str = "pyramidal"
    # "newton" (shipped) or "cg": MuJoCo's conjugate-gradient solver needs no Hessian, so no batched Cholesky of
    # it per iteration (RESULTS.md, "One env step at the IRL run's batch": the Cholesky and triangular-solve
    # kernels are among the costliest of a small-batch step), at the price of slower convergence: the released
    # experts need 16 CG iterations in MJX, against 4 Newton ones (RESULTS.md, "MuJoCo's CG solver in MJX").
    solver: str = "newton"

    def __post_init__(self):
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"cone must be 'pyramidal' or 'elliptic', got {self.cone!r}")
        if self.solver not in ("newton", "cg"):
            raise ValueError(f"solver must be 'newton' or 'cg', got {self.solver!r}")


def sim_changes(items: Sequence[str]) -> dict[str, Any]:
    """The ``SimConfig`` fields that ``NAME=VALUE`` items set, each VALUE read as the type of that field's default.

    Raises:
      ValueError: for an unknown field, a value of the wrong type, or one ``SimConfig`` refuses.
    """
    defaults = SimConfig()
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    booleans = {"true": True, "1": True, "false": False, "0": False}
    changes = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in fields:
            raise ValueError(f"--sim {item!r}: unknown field {name!r} (fields: {', '.join(sorted(fields))})")
        kind = type(getattr(defaults, name))
        try:
            changes[name] = booleans[value.lower()] if kind is bool else kind(value)
        except (KeyError, ValueError):
            expected = {bool: "true or false", int: "an integer", float: "a number"}.get(kind, kind.__name__)
            raise ValueError(f"--sim {item!r}: {name} takes {expected}") from None
    dataclasses.replace(defaults, **changes)  # SimConfig's own checks (cone, solver)
    return changes


def sim_config(items: Sequence[str], base: SimConfig) -> SimConfig:
    """``base`` with the ``NAME=VALUE`` items of ``sim_changes`` set (``evaluate --sim``, ``transfer.py --sim``;
    run.py keeps the changes themselves in ``RunOptions.sim``)."""
    return dataclasses.replace(base, **sim_changes(items))


def sim_config_from_json(data: Mapping[str, Any], base: SimConfig) -> SimConfig:
    """The ``SimConfig`` a JSON object records (``dataclasses.asdict`` of one: a run's ``config.json`` "sim", an
    export's ``spec.json`` "sim"); a field it lacks, added since it was written, takes ``base``'s (the task's
    default, ``AdroitHandEnv.default_sim``).

    Raises:
      ValueError: for a field ``SimConfig`` does not have, or a value it refuses.
    """
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    if unknown := sorted(set(data) - fields):
        raise ValueError(f"unknown SimConfig field(s) {', '.join(unknown)}")
    return dataclasses.replace(base, **data)


def sim_differences(sim: SimConfig, base: SimConfig) -> tuple[tuple[str, Any], ...]:
    """``(name, value)`` of each field of ``sim`` whose value differs from ``base``'s, in field order."""
    return tuple((f.name, getattr(sim, f.name)) for f in dataclasses.fields(SimConfig)
                 if getattr(sim, f.name) != getattr(base, f.name))


def reference_model(task: str) -> mujoco.MjModel:
    """The model exactly as the reference env compiles it (before its actuator edits)."""
    return mujoco.MjModel.from_xml_path(str(asset_dir() / f"adroit_{task}.xml"))


def set_reference_actuation(model: mujoco.MjModel) -> None:
    """The actuator gains and biases the reference envs set in ``__init__`` (position servos; wrist/arm kp 10)."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(model.nu)]
    wr0, wr1 = names.index("A_WRJ1"), names.index("A_WRJ0") + 1
    ff0, th1 = names.index("A_FFJ3"), names.index("A_THJ0") + 1
    model.actuator_gainprm[wr0:wr1, :3] = np.array([10, 0, 0])
    model.actuator_gainprm[ff0:th1, :3] = np.array([1, 0, 0])
    model.actuator_biasprm[wr0:wr1, :3] = np.array([0, -10, 0])
    model.actuator_biasprm[ff0:th1, :3] = np.array([0, -1, 0])


def _mixed_pair_params(ref: mujoco.MjModel, g1: int, g2: int) -> dict[str, Any]:
    """The contact parameters MuJoCo mixes for a dynamically found pair (mj_contactParam), for an explicit pair."""
    if ref.geom_priority[g1] != ref.geom_priority[g2]:
        src = g1 if ref.geom_priority[g1] > ref.geom_priority[g2] else g2
        fr = ref.geom_friction[src]
        solref, solimp = ref.geom_solref[src], ref.geom_solimp[src]
        condim = int(ref.geom_condim[src])
    else:
        fr = np.maximum(ref.geom_friction[g1], ref.geom_friction[g2])
        s1, s2 = ref.geom_solmix[g1], ref.geom_solmix[g2]
        mix = 0.5 if (s1 < mujoco.mjMINVAL and s2 < mujoco.mjMINVAL) else s1 / (s1 + s2)
        solref = mix * ref.geom_solref[g1] + (1 - mix) * ref.geom_solref[g2]
        solimp = mix * ref.geom_solimp[g1] + (1 - mix) * ref.geom_solimp[g2]
        condim = int(max(ref.geom_condim[g1], ref.geom_condim[g2]))
    return dict(
        condim=condim,
        friction=[fr[0], fr[0], fr[1], fr[2], fr[2]],
        solref=list(solref),
        solimp=list(solimp),
        # MuJoCo 4 adds the two geoms' margins and gaps (seen: includemargin 0.001 for two 0.0005 margins).
        margin=float(ref.geom_margin[g1] + ref.geom_margin[g2]),
        gap=float(ref.geom_gap[g1] + ref.geom_gap[g2]),
    )


def keep_reference_inertia(spec: mujoco.MjSpec, ref: mujoco.MjModel, body_name: str) -> None:
    """Pin a body's mass and inertia to the shipped values, so geometry stand-ins don't change its dynamics."""
    b = ref.body(body_name).id
    body = spec.body(body_name)
    body.explicitinertial = True
    body.mass = float(ref.body_mass[b])
    body.ipos = ref.body_ipos[b].copy()
    body.iquat = ref.body_iquat[b].copy()
    body.inertia = ref.body_inertia[b].copy()


def name_geom(spec: mujoco.MjSpec, body_name: str, index: int, name: str) -> mujoco.MjsGeom:
    geom = spec.body(body_name).geoms[index]
    geom.name = name
    return geom


def build_model(
    task: str,
    edit_task: Any,
    contact_pairs: Iterable[tuple[str, str]],
    sim: SimConfig,
    keep_sensors: tuple[str, ...] = (),
) -> mujoco.MjModel:
    """Load the shipped model of ``task``, apply the common edits and ``edit_task(spec, ref)``, compile.

    ``edit_task`` names geoms it pairs and makes its geometry stand-ins; ``contact_pairs`` (geom names) are the
    only collisions left.
    """
    ref = reference_model(task)
    spec = mujoco.MjSpec.from_file(str(asset_dir() / f"adroit_{task}.xml"))
    table = name_geom(spec, "table", 0, TABLE)
    table.type = mujoco.mjtGeom.mjGEOM_PLANE
    table.pos = [0.0, 0.0, 0.0]  # shipped box: centre z = -0.025, half height 0.025, so its top is at z = 0
    table.size = [0.45, 0.45, 0.025]
    edit_task(spec, ref)

    # Pair parameters come from the shipped geoms; pair geometry types from the edited ones.
    edited = spec.compile()
    # Edits only rename and retype geoms, so an edited geom's id is its shipped geom's id.
    assert ref.ngeom == edited.ngeom and np.array_equal(ref.geom_bodyid, edited.geom_bodyid), \
        "the task's edits added, removed or moved geoms"
    for g in spec.geoms:
        g.contype = 0
        g.conaffinity = 0
    for p in list(spec.pairs):  # the shipped explicit pairs are the hand self-collisions
        if not sim.hand_self_collisions:
            spec.delete(p)
        elif sim.cone == "elliptic":
            p.condim = 3
            p.friction = [SELF_COLLISION_FRICTION] * 2 + list(p.friction[2:])
    for n1, n2 in contact_pairs:
        e1, e2 = edited.geom(n1).id, edited.geom(n2).id
        params = _mixed_pair_params(ref, e1, e2)
        if not {int(edited.geom_type[e1]), int(edited.geom_type[e2])} <= _PRIMITIVES:
            params["margin"] = 0.0
        spec.add_pair(geomname1=n1, geomname2=n2, **params)

    for s in list(spec.sensors):
        if s.name not in keep_sensors:
            spec.delete(s)
    spec.option.noslip_iterations = 0
    spec.option.iterations = sim.solver_iterations
    spec.option.ls_iterations = sim.ls_iterations
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if sim.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.solver = mujoco.mjtSolver.mjSOL_CG if sim.solver == "cg" else mujoco.mjtSolver.mjSOL_NEWTON
    if sim.max_contact_points >= 0:
        spec.add_numeric(name="max_contact_points", data=[sim.max_contact_points])  # read by MJX's collision
    if sim.max_geom_pairs >= 0:
        spec.add_numeric(name="max_geom_pairs", data=[sim.max_geom_pairs])  # read by MJX's collision
    model = spec.compile()
    set_reference_actuation(model)
    return model


def pairs(group_a: Iterable[str], group_b: Iterable[str]) -> list[tuple[str, str]]:
    return [(a, b) for a in group_a for b in group_b]


class AdroitHandEnv:
    """Base class of the four Adroit tasks: MJX model, action mapping, frame-skipped step, State bookkeeping.

    Subclasses set the task constants and implement ``_edit_spec``, ``_contact_pairs``, ``sample_params``,
    ``_apply_params`` and ``observe``.
    """

    task: str
    episode_length: int
    observation_size: int
    task_feature_indices: tuple[int, ...]
    keep_sensors: tuple[str, ...] = ()
    # SimConfig fields this task sets otherwise (``default_sim``): a setting that passes this task's fidelity checks
    # and fails another's stays out of SimConfig's defaults. Empty: SimConfig's.
    sim_defaults: Mapping[str, Any] = MappingProxyType({})

    @classmethod
    def default_sim(cls) -> SimConfig:
        """``SimConfig()`` with the task's ``sim_defaults`` set: what ``make(task)`` simulates."""
        return dataclasses.replace(SimConfig(), **cls.sim_defaults)

    def __init__(self, sim: SimConfig | None = None):
        """``sim``: the MJX settings; None: the task's (``default_sim``)."""
        sim = self.default_sim() if sim is None else sim
        self.sim = sim
        self.mj_model = build_model(self.task, self._edit_spec, self._contact_pairs(sim), sim, self.keep_sensors)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.action_size = int(self.mj_model.nu)
        ctrlrange = self.mj_model.actuator_ctrlrange
        self._act_mean = jnp.asarray(ctrlrange.mean(axis=1), jnp.float32)
        self._act_rng = jnp.asarray(0.5 * (ctrlrange[:, 1] - ctrlrange[:, 0]), jnp.float32)
        self._init_qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        # Contact slots of each condim group that the cap cut to exactly max_contact_points (MJX keeps the contact
        # arrays of its jax implementation in ``Data._impl``; their layout, grouped by condim, is static).
        dims = np.asarray(mjx.make_data(self.mjx_model)._impl.contact.dim)
        cap = sim.max_contact_points
        self._capped_slots = tuple(
            np.flatnonzero(dims == c) for c in np.unique(dims) if cap >= 0 and np.sum(dims == c) == cap
        )
        self._widest_margin = float(np.max(self.mj_model.pair_margin, initial=0.0))  # MJX: includemargin = margin
        # The collision groups that MJX's broad phase culls to max_geom_pairs, as (geom1, geom2) index arrays, in the
        # grouping of MJX's collision driver (geom types and condim); planes and height fields are never culled.
        self._culled_groups = tuple(
            (np.array([g1 for g1, _, _ in pairs]), np.array([g2 for _, g2, _ in pairs]))
            for key, pairs in collision_driver._geom_groups(self.mj_model).items()
            if 0 <= sim.max_geom_pairs < len(pairs) and not set(key.types) & collision_driver._GEOM_NO_BROADPHASE
        )
        self._geom_rbound = jnp.asarray(self.mj_model.geom_rbound, jnp.float32)

    # --- task hooks -------------------------------------------------------------------------------------------
    def _edit_spec(self, spec: mujoco.MjSpec, ref: mujoco.MjModel) -> None:
        raise NotImplementedError

    def _contact_pairs(self, sim: SimConfig) -> list[tuple[str, str]]:
        raise NotImplementedError

    def sample_params(self, key: jax.Array) -> dict[str, jax.Array]:
        """The per-episode task parameters the reference ``reset_model`` draws."""
        raise NotImplementedError

    def task_model(self, params: dict[str, jax.Array]) -> mjx.Model:
        """The MJX model of one env: the shared model with this env's task parameters written in."""
        return self.mjx_model

    def observe(self, data: mjx.Data, params: dict[str, jax.Array]) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(obs, dense v0 reward, goal_achieved) of ``data`` as the reference computes them after a step."""
        raise NotImplementedError

    # --- shared machinery -------------------------------------------------------------------------------------
    def make_data(
        self, qpos: jax.Array, qvel: jax.Array, params: dict[str, jax.Array], dynamics: bool = True
    ) -> mjx.Data:
        """MJX data holding a physical state and task parameters.

        ``dynamics`` (static): everything the reference's ``mj_forward`` computes (``mjx.forward``: positions,
        contacts, sensors, constraint forces, accelerations), or, when False, positions alone (``mjx.kinematics``;
        contacts, forces, accelerations and sensors keep ``mjx.make_data``'s zeros). An env step needs no more than
        the latter, since ``mjx.step`` recomputes everything from qpos, qvel, ctrl and ``qacc_warmstart`` (which
        ``mjx.forward`` leaves at zero too), and the observations read positions only, apart from hammer's touch
        sensor, which reads 0 at the reference's reset states as under ``mjx.forward``
        (``test_env_fidelity.test_reset_computes_positions_only_and_changes_nothing``).
        """
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype), qvel=jnp.asarray(qvel, data.qvel.dtype))
        model = self.task_model(params)
        return mjx.forward(model, data) if dynamics else mjx.kinematics(model, data)

    def reset(self, key: jax.Array) -> State:
        """A fresh episode at the reference's initial state, with task parameters drawn from ``key``.

        Positions only (``init_state(..., dynamics=False)``). Through ``mjx.forward`` every program that resets
        compiled a second copy of the whole physics pipeline next to the step's, which recomputes all of it: the
        paper preset's hammer setup took 101-104 s on the CPU against 74-77 s now (RESULTS.md, 2026-12-25).
        """
        params = self.sample_params(key)
        qpos, qvel = self.initial_qpos_qvel(params)
        return self.init_state(qpos, qvel, params, dynamics=False)

    def init_state(
        self, qpos: jax.Array, qvel: jax.Array, params: dict[str, jax.Array], dynamics: bool = True
    ) -> State:
        """A fresh episode's State at a given physical state (``reset`` uses the reference's initial one).

        ``dynamics`` (static) as in ``make_data``: False for states whose touch sensor reads 0 (nothing touches
        hammer's nail), such as the reference's resets.
        """
        data = self.make_data(qpos, qvel, params, dynamics)
        obs, _, goal = self.observe(data, params)
        info = dict(params, truncation=jnp.bool_(False), nan_action=jnp.bool_(False))
        metrics = {"goal_achieved": goal, "step": jnp.int32(0), "contact_cap_reached": jnp.bool_(False)}
        return State(data, obs, jnp.float32(0.0), jnp.bool_(False), metrics, info)

    def task_params(self, info: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
        """The task parameters the reset drew, from a ``State.info`` (without its ``truncation`` and ``nan_action``
        flags, which ``init_state`` and ``step`` add)."""
        return {k: v for k, v in info.items() if k not in ("truncation", "nan_action")}

    def initial_qpos_qvel(self, params: dict[str, jax.Array]) -> tuple[jax.Array, jax.Array]:
        """The reference resets to ``init_qpos`` (= qpos0) and zero velocity."""
        return self._init_qpos, jnp.zeros(self.mj_model.nv, jnp.float32)

    def check_action(self, action: jax.Array) -> None:
        """Trace-time check: the action of one env is a float vector of ``action_size``."""
        shape = getattr(action, "shape", None)
        if shape != (self.action_size,):
            raise ValueError(
                f"{self.task}: action must have shape ({self.action_size},) for one env (vmap for batches), "
                f"got {shape}"
            )
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise TypeError(f"{self.task}: action must be a floating-point array, got dtype {action.dtype}")

    def step(self, state: State, action: jax.Array) -> State:
        """One env step: clip to [-1, 1], map to ``mid + a * half_range``, 5 physics substeps.

        NaN entries of the action are replaced by 0 (the middle of each actuator's range) and flagged in
        ``info["nan_action"]``, so a NaN from a policy never reaches the simulator state.
        """
        self.check_action(action)
        nan = jnp.isnan(action)
        action = jnp.where(nan, 0.0, action)
        ctrl = self._act_mean + jnp.clip(action, -1.0, 1.0) * self._act_rng
        data = state.data.replace(ctrl=ctrl.astype(state.data.ctrl.dtype))
        params = self.task_params(state.info)
        model = self.task_model(params)

        def substep(_, carry):
            d, cap_reached = carry
            d = mjx.step(model, d)
            return d, cap_reached | self.contact_cap_reached(d)

        data, cap_reached = jax.lax.fori_loop(0, FRAME_SKIP, substep, (data, jnp.bool_(False)))
        obs, reward, goal = self.observe(data, params)
        step = state.metrics["step"] + 1
        done = step >= self.episode_length
        info = dict(state.info, truncation=done, nan_action=jnp.any(nan))
        metrics = dict(state.metrics, goal_achieved=goal, step=step, contact_cap_reached=cap_reached)
        return state.replace(
            data=data, obs=obs, reward=reward.astype(jnp.float32), done=done, metrics=metrics, info=info
        )

    def contact_cap_reached(self, data: mjx.Data) -> jax.Array:
        """True when a capped condim group or a culled collision group may have dropped an active contact.

        The contact cap keeps the deepest slots, and a slot is active when its distance is below its pair's margin,
        which differs between pairs; so a group counts as full when every kept slot lies within the widest margin
        of any pair. The pair cull keeps the ``max_geom_pairs`` pairs of smallest bounding-sphere distance
        (centre distance less both radii, at the positions the collision used, which ``geom_xpos`` still holds
        after a step); a culled pair's geoms are at least that far apart, so none can touch while the largest kept
        distance is at least the widest margin. While this is False, the model computes what it would without
        either cap (up to the order of the contacts the solver sums over).
        """
        dist = data._impl.contact.dist
        full = [jnp.all(dist[slots] < self._widest_margin) for slots in self._capped_slots]
        for geom1, geom2 in self._culled_groups:
            centres = jnp.linalg.norm(data.geom_xpos[geom2] - data.geom_xpos[geom1], axis=-1)
            bounding = centres - self._geom_rbound[geom1] - self._geom_rbound[geom2]
            farthest_kept = -jax.lax.top_k(-bounding, self.sim.max_geom_pairs)[0][-1]
            full.append(farthest_kept < self._widest_margin)
        return jnp.any(jnp.stack(full)) if full else jnp.bool_(False)

    def from_reference_state(self, state: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, dict]:
        """(qpos, qvel, params) of ours for a reference ``get_env_state()`` dict (DAPG ``init_state_dict``)."""
        raise NotImplementedError

    def to_reference_state(self, qpos, qvel, params) -> dict[str, np.ndarray]:
        """The reference ``set_env_state`` dict for one of our states."""
        raise NotImplementedError
