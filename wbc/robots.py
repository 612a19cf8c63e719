"""What the controller needs to know of each robot: model files, joint order, frames, postures.

The models themselves are ``robots/<name>/<name>.urdf`` (and ``.xml`` for MuJoCo), generated
by ``python -m legs_f2f.models.build``. Limits are read from the URDF so there is one source.
On an onboard computer with ``wbc`` installed alone, pass ``robots_dir`` or set
``LEGS_F2F_ROBOTS_DIR`` to the copied ``robots/`` folder.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROBOTS = ("go2_saber", "ur5e")
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
LEGS = ("FL", "FR", "RL", "RR")
FEET = tuple(f"{leg}_foot" for leg in LEGS)

# Nominal postures [rad]: Go2 standing (trunk ≈ 0.30 m), arm folded above the trunk with the
# gripper looking forward; UR5e with the gripper pointing down over the table.
GO2_STANCE = {"hip": 0.0, "thigh": 0.9, "calf": -1.8}
SABER_STOW = (0.0, 0.5, 1.9, 0.0, -0.9, 0.0)
UR5E_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
UR5E_HOME = (0.0, -1.9, 1.9, -1.57, -1.57, 0.0)  # in UR5E_JOINTS order
GRIPPER_OPEN_EACH = 0.03  # [m] per finger in the nominal posture (width 0.06 m)


class RobotSpecError(ValueError):
    """Unknown robot or missing model files."""


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """One robot's runtime facts.

    Attributes:
        name: registry name.
        urdf, mjcf: model files.
        floating: free-flying base (Go2) or fixed (UR5e).
        root_body: name of the root link / body.
        joint_names: actuated joints in model order.
        position_limits: (nj, 2) [rad] or [m].
        effort_limits: (nj,) [N·m] or [N].
        velocity_limits: (nj,) [rad/s] or [m/s].
        feet: contact frames (empty on a fixed base).
        arm_joints: joints that move the TCP (not legs, not fingers).
        gripper_joints: finger joints; width = their sum.
        frames: named frames present in both models.
        nominal_q: (nj,) nominal posture.
    """

    name: str
    urdf: Path
    mjcf: Path
    floating: bool
    root_body: str
    joint_names: tuple[str, ...]
    position_limits: np.ndarray
    effort_limits: np.ndarray
    velocity_limits: np.ndarray
    feet: tuple[str, ...]
    arm_joints: tuple[str, ...]
    gripper_joints: tuple[str, ...]
    frames: tuple[str, ...]
    nominal_q: np.ndarray

    def index(self, joints: tuple[str, ...]) -> np.ndarray:
        """Indices of ``joints`` in :attr:`joint_names`."""
        missing = [j for j in joints if j not in self.joint_names]
        if missing:
            raise RobotSpecError(f"{self.name} has no joints {missing}")
        return np.array([self.joint_names.index(j) for j in joints], dtype=int)


def robots_dir(override: Path | str | None = None) -> Path:
    """The folder holding ``<robot>/<robot>.urdf``."""
    if override is not None:
        return Path(override)
    env = os.environ.get("LEGS_F2F_ROBOTS_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1] / "robots"


def _nominal(name: str, joint: str) -> float:
    if joint in FINGER_JOINTS:
        return GRIPPER_OPEN_EACH
    if name == "go2_saber":
        if joint.startswith(LEGS):
            return GO2_STANCE[joint.split("_")[1]]
        return SABER_STOW[int(joint[5]) - 1]
    return UR5E_HOME[UR5E_JOINTS.index(joint)]


def robot_spec(name: str, robots_dir_override: Path | str | None = None) -> RobotSpec:
    """The :class:`RobotSpec` of robot ``name`` (one of :data:`ROBOTS`)."""
    if name not in ROBOTS:
        raise RobotSpecError(f"unknown robot {name!r}; valid robots: {', '.join(ROBOTS)}")
    d = robots_dir(robots_dir_override) / name
    urdf, mjcf = d / f"{name}.urdf", d / f"{name}.xml"
    for f in (urdf, mjcf):
        if not f.is_file():
            raise RobotSpecError(f"model file {f} is missing (python -m legs_f2f.models.build)")
    root = ET.parse(urdf).getroot()
    names, lim, eff, vel, frames = [], [], [], [], []
    for j in root.findall("joint"):
        if j.get("type") == "fixed":
            frames.append(j.find("child").get("link"))
            continue
        el = j.find("limit")
        names.append(j.get("name"))
        lim.append((float(el.get("lower")), float(el.get("upper"))))
        eff.append(float(el.get("effort")))
        vel.append(float(el.get("velocity")))
    floating = name == "go2_saber"
    joint_names = tuple(names)
    arm = tuple(n for n in joint_names if n not in FINGER_JOINTS and not n.startswith(LEGS))
    return RobotSpec(
        name=name,
        urdf=urdf,
        mjcf=mjcf,
        floating=floating,
        root_body=root.find("link").get("name"),
        joint_names=joint_names,
        position_limits=np.array(lim),
        effort_limits=np.array(eff),
        velocity_limits=np.array(vel),
        feet=FEET if floating else (),
        arm_joints=arm,
        gripper_joints=FINGER_JOINTS,
        frames=tuple(frames),
        nominal_q=np.array([_nominal(name, n) for n in joint_names]),
    )
