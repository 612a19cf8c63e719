"""``moving_banana`` (UR5e): a banana lies on a platform that drives across the table.

The platform (a 24 × 18 cm plate on a slide joint, 2 mm above the table, driven by a
velocity servo) starts on a random side, ramps up over ``ramp_s`` to a speed drawn per
episode, and drives straight across in front of the robot; the banana (three capsules, a
curved 19 cm fruit, 3.4 cm thick) lies on it at a random yaw and offset and rides on it by
friction.

Success: held by both fingers ``lift_height`` above the plate for ``hold_s`` (moment of
success: the lift). Failures: ``missed`` (the platform carried it out of reach, or it fell
off), ``dropped`` (held, then lost), ``timeout``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_TOP_DOWN, Scene, SceneConfig, check_range
from legs_f2f.scenes.lift_rule import LiftRule, check_lift_config
from legs_f2f.sim.composer import TABLE_HEIGHT, ObjectSpec
from wbc.se3 import make_T, mat_to_quat, rot_y, rot_z

PLATE_HALF = (0.12, 0.09, 0.01)  # [m]
PLATE_MASS = 1.5  # [kg]
PLATE_Z = TABLE_HEIGHT + PLATE_HALF[2] + 0.002  # [m] plate centre (2 mm clear of the table)
PLATE_TOP = PLATE_Z + PLATE_HALF[2]
BANANA_RADIUS = 0.017  # [m] middle segment (the grasp)
BANANA_HALF = 0.04  # [m]
TIP_RADIUS, TIP_HALF, TIP_BEND = 0.013, 0.03, 0.45  # [m], [m], [rad]
BANANA_MASS = 0.12  # [kg]
START_Y = 0.55  # [m] |y| of the plate's start
LEAVE_Y = 0.6  # [m] |y| of the banana beyond which it is out of reach


@dataclass(frozen=True, kw_only=True)
class MovingBananaConfig(SceneConfig):
    """Settings of :class:`MovingBanana`.

    Attributes:
        speed: range of the platform speed [m/s].
        ramp_s: time to reach it [s].
        lane_x: range of the platform's x [m].
        offset: largest offset of the banana from the plate centre [m].
        drive_gain: velocity-servo gain of the platform [1/s].
        lift_height, hold_s, drop_s: the success and drop rule [m], [s], [s].
    """

    timeout_s: float = 10.0
    speed: tuple[float, float] = (0.05, 0.20)
    ramp_s: float = 0.3
    lane_x: tuple[float, float] = (0.0, 0.2)
    offset: float = 0.03
    drive_gain: float = 40.0
    lift_height: float = 0.08
    hold_s: float = 0.5
    drop_s: float = 0.25

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("speed", self.speed, 0.0, 1.0)
        check_range("lane_x", self.lane_x, -0.4, 0.4)
        check_range("(0, offset)", (0.0, self.offset), 0.0, 0.05)
        check_range("(0.01, ramp_s)", (0.01, self.ramp_s), 0.01, 5.0)
        check_range("(1, drive_gain)", (1.0, self.drive_gain), 1.0, 500.0)
        check_lift_config(self)


class MovingBanana(Scene):
    """The banana on a moving platform (see the module docstring)."""

    name = "moving_banana"
    robots = ("ur5e", "gripper")
    config_cls = MovingBananaConfig
    target = "banana"

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="banana",
                shape="capsule",
                size=(BANANA_RADIUS, BANANA_HALF),
                mass=BANANA_MASS,
                rgba=(0.95, 0.85, 0.2, 1.0),
                pos=(0.1, 0.5, PLATE_TOP + BANANA_RADIUS),
                friction=1.0,
            ),
        )

    def _extend(self, spec: mujoco.MjSpec) -> None:
        banana = spec.body("banana")
        for sgn in (-1, 1):  # tips bend towards +x of the body (curved in its xz plane)
            R = rot_y(-sgn * TIP_BEND)
            end = np.array([0.0, 0.0, sgn * BANANA_HALF])
            c = end + R @ np.array([0.0, 0.0, sgn * TIP_HALF])
            banana.add_geom(
                name=f"banana_tip_{'ab'[sgn > 0]}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[TIP_RADIUS, TIP_HALF, 0],
                pos=c.tolist(),
                quat=mat_to_quat(R).tolist(),
                rgba=[0.9, 0.8, 0.15, 1.0],
                mass=0.02,
                friction=[1.0, 0.005, 0.0001],
                condim=4,
            )
        plate = spec.worldbody.add_body(name="platform", pos=[0.1, START_Y, PLATE_Z])
        plate.add_joint(
            name="platform_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], damping=0.0
        )
        plate.add_geom(
            name="platform_plate",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(PLATE_HALF),
            rgba=[0.3, 0.55, 0.35, 1.0],
            mass=PLATE_MASS,
            friction=[1.0, 0.005, 0.0001],
        )

    def _bind(self) -> None:
        self._qadr = self.model.joint("banana_free").qposadr[0]
        self._plate = self.model.body("platform").id
        j = self.model.joint("platform_slide")
        self._pq, self._pv = j.qposadr[0], j.dofadr[0]
        self._plate_geom = np.array([self.model.geom("platform_plate").id])

    def _sample(self, rng: np.random.Generator) -> None:
        c = self.config
        self.side = float(rng.choice([-1.0, 1.0]))  # +1: starts at +y, drives to -y
        self.speed = float(rng.uniform(*c.speed))
        self.lane_x = float(rng.uniform(*c.lane_x))
        self.yaw = float(rng.uniform(-np.pi, np.pi))
        self.offset = rng.uniform(-c.offset, c.offset, 2)
        self._lift = LiftRule(c.lift_height, c.hold_s, c.drop_s)

    def platform_velocity(self, t: float) -> float:
        """Commanded platform velocity along y at ``t`` [m/s]."""
        return -self.side * self.speed * min(t / self.config.ramp_s, 1.0)

    def _place(self) -> None:
        # The plate body sits at (0.1, START_Y); its slide joint moves it along y.
        self.model.body_pos[self._plate] = (self.lane_x, 0.0, PLATE_Z)
        self.data.qpos[self._pq] = self.side * START_Y
        # Banana lying on its side: capsule axis horizontal, curve in the horizontal plane.
        R = rot_z(self.yaw) @ np.column_stack([(0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)])
        a = self._qadr
        self.data.qpos[a : a + 3] = (
            self.lane_x + self.offset[0],
            self.side * START_Y + self.offset[1],
            PLATE_TOP + BANANA_RADIUS + 0.001,
        )
        self.data.qpos[a + 3 : a + 7] = mat_to_quat(R)

    def _physics_step(self) -> None:
        d = self.data
        err = self.platform_velocity(self.time) - d.qvel[self._pv]
        d.qfrc_applied[self._pv] = PLATE_MASS * self.config.drive_gain * err

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        return make_T(R_TOP_DOWN, np.array([-0.1, 0.0, TABLE_HEIGHT + 0.3]))

    def _score(self) -> tuple | None:
        p = self.target_pose()[:3, 3]
        held = self.holding()
        clearance = p[2] - BANANA_RADIUS - PLATE_TOP
        self._info = {"held": bool(held), "clearance_m": round(float(clearance), 4)}
        verdict = self._lift.update(self.time, held, clearance)
        if verdict is not None:
            return verdict
        if not self._lift.held_once and (abs(p[1]) > LEAVE_Y or p[2] < PLATE_TOP - 0.02):
            return False, "missed"
        return None
