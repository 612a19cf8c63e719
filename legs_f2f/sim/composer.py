"""The scene composer: a robot, a floor, lights, cameras and objects in one MuJoCo model.

Later scenes only add their objects (:class:`ObjectSpec`) and their motion. Three
embodiments: ``go2_saber`` on the floor, ``ur5e`` on its table, and ``gripper``: the floating
UMI gripper of the demonstrations, a free body pulled by a mocap target through a weld.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from legs_f2f.models.description import Body, Inertial, Robot
from legs_f2f.models.gripper import FINGER_JOINTS, build_gripper, robot_with_gripper
from legs_f2f.models.mjcf_writer import to_mjcf
from legs_f2f.sim.config import SimConfig
from wbc.robots import ROBOTS, robot_spec

EMBODIMENTS = ROBOTS + ("gripper",)
TABLE_HEIGHT = 0.75  # [m] table top under the UR5e and the arm scenes
TABLE_HALF = (0.6, 0.8, 0.025)  # [m] table top half extents
UR5E_BASE_POS = (-0.45, 0.0, TABLE_HEIGHT)  # [m] UR5e base on the table
# The UR5e's base x axis points away from its workspace (DH convention), so the base is turned
# by π about z to reach over the table towards +x.
UR5E_BASE_QUAT = (0.0, 0.0, 0.0, 1.0)
GRIPPER_START = (0.0, 0.0, 1.0)  # [m] floating gripper's initial position


class SceneError(ValueError):
    """A bad embodiment name or object specification."""


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    """An object of a scene.

    Attributes:
        name: unique name; its mask label and its ground-truth key.
        shape: ``box`` (half extents), ``sphere`` (radius), ``capsule`` / ``cylinder``
            (radius, half length).
        size: shape parameters [m].
        mass: [kg].
        rgba: colour.
        pos, quat: initial pose in world (quat wxyz).
        free: a free body (falls, can be grasped) or a kinematic mocap body (moved by the scene).
        friction: sliding friction coefficient.
    """

    name: str
    shape: str = "box"
    size: tuple[float, ...] = (0.02, 0.02, 0.02)
    mass: float = 0.1
    rgba: tuple[float, float, float, float] = (0.9, 0.4, 0.1, 1.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    free: bool = True
    friction: float = 1.0

    def __post_init__(self) -> None:
        if self.shape not in ("box", "sphere", "capsule", "cylinder"):
            raise SceneError(f"object {self.name}: unknown shape {self.shape!r}")
        if not self.mass > 0.0:
            raise SceneError(f"object {self.name}: mass must be > 0")
        if not all(np.isfinite(self.pos)) or not all(s > 0 for s in self.size):
            raise SceneError(f"object {self.name}: bad pose or size")


@dataclass(kw_only=True)
class ComposedScene:
    """The compiled model and the names that matter in it."""

    model: mujoco.MjModel
    embodiment: str
    joint_names: tuple[str, ...]
    objects: tuple[str, ...]
    cameras: tuple[str, ...]
    root_body: str
    object_geoms: dict[str, np.ndarray] = field(default_factory=dict)
    robot_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


def _floating_gripper() -> Robot:
    body = build_gripper()
    body.pos = GRIPPER_START
    return robot_with_gripper("floating_gripper", body, floating=True)


def _add_object(world: mujoco.MjsBody, obj: ObjectSpec) -> None:
    body = world.add_body(name=obj.name, pos=obj.pos, quat=obj.quat, mocap=not obj.free)
    if obj.free:
        body.add_freejoint(name=f"{obj.name}_free")
    gtype = getattr(mujoco.mjtGeom, f"mjGEOM_{obj.shape.upper()}")
    size = list(obj.size) + [0.0] * (3 - len(obj.size))
    body.add_geom(
        name=f"{obj.name}_geom",
        type=gtype,
        size=size,
        rgba=obj.rgba,
        mass=obj.mass,
        friction=[obj.friction, 0.005, 0.0001],
        condim=4,
    )


def compose(
    embodiment: str,
    objects: tuple[ObjectSpec, ...] = (),
    *,
    config: SimConfig | None = None,
    table: bool | None = None,
    extend: Callable[[mujoco.MjSpec], None] | None = None,
) -> ComposedScene:
    """Build the MuJoCo model of a scene.

    Args:
        embodiment: ``go2_saber``, ``ur5e`` or ``gripper``.
        objects: the scene's objects.
        config: rates and image size (defaults to :class:`SimConfig`).
        table: add the table (default: for the UR5e and the floating gripper).
        extend: called with the spec after the objects are added and before compiling, for
            what an :class:`ObjectSpec` cannot say (extra geoms on an object's body, a
            human hand, equality constraints, static fixtures).

    Returns:
        The compiled scene.
    """
    if embodiment not in EMBODIMENTS:
        raise SceneError(f"unknown robot {embodiment!r}; valid robots: {', '.join(EMBODIMENTS)}")
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise SceneError(f"duplicate object names in {names}")
    config = config or SimConfig()
    if embodiment == "gripper":
        spec = mujoco.MjSpec.from_string(to_mjcf(_floating_gripper(), timestep=config.physics_dt))
        root_body, joint_names = "gripper_base", FINGER_JOINTS
    else:
        rs = robot_spec(embodiment)
        spec = mujoco.MjSpec.from_file(str(rs.mjcf))
        root_body, joint_names = rs.root_body, rs.joint_names
    spec.option.timestep = config.physics_dt
    # Objects get their inertia from their shape; every robot body carries an explicit one.
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
    h, w = config.image_size
    spec.visual.global_.offwidth = max(w, 640)
    spec.visual.global_.offheight = max(h, 480)
    if config.fast_visuals:
        spec.visual.quality.shadowsize = 0
        spec.visual.quality.offsamples = 0
    world = spec.worldbody
    reserved = {b.name for b in spec.bodies}
    clash = reserved & set(names)
    if clash:
        raise SceneError(f"object names {sorted(clash)} are taken by the robot")

    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256,
        height=256,
        rgb1=[0.42, 0.45, 0.48],
        rgb2=[0.36, 0.39, 0.42],
    )
    spec.add_material(name="floor_mat", textures=["", "grid"], texrepeat=[8, 8])
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        material="floor_mat",
        friction=[1.0, 0.005, 0.0001],
    )
    world.add_light(
        name="sun",
        pos=[0.5, -0.5, 3.0],
        dir=[-0.2, 0.2, -1.0],
        diffuse=[0.7, 0.7, 0.7],
        castshadow=False,
    )
    world.add_light(
        name="fill",
        pos=[-1.5, 1.0, 2.0],
        dir=[0.6, -0.3, -0.7],
        diffuse=[0.3, 0.3, 0.3],
        castshadow=False,
    )
    if table if table is not None else embodiment != "go2_saber":
        tb = world.add_body(name="table", pos=[0.0, 0.0, TABLE_HEIGHT - TABLE_HALF[2]])
        tb.add_geom(
            name="table_top",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(TABLE_HALF),
            rgba=[0.55, 0.42, 0.3, 1.0],
        )
        for sx in (-1, 1):
            for sy in (-1, 1):
                tb.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[0.03, 0.03, 0.35],
                    pos=[sx * 0.55, sy * 0.75, -0.375],
                    rgba=[0.4, 0.3, 0.2, 1.0],
                    contype=0,
                    conaffinity=0,
                )
    if embodiment == "ur5e":
        spec.body(root_body).pos = list(UR5E_BASE_POS)
        spec.body(root_body).quat = list(UR5E_BASE_QUAT)
    if embodiment == "gripper":
        target = world.add_body(name="gripper_target", mocap=True, pos=list(GRIPPER_START))
        target.add_site(name="gripper_target_site", size=[0.005] * 3, rgba=[0, 1, 0, 0])
        spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD,
            name="gripper_handle",
            name1="gripper_target",
            name2="gripper_base",
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            solref=[0.01, 1.0],
            data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0],
        )
    for o in objects:
        _add_object(world, o)
    if extend is not None:
        extend(spec)
    # Third-person camera looking at the workspace.
    look = (
        np.array([0.25, 0.0, 0.3])
        if embodiment == "go2_saber"
        else np.array([0.0, 0.0, TABLE_HEIGHT + 0.2])
    )
    eye = look + np.array([0.75, -1.0, 0.5])
    world.add_camera(name="scene_cam", pos=eye.tolist(), xyaxes=_xyaxes(eye, look), fovy=45.0)
    model = spec.compile()
    object_geoms = {
        o: np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(o).id])
        for o in names
    }
    robot_root = model.body(root_body).id
    robot_geoms = np.array(
        [g for g in range(model.ngeom) if _is_descendant(model, model.geom_bodyid[g], robot_root)]
    )
    cams = tuple(model.camera(i).name for i in range(model.ncam))
    return ComposedScene(
        model=model,
        embodiment=embodiment,
        joint_names=tuple(joint_names),
        objects=tuple(names),
        cameras=cams,
        root_body=root_body,
        object_geoms=object_geoms,
        robot_geoms=robot_geoms,
    )


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return body == root


def _xyaxes(eye: np.ndarray, look: np.ndarray) -> list[float]:
    fwd = look - eye
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return x.tolist() + y.tolist()


__all__ = [
    "EMBODIMENTS",
    "ComposedScene",
    "ObjectSpec",
    "SceneError",
    "compose",
    "Body",
    "Inertial",
]
