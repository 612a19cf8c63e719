"""Drives the floating UMI gripper along EE chunks: the demonstration embodiment.

The chunk is merged into the controller's own :class:`~wbc.trajectory.TrajectoryBuffer`
(the same merging, interpolation and speed limit the whole-body controller uses) and
sampled every control tick; the sample moves the mocap target the gripper is welded to, and
the width goes to the finger drives as a joint PD command. The gripper is a free body with
mass, so it lags and deflects under load as a hand-held gripper would.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.models.gripper import FINGER_JOINTS, STROKE, TCP_OFFSET
from legs_f2f.sim.backend import Simulation
from wbc.messages import EEChunk
from wbc.protocol import LowCmd
from wbc.se3 import mat_to_quat
from wbc.trajectory import TrajectoryBuffer, TrajectoryConfig

FINGER_KP = 600.0  # [N/m] finger position gain: ~8 N per finger on a 3 cm object at width 0
FINGER_KD = 10.0  # [N·s/m]
TRACKING = TrajectoryConfig(blend_s=0.05, max_lin_speed=2.0, max_ang_speed=8.0)


class FloatingGripperDriver:
    """Follows chunks with the floating gripper of a ``gripper`` simulation.

    Args:
        sim: a simulation composed with the ``gripper`` embodiment.
        T_world_odom: (4, 4) odom in world (identity: the demonstrations' odom is the world).
    """

    def __init__(self, sim: Simulation, T_world_odom: np.ndarray | None = None) -> None:
        if sim.scene.embodiment != "gripper":
            raise ValueError(
                f"FloatingGripperDriver drives the 'gripper' embodiment, not "
                f"{sim.scene.embodiment!r}"
            )
        self.sim = sim
        self.T_world_odom = np.eye(4) if T_world_odom is None else np.asarray(T_world_odom)
        self.buffer = TrajectoryBuffer(TRACKING)
        self.rejected = 0

    def reset(self) -> None:
        """Hold the gripper where it is, fingers as they are."""
        T = np.linalg.inv(self.T_world_odom) @ self.sim.truth().T_world_tcp
        self.buffer.clear()
        self.buffer.hold(T, self.width())

    def width(self) -> float:
        """Measured gripper width (sum of the finger joints) [m]."""
        m, d = self.sim.model, self.sim.data
        return float(sum(d.qpos[m.joint(j).qposadr[0]] for j in FINGER_JOINTS))

    def add(self, chunk: EEChunk, now: float) -> None:
        """Merge a chunk (raises ChunkError, keeping the old trajectory, if refused)."""
        self.buffer.add(chunk, now)

    def tick(self, t: float) -> None:
        """Command the mocap target and the fingers for the control period starting at ``t``."""
        s = self.buffer.sample(t)
        T = self.T_world_odom @ s.T
        d = self.sim.data
        d.mocap_pos[0] = T[:3, 3] - TCP_OFFSET * T[:3, 2]
        d.mocap_quat[0] = mat_to_quat(T[:3, :3])
        each = float(np.clip(s.gripper_width, 0.0, STROKE)) / 2.0
        z = np.zeros(2)
        self.sim.robot.write(
            LowCmd(
                joint_names=FINGER_JOINTS,
                q_des=np.full(2, each),
                dq_des=z,
                kp=np.full(2, FINGER_KP),
                kd=np.full(2, FINGER_KD),
                tau_ff=z,
            )
        )
