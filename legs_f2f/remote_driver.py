"""Drives a scene's robot through a whole-body controller in another process (``wbc.serve``).

The out-of-process counterpart of :class:`~legs_f2f.wbc_driver.WbcDriver`, with the same
calls (``reset``, ``add``, ``tick``, ``width``, ``robot_state``, ``T_world_odom_at``, ...).
The simulation process is then the robot and the policy side::

    sim process                                           python -m wbc.serve
    MujocoBridge ── LowState_ (DDS rt/lowstate, ...) ──▶  controller
                 ◀─ LowCmd_  (DDS rt/lowcmd, ...) ────
    policy ─── EEChunk + sync (ZeroMQ chunk link) ────▶
           ◀── RobotState ────────────────────────────

With the bridge's lockstep clock and :meth:`RemoteDriver.add` waiting for the controller
to confirm each chunk (a ``sync``), the chunk is in the controller's trajectory before the
state of the tick it is added at, as in-process; and :meth:`RemoteDriver.robot_state`
syncs too, which the controller answers with its RobotState of the last tick first (the
controller's estimate of its last step, as in-process; before the episode's first tick, the
true pose in the controller's odom): the run is deterministic, a learned policy's included.

Odom, with the pose sensor (the default on the Go2, as in-process): the simulated VIO
(:class:`~legs_f2f.sim.pose_sensor.PoseSensor`, the same generator as the in-process
driver's) is polled here every tick, and its readings go to the controller over the chunk
link (:class:`wbc.messages.PoseReading`, then a ``sync`` in lockstep, so each reaches the
controller's tick it arrives at in-process). At reset the controller is told where the base
starts in the sensor's odom (the reading sent just before ``reset``: the truth, as the
in-process driver starts its controller), so the controller's odom is the sensor's, as
in-process, and :meth:`T_world_odom_at` is the sensor's drift.

Without the pose sensor (``pose_sensor=PoseSensorConfig(enabled=False)``, or a fixed base)
the served controller's odom is where the base stood, gravity aligned, when it was last
reset. The policy side sees the frame the in-process driver gives it without a pose sensor,
the world at the episode's start: states coming up and chunks going down are mapped between
the two frames here (a learned policy, trained on the in-process frame, reads absolute
positions), and :meth:`T_world_odom_at` is the identity.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from legs_f2f.scenes.base import Scene
from legs_f2f.sim.bridge import BridgeConfig, MujocoBridge
from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig
from legs_f2f.wbc_driver import episode_pose_sensor
from wbc.chunk_link import ChunkLinkClient
from wbc.messages import EEChunk, PoseReading, RobotState
from wbc.robots import FINGER_JOINTS
from wbc.se3 import inv_T, rot_z

if TYPE_CHECKING:
    from legs_f2f.episode import EpisodeConfig, EpisodeResult
    from legs_f2f.experts import ExpertPolicy

__all__ = ["RemoteDriver", "RemoteDriverError", "RemoteStats", "run_remote_episode"]


class RemoteDriverError(RuntimeError):
    """The remote driver cannot run (floating gripper, used before reset, no controller
    answering at the first reset)."""


@dataclass
class RemoteStats:
    """What the simulation side saw of the remote controller.

    Attributes:
        chunks_sent: chunks handed to the chunk link.
        poses_sent: pose sensor readings handed to the chunk link.
        sync_timeouts: chunks the controller did not confirm in time (it may be gone).
        state_timeouts: lockstep: reads of the robot state whose RobotState of the last
            tick did not come with the controller's sync answer in time (the newest one
            there was is used).
        answered, timeouts, holds, bad_commands: the bridge's counters (lockstep answers,
            waits that ran out, damping holds begun, refused LowCmd samples).
    """

    chunks_sent: int = 0
    poses_sent: int = 0
    sync_timeouts: int = 0
    state_timeouts: int = 0
    answered: int = 0
    timeouts: int = 0
    holds: int = 0
    bad_commands: int = 0


class RemoteDriver:
    """Follows chunks with a scene's robot through a controller served elsewhere.

    Args:
        scene: a scene built for ``go2_saber`` or ``ur5e``.
        endpoint: the controller's chunk link (``tcp://HOST:PORT``).
        bridge: clock and DDS settings of the robot bridge (lockstep by default).
        keys_dir: CurveZMQ client keys (``python -m wbc.keys``), or None on loopback.
        sync_timeout_s: longest wait for the controller to confirm a chunk [s].
        connect_timeout_s: longest wait for the controller at the first reset [s] (it may
            still be starting).
        pose_sensor: the simulated VIO of the floating base, whose readings go to the
            controller (ignored on a fixed base); None: the in-process driver's default.
    """

    def __init__(
        self,
        scene: Scene,
        endpoint: str,
        bridge: BridgeConfig | None = None,
        keys_dir: Path | str | None = None,
        sync_timeout_s: float = 1.0,
        connect_timeout_s: float = 60.0,
        pose_sensor: PoseSensorConfig | None = None,
    ) -> None:
        if scene.robot == "gripper":
            raise RemoteDriverError("the floating gripper has no controller to serve")
        self.scene = scene
        self.bridge = MujocoBridge(scene.sim, bridge)
        self.endpoint = endpoint
        self.link: ChunkLinkClient | None = ChunkLinkClient(endpoint, keys_dir=keys_dir)
        self.sync_timeout_s = sync_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.spec_floating = scene.sim.scene.embodiment == "go2_saber"
        self.pose_sensor = PoseSensorConfig() if pose_sensor is None else pose_sensor
        self.sensor: PoseSensor | None = None
        # The controller's odom in the policy's (identity with the pose sensor; set at reset).
        self._T_map = np.eye(4)
        self._T_map_inv = np.eye(4)
        self._counts = RemoteStats()
        self._reset_done = False
        self._tick: int | None = None  # the LowState tick last exchanged in this episode

    # --- episode ----------------------------------------------------------------------------

    def reset(self) -> None:
        """Start an episode (after ``scene.reset(seed)``): the controller forgets its
        trajectory and starts odom at the base pose in the pose sensor's frame (without one:
        re-zeroes odom at the base pose it will read next)."""
        s = self.scene
        truth = s.sim.truth()
        T = truth.T_world_base
        self._T_map = np.eye(4)
        self.sensor = None
        start: PoseReading | None = None
        if self.spec_floating and self.pose_sensor.enabled:
            self.sensor, T_odom_base0 = episode_pose_sensor(s, self.pose_sensor)
            start = PoseReading(t_capture=float(s.time), T_odom_base=T_odom_base0)
        elif self.spec_floating:  # gravity-aligned odom at the base: yaw and position only
            yaw = float(np.arctan2(T[1, 0], T[0, 0]))
            self._T_map[:3, :3] = rot_z(yaw)
            self._T_map[:3, 3] = T[:3, 3]
        self._T_map_inv = inv_T(self._T_map)
        if self.link is not None:
            if start is not None:  # the controller starts odom at the newest fresh reading
                self.link.send_pose(start)
            self.link.reset()
            wait = self.sync_timeout_s if self._reset_done else self.connect_timeout_s
            if not self.link.sync(wait):
                if not self._reset_done:
                    raise RemoteDriverError(
                        f"no controller answers at {self.endpoint} within {wait:g} s "
                        "(is `python -m wbc.serve` running there, on the same DDS domain?)"
                    )
                self._counts.sync_timeouts += 1
            self.link.latest = None  # the last episode's states say nothing of this one
        self._tick = None
        self._reset_done = True

    def add(self, chunk: EEChunk, now: float) -> None:
        """Send a chunk (the policy's odom: the pose sensor's, or without one the world at
        the episode's start) in the controller's odom, and wait until the controller has
        taken it in."""
        self._check()
        if self.link is None:
            return
        if self.spec_floating and self.sensor is None:
            chunk = EEChunk(
                seq=chunk.seq,
                timestamps=chunk.timestamps,
                T_odom_tcp=self._T_map_inv @ chunk.T_odom_tcp,
                gripper_width=chunk.gripper_width,
            )
        self.link.send_chunk(chunk)
        self._counts.chunks_sent += 1
        if not self.link.sync(self.sync_timeout_s):
            self._counts.sync_timeouts += 1

    def tick(self, t: float) -> None:
        """Send the pose readings that arrive at ``t``, publish the state at ``t`` and apply
        the controller's answer (or the damping hold)."""
        self._check()
        if self.sensor is not None:
            readings = self.sensor.poll(t, self.scene.sim.truth().T_world_base)
            if readings and self.link is not None:
                for m in readings:
                    self.link.send_pose(
                        PoseReading(t_capture=m.t_capture, T_odom_base=m.T_odom_base)
                    )
                    self._counts.poses_sent += 1
                if self.bridge.config.clock == "lockstep" and not self.link.sync(
                    self.sync_timeout_s
                ):
                    self._counts.sync_timeouts += 1
        self.bridge.exchange()
        self._tick = self.bridge.tick_ms_published

    def drop_chunk_link(self) -> None:
        """Close the chunk link (what losing the network to the controller looks like)."""
        if self.link is not None:
            self.link.close()
            self.link = None

    def close(self) -> None:
        self.drop_chunk_link()
        self.bridge.close()

    # --- what the robot reports --------------------------------------------------------------

    def width(self) -> float:
        """Measured gripper width (sum of the finger joints) [m]."""
        ls = self.scene.sim.robot.read()
        return float(sum(ls.q[ls.index(j)] for j in FINGER_JOINTS))

    def robot_state(self) -> RobotState:
        """The controller's RobotState of the last tick exchanged (lockstep; realtime: the
        newest it sent), its own estimate; before the episode's first tick (or without the
        chunk link), the true pose in the controller's odom, where its estimator starts after
        :meth:`reset`."""
        link = self.link
        if link is not None and self._tick is not None:
            if self.bridge.config.clock == "lockstep":
                # The controller answers a sync with its RobotState of the last tick first.
                want = self._tick * 1e-3
                ok = link.sync(self.sync_timeout_s)
                if not ok or link.latest is None or abs(link.latest.t - want) > 2.5e-4:
                    self._counts.state_timeouts += 1
            else:
                link.poll(0.0)
            st = link.latest
            if st is not None:
                if not self.spec_floating or self.sensor is not None:
                    return st
                T = self._T_map
                return RobotState(
                    t=st.t,
                    T_odom_tcp=T @ st.T_odom_tcp,
                    gripper_width=st.gripper_width,
                    T_odom_base=T @ st.T_odom_base,
                    joint_names=st.joint_names,
                    q=st.q,
                )
        truth = self.scene.sim.truth()
        ls = self.scene.sim.robot.read()
        T_odom_world = self.T_odom_world_at(self.scene.time)
        return RobotState(
            t=float(self.scene.time),
            T_odom_tcp=T_odom_world @ truth.T_world_tcp,
            gripper_width=self.width(),
            T_odom_base=T_odom_world @ truth.T_world_base,
            joint_names=ls.joint_names,
            q=ls.q,
        )

    def T_world_odom_at(self, t: float) -> np.ndarray:
        """(4, 4) the policy's odom in world (privileged: expert and scoring): the pose
        sensor's drifting frame; without it the identity (the controller's own odom is
        mapped to the world at the episode's start here)."""
        if self.sensor is None:
            return np.eye(4)
        return self.sensor.T_world_odom(float(t))

    def T_odom_world_at(self, t: float) -> np.ndarray:
        """(4, 4) the inverse of :meth:`T_world_odom_at`."""
        return inv_T(self.T_world_odom_at(t))

    @property
    def drifts(self) -> bool:
        """True when the policy's odom drifts from the world (the pose sensor on, as the
        in-process driver's); else it is the world at the episode's start."""
        return self.spec_floating and self.pose_sensor.enabled

    @property
    def T_world_odom(self) -> np.ndarray:
        return self.T_world_odom_at(self.scene.time)

    @property
    def stats(self) -> RemoteStats:
        st = self._counts
        b = self.bridge.stats
        st.answered, st.timeouts, st.holds, st.bad_commands = (
            b.answered,
            b.timeouts,
            b.holds,
            b.bad_commands,
        )
        return st

    def stats_dict(self) -> dict:
        return asdict(self.stats)

    def _check(self) -> None:
        if not self._reset_done:
            raise RemoteDriverError("call reset() (after scene.reset(seed)) before driving")


def run_remote_episode(
    scene: Scene,
    policy: ExpertPolicy,
    seed: int,
    driver: RemoteDriver,
    config: EpisodeConfig | None = None,
) -> EpisodeResult:
    """:func:`legs_f2f.episode.run_episode` with ``driver`` in place of the in-process one
    (the same loop: the runtime at zero latency). Its ``controller_stats`` are
    :class:`RemoteStats`."""
    from legs_f2f.episode import run_episode

    return run_episode(scene, policy, seed, config, driver=driver)
