"""Scene building: the base scene, the UR5e with its suction cup, and a task's object pool.

A task asks for a fixed *pool* of objects (template name and count, e.g. ``(("block", 12),)``);
the builder attaches every object of the pool once, parks each outside the workspace, gives each
graspable object its suction weld (DESIGN section 4), sets MJX's collision limits, and turns all
MJCF names into integer ids once (``SceneIds``), so that simulation code only indexes.

Templates live in ``mjcf/objects/<name>.xml``: one body each, free (it has a ``freejoint``,
and is graspable) or static (a mocap body, placed per episode through ``mocap_pos``). Every
object is a box or a union of boxes. Per-episode sizes are batched model fields: see
``resize_boxes``.

Geom groups: 0 table and mat, 1 objects (rendered), 2 visual markers (rendered), 3 robot.
"""
from __future__ import annotations

import contextlib
import dataclasses
import sys
import warnings
from pathlib import Path
from typing import Sequence

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hclm_jax import config_checks as check
from hclm_jax import workspace as ws

MJCF_DIR = Path(__file__).resolve().parents[2] / "mjcf"
OBJECTS_DIR = MJCF_DIR / "objects"
GROUP_TABLE, GROUP_OBJECT, GROUP_MARKER, GROUP_ROBOT = 0, 1, 2, 3
RENDERED_GROUPS = (GROUP_OBJECT, GROUP_MARKER)
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
CUP_BODY, CUP_GEOM, TIP_SITE = "suction", "suction_cup", "suction_tip"


def template_names() -> tuple[str, ...]:
    """Names of the object templates under ``mjcf/objects``."""
    return tuple(sorted(p.stem for p in OBJECTS_DIR.glob("*.xml")))


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physics and scene settings (DESIGN section 3 lists the measured stable values).

    Attributes:
      timestep: physics step in seconds. 0.005 is inside the measured stable range
        (0.002-0.01 s with Newton 4/4, pyramidal cones, implicitfast).
      solver_iterations: Newton iterations; 1 (the usual MJX locomotion setting) collapses stacks.
      ls_iterations: line-search iterations.
      contact_solref: geom contact time constant (s); at least 2 x timestep. 0.01 cuts the
        penetration of dropped cubes to a few mm (DESIGN section 3).
      weld_solref: suction weld time constant (s); 0.005 keeps a lifted block within 1 mm.
      geom_pairs_per_free_box: ``max_geom_pairs`` = this x number of free boxes (2-2.5 kept piles
        right in the probe); None disables the limit.
      contact_points_per_free_box: ``max_contact_points`` = this x free boxes + 8; None disables.
      robot: attach the UR5e (tests of objects alone may leave it out).
      park_x: x of the first parking spot (behind the robot, outside the workspace); parked
        objects sit on the table in a grid with ``park_spacing`` between them.
      park_spacing: spacing (m) of the parking grid.
    """

    timestep: float = 0.005
    solver_iterations: int = 4
    ls_iterations: int = 4
    contact_solref: float = 0.01
    weld_solref: float = 0.005
    geom_pairs_per_free_box: float | None = 2.5
    contact_points_per_free_box: float | None = 4.0
    robot: bool = True
    park_x: float = -0.6
    park_spacing: float = 0.35

    def __post_init__(self):
        check.above(self, "timestep", 0, unit="s")
        check.require(self, "contact_solref", self.contact_solref >= 2 * self.timestep,
                      f">= twice the timestep ({self.timestep} s) for stable contacts")


@dataclasses.dataclass(frozen=True, eq=False)
class SceneIds:
    """Integer ids of everything simulation code touches (numpy, static).

    N = number of objects in the pool, G = number of geoms in the model.
    """

    template: tuple[str, ...]  # [N] template name of each object
    body: np.ndarray  # [N] body id
    free: np.ndarray  # [N] bool, free (graspable) vs static (mocap)
    qpos_adr: np.ndarray  # [N] start of the object's 7 free-joint qpos, -1 if static
    dof_adr: np.ndarray  # [N] start of its 6 dofs, -1 if static
    mocap: np.ndarray  # [N] mocap id, -1 if free
    weld: np.ndarray  # [N] equality id of its suction weld, -1 if static
    geom_object: np.ndarray  # [G] object index of each geom, -1 for table/robot
    object_geoms: tuple[np.ndarray, ...]  # [N] geom ids of each object
    rendered_geoms: np.ndarray  # geom ids drawn in the heightmap (groups 1, 2)
    park_pos: np.ndarray  # [N, 3] parking position of each object
    arm_qpos_adr: np.ndarray  # [6]
    arm_dof_adr: np.ndarray  # [6]
    arm_actuators: np.ndarray  # [6]
    cup_body: int
    cup_geom: int
    tip_site: int
    table_geom: int

    @property
    def n_objects(self) -> int:
        return len(self.template)

    def objects_of(self, template: str) -> np.ndarray:
        """Object indices of one template, in pool order."""
        return np.array([i for i, t in enumerate(self.template) if t == template], np.int32)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene: the MuJoCo model, its MJX copy and the ids."""

    mj_model: mujoco.MjModel
    model: mjx.Model
    ids: SceneIds
    config: SceneConfig
    pool: tuple[tuple[str, int], ...]


def _is_free(body: mujoco.MjsBody) -> bool:
    return any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in body.joints)


def _park_positions(n: int, config: SceneConfig) -> np.ndarray:
    cols = 6
    i = np.arange(n)
    x = config.park_x - config.park_spacing * (i // cols)
    y = -0.9 + config.park_spacing * (i % cols)
    return np.stack([x, y, np.zeros(n)], axis=1).astype(np.float64)


def build_scene(pool: Sequence[tuple[str, int]], config: SceneConfig | None = None) -> Scene:
    """Assemble the base scene, the robot and ``pool`` into one compiled model.

    Args:
      pool: (template name, count) pairs; objects are indexed in this order.
      config: physics settings; ``SceneConfig()`` if None.
    Returns:
      The compiled ``Scene``. Every object starts parked outside the workspace.
    """
    config = SceneConfig() if config is None else config
    known = template_names()
    pool = tuple((str(name), int(count)) for name, count in pool)
    for name, count in pool:
        if name not in known:
            raise ValueError(f"unknown object template {name!r}; known templates: {', '.join(known)}")
        if count < 0:
            raise ValueError(f"object count for {name!r} must be >= 0, got {count}")

    spec = mujoco.MjSpec.from_file(str(MJCF_DIR / "scene.xml"))
    spec.option.timestep = config.timestep
    spec.option.iterations = config.solver_iterations
    spec.option.ls_iterations = config.ls_iterations
    if config.robot:
        robot = mujoco.MjSpec.from_file(str(MJCF_DIR / "ur5e.xml"))
        # The robot's file carries its own options; give it the scene's, so that attaching does
        # not warn about the conflict (the parent's values win either way).
        robot.option.timestep = config.timestep
        robot.option.iterations = config.solver_iterations
        robot.option.ls_iterations = config.ls_iterations
        with _no_empty_prefix_warning():
            spec.attach(robot, frame=spec.worldbody.add_frame(), prefix="")

    templates = [name for name, count in pool for _ in range(count)]
    park = _park_positions(len(templates), config)
    names = []
    for i, name in enumerate(templates):
        child = mujoco.MjSpec.from_file(str(OBJECTS_DIR / f"{name}.xml"))
        src = child.worldbody.first_body()
        z0 = 0.0 if src.mocap else _rest_height(child)
        park[i, 2] = z0
        frame = spec.worldbody.add_frame(pos=park[i].tolist())
        body = frame.attach_body(src, f"obj{i}_", "")
        names.append(body.name)
        for g in body.geoms:
            g.solref = [config.contact_solref, 1.0]

    # Static (mocap) bodies are not welded to the world in MuJoCo's collision filter: exclude
    # their contacts with the table and with each other, which would only cost MJX time.
    static = [nm for nm in names if spec.body(nm).mocap]
    for j, a in enumerate(static):
        spec.add_exclude(bodyname1="world", bodyname2=a)
        for b in static[j + 1 :]:
            spec.add_exclude(bodyname1=a, bodyname2=b)

    n_free_boxes = 0
    for i, name in enumerate(names):
        body = spec.body(name)
        if _is_free(body):
            n_free_boxes += len(body.geoms)
            if config.robot:
                spec.add_equality(
                    name=f"suction_{i}",
                    type=mujoco.mjtEq.mjEQ_WELD,
                    objtype=mujoco.mjtObj.mjOBJ_BODY,
                    name1=CUP_BODY,
                    name2=name,
                    active=False,
                    solref=[config.weld_solref, 1.0],
                )
    n_contact_boxes = n_free_boxes + (1 if config.robot else 0)
    if config.geom_pairs_per_free_box is not None and n_contact_boxes:
        spec.add_numeric(
            name="max_geom_pairs",
            data=[float(max(8, round(config.geom_pairs_per_free_box * n_contact_boxes)))],
        )
    if config.contact_points_per_free_box is not None and n_contact_boxes:
        spec.add_numeric(
            name="max_contact_points",
            data=[float(round(config.contact_points_per_free_box * n_contact_boxes) + 8)],
        )

    with _no_empty_prefix_warning():
        mj_model = spec.compile()
    ids = _make_ids(mj_model, templates, names, park, config)
    _set_weld_identity(mj_model, ids)
    # This process's first device, which is MJX's default of jax.devices()[0] in a one-process
    # run; in a run over several processes that default is process 0's device, which the other
    # processes cannot address (their jitted env programs would close over it).
    model = mjx.put_model(mj_model, device=jax.local_devices()[0], impl="jax")
    return Scene(mj_model=mj_model, model=model, ids=ids, config=config, pool=pool)



_EMPTY_PREFIX = "Attaching a spec with an empty prefix"


@contextlib.contextmanager
def _no_empty_prefix_warning():
    """Drop MuJoCo's empty-prefix warning, which the user cannot act on: the robot is attached
    without a name prefix on purpose (its names are the joint names). MuJoCo raises it both as a
    Python warning and through its C warning callback (printed as "WARNING: ..."); every other
    warning passes through unchanged."""
    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if _EMPTY_PREFIX in message:
            return
        if previous is not None:
            previous(message)
        else:
            print(f"WARNING: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(handler)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_EMPTY_PREFIX)
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _rest_height(child: mujoco.MjSpec) -> float:
    """Height of a free template's body origin when it rests flat on the table."""
    m = child.compile()
    lowest = min(m.geom_pos[g, 2] - m.geom_size[g, 2] for g in range(m.ngeom))
    return float(-lowest) + 1e-4


def _set_weld_identity(mj_model: mujoco.MjModel, ids: SceneIds) -> None:
    # Relative poses are captured at activation; until then keep an identity quaternion so the
    # inactive constraint rows stay finite.
    for e in ids.weld[ids.weld >= 0]:
        mj_model.eq_data[e, :] = 0.0
        mj_model.eq_data[e, 6] = 1.0
        mj_model.eq_data[e, 10] = 1.0


def _make_ids(m, templates, names, park, config) -> SceneIds:
    n = len(names)
    body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, nm) for nm in names], np.int32)
    free = np.array([m.body_jntnum[b] > 0 for b in body], bool)
    qpos_adr = np.array(
        [m.jnt_qposadr[m.body_jntadr[b]] if f else -1 for b, f in zip(body, free)], np.int32
    )
    dof_adr = np.array([m.jnt_dofadr[m.body_jntadr[b]] if f else -1 for b, f in zip(body, free)], np.int32)
    mocap = np.array([m.body_mocapid[b] for b in body], np.int32)
    geom_object = np.full(m.ngeom, -1, np.int32)
    object_geoms = []
    for i, b in enumerate(body):
        g = np.arange(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b], dtype=np.int32)
        geom_object[g] = i
        object_geoms.append(g)
    weld = np.full(n, -1, np.int32)
    if config.robot:
        for i in range(n):
            if free[i]:
                weld[i] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"suction_{i}")
    rendered = np.array(
        [g for g in range(m.ngeom) if geom_object[g] >= 0 and m.geom_group[g] in RENDERED_GROUPS],
        np.int32,
    )
    if np.any(m.geom_type[rendered] != mujoco.mjtGeom.mjGEOM_BOX):
        raise ValueError("every rendered object geom must be a box (DESIGN section 2)")

    def name2id(kind, nm):
        i = mujoco.mj_name2id(m, kind, nm)
        if i < 0:
            raise ValueError(f"the scene has no {kind.name[6:].lower()} named {nm!r}")
        return i

    if config.robot:
        joints = [name2id(mujoco.mjtObj.mjOBJ_JOINT, j) for j in ARM_JOINTS]
        arm_qpos = np.array([m.jnt_qposadr[j] for j in joints], np.int32)
        arm_dof = np.array([m.jnt_dofadr[j] for j in joints], np.int32)
        acts = np.array([name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in ARM_JOINTS], np.int32)
        cup_body = name2id(mujoco.mjtObj.mjOBJ_BODY, CUP_BODY)
        cup_geom = name2id(mujoco.mjtObj.mjOBJ_GEOM, CUP_GEOM)
        tip_site = name2id(mujoco.mjtObj.mjOBJ_SITE, TIP_SITE)
    else:
        arm_qpos = arm_dof = acts = np.zeros(0, np.int32)
        cup_body = cup_geom = tip_site = -1
    return SceneIds(
        template=tuple(templates),
        body=body,
        free=free,
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        mocap=mocap,
        weld=weld,
        geom_object=geom_object,
        object_geoms=tuple(object_geoms),
        rendered_geoms=rendered,
        park_pos=park,
        arm_qpos_adr=arm_qpos,
        arm_dof_adr=arm_dof,
        arm_actuators=acts,
        cup_body=cup_body,
        cup_geom=cup_geom,
        tip_site=tip_site,
        table_geom=name2id(mujoco.mjtObj.mjOBJ_GEOM, "mat"),
    )


def resize_boxes(model, geom_ids, half_sizes, positions=None, masses=None, geom_bodyid=None):
    """Per-episode box sizes as model fields (vmap the result with ``in_axes`` over envs).

    Updates ``geom_size``, ``geom_rbound`` (MJX's broad phase reads it), ``geom_aabb`` and
    optionally ``geom_pos`` (unions of boxes, e.g. container walls) and the owning bodies' mass.

    Args:
      model: the scene's MJX model (possibly already batched), or any pytree with those fields
        and ``replace``, e.g. ``env.ModelFields`` (then pass ``geom_bodyid``).
      geom_ids: [K] static geom ids.
      half_sizes: [K, 3] half extents.
      positions: [K, 3] geom positions in their body frame, or None to keep them.
      masses: [K] new masses of the geoms' bodies (a box of a uniform density has
        mass = density * 8 * prod(half_sizes)), or None to keep them.
      geom_bodyid: [G] static body of each geom (default ``model.geom_bodyid``; e.g.
        ``scene.mj_model.geom_bodyid`` for ``ModelFields``), read only if ``masses`` is given.
    Returns:
      The model with those fields replaced.
    """
    geom_ids = np.asarray(geom_ids, np.int32)
    half_sizes = jnp.asarray(half_sizes, jnp.float32)
    updates = {
        "geom_size": model.geom_size.at[..., geom_ids, :].set(half_sizes),
        "geom_rbound": model.geom_rbound.at[..., geom_ids].set(jnp.linalg.norm(half_sizes, axis=-1)),
    }
    aabb = jnp.concatenate([jnp.zeros_like(half_sizes), half_sizes], axis=-1)
    updates["geom_aabb"] = model.geom_aabb.at[..., geom_ids, :].set(aabb)
    if positions is not None:
        updates["geom_pos"] = model.geom_pos.at[..., geom_ids, :].set(jnp.asarray(positions, jnp.float32))
    if masses is not None:
        bodyid = model.geom_bodyid if geom_bodyid is None else geom_bodyid
        bodies = np.asarray(bodyid)[geom_ids]
        m = jnp.asarray(masses, jnp.float32)
        inertia = m[..., None] / 3.0 * (jnp.sum(half_sizes**2, -1, keepdims=True) - half_sizes**2)
        updates["body_mass"] = model.body_mass.at[..., bodies].set(m)
        updates["body_inertia"] = model.body_inertia.at[..., bodies, :].set(inertia)
    return model.replace(**updates)


def workspace_margin_ok(xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """True where points [..., 2] lie inside the workspace shrunk by ``margin`` (m)."""
    x, y = xy[..., 0], xy[..., 1]
    return (
        (x >= ws.X_BOUNDS[0] + margin) & (x <= ws.X_BOUNDS[1] - margin)
        & (y >= ws.Y_BOUNDS[0] + margin) & (y <= ws.Y_BOUNDS[1] - margin)
    )
