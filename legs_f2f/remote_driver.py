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

Odom: the served controller has no pose sensor; its odom is where the base stood, gravity
aligned, when it was last reset (:meth:`RemoteDriver.reset` sends ``reset``). The policy
side sees the frame the in-process driver gives it without a pose sensor, the world at the
episode's start: states coming up and chunks going down are mapped between the two frames
here (a learned policy, trained on the in-process frame, reads absolute positions), and
:meth:`T_world_odom_at` is the identity.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from legs_f2f.scenes.base import Scene
from legs_f2f.sim.bridge import BridgeConfig, MujocoBridge
from wbc.chunk_link import ChunkLinkClient
from wbc.messages import EEChunk, RobotState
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
        sync_timeouts: chunks the controller did not confirm in time (it may be gone).
        state_timeouts: lockstep: reads of the robot state whose RobotState of the last
            tick did not come with the controller's sync answer in time (the newest one
            there was is used).
        answered, timeouts, holds, bad_commands: the bridge's counters (lockstep answers,
            waits that ran out, damping holds begun, refused LowCmd samples).
    """

    chunks_sent: int = 0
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
    """

    def __init__(
        self,
        scene: Scene,
        endpoint: str,
        bridge: BridgeConfig | None = None,
        keys_dir: Path | str | None = None,
        sync_timeout_s: float = 1.0,
        connect_timeout_s: float = 60.0,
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
        self._T_world_odom = np.eye(4)  # the controller's odom in world (set at reset)
        self._T_odom_world = np.eye(4)
        self._counts = RemoteStats()
        self._reset_done = False
        self._tick: int | None = None  # the LowState tick last exchanged in this episode

    # --- episode ----------------------------------------------------------------------------

    def reset(self) -> None:
        """Start an episode (after ``scene.reset(seed)``): the controller forgets its
        trajectory and re-zeroes odom at the base pose it will read next."""
        truth = self.scene.sim.truth()
        T = truth.T_world_base
        if self.spec_floating:  # gravity-aligned odom at the base: yaw and position only
            yaw = float(np.arctan2(T[1, 0], T[0, 0]))
            self._T_world_odom = np.eye(4)
            self._T_world_odom[:3, :3] = rot_z(yaw)
            self._T_world_odom[:3, 3] = T[:3, 3]
        else:
            self._T_world_odom = np.eye(4)
        self._T_odom_world = inv_T(self._T_world_odom)
        if self.link is not None:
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
        """Send a chunk (the policy's odom: the world at the episode's start) in the
        controller's odom, and wait until the controller has taken it in."""
        self._check()
        if self.link is None:
            return
        if self.spec_floating:
            chunk = EEChunk(
                seq=chunk.seq,
                timestamps=chunk.timestamps,
                T_odom_tcp=self._T_odom_world @ chunk.T_odom_tcp,
                gripper_width=chunk.gripper_width,
            )
        self.link.send_chunk(chunk)
        self._counts.chunks_sent += 1
        if not self.link.sync(self.sync_timeout_s):
            self._counts.sync_timeouts += 1

    def tick(self, t: float) -> None:
        """Publish the state at ``t`` and apply the controller's answer (or the damping hold)."""
        self._check()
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
                if not self.spec_floating:
                    return st
                T = self._T_world_odom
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
        return RobotState(
            t=float(self.scene.time),
            T_odom_tcp=truth.T_world_tcp.copy(),
            gripper_width=self.width(),
            T_odom_base=truth.T_world_base.copy(),
            joint_names=ls.joint_names,
            q=ls.q,
        )

    def T_world_odom_at(self, t: float) -> np.ndarray:
        """(4, 4) the policy's odom in world (privileged: expert and scoring): the identity
        (the controller's own odom is mapped to the world at the episode's start here)."""
        return np.eye(4)

    def T_odom_world_at(self, t: float) -> np.ndarray:
        """(4, 4) the inverse of :meth:`T_world_odom_at`."""
        return np.eye(4)

    @property
    def drifts(self) -> bool:
        """False: the policy's odom is the world at the episode's start, as the in-process
        driver's without a pose sensor (the served controller has none)."""
        return False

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
