"""The MuJoCo backend and wbc's test double behave alike on the controller <-> robot protocol
(:func:`wbc.mock_robot.check_robot_interface`)."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import compose
from wbc.mock_robot import MockRobot, check_robot_interface


@pytest.mark.parametrize("robot", ["ur5e", "go2_saber"])
def test_mujoco_backend_conforms(robot: str) -> None:
    sim = Simulation(compose(robot))
    try:
        check_robot_interface(sim.robot, sim.step, sim.robot.torque_limits)
    finally:
        sim.close()


@pytest.mark.parametrize("robot", ["ur5e", "go2_saber"])
def test_double_conforms_with_the_backend_s_joints_and_limits(robot: str) -> None:
    sim = Simulation(compose(robot))
    try:
        names, lim = sim.robot.joint_names, sim.robot.torque_limits
        q0 = sim.robot.read().q
    finally:
        sim.close()
    double = MockRobot(names, lim, q0=q0)
    np.testing.assert_array_equal(double.read().q, q0)
    check_robot_interface(double, lambda: double.step(0.002), lim)
