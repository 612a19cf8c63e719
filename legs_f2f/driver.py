"""The controller ↔ robot-side interface of an episode: what drives an embodiment along chunks.

Every embodiment has one driver, made by :func:`make_driver`::

    scene.reset(seed); driver.reset()           (after the scene, before the first chunk)
    driver.add(chunk, now)                      an EEChunk in odom; raises ChunkError if refused
    driver.tick(t)                              one control period (2 ms) from t
    driver.robot_state()                        what a policy may read: the odom estimate
    driver.T_odom_world_at(t)                   privileged: the true odom of time t (experts,
                                                the runtime's frames, scoring)

Implemented by :class:`~legs_f2f.floating_gripper.FloatingGripperDriver` (the demonstration
gripper, odom fixed in the world) and :class:`~legs_f2f.wbc_driver.WbcDriver` (the robots,
through the whole-body controller; odom drifts on the Go2).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from legs_f2f.scenes.base import Scene
from wbc.controller import ControllerStats
from wbc.messages import EEChunk, RobotState


class DriverError(RuntimeError):
    """No driver for an embodiment, or a driver used out of order."""


@runtime_checkable
class Driver(Protocol):
    """Drives one scene's embodiment along EE chunks (see the module docstring)."""

    def reset(self) -> None:
        """Start an episode (after ``scene.reset(seed)``): hold the current pose."""

    def add(self, chunk: EEChunk, now: float) -> None:
        """Merge ``chunk`` (odom frame) at robot time ``now`` [s].

        Raises:
            ChunkError: the controller refused it; the old trajectory stays.
        """

    def tick(self, t: float) -> None:
        """Command the control period that starts at ``t`` [s]."""

    def width(self) -> float:
        """Measured gripper width [m]."""

    def robot_state(self) -> RobotState:
        """The robot's own estimate in odom (T_odom_tcp (4, 4), gripper width [m], ...)."""

    def T_odom_world_at(self, t: float) -> np.ndarray:
        """(4, 4) where the true odom of time ``t`` [s] puts the world (privileged)."""

    @property
    def drifts(self) -> bool:
        """True when odom drifts from the world over the episode."""

    @property
    def stats(self) -> ControllerStats | None:
        """The whole-body controller's counters; None without one (the gripper)."""


def make_driver(scene: Scene) -> Driver:
    """The driver of ``scene``'s embodiment.

    Raises:
        DriverError: for an embodiment no driver knows (the message lists those known).
    """
    if scene.robot == "gripper":
        from legs_f2f.floating_gripper import FloatingGripperDriver

        return FloatingGripperDriver(scene.sim)
    if scene.robot in ("go2_saber", "ur5e"):
        from legs_f2f.wbc_driver import WbcDriver

        return WbcDriver(scene)
    raise DriverError(f"no driver for robot {scene.robot!r}; known: gripper, go2_saber, ur5e")
