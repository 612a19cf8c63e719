"""Drives a scene's own robot (Go2 + Saber, UR5e) along EE chunks through the whole-body controller.

The robot counterpart of :class:`~legs_f2f.floating_gripper.FloatingGripperDriver`, with the
same :class:`~legs_f2f.driver.Driver` interface. Every control tick (2 ms)::

    truth.T_world_base ─▶ PoseSensor.poll ─▶ delayed, noisy T_odom_base (Go2 only)
    MujocoRobot.read() ─▶ LowState ─┐
                                    ├─▶ WholeBodyController.step ─▶ LowCmd ─▶ MujocoRobot.write
    chunks (odom) ─▶ add_chunk ─────┘

Nothing is teleported: the controller's QP produces joint commands that the simulated motors
apply, and the controller only knows its own estimate of where the base is in *odom*. Odom
drifts from the world (the pose sensor's random walk, Go2 only; on the fixed-base UR5e odom
is the world). The true drift :meth:`WbcDriver.T_world_odom_at` is privileged information:
the scripted expert uses it to express world-frame plans in odom, and the scoring uses the
world. The policy side reads :meth:`WbcDriver.robot_state` (the controller's estimate).

The pose sensor's randomness comes from ``default_rng([scene.seed, 2])`` (the runtime uses
``[seed, 1]`` for latency draws), so the same seed gives the same episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from legs_f2f.scenes.base import Scene
from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig
from wbc.controller import (
    GO2_EE_KP,
    GO2_EE_ROT_KP,
    UR5E_MAX_ANG_SPEED,
    ControllerConfig,
    ControllerStats,
    WholeBodyController,
    robot_defaults,
)
from wbc.frames import RobotFrames
from wbc.messages import ChunkError, EEChunk, RobotState
from wbc.robots import robot_spec
from wbc.se3 import inv_T

__all__ = [
    "GO2_EE_KP",
    "GO2_EE_ROT_KP",
    "SENSOR_STREAM",
    "UR5E_MAX_ANG_SPEED",
    "WbcDriver",
    "WbcDriverConfig",
    "WbcDriverError",
    "default_controller",
    "episode_pose_sensor",
]

SENSOR_STREAM = 2  # [-] second key of the pose sensor's generator: default_rng([seed, 2])


def default_controller(robot: str) -> ControllerConfig:
    """The controller settings the driver uses for ``robot`` unless told otherwise (the
    robot's own, :func:`wbc.controller.robot_defaults`: ``wbc.serve`` runs the same)."""
    return robot_defaults(robot)


def episode_pose_sensor(scene: Scene, config: PoseSensorConfig) -> tuple[PoseSensor, np.ndarray]:
    """The episode's simulated VIO (generator ``[seed, SENSOR_STREAM]``) and the true base
    pose in its odom now (4, 4), where the controller's estimate starts."""
    seed = 0 if scene.seed is None else scene.seed
    sensor = PoseSensor(config, np.random.default_rng([seed, SENSOR_STREAM]))
    return sensor, inv_T(sensor.T_world_odom(scene.time)) @ scene.sim.truth().T_world_base


class WbcDriverError(RuntimeError):
    """The driver cannot run (wrong embodiment, used before ``reset``)."""


@dataclass(frozen=True, kw_only=True)
class WbcDriverConfig:
    """Settings of :class:`WbcDriver`.

    Attributes:
        controller: the whole-body controller's settings; None: :func:`default_controller`
            of the scene's robot (dynamic QP; stiffer EE gains on the Go2 + Saber).
        pose_sensor: the simulated VIO of the floating base (ignored on a fixed base).
    """

    controller: ControllerConfig | None = None
    pose_sensor: PoseSensorConfig = field(default_factory=PoseSensorConfig)

    def __post_init__(self) -> None:
        if self.controller is not None and not isinstance(self.controller, ControllerConfig):
            raise WbcDriverError(
                f"controller must be a ControllerConfig, got {type(self.controller).__name__}"
            )
        if not isinstance(self.pose_sensor, PoseSensorConfig):
            raise WbcDriverError(
                f"pose_sensor must be a PoseSensorConfig, got {type(self.pose_sensor).__name__}"
            )


class WbcDriver:
    """Follows chunks with a scene's robot through :class:`~wbc.controller.WholeBodyController`.

    Args:
        scene: a scene built for ``go2_saber`` or ``ur5e`` (not the floating gripper).
        config: controller and pose-sensor settings.

    Raises:
        WbcDriverError: if the scene's embodiment is the floating gripper.
    """

    def __init__(self, scene: Scene, config: WbcDriverConfig | None = None) -> None:
        if scene.robot == "gripper":
            raise WbcDriverError(
                "WbcDriver drives go2_saber or ur5e; the floating gripper has "
                "legs_f2f.floating_gripper.FloatingGripperDriver"
            )
        self.scene = scene
        self.config = WbcDriverConfig() if config is None else config
        c = self.config.controller
        self.controller_config = default_controller(scene.robot) if c is None else c
        if self.controller_config.control_dt != scene.config.sim.control_dt:
            raise WbcDriverError(
                f"controller control_dt {self.controller_config.control_dt} s != scene "
                f"control_dt {scene.config.sim.control_dt} s"
            )
        self.spec = robot_spec(scene.robot)
        self.frames = RobotFrames(self.spec)
        self.controller: WholeBodyController | None = None
        self.sensor: PoseSensor | None = None
        self.rejected = 0
        self._T_odom_base0 = np.eye(4)

    # --- episode ----------------------------------------------------------------------------

    def reset(self) -> None:
        """Start an episode (after ``scene.reset(seed)``): a fresh controller, estimator and
        pose sensor; the robot holds its current pose until the first chunk."""
        s = self.scene
        if self.spec.floating:
            self.sensor, T_odom_base0 = episode_pose_sensor(s, self.config.pose_sensor)
        else:  # fixed base: odom is the world, the base stays where it is bolted
            self.sensor = None
            T_odom_base0 = s.sim.truth().T_world_base
        self._T_odom_base0 = T_odom_base0
        self.controller = WholeBodyController(
            self.spec, self.controller_config, T_odom_base0=T_odom_base0
        )
        self.rejected = 0

    def add(self, chunk: EEChunk, now: float) -> None:
        """Merge a chunk (odom frame) into the controller's trajectory.

        Raises:
            ChunkError: if the controller refused it (the old trajectory stays).
        """
        try:
            self._ctrl().add_chunk(chunk, now)
        except ChunkError:
            self.rejected += 1
            raise

    def tick(self, t: float) -> None:
        """One controller tick for the control period starting at ``t`` [s]."""
        ctrl = self._ctrl()
        sim = self.scene.sim
        poses = ()
        if self.sensor is not None:
            poses = self.sensor.poll(t, sim.truth().T_world_base)
        sim.robot.write(ctrl.step(sim.robot.read(), poses))

    # --- what the robot reports --------------------------------------------------------------

    def width(self) -> float:
        """Measured gripper width (sum of the finger joints) [m]."""
        d, m = self.scene.sim.data, self.scene.sim.model
        return float(sum(d.qpos[m.joint(j).qposadr[0]] for j in self.spec.gripper_joints))

    def robot_state(self) -> RobotState:
        """The controller's own estimate, in odom (what a policy on the robot would read).

        Returns:
            RobotState with T_odom_base (4, 4) from the estimator, T_odom_tcp (4, 4) from it
            and the measured joints, the measured gripper width [m] and q (nj,).
        """
        ctrl = self._ctrl()
        ls = self.scene.sim.robot.read()
        est = ctrl.last_estimate
        T_odom_base = self._T_odom_base0 if est is None else est.T_odom_base
        return self.frames.robot_state(ls, T_odom_base)

    def T_world_odom_at(self, t: float) -> np.ndarray:
        """(4, 4) the true odom frame in world at ``t`` [s] (privileged: expert and scoring)."""
        if self.sensor is None:
            return np.eye(4)
        return self.sensor.T_world_odom(float(t))

    def T_odom_world_at(self, t: float) -> np.ndarray:
        """(4, 4) the inverse of :meth:`T_world_odom_at` (what an expert maps world plans by)."""
        return inv_T(self.T_world_odom_at(t))

    @property
    def drifts(self) -> bool:
        """True when odom drifts from the world (a floating base with its pose sensor on)."""
        return self.spec.floating and self.config.pose_sensor.enabled

    @property
    def T_world_odom(self) -> np.ndarray:
        """(4, 4) the true odom frame in world now (privileged)."""
        return self.T_world_odom_at(self.scene.time)

    @property
    def stats(self) -> ControllerStats:
        """The controller's counters (QP failures, holds, refused chunks, ...)."""
        return self._ctrl().stats

    def _ctrl(self) -> WholeBodyController:
        if self.controller is None:
            raise WbcDriverError("call reset() (after scene.reset(seed)) before driving")
        return self.controller
