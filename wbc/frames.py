"""Every transform of the stack in one place, built on a Pinocchio model of the robot's URDF.

Frames: ``odom`` (where the state estimate says things are), ``base`` (the
robot's root link: the Go2 trunk, the UR5e ``base_link``), ``arm_base`` (the arm mount; the
root link itself on the UR5e), ``tcp`` (gripper centre, UMI convention) and ``cam`` (wrist
camera, OpenCV convention)::

    T_odom_cam = T_odom_base @ T_base_arm_base @ T_arm_base_tcp(q) @ T_tcp_cam

This module is also the boundary to Pinocchio's conventions: :meth:`RobotFrames.pin_q`
converts the base quaternion (wxyz -> xyzw, through :func:`wbc.se3.quat_wxyz_to_xyzw`) and
:func:`base_velocity_world_to_body` turns MuJoCo's world-frame free-joint linear velocity
into Pinocchio's body-frame one. Joint arrays are always in :attr:`RobotSpec.joint_names`
order; the mapping to Pinocchio's ``q`` / ``v`` indices is done here.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wbc.messages import RobotState
from wbc.protocol import LowState
from wbc.robots import RobotSpec
from wbc.se3 import inv_T, mat_to_quat, quat_wxyz_to_xyzw

__all__ = ["FramesError", "RobotFrames", "base_velocity_world_to_body"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class FramesError(ValueError):
    """A model without a required frame, or arrays of the wrong shape."""


def base_velocity_world_to_body(
    R_world_base: np.ndarray, v_world: np.ndarray, w_body: np.ndarray
) -> np.ndarray:
    """MuJoCo free-joint velocity -> Pinocchio free-flyer velocity (the one place this happens).

    MuJoCo's free joint stores the linear velocity of the body origin in the world frame and
    the angular velocity in the body frame; Pinocchio's free flyer stores both in the body
    frame.

    Args:
        R_world_base: (3, 3) base orientation (or a (4, 4) transform; its rotation is used).
        v_world: (3,) linear velocity of the base origin in world [m/s] (``qvel[0:3]``).
        w_body: (3,) angular velocity in the base frame [rad/s] (``qvel[3:6]``).

    Returns:
        (6,) ``[v_body, w_body]`` [m/s, rad/s], Pinocchio's ``v[0:6]``.
    """
    r = np.asarray(R_world_base, dtype=float)
    if r.shape == (4, 4):
        r = r[:3, :3]
    if r.shape != (3, 3):
        raise FramesError(f"R_world_base must be (3, 3) or (4, 4), got {r.shape}")
    v_world = np.asarray(v_world, dtype=float).reshape(3)
    w_body = np.asarray(w_body, dtype=float).reshape(3)
    return np.concatenate([r.T @ v_world, w_body])


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous increasing range, else ``idx`` itself."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class RobotFrames:
    """Kinematics of one robot: the fixed mounts, the TCP / camera chain and the feet.

    Args:
        spec: the robot (:func:`wbc.robots.robot_spec`); a free flyer is added when
            ``spec.floating``.

    Attributes:
        T_base_arm_base: (4, 4) arm mount in the base frame (identity on the UR5e, whose
            root link is the arm base).
        T_tcp_cam: (4, 4) wrist camera in the TCP frame.
        T_base_imu: (4, 4) IMU in the base frame (identity without an ``imu`` frame).
        model: the Pinocchio model (read-only by convention).
        nq, nv: Pinocchio configuration / velocity sizes.
    """

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        if spec.floating:
            self.model = pin.buildModelFromUrdf(str(spec.urdf), pin.JointModelFreeFlyer())
        else:
            self.model = pin.buildModelFromUrdf(str(spec.urdf))
        self.data = self.model.createData()
        self.nq, self.nv = self.model.nq, self.model.nv
        self._base_nq = 7 if spec.floating else 0
        self._base_nv = 6 if spec.floating else 0
        idx_q, idx_v = [], []
        for name in spec.joint_names:
            if not self.model.existJointName(name):
                raise FramesError(f"joint {name!r} of {spec.name} is not in {spec.urdf}")
            j = self.model.joints[self.model.getJointId(name)]
            if j.nq != 1 or j.nv != 1:
                raise FramesError(f"joint {name!r} is not a 1-DoF joint")
            idx_q.append(j.idx_q)
            idx_v.append(j.idx_v)
        if len(idx_q) != self.nq - self._base_nq:
            raise FramesError(
                f"{spec.name}: spec names {len(idx_q)} joints, the model has "
                f"{self.nq - self._base_nq} joint coordinates"
            )
        self._idx_q = np.array(idx_q, dtype=int)
        self._idx_v = np.array(idx_v, dtype=int)
        self._nj = len(idx_q)
        # Slices when the joints are contiguous and in order (both robots): cheaper to assign.
        self._sl_q = _as_slice(self._idx_q)
        self._sl_v = _as_slice(self._idx_v)
        self._fid_tcp = self._frame_id("tcp")
        self._fid_cam = self._frame_id("cam")
        self._fid_feet = [self._frame_id(f) for f in spec.feet]
        # Base-at-identity configuration reused by every base-relative query.
        self._q0 = pin.neutral(self.model)
        self._v0 = np.zeros(self.nv)
        self.T_base_arm_base = self._fixed_T("arm_base") if self._has("arm_base") else np.eye(4)
        self.T_base_imu = self._fixed_T("imu") if self._has("imu") else np.eye(4)
        pin.framesForwardKinematics(self.model, self.data, self._q0)
        self.T_tcp_cam = (
            self.data.oMf[self._fid_tcp].inverse() * self.data.oMf[self._fid_cam]
        ).homogeneous.copy()
        self.T_base_arm_base.setflags(write=False)
        self.T_base_imu.setflags(write=False)
        self.T_tcp_cam.setflags(write=False)
        self._T_arm_base_base = inv_T(self.T_base_arm_base)
        self._gi: np.ndarray | None = None  # finger joint indices, found on first robot_state

    # --- construction helpers ----------------------------------------------------------

    def _has(self, name: str) -> bool:
        return self.model.existFrame(name)

    def _frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise FramesError(f"{self.spec.name}: frame {name!r} is missing from {self.spec.urdf}")
        return self.model.getFrameId(name)

    def _fixed_T(self, name: str) -> np.ndarray:
        """(4, 4) pose of a frame welded to the root link, in the base frame."""
        f = self.model.frames[self._frame_id(name)]
        root_joint = 1 if self.spec.floating else 0
        if f.parentJoint != root_joint:
            raise FramesError(f"frame {name!r} is not fixed to the base of {self.spec.name}")
        return f.placement.homogeneous.copy()

    def _check_joints(self, q_joints: np.ndarray, what: str = "q_joints") -> np.ndarray:
        q = q_joints if type(q_joints) is np.ndarray else np.asarray(q_joints, dtype=float)
        if q.shape != (self._nj,):
            raise FramesError(f"{what} has shape {q.shape}, expected ({self._nj},)")
        return q

    def _base_q(self, q_joints: np.ndarray) -> np.ndarray:
        q = self._q0.copy()
        q[self._sl_q] = self._check_joints(q_joints)
        return q

    # --- Pinocchio boundary -------------------------------------------------------------

    def pin_q(self, T_odom_base: np.ndarray, q_joints: np.ndarray) -> np.ndarray:
        """Pinocchio configuration (nq,) from the base pose and the joint positions.

        Args:
            T_odom_base: (4, 4) base pose (ignored on a fixed base).
            q_joints: (nj,) joint positions in ``spec.joint_names`` order [rad] or [m].

        Returns:
            (nq,) ``[p (3), quat xyzw (4), joints]`` (floating) or ``[joints]`` (fixed).
        """
        q = self._q0.copy()
        q[self._idx_q] = self._check_joints(q_joints)
        if self.spec.floating:
            t = np.asarray(T_odom_base, dtype=float)
            if t.shape != (4, 4):
                raise FramesError(f"T_odom_base has shape {t.shape}, expected (4, 4)")
            q[0:3] = t[:3, 3]
            q[3:7] = quat_wxyz_to_xyzw(mat_to_quat(t[:3, :3]))
        return q

    def pin_v(self, v_base: np.ndarray, w_base: np.ndarray, dq_joints: np.ndarray) -> np.ndarray:
        """Pinocchio velocity (nv,) from the base twist in the base frame and joint velocities.

        Args:
            v_base: (3,) base linear velocity in the base frame [m/s] (ignored if fixed).
            w_base: (3,) base angular velocity in the base frame [rad/s] (ignored if fixed).
            dq_joints: (nj,) joint velocities [rad/s] or [m/s].

        Returns:
            (nv,) ``[v_base, w_base, dq]`` (floating) or ``[dq]`` (fixed).
        """
        v = self._v0.copy()
        v[self._idx_v] = self._check_joints(dq_joints, "dq_joints")
        if self.spec.floating:
            v[0:3] = np.asarray(v_base, dtype=float).reshape(3)
            v[3:6] = np.asarray(w_base, dtype=float).reshape(3)
        return v

    def joints_from_pin(self, x: np.ndarray, *, velocity: bool = False) -> np.ndarray:
        """(nj,) joint part of a Pinocchio ``q`` (nq,) or ``v`` (nv,), in spec order."""
        x = np.asarray(x, dtype=float)
        n = self.nv if velocity else self.nq
        if x.shape != (n,):
            raise FramesError(f"expected a ({n},) Pinocchio vector, got {x.shape}")
        return x[self._idx_v if velocity else self._idx_q].copy()

    # --- the transform chain ------------------------------------------------------------

    def T_base_tcp(self, q_joints: np.ndarray) -> np.ndarray:
        """(4, 4) TCP in the base frame at joint positions ``q_joints`` (nj,)."""
        pin.forwardKinematics(self.model, self.data, self._base_q(q_joints))
        return pin.updateFramePlacement(self.model, self.data, self._fid_tcp).homogeneous.copy()

    def T_arm_base_tcp(self, q_joints: np.ndarray) -> np.ndarray:
        """(4, 4) TCP in the arm-base frame."""
        return self._T_arm_base_base @ self.T_base_tcp(q_joints)

    def T_odom_tcp(self, T_odom_base: np.ndarray, q_joints: np.ndarray) -> np.ndarray:
        """(4, 4) TCP in odom, given the base pose (4, 4) and joints (nj,)."""
        return np.asarray(T_odom_base, dtype=float) @ self.T_base_tcp(q_joints)

    def robot_state(self, ls: LowState, T_odom_base: np.ndarray) -> RobotState:
        """What the controller reports up for a measured state and an estimated base pose.

        Args:
            ls: the measured joints, ``ls.q`` (nj,) in spec order [rad] or [m], at ``ls.t`` [s].
            T_odom_base: (4, 4) estimated base pose in odom.

        Returns:
            RobotState at ``ls.t``: T_odom_tcp (4, 4) from ``T_odom_base`` and the measured
            joints, the gripper width (the finger joints' sum) [m], T_odom_base and ``ls.q``.

        Raises:
            RobotSpecError: if the spec's finger joints are not among its joints.
        """
        if self._gi is None:
            self._gi = self.spec.index(self.spec.gripper_joints)
        return RobotState(
            t=ls.t,
            T_odom_tcp=self.T_odom_tcp(T_odom_base, ls.q),
            gripper_width=float(np.sum(ls.q[self._gi])),
            T_odom_base=T_odom_base,
            joint_names=ls.joint_names,
            q=ls.q,
        )

    def T_odom_cam(self, T_odom_base: np.ndarray, q_joints: np.ndarray) -> np.ndarray:
        """(4, 4) wrist camera (OpenCV axes) in odom: ``T_odom_tcp @ T_tcp_cam``."""
        return self.T_odom_tcp(T_odom_base, q_joints) @ self.T_tcp_cam

    def foot_positions_base(self, q_joints: np.ndarray) -> np.ndarray:
        """(n_feet, 3) foot frame origins in the base frame [m] ((0, 3) on a fixed base)."""
        pin.forwardKinematics(self.model, self.data, self._base_q(q_joints))
        out = np.empty((len(self._fid_feet), 3))
        for k, fid in enumerate(self._fid_feet):
            out[k] = pin.updateFramePlacement(self.model, self.data, fid).translation
        return out

    def feet_kinematics_base(
        self, q_joints: np.ndarray, dq_joints: np.ndarray, w_base: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Foot positions and velocities relative to the base origin, in the base frame.

        One forward pass with the base at the origin, linear velocity zero and angular
        velocity ``w_base``: the velocity returned is ``w × p_foot + J_foot dq``, so a foot
        that is static in the world gives ``v_base = −(w × p_foot + J_foot dq)``.

        Args:
            q_joints: (nj,) joint positions.
            dq_joints: (nj,) joint velocities.
            w_base: (3,) base angular velocity in the base frame [rad/s].

        Returns:
            ``(p, v)``: (n_feet, 3) positions [m] and (n_feet, 3) velocities [m/s].
        """
        q = self._base_q(q_joints)
        v = self._v0.copy()
        v[self._sl_v] = self._check_joints(dq_joints, "dq_joints")
        if self.spec.floating:
            v[3:6] = w_base
        pin.forwardKinematics(self.model, self.data, q, v)
        n = len(self._fid_feet)
        p_out, v_out = np.empty((n, 3)), np.empty((n, 3))
        for k, fid in enumerate(self._fid_feet):
            p_out[k] = pin.updateFramePlacement(self.model, self.data, fid).translation
            v_out[k] = pin.getFrameVelocity(self.model, self.data, fid, _LWA).linear
        return p_out, v_out
