"""Drives the floating UMI gripper along EE chunks: the demonstration embodiment.

The chunk is merged into the controller's own :class:`~wbc.trajectory.TrajectoryBuffer`
(the same merging, interpolation and speed limit the whole-body controller uses) and
sampled every control tick; the sample moves the mocap target the gripper is welded to, and
the width goes to the finger drives through :class:`~wbc.gripper.GripperController`, the
force-limited gripper law the whole-body controller uses on the robots (a grasped object is
squeezed with at most ``force_limit`` per finger, not crushed). The gripper is a free body
with mass, so it lags and deflects under load as a hand-held gripper would.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.models.gripper import FINGER_JOINTS, TCP_OFFSET
from legs_f2f.sim.backend import Simulation
from wbc.controller import ControllerStats
from wbc.gripper import GripperConfig, GripperController
from wbc.messages import EEChunk, RobotState
from wbc.protocol import LowCmd
from wbc.se3 import mat_to_quat
from wbc.trajectory import TrajectoryBuffer, TrajectoryConfig

TRACKING = TrajectoryConfig(blend_s=0.05, max_lin_speed=2.0, max_ang_speed=8.0)


class FloatingGripperDriver:
    """Follows chunks with the floating gripper of a ``gripper`` simulation (a
    :class:`~legs_f2f.driver.Driver`).

    Args:
        sim: a simulation composed with the ``gripper`` embodiment.
        T_world_odom: (4, 4) odom in world (identity: the demonstrations' odom is the world).
        gripper: finger gains and force limit (the whole-body controller's defaults).
    """

    def __init__(
        self,
        sim: Simulation,
        T_world_odom: np.ndarray | None = None,
        gripper: GripperConfig | None = None,
    ) -> None:
        if sim.scene.embodiment != "gripper":
            raise ValueError(
                f"FloatingGripperDriver drives the 'gripper' embodiment, not "
                f"{sim.scene.embodiment!r}"
            )
        self.sim = sim
        self.T_world_odom = np.eye(4) if T_world_odom is None else np.asarray(T_world_odom)
        self.buffer = TrajectoryBuffer(TRACKING)
        self.rejected = 0
        m = sim.model
        self._qadr = [int(m.joint(j).qposadr[0]) for j in FINGER_JOINTS]
        self._vadr = [int(m.joint(j).dofadr[0]) for j in FINGER_JOINTS]
        self.fingers = GripperController(
            GripperConfig() if gripper is None else gripper,
            np.array([m.jnt_range[m.joint(j).id] for j in FINGER_JOINTS]),
            np.array([m.actuator(j).ctrlrange[1] for j in FINGER_JOINTS]),
        )

    def reset(self) -> None:
        """Hold the gripper where it is, fingers as they are."""
        T = np.linalg.inv(self.T_world_odom) @ self.sim.truth().T_world_tcp
        self.buffer.clear()
        self.buffer.hold(T, self.width())

    def width(self) -> float:
        """Measured gripper width (sum of the finger joints) [m]."""
        return float(self.sim.data.qpos[self._qadr].sum())

    def add(self, chunk: EEChunk, now: float) -> None:
        """Merge a chunk (raises ChunkError, keeping the old trajectory, if refused)."""
        self.buffer.add(chunk, now)

    def robot_state(self) -> RobotState:
        """The gripper's tracked tcp pose in odom (UMI's SLAM: the true pose) and its width.

        Returns:
            RobotState with T_odom_tcp (4, 4), the measured width [m], T_odom_base = the
            tcp pose (the gripper has no base) and q (2,) the finger joints [m].
        """
        T = np.linalg.inv(self.T_world_odom) @ self.sim.truth().T_world_tcp
        q = self.sim.data.qpos[self._qadr]
        return RobotState(
            t=float(self.sim.data.time),
            T_odom_tcp=T,
            gripper_width=float(q.sum()),
            T_odom_base=T,
            joint_names=FINGER_JOINTS,
            q=q,
        )

    def T_odom_world_at(self, t: float) -> np.ndarray:  # noqa: ARG002 - odom is fixed
        """(4, 4) where odom puts the world (fixed: the inverse of ``T_world_odom``)."""
        return np.linalg.inv(self.T_world_odom)

    @property
    def drifts(self) -> bool:
        """False: the gripper's odom is fixed in the world."""
        return False

    @property
    def stats(self) -> ControllerStats | None:
        """None: no whole-body controller."""
        return None

    def tick(self, t: float) -> None:
        """Command the mocap target and the fingers for the control period starting at ``t``."""
        s = self.buffer.sample(t)
        T = self.T_world_odom @ s.T
        d = self.sim.data
        d.mocap_pos[0] = T[:3, 3] - TCP_OFFSET * T[:3, 2]
        d.mocap_quat[0] = mat_to_quat(T[:3, :3])
        q_des, dq_des, kp, kd, tau = self.fingers.command(
            s.gripper_width, d.qpos[self._qadr], d.qvel[self._vadr]
        )
        self.sim.robot.write(
            LowCmd(joint_names=FINGER_JOINTS, q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau)
        )
