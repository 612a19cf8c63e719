"""The Unitree Go2 (from example-robot-data's ``go2_description``) carrying the Saber arm.

The Go2's numbers (link masses, inertias, joint placements and limits, torque limits
23.7 / 23.7 / 45.43 N·m) are read from the vendor URDF; its fixed parts (rotors, feet,
IMU) are welded into their moving bodies. Feet are spheres of :data:`FOOT_RADIUS`; the trunk
collides as a box; the vendor's convex meshes are drawn as visuals.
"""

from __future__ import annotations

import shutil
import site
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from legs_f2f.models.description import (
    Body,
    DescriptionError,
    Frame,
    Geom,
    Inertial,
    Joint,
    Robot,
    pose_T,
    weld,
)
from legs_f2f.models.gripper import build_gripper, robot_with_gripper
from legs_f2f.models.saber import R_LINK6_GRIPPER, SABER, build_saber
from wbc.se3 import mat_to_quat, rpy_to_mat

FOOT_RADIUS = 0.022  # [m] Go2 foot sphere
FOOT_FRICTION = 0.9  # rubber foot on floor (estimate)
T_BASE_ARM_BASE = np.array(  # (4, 4) Saber mount on the trunk, as UMI-on-Legs mounts its arm
    [[1.0, 0, 0, 0.085], [0, 1.0, 0, 0.0], [0, 0, 1.0, 0.094], [0, 0, 0, 1.0]]
)
TRUNK_BOX_HALF = (0.188, 0.06, 0.055)  # [m] trunk collision box (Go2 body 0.376 m long)
# Reflected rotor inertia I_rotor * N² [kg·m²]: rotor 1.118e-4 kg·m² from the URDF, gear
# ratio 6.33 (hip, thigh) and 6.33 * 1.5 (calf; estimate).
LEG_ARMATURE = {
    "hip": 1.118e-4 * 6.33**2,
    "thigh": 1.118e-4 * 6.33**2,
    "calf": 1.118e-4 * (6.33 * 1.5) ** 2,
}
LEG_DAMPING = 0.05  # [N·m·s/rad] (estimate)
GO2_COLOR = (0.25, 0.25, 0.28, 1.0)


def example_robot_data_dir() -> Path:
    """``share/example-robot-data/robots`` of the installed example-robot-data 6.0.0."""
    roots = [Path(p) for p in site.getsitepackages() + [site.getusersitepackages()]]
    roots += [Path(p) for p in sys.path if p]
    for r in roots:
        d = r / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if d.is_dir():
            return d
    raise DescriptionError(
        "example-robot-data is not installed; `pip install example-robot-data==6.0.0` "
        "(only needed to regenerate robots/*/ with python -m legs_f2f.models.build)"
    )


def _origin(el: ET.Element | None) -> np.ndarray:
    if el is None:
        return np.eye(4)
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    t = np.eye(4)
    t[:3, :3] = rpy_to_mat(np.array(rpy))
    t[:3, 3] = xyz
    return t


def _inertial(link: ET.Element) -> Inertial | None:
    el = link.find("inertial")
    if el is None or float(el.find("mass").get("value")) <= 0.0:
        return None
    i = {k: float(v) for k, v in el.find("inertia").attrib.items()}
    m = np.array(
        [
            [i["ixx"], i["ixy"], i["ixz"]],
            [i["ixy"], i["iyy"], i["iyz"]],
            [i["ixz"], i["iyz"], i["izz"]],
        ]
    )
    t = _origin(el.find("origin"))
    inertia = t[:3, :3] @ m @ t[:3, :3].T
    return Inertial(
        mass=float(el.find("mass").get("value")),
        com=tuple(t[:3, 3]),
        inertia=tuple(map(tuple, inertia)),
    )


def _visual_meshes(link: ET.Element) -> list[tuple[str, np.ndarray]]:
    """The vendor's convex STL meshes for a link (MuJoCo cannot read its .dae visuals)."""
    out = []
    cols = link.findall("collision")
    for el in cols or link.findall("visual"):
        mesh = el.find("geometry/mesh")
        if mesh is None:
            continue
        stem = Path(mesh.get("filename")).stem
        name = f"{stem}.stl" if stem.endswith("_convex") else f"{stem}_convex.stl"
        out.append((name, _origin(el.find("origin"))))
    return out


def _go2_tree(urdf: Path) -> tuple[Body, set[str]]:
    """Parse the vendor URDF into a body tree; returns (root, mesh file names used)."""
    tree = ET.parse(urdf).getroot()
    links = {lk.get("name"): lk for lk in tree.findall("link")}
    joints = tree.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    for j in joints:
        children.setdefault(j.find("parent").get("link"), []).append(j)
    meshes: set[str] = set()

    def make(name: str, joint: Joint | None, t: np.ndarray) -> Body:
        link = links[name]
        geoms = []
        if not name.endswith("_foot"):
            for mesh, tm in _visual_meshes(link):
                meshes.add(mesh)
                geoms.append(
                    Geom(
                        kind="mesh",
                        mesh=mesh,
                        pos=tuple(tm[:3, 3]),
                        quat=tuple(mat_to_quat(tm[:3, :3])),
                        rgba=GO2_COLOR,
                    )
                )
        body = Body(
            name=name,
            pos=tuple(t[:3, 3]),
            quat=tuple(mat_to_quat(t[:3, :3])),
            joint=joint,
            inertial=_inertial(link),
            geoms=geoms,
        )
        for j in children.get(name, []):
            child = j.find("child").get("link")
            tj = _origin(j.find("origin"))
            if j.get("type") == "fixed":
                if _inertial(links[child]) is None and not children.get(child):
                    body.frames.append(
                        Frame(name=child, pos=tuple(tj[:3, 3]), quat=tuple(mat_to_quat(tj[:3, :3])))
                    )
                    continue
                part = make(child, None, tj)
                if child.endswith("_foot"):
                    part.frames.append(Frame(name=child))
                    part.geoms.append(
                        Geom(
                            name=child,
                            kind="sphere",
                            size=(FOOT_RADIUS,),
                            rgba=(0.1, 0.1, 0.1, 1.0),
                            collide=True,
                            friction=FOOT_FRICTION,
                        )
                    )
                weld(body, part)
            elif j.get("type") == "revolute":
                lim = j.find("limit")
                kind = child.split("_")[1]
                axis = [float(v) for v in j.find("axis").get("xyz").split()]
                jt = Joint(
                    name=j.get("name"),
                    axis=tuple(axis),
                    lower=float(lim.get("lower")),
                    upper=float(lim.get("upper")),
                    effort=float(lim.get("effort")),
                    velocity=float(lim.get("velocity")),
                    armature=LEG_ARMATURE[kind],
                    damping=LEG_DAMPING,
                )
                body.add(make(child, jt, tj))
            else:
                raise DescriptionError(f"{urdf}: unsupported joint type {j.get('type')}")
        return body

    return make("base", None, np.eye(4)), meshes


def build(erd: Path | None = None) -> tuple[Robot, set[Path]]:
    """The Go2 + Saber + gripper description.

    Args:
        erd: example-robot-data's ``robots`` directory (found automatically by default).

    Returns:
        (robot, mesh files to copy next to the written models).
    """
    erd = erd or example_robot_data_dir()
    go2 = erd / "go2_description"
    root, meshes = _go2_tree(go2 / "urdf" / "go2.urdf")
    root.geoms.append(
        Geom(
            name="trunk_box",
            kind="box",
            size=TRUNK_BOX_HALF,
            rgba=(0.3, 0.3, 0.33, 0.0),
            collide=True,
        )
    )
    root.frames.append(Frame(name="arm_base", pos=tuple(T_BASE_ARM_BASE[:3, 3])))
    # The arm's mounting plate (estimate: 0.15 kg aluminium plate, 10 x 8 x 1 cm).
    weld(
        root,
        Body(
            name="arm_mount",
            inertial=Inertial.box(0.15, (0.10, 0.08, 0.01)),
            pos=tuple(T_BASE_ARM_BASE[:3, 3] - np.array([0.0, 0.0, 0.005])),
        ),
    )
    link1, link6 = build_saber(SABER)
    link1.pos = tuple(T_BASE_ARM_BASE[:3, 3])
    root.add(link1)
    t_flange = pose_T((SABER.flange, 0.0, 0.0), mat_to_quat(R_LINK6_GRIPPER))
    gripper = build_gripper()
    weld(link6, gripper, t_flange)
    robot = robot_with_gripper("go2_saber", root, floating=True)
    robot.validate()
    return robot, {go2 / "collisions" / m for m in sorted(meshes)}


def copy_meshes(meshes: set[Path], dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for m in meshes:
        shutil.copyfile(m, dest / m.name)
