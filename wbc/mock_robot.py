"""A robot-side test double of :class:`~wbc.protocol.RobotInterface`, and the protocol's
conformance checks (upkie's mock-backend idea: the controller's tests need no simulator).

:class:`MockRobot` is a set of independent joints, each a unit inertia with the motor law of
:mod:`wbc.protocol` (``tau = tau_ff + kp (q_des - q) + kd (dq_des - dq)``, clipped to the
joint's limit), integrated by semi-implicit Euler::

    robot.write(cmd)       the command held until the next write (unnamed joints: no torque)
    robot.step(dt)         tau from the held command at the current state; dq += tau dt;
                           q += dq dt; t += dt
    robot.read()           LowState at t: q, dq, the tau of the last step, a level IMU

No gravity, no contact, no coupling: it is what the controller's interface code talks to,
not a model of a robot. :func:`check_robot_interface` is what every robot side (this double,
the MuJoCo backend, a real robot's adapter on a stand) must do alike.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from wbc.protocol import LowCmd, LowState, ProtocolError, RobotInterface, full_command

GRAVITY = 9.81  # [m/s²] what a level accelerometer at rest reads along +z


class MockRobot:
    """Independent unit-inertia joints driven by the protocol's motor law.

    Args:
        joint_names: the actuated joints.
        torque_limits: (nj,) [N·m] or [N], > 0.
        q0: (nj,) initial positions (zeros by default).

    Raises:
        ProtocolError: duplicate names, or limits / q0 of the wrong shape or sign.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        torque_limits: np.ndarray,
        q0: np.ndarray | None = None,
    ) -> None:
        self._names = tuple(joint_names)
        n = len(self._names)
        if n == 0 or len(set(self._names)) != n:
            raise ProtocolError(f"joint names must be unique and non-empty, got {self._names}")
        lim = np.asarray(torque_limits, dtype=float)
        if lim.shape != (n,) or not np.all(lim > 0.0):
            raise ProtocolError(f"torque_limits must be ({n},) and > 0, got {lim}")
        self._limit = lim.copy()
        self.q = np.zeros(n) if q0 is None else np.array(q0, dtype=float)
        if self.q.shape != (n,):
            raise ProtocolError(f"q0 must be ({n},), got {self.q.shape}")
        self.dq = np.zeros(n)
        self.t = 0.0
        self._tau = np.zeros(n)
        self.write(LowCmd.zeros(self._names))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def torque_limits(self) -> np.ndarray:
        """(nj,) [N·m] or [N]."""
        return self._limit.copy()

    def read(self) -> LowState:
        return LowState(
            t=self.t,
            joint_names=self._names,
            q=self.q.copy(),
            dq=self.dq.copy(),
            tau=self._tau.copy(),
            accel=np.array([0.0, 0.0, GRAVITY]),
        )

    def write(self, cmd: LowCmd) -> None:
        full = full_command(cmd, self._names)
        self._full = full

    def step(self, dt: float) -> None:
        """Advance ``dt`` [s] under the held command."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        c = self._full
        tau = c["tau_ff"] + c["kp"] * (c["q_des"] - self.q) + c["kd"] * (c["dq_des"] - self.dq)
        np.clip(tau, -self._limit, self._limit, out=tau)
        self._tau = tau
        self.dq = self.dq + tau * dt
        self.q = self.q + self.dq * dt
        self.t += dt


def check_robot_interface(
    robot: RobotInterface, step: Callable[[], None], torque_limits: np.ndarray
) -> None:
    """Assert what every robot side of the protocol does (raises AssertionError otherwise).

    Args:
        robot: the robot side, at rest and just made.
        step: advances the robot by one control period under the last command.
        torque_limits: (nj,) the robot's limits [N·m] or [N].

    Checks: it is a :class:`RobotInterface`; ``read`` names its joints in a fixed order with
    (nj,) arrays, returns copies and a clock that advances with ``step``; a command naming
    an unknown joint is refused with :class:`ProtocolError`; the measured torque follows the
    PD law; a command holds until the next; joints a command does not name get no torque;
    torque is clipped to the limit.
    """
    assert isinstance(robot, RobotInterface)
    names = robot.joint_names
    n = len(names)
    s0 = robot.read()
    assert s0.joint_names == names and s0.q.shape == s0.dq.shape == s0.tau.shape == (n,)
    assert s0.imu_quat.shape == (4,) and s0.gyro.shape == s0.accel.shape == (3,)
    s0.q[:] = 1e3  # a copy: the robot is not changed
    assert not np.any(robot.read().q == 1e3)
    try:
        robot.write(LowCmd.zeros((*names, "no_such_joint")))
    except ProtocolError as e:
        assert "no_such_joint" in str(e)
    else:
        raise AssertionError("a command naming an unknown joint must raise ProtocolError")
    lim = np.asarray(torque_limits, dtype=float)
    # A small PD toward +0.1 from the state at rest: tau = kp (q_des - q) (within 10 %: the
    # joints move a little within one period, a legged robot under gravity).
    s = robot.read()
    kp = 1e-3 * lim
    robot.write(
        LowCmd(
            joint_names=names,
            q_des=s.q + 0.1,
            dq_des=np.zeros(n),
            kp=kp,
            kd=np.zeros(n),
            tau_ff=np.zeros(n),
        )
    )
    t0 = s.t
    step()
    s1 = robot.read()
    assert s1.t > t0, "the clock must advance with step"
    # (the MuJoCo backend's sensors read zero until the first physics step: checked after it)
    assert abs(float(np.linalg.norm(s1.imu_quat)) - 1.0) < 1e-6, s1.imu_quat
    np.testing.assert_allclose(s1.tau, kp * 0.1, rtol=0.1, atol=1e-9 * float(lim.max()))
    # Only joint 0 commanded, with a huge feed-forward: clipped to its limit; others get 0.
    big = LowCmd(
        joint_names=(names[0],),
        q_des=np.zeros(1),
        dq_des=np.zeros(1),
        kp=np.zeros(1),
        kd=np.zeros(1),
        tau_ff=np.array([10.0 * lim[0]]),
    )
    robot.write(big)
    v0 = robot.read().dq[0]
    step()
    s2 = robot.read()
    assert abs(s2.tau[0] - lim[0]) <= 1e-9 * max(1.0, lim[0]), (s2.tau[0], lim[0])
    assert np.all(s2.tau[1:] == 0.0), "unnamed joints must get no torque"
    assert s2.dq[0] > v0, "a positive torque accelerates the joint positively"
    step()  # the command holds
    assert abs(robot.read().tau[0] - lim[0]) <= 1e-9 * max(1.0, lim[0])
