"""legs_f2f.driver: both embodiments' drivers implement the one Driver interface alike."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.driver import Driver, DriverError, make_driver
from legs_f2f.floating_gripper import FloatingGripperDriver
from legs_f2f.scenes import make_scene
from legs_f2f.wbc_driver import WbcDriver
from wbc.messages import ChunkError, EEChunk, RobotState


@pytest.mark.parametrize(
    ("robot", "cls"), [("gripper", FloatingGripperDriver), ("ur5e", WbcDriver)]
)
def test_drivers_implement_the_interface(robot: str, cls: type) -> None:
    scene = make_scene("moving_banana", robot=robot)
    try:
        d = make_driver(scene)
        scene.reset(0)
        d.reset()
        assert isinstance(d, cls) and isinstance(d, Driver)  # (reads the properties: after reset)
        st = d.robot_state()
        assert isinstance(st, RobotState) and st.T_odom_tcp.shape == (4, 4)
        assert st.gripper_width == pytest.approx(d.width(), abs=1e-9)
        truth = d.T_odom_world_at(scene.time) @ scene.tcp_pose()
        np.testing.assert_allclose(st.T_odom_tcp[:3, 3], truth[:3, 3], atol=5e-3)
        assert d.drifts is False  # the gripper's and the UR5e's odom is the world
        assert (d.stats is None) == (robot == "gripper")
        # a chunk the trajectory buffer refuses (stamps 1 µs apart) raises the controller's
        # own error type, on both embodiments
        t = scene.time
        bad = EEChunk(
            seq=0,
            timestamps=t + np.array([0.0, 1e-6]),
            T_odom_tcp=np.repeat(st.T_odom_tcp[None], 2, axis=0),
            gripper_width=np.full(2, 0.05),
        )
        with pytest.raises(ChunkError):
            d.add(bad, t)
        d.tick(t)
        scene.step()
    finally:
        scene.close()


def test_unknown_embodiment_is_a_clear_error() -> None:
    scene = make_scene("moving_banana", robot="gripper")
    try:
        scene.robot = "spot"
        with pytest.raises(DriverError, match="no driver for robot 'spot'; known: gripper"):
            make_driver(scene)
    finally:
        scene.close()
