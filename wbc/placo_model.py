"""The PlaCo robot model the QP and the IK work on, and the state written into it each tick.

- The finger joints are locked (rewritten as ``fixed`` in the URDF text handed to PlaCo): the
  gripper is commanded apart (:mod:`wbc.gripper`), so the QP has 2 fewer variables.
- The motors' rotor inertia (armature) and viscous joint damping are read from the robot's
  MJCF with ElementTree (no mujoco import), so the inverse dynamics matches the motors.
- PlaCo's model always has a free-flyer root; on a fixed base it is set to ``T_odom_base``
  and masked by the solvers.

Conventions: PlaCo's ``world`` is the controller's ``odom``. The base quaternion
goes from wxyz to Pinocchio's xyzw through :func:`wbc.se3.quat_wxyz_to_xyzw` only; base
velocities arrive already in the base frame (the estimator does the conversion).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import placo

from wbc.robots import RobotSpec
from wbc.se3 import mat_to_quat, quat_wxyz_to_xyzw


def _locked_urdf(spec: RobotSpec, contacts: dict[str, np.ndarray] | None = None) -> str:
    """URDF text with the fingers locked and, per foot, a ``<foot>_contact`` frame at the
    given offset (foot frame coordinates)."""
    root = ET.parse(spec.urdf).getroot()
    for j in root.findall("joint"):
        if j.get("name") in spec.gripper_joints:
            j.set("type", "fixed")
    for foot, off in (contacts or {}).items():
        ET.SubElement(root, "link", name=f"{foot}_contact")
        j = ET.SubElement(root, "joint", name=f"{foot}_contact_fixed", type="fixed")
        ET.SubElement(j, "origin", xyz=" ".join(f"{v:.9g}" for v in off), rpy="0 0 0")
        ET.SubElement(j, "parent", link=foot)
        ET.SubElement(j, "child", link=f"{foot}_contact")
    return ET.tostring(root, encoding="unicode")


def mjcf_foot_radius(spec: RobotSpec) -> float:
    """Radius of the foot spheres in the robot's MJCF [m] (0 if there are none)."""
    try:
        root = ET.parse(spec.mjcf).getroot()
    except (OSError, ET.ParseError):
        return 0.0
    for g in root.iter("geom"):
        if g.get("name") in spec.feet and g.get("type") == "sphere":
            return float(g.get("size").split()[0])
    return 0.0


def mjcf_joint_dynamics(spec: RobotSpec) -> dict[str, tuple[float, float]]:
    """joint name -> (armature [kg·m²], damping [N·m·s/rad]) from the robot's MJCF."""
    out: dict[str, tuple[float, float]] = {}
    try:
        root = ET.parse(spec.mjcf).getroot()
    except (OSError, ET.ParseError):
        return out
    for j in root.iter("joint"):
        name = j.get("name")
        if name in spec.joint_names:
            out[name] = (float(j.get("armature", 0.0)), float(j.get("damping", 0.0)))
    return out


def as_index(idx: np.ndarray) -> np.ndarray | slice:
    """A slice when the indices are a contiguous increasing run (views, ~1 us cheaper each)."""
    idx = np.asarray(idx, dtype=int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0] + idx.size))
    return idx


class PlacoModel:
    """A placo.RobotWrapper of one robot with its fingers locked, and the state writer.

    Args:
        spec: the robot.
        motor_dynamics: use the MJCF's armature and damping (True) or none.
    """

    def __init__(self, spec: RobotSpec, motor_dynamics: bool = True) -> None:
        self.spec = spec
        flags = placo.Flags.ignore_collisions
        self.robot = placo.RobotWrapper(str(spec.urdf.parent), flags, _locked_urdf(spec))
        #: contact frame of each foot: the bottom of its sphere in the nominal stance (a
        #: sphere rolls, so its centre moves when the calf turns; this point does not, to
        #: first order). Its offset is computed at the nominal posture, trunk level.
        self.contact_frames: dict[str, str] = {}
        radius = mjcf_foot_radius(spec) if spec.feet else 0.0
        if radius > 0.0:
            st = self.robot.state
            q = np.zeros(self.robot.model.nq)
            q[6] = 1.0
            names = list(self.robot.joint_names())
            q[7:] = spec.nominal_q[spec.index(tuple(names))]
            st.q = q
            self.robot.update_kinematics()
            offs = {}
            for f in spec.feet:
                R = np.asarray(self.robot.get_T_world_frame(f))[:3, :3]
                offs[f] = R.T @ np.array([0.0, 0.0, -radius])
            self.robot = placo.RobotWrapper(str(spec.urdf.parent), flags, _locked_urdf(spec, offs))
            self.contact_frames = {f: f"{f}_contact" for f in spec.feet}
        else:
            self.contact_frames = {f: f for f in spec.feet}
        self.joints: tuple[str, ...] = tuple(self.robot.joint_names())
        #: indices in spec.joint_names order of the model's joints
        self.spec_idx = as_index(spec.index(self.joints))
        self.nq, self.nv = self.robot.model.nq, self.robot.model.nv
        self.nj = self.nv - 6
        self.damping = np.zeros(self.nv)
        if motor_dynamics:
            dyn = mjcf_joint_dynamics(spec)
            for k, j in enumerate(self.joints):
                arm, damp = dyn.get(j, (0.0, 0.0))
                if arm > 0.0:
                    self.robot.set_rotor_inertia(j, arm)
                self.damping[6 + k] = damp
        self.effort = np.asarray(self.robot.model.effortLimit[6:], dtype=float).copy()
        self.q = np.zeros(self.nq)
        self.q[6] = 1.0
        self.qd = np.zeros(self.nv)
        self.T_base = np.eye(4)
        #: write the state into PlaCo only when something reads the model (the compiled
        #: core has its own kinematics; a tick that never asks PlaCo saves its update)
        self.deferred = False
        self._dirty = False

    @property
    def robot(self) -> placo.RobotWrapper:
        """The PlaCo robot, at the last written state."""
        if self._dirty:
            self._flush()
        return self._robot

    @robot.setter
    def robot(self, value: placo.RobotWrapper) -> None:
        self._robot = value
        self._dirty = False

    def write(
        self,
        T_odom_base: np.ndarray,
        v_base: np.ndarray,
        w_base: np.ndarray,
        q: np.ndarray,
        dq: np.ndarray,
    ) -> None:
        """Set the model's state and update its kinematics.

        Args:
            T_odom_base: (4, 4) base pose in odom.
            v_base, w_base: (3,) base linear / angular velocity in the base frame.
            q, dq: (nj_spec,) joint positions / velocities in spec.joint_names order.
        """
        self.T_base = T_odom_base
        qv, qdv = self.q, self.qd
        qv[7:] = q[self.spec_idx]
        qdv[0:3] = v_base
        qdv[3:6] = w_base
        qdv[6:] = dq[self.spec_idx]
        if self.deferred:
            self._dirty = True
            return
        self._flush()

    def sync(self) -> None:
        """Bring PlaCo's robot to the last written state now (a PlaCo solver built on it reads
        its state directly, not through :attr:`robot`)."""
        if self._dirty:
            self._flush()

    def _flush(self) -> None:
        self._dirty = False
        robot = self._robot
        st = robot.state
        st.q = self.q
        # The base pose goes in as a matrix (PlaCo converts it in C++: 1 us instead of the
        # ~25 us of a Python quaternion round trip); :meth:`base_q` is the wxyz -> xyzw path.
        robot.set_T_world_fbase(self.T_base)
        st.qd = self.qd
        robot.update_kinematics()

    @staticmethod
    def base_q(T_odom_base: np.ndarray) -> np.ndarray:
        """(7,) Pinocchio free-flyer configuration [x y z qx qy qz qw] of a base pose."""
        return np.concatenate(
            [T_odom_base[:3, 3], quat_wxyz_to_xyzw(mat_to_quat(T_odom_base[:3, :3]))]
        )

    def frame(self, name: str) -> np.ndarray:
        """(4, 4) pose of frame ``name`` in odom at the current state."""
        return np.asarray(self.robot.get_T_world_frame(name))
