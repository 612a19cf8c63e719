"""Controller <-> robot protocol: ``LowState`` in, ``LowCmd`` out, joints addressed by name.

The torque a motor applies follows Unitree SDK2 semantics::

    tau = tau_ff + kp * (q_des - q) + kd * (dq_des - dq)      # [N·m] or [N] for prismatic

then clipped to the joint's torque limit. The MuJoCo backend (``legs_f2f.sim.backend``)
implements :class:`RobotInterface` in-process; a real robot implements the same protocol
(an adapter to unitree_sdk2 and the Saber SDK is the documented swap point).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


class ProtocolError(ValueError):
    """A LowState or LowCmd that does not match the robot it is meant for."""


@dataclass(frozen=True, kw_only=True)
class LowState:
    """What the robot reports each tick.

    Attributes:
        t: robot clock [s].
        joint_names: names of the actuated joints, in the order of the arrays below.
        q: (nj,) joint positions [rad] or [m].
        dq: (nj,) joint velocities [rad/s] or [m/s].
        tau: (nj,) measured (applied) joint torques [N·m] or [N].
        imu_quat: (4,) IMU orientation wxyz, world-aligned (identity on a fixed base).
        gyro: (3,) angular velocity in the IMU frame [rad/s].
        accel: (3,) specific force in the IMU frame [m/s²] (reads +g up when at rest).
        foot_force: (n_feet,) contact normal force of each foot [N], in the robot spec's feet
            order (Go2: FL, FR, RL, RR; the SDK's ``foot_force`` reordered by the adapter);
            empty (0,) when the robot reports none (fixed base, or no sensor).
    """

    t: float
    joint_names: tuple[str, ...]
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    imu_quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    foot_force: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if np.ndim(self.foot_force) != 1:
            raise ProtocolError(
                f"LowState.foot_force has shape {np.shape(self.foot_force)}, expected (n_feet,)"
            )
        n = len(self.joint_names)
        for name in ("q", "dq", "tau"):
            a = getattr(self, name)
            if np.shape(a) != (n,):
                raise ProtocolError(f"LowState.{name} has shape {np.shape(a)}, expected ({n},)")

    def index(self, name: str) -> int:
        """Index of joint ``name`` in the arrays."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ProtocolError(
                f"unknown joint {name!r}; joints are {', '.join(self.joint_names)}"
            ) from None


@dataclass(frozen=True, kw_only=True)
class LowCmd:
    """Per-joint command, Unitree SDK2 semantics (see module docstring).

    Attributes:
        joint_names: the joints commanded, in the order of the arrays; joints of the robot
            that are not named get zero torque.
        q_des, dq_des: (nj,) targets [rad], [rad/s] (or [m], [m/s]).
        kp: (nj,) stiffness [N·m/rad] (or [N/m]), >= 0.
        kd: (nj,) damping [N·m·s/rad] (or [N·s/m]), >= 0.
        tau_ff: (nj,) feed-forward torque [N·m] (or [N]).
    """

    joint_names: tuple[str, ...]
    q_des: np.ndarray
    dq_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if len(set(self.joint_names)) != n:
            raise ProtocolError("LowCmd.joint_names has duplicates")
        for name in ("q_des", "dq_des", "kp", "kd", "tau_ff"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n,):
                raise ProtocolError(f"LowCmd.{name} has shape {a.shape}, expected ({n},)")
            if not np.all(np.isfinite(a)):
                raise ProtocolError(f"LowCmd.{name} has non-finite values")
            object.__setattr__(self, name, a)
        if np.any(self.kp < 0.0) or np.any(self.kd < 0.0):
            raise ProtocolError("LowCmd gains kp and kd must be >= 0")

    @classmethod
    def zeros(cls, joint_names: tuple[str, ...]) -> LowCmd:
        """A command that applies no torque."""
        z = np.zeros(len(joint_names))
        return cls(joint_names=tuple(joint_names), q_des=z, dq_des=z, kp=z, kd=z, tau_ff=z)

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(nj,) torque before limits for measured ``q``, ``dq`` in this command's joint order."""
        return self.tau_ff + self.kp * (self.q_des - q) + self.kd * (self.dq_des - dq)


def full_command(cmd: LowCmd, joint_names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``cmd``'s five arrays in the robot's joint order; joints it does not name get zeros.

    Args:
        cmd: the command.
        joint_names: all the robot's joints, in its order.

    Returns:
        ``{"q_des", "dq_des", "kp", "kd", "tau_ff"}`` -> (len(joint_names),) arrays.

    Raises:
        ProtocolError: ``cmd`` names a joint the robot does not have.
    """
    unknown = [j for j in cmd.joint_names if j not in joint_names]
    if unknown:
        raise ProtocolError(
            f"LowCmd names unknown joints {unknown}; robot joints are {', '.join(joint_names)}"
        )
    idx = np.array([joint_names.index(j) for j in cmd.joint_names], dtype=int)
    n = len(joint_names)
    full = {k: np.zeros(n) for k in ("q_des", "dq_des", "kp", "kd", "tau_ff")}
    for k, a in full.items():  # joints the command does not name get zero torque
        a[idx] = getattr(cmd, k)
    return full


@runtime_checkable
class RobotInterface(Protocol):
    """What the controller talks to: the MuJoCo backend or a real robot's adapter."""

    @property
    def joint_names(self) -> tuple[str, ...]: ...

    def read(self) -> LowState:
        """The latest state."""
        ...

    def write(self, cmd: LowCmd) -> None:
        """Set the command applied until the next ``write``."""
        ...
