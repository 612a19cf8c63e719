"""wbc.mock_robot: the robot-side double passes the protocol's conformance checks, and the
whole-body controller runs on it without a simulator."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.controller import ControllerConfig, WholeBodyController
from wbc.mock_robot import MockRobot, check_robot_interface
from wbc.protocol import LowCmd, ProtocolError
from wbc.qp_tasks import QPConfig
from wbc.robots import robot_spec

DT = 0.002


def test_mock_robot_conforms() -> None:
    lim = np.array([5.0, 2.0, 1.0])
    r = MockRobot(("a", "b", "c"), lim)
    check_robot_interface(r, lambda: r.step(DT), lim)


def test_mock_robot_integrates_the_motor_law() -> None:
    r = MockRobot(("a",), np.array([10.0]))
    r.write(LowCmd(joint_names=("a",), q_des=[1.0], dq_des=[0.0], kp=[4.0], kd=[0.0], tau_ff=[0]))
    for _ in range(2000):  # undamped unit inertia, omega = 2 rad/s: q = 1 - cos(2 t)
        r.step(0.0005)
    assert r.read().q[0] == pytest.approx(1.0 - np.cos(2.0), abs=5e-3)


def test_mock_robot_bad_construction() -> None:
    with pytest.raises(ProtocolError, match="unique"):
        MockRobot(("a", "a"), np.ones(2))
    with pytest.raises(ProtocolError, match="torque_limits"):
        MockRobot(("a",), np.array([0.0]))


@pytest.mark.parametrize("mode", ["dynamic", "kinematic"])
def test_controller_commands_the_double_within_limits(mode: str) -> None:
    """The UR5e controller on the double: commands name the robot's joints, stay within the
    torque limits, and the controller never raises (no chunk: it holds)."""
    spec = robot_spec("ur5e")
    robot = MockRobot(spec.joint_names, spec.effort_limits, q0=spec.nominal_q)
    ctrl = WholeBodyController(spec, ControllerConfig(mode=mode))
    for _ in range(50):
        s = robot.read()
        cmd = ctrl.step(s)
        assert set(cmd.joint_names) <= set(robot.joint_names)
        i = [s.joint_names.index(j) for j in cmd.joint_names]
        tau = cmd.torque(s.q[i], s.dq[i])
        assert np.all(np.abs(tau) <= spec.effort_limits[i] * (1 + 1e-9) + 1e-9)
        robot.write(cmd)
        robot.step(DT)
    assert ctrl.stats.ticks == 50 and ctrl.stats.errors == 0


def test_the_qp_plans_below_the_floor_friction_and_within_the_controller_torque_limits() -> None:
    """The Go2's QP on the double: its friction pyramids use mu (1 - friction_margin) and its
    torque bounds are the controller's (effort limits less torque_margin)."""
    spec = robot_spec("go2_saber")
    robot = MockRobot(spec.joint_names, spec.effort_limits, q0=spec.nominal_q)
    # PlaCo's backend (its contacts and model limits are inspected; the compiled core's
    # friction and torque bounds are checked in test_qp_core)
    cfg = ControllerConfig(
        torque_margin=0.2, qp=QPConfig(mu=0.9, friction_margin=0.25), qp_backend="placo"
    )
    ctrl = WholeBodyController(spec, cfg)
    ctrl.step(robot.read())
    assert [c.mu for c in ctrl.qp.contacts] == pytest.approx([0.675] * 4)
    m = ctrl.model
    lim = np.asarray(m.robot.model.effortLimit)[6:]
    assert lim == pytest.approx(0.8 * spec.effort_limits[m.spec_idx])
    assert ctrl.stats.errors == 0
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="friction_margin"):
            QPConfig(friction_margin=bad)
