"""``pullback_car`` (UR5e): a wound-up toy car crosses the table in front of the robot.

The car is let go at a random time from one side of the table (random side, x 0.0–0.25 m,
heading ±10° off straight across) and its motor drives it at a speed that starts at
``v0`` and decays as ``v0·exp(−t/tau)`` (both random per episode; ≈ 25 cm/s on average over
the crossing). The motor is a force on the car while its wheels touch the table (a
velocity servo with gain ``drive_gain``, wheels sliding almost freely: low-friction wheel
contacts stand in for rolling), so a gripper that holds or lifts it wins over it.

Only the cabin between the wheels (≈ 5 cm along the car) fits between the fingers: the
wheels stick out to 8.4 cm, wider than the 8 cm stroke. At 25 cm/s the grasp window is
under 0.4 s.

Success: held by both fingers with the wheels ``lift_height`` clear of the table for
``hold_s``; moment of success: the lift. Failures: ``missed`` (the car left the table's
reachable band or fell off), ``dropped`` (held, then lost), ``timeout``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_TOP_DOWN, Scene, SceneConfig, check_range
from legs_f2f.scenes.lift_rule import LiftRule, check_lift_config
from legs_f2f.sim.composer import TABLE_HEIGHT, ObjectSpec
from wbc.se3 import make_T

CABIN_HALF = (0.05, 0.026, 0.018)  # [m] car body half extents (x along the car)
WHEEL_RADIUS = 0.012  # [m]
WHEEL_HALF_WIDTH = 0.006  # [m]
WHEEL_X, WHEEL_Y = 0.037, 0.036  # [m] wheel centres (wheels reach |y| 0.042: 8.4 cm)
CAR_MASS = 0.15  # [kg]
RIDE_Z = WHEEL_RADIUS + CABIN_HALF[2]  # [m] body origin above the table on its wheels
LEAVE_Y = 0.62  # [m] |y| beyond which the car has left the reachable band


@dataclass(frozen=True, kw_only=True)
class PullbackCarConfig(SceneConfig):
    """Settings of :class:`PullbackCar`.

    Attributes:
        v0: initial speed range [m/s].
        tau: speed decay time-constant range [s].
        launch_s: release time range [s].
        start_x: range of the lane's x [m].
        heading_deg: largest heading deviation from straight across [deg].
        drive_gain: motor velocity-servo gain [1/s].
        lift_height: wheel clearance over the table that counts as lifted [m].
        hold_s: lifted and held this long [s].
        drop_s: time without a hold, once held, that counts as a drop [s].
    """

    timeout_s: float = 8.0
    v0: tuple[float, float] = (0.30, 0.45)
    tau: tuple[float, float] = (2.0, 4.0)
    launch_s: tuple[float, float] = (0.3, 0.8)
    start_x: tuple[float, float] = (0.0, 0.25)
    heading_deg: float = 10.0
    drive_gain: float = 20.0
    lift_height: float = 0.05
    hold_s: float = 0.3
    drop_s: float = 0.25

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("v0", self.v0, 0.0, 2.0)
        check_range("tau", self.tau, 0.05, 100.0)
        check_range("launch_s", self.launch_s, 0.0, 10.0)
        check_range("start_x", self.start_x, -0.5, 0.5)
        check_range("(0, heading_deg)", (0.0, self.heading_deg), 0.0, 45.0)
        check_range("(1, drive_gain)", (1.0, self.drive_gain), 1.0, 200.0)
        check_lift_config(self)


class PullbackCar(Scene):
    """The pull-back car (see the module docstring)."""

    name = "pullback_car"
    robots = ("ur5e", "gripper")
    config_cls = PullbackCarConfig
    target = "car"

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="car",
                shape="box",
                size=CABIN_HALF,
                mass=CAR_MASS,
                rgba=(0.85, 0.1, 0.1, 1.0),
                pos=(0.1, 0.5, TABLE_HEIGHT + RIDE_Z),
                friction=1.0,
            ),
        )

    def _extend(self, spec: mujoco.MjSpec) -> None:
        car = spec.body("car")
        car.add_geom(
            name="car_roof",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.022, 0.022, 0.008],
            pos=[-0.005, 0, CABIN_HALF[2] + 0.008],
            rgba=[0.2, 0.3, 0.8, 1.0],
            mass=0.005,
        )
        for sx in (-1, 1):
            for sy in (-1, 1):
                car.add_geom(
                    name=f"car_wheel_{'fr'[sx > 0]}{'rl'[sy > 0]}",
                    type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                    size=[WHEEL_RADIUS, WHEEL_HALF_WIDTH, 0],
                    pos=[sx * WHEEL_X, sy * WHEEL_Y, -CABIN_HALF[2]],
                    quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0],
                    rgba=[0.1, 0.1, 0.1, 1],
                    mass=0.005,
                    priority=1,
                    friction=[0.02, 0.005, 0.0001],
                    condim=3,
                )

    def _bind(self) -> None:
        self._qadr = self.model.joint("car_free").qposadr[0]
        self._vadr = self.model.joint("car_free").dofadr[0]
        self._car = self.model.body("car").id
        self._table = np.array([self.model.geom("table_top").id])

    def _sample(self, rng: np.random.Generator) -> None:
        c = self.config
        self.side = float(rng.choice([-1.0, 1.0]))  # +1: starts on the left (+y), drives to -y
        self.v0 = float(rng.uniform(*c.v0))
        self.tau = float(rng.uniform(*c.tau))
        self.t_launch = float(rng.uniform(*c.launch_s))
        self.lane_x = float(rng.uniform(*c.start_x))
        dev = np.deg2rad(rng.uniform(-c.heading_deg, c.heading_deg))
        self.heading = -self.side * np.pi / 2 + dev  # yaw of the car's x axis
        self._lift = LiftRule(c.lift_height, c.hold_s, c.drop_s)

    def _place(self) -> None:
        a = self._qadr
        self.data.qpos[a : a + 3] = (self.lane_x, self.side * 0.5, TABLE_HEIGHT + RIDE_Z + 0.001)
        half = 0.5 * self.heading
        self.data.qpos[a + 3 : a + 7] = (np.cos(half), 0.0, 0.0, np.sin(half))

    def speed_command(self, t: float) -> float:
        """The motor's speed target at ``t`` [m/s] (0 before the launch)."""
        if t < self.t_launch:
            return 0.0
        return self.v0 * float(np.exp(-(t - self.t_launch) / self.tau))

    def _physics_step(self) -> None:
        d = self.data
        d.xfrc_applied[self._car] = 0.0
        if self.time < self.t_launch or not self.contacts.touching(d, self._table):
            return
        R = d.xmat[self._car].reshape(3, 3)
        fwd = R[:, 0].copy()
        fwd[2] = 0.0
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        v = d.qvel[self._vadr : self._vadr + 3].copy()
        v[2] = 0.0
        err = self.speed_command(self.time) * fwd - v
        d.xfrc_applied[self._car, :3] = CAR_MASS * self.config.drive_gain * err
        w = d.qvel[self._vadr + 3 : self._vadr + 6]
        d.xfrc_applied[self._car, 5] = -0.002 * w[2]  # wheels resist turning in place

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        return make_T(R_TOP_DOWN, np.array([-0.1, 0.0, TABLE_HEIGHT + 0.3]))

    def _score(self) -> tuple | None:
        p = self.target_pose()[:3, 3]
        held = self.holding()
        clearance = p[2] - RIDE_Z - TABLE_HEIGHT
        self._info = {"held": bool(held), "clearance_m": round(float(clearance), 4)}
        verdict = self._lift.update(self.time, held, clearance)
        if verdict is not None:
            return verdict
        if not self._lift.held_once and (abs(p[1]) > LEAVE_Y or p[2] < TABLE_HEIGHT - 0.05):
            return False, "missed"
        return None
