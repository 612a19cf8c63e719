"""wbc.serve with a pose sensor on the chunk link: where odom starts and when readings count.

The server runs its real controller and a real chunk link on loopback; the robot link is a
standing Go2 + Saber written here (the LowStates a robot at rest would send, no DDS), driven
tick by tick so that what each tick hands the estimator is known.
"""

from __future__ import annotations

import time

import numpy as np

from wbc import se3
from wbc.chunk_link import ChunkLinkClient, ChunkLinkConfig, ChunkLinkServer
from wbc.messages import Control, PoseReading
from wbc.protocol import LowState
from wbc.robots import robot_spec
from wbc.serve import ServeConfig, Server


class _StandingRobot:
    """The robot link of a Go2 + Saber at rest: every ``read`` is the next 2 ms tick."""

    def __init__(self) -> None:
        self.spec = robot_spec("go2_saber")
        self.t = 0.0
        self.last_state_time = time.monotonic()
        self.commands = 0

    def read(self) -> LowState:
        self.t += 0.002
        self.last_state_time = time.monotonic()
        q = self.spec.nominal_q
        z = np.zeros_like(q)
        return LowState(
            t=round(self.t, 6), joint_names=self.spec.joint_names, q=q, dq=z, tau=z,
            imu_quat=np.array([1.0, 0, 0, 0]), gyro=np.zeros(3), accel=np.array([0, 0, 9.81]),
        )  # fmt: skip

    def write(self, cmd) -> None:
        self.commands += 1

    def wait(self, timeout_s: float) -> bool:
        return True


def _served():
    chunks = ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://127.0.0.1:0"))
    robot = _StandingRobot()
    server = Server(ServeConfig(robot="go2_saber"), robot, chunks)
    client = ChunkLinkClient(chunks.endpoint)
    return server, robot, chunks, client


def _handled(server: Server, client: ChunkLinkClient) -> None:
    """Serve the chunk link until the client's messages so far are handled."""
    token = client._sync_n + 1
    client.send(Control(command="sync", reason=str(token)))
    client._sync_n = token
    t_end = time.monotonic() + 5.0
    while client._synced != str(token):
        assert time.monotonic() < t_end, "the server did not answer the sync"
        server._service_link()
        client.poll(0.001)


def _T(x: float, y: float, yaw: float) -> np.ndarray:
    return se3.make_T(se3.rot_z(yaw), np.array([x, y, 0.3]))


def test_a_reset_after_a_fresh_reading_starts_odom_there_and_later_readings_correct() -> None:
    server, robot, chunks, client = _served()
    try:
        T0 = _T(1.5, -0.7, 0.4)
        client.send_pose(PoseReading(t_capture=0.0, T_odom_base=T0))
        client.reset()
        _handled(server, client)
        assert server.status.pose_odom
        server.tick(robot.read())
        est = server.controller.last_estimate
        np.testing.assert_allclose(est.T_odom_base[:2, 3], T0[:2, 3], atol=1e-9)
        yaw = np.arctan2(est.T_odom_base[1, 0], est.T_odom_base[0, 0])
        assert abs(yaw - 0.4) < 1e-9

        # A reading captured later than the robot's clock waits for its tick; one that is
        # due goes to the estimator (which pulls odom towards it).
        n0 = server.controller.estimator.n_measurements_used
        now = robot.t
        T1 = _T(1.6, -0.7, 0.4)  # 10 cm ahead of the estimate
        client.send_pose(PoseReading(t_capture=now, T_odom_base=T1))
        client.send_pose(PoseReading(t_capture=now + 0.02, T_odom_base=T1))
        _handled(server, client)
        server.tick(robot.read())
        assert server.status.poses == 1 and len(server._poses) == 1
        assert server.controller.estimator.n_measurements_used == n0 + 1
        for _ in range(12):
            server.tick(robot.read())
        assert server.status.poses == 2 and not server._poses
        x = server.controller.last_estimate.T_odom_base[0, 3]
        assert 1.5 < x <= 1.6 + 1e-9, x
        # The start reading came while odom was still the legs' (it only started odom).
        assert server.status.poses_unused == 1 and server.status.poses_dropped == 0

        # An outlier (a reading 2 m away) is refused, not averaged in.
        client.send_pose(PoseReading(t_capture=robot.t, T_odom_base=_T(3.6, -0.7, 0.4)))
        _handled(server, client)
        server.tick(robot.read())
        assert server.status.poses_dropped == 1 and server.status.poses == 2
        assert abs(server.controller.last_estimate.T_odom_base[0, 3] - x) < 0.01
    finally:
        client.close()
        chunks.close()


def test_without_a_fresh_reading_odom_is_the_legs_and_readings_are_ignored() -> None:
    server, robot, chunks, client = _served()
    try:
        client.send_pose(PoseReading(t_capture=0.0, T_odom_base=_T(1.5, 0.0, 0.0)))
        _handled(server, client)
        server._pose_newest = (time.monotonic() - 10.0, server._pose_newest[1])  # stale
        client.reset()
        _handled(server, client)
        assert not server.status.pose_odom
        server.tick(robot.read())
        np.testing.assert_allclose(server.controller.last_estimate.T_odom_base[:2, 3], 0.0)
        unused = server.status.poses_unused
        client.send_pose(PoseReading(t_capture=robot.t, T_odom_base=_T(1.5, 0.0, 0.0)))
        _handled(server, client)
        for _ in range(5):
            server.tick(robot.read())
        assert server.status.poses_unused == unused + 1 and server.status.poses == 0
        np.testing.assert_allclose(server.controller.last_estimate.T_odom_base[:2, 3], 0.0)
        assert chunks.stats.poses == 2
    finally:
        client.close()
        chunks.close()
