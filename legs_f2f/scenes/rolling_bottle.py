"""``rolling_bottle`` (UR5e): a half-filled bottle is thrown onto the table and rolls.

The bottle (a 5 cm × 14 cm body with a neck) is thrown from a random height (5–20 cm above
the top) at the side of the table, with a random speed and angle, lying roughly along x so
that it rolls across in front of the robot. Its mass is asymmetric — the liquid is a rigid
stand-in 3 cm towards the base and 3 mm off the axis — so it wobbles and, with the neck,
curves; sloshing adds a random horizontal force (an Ornstein–Uhlenbeck process drawn from
the episode's generator). Rolling resistance slows it down.

A bin stands on the robot's right (−y), off the bottle's lane. Success: the bottle rests
inside the bin, released, for ``rest_s`` (moment of success: when it came to rest there).
Failures: ``missed`` (it left the reachable band or the table before being grasped),
``dropped`` (grasped, then lost outside the bin), ``timeout``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_TOP_DOWN, Scene, SceneConfig, check_range
from legs_f2f.sim.composer import TABLE_HEIGHT, ObjectSpec
from wbc.se3 import make_T, mat_to_quat, rot_x, rot_z

BOTTLE_RADIUS = 0.025  # [m]
BOTTLE_HALF = 0.07  # [m]
NECK_RADIUS, NECK_HALF = 0.011, 0.025  # [m]
SHELL_MASS, LIQUID_MASS = 0.06, 0.2  # [kg]
LIQUID_POS = (0.003, 0.0, -0.03)  # [m] the liquid's centre in the bottle frame
ROLLING_FRICTION = 0.001  # [m] rolling resistance of the bottle on the table
BIN_CENTRE = (-0.2, -0.32)  # [m] (x, y) on the table
BIN_INNER = (0.13, 0.08)  # [m] inner half extents
BIN_WALL = (0.005, 0.035)  # [m] wall half thickness and half height
LEAVE_Y = 0.75  # [m]


@dataclass(frozen=True, kw_only=True)
class RollingBottleConfig(SceneConfig):
    """Settings of :class:`RollingBottle`.

    Attributes:
        height: range of the throw height above the table [m].
        speed: range of the throw speed [m/s].
        angle_deg: largest deviation of the throw from straight across [deg].
        lane_x: range of the throw's x [m].
        slosh_force: standard deviation of the sloshing force [N].
        slosh_tau: its correlation time [s].
        rest_s: time at rest in the bin [s].
        drop_s: time without a hold, once held, that counts as a drop (outside the bin) [s].
    """

    timeout_s: float = 12.0
    height: tuple[float, float] = (0.05, 0.20)
    speed: tuple[float, float] = (0.5, 0.8)
    angle_deg: float = 10.0
    lane_x: tuple[float, float] = (0.05, 0.25)
    slosh_force: float = 0.04
    slosh_tau: float = 0.3
    rest_s: float = 0.3
    drop_s: float = 0.4

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("height", self.height, 0.0, 0.5)
        check_range("speed", self.speed, 0.0, 3.0)
        check_range("lane_x", self.lane_x, -0.4, 0.4)
        check_range("(0, angle_deg)", (0.0, self.angle_deg), 0.0, 45.0)
        check_range("(0, slosh_force)", (0.0, self.slosh_force), 0.0, 5.0)
        check_range("(0.01, slosh_tau)", (0.01, self.slosh_tau), 0.01, 10.0)
        check_range(
            "(rest_s, drop_s)",
            (min(self.rest_s, self.drop_s), max(self.rest_s, self.drop_s)),
            0.01,
            10.0,
        )


class RollingBottle(Scene):
    """The rolling bottle (see the module docstring)."""

    name = "rolling_bottle"
    robots = ("ur5e", "gripper")
    config_cls = RollingBottleConfig
    target = "bottle"

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="bottle",
                shape="cylinder",
                size=(BOTTLE_RADIUS, BOTTLE_HALF),
                mass=SHELL_MASS,
                rgba=(0.55, 0.8, 0.95, 1.0),
                pos=(0.1, 0.5, TABLE_HEIGHT + 0.1),
                friction=1.0,
            ),
        )

    def _extend(self, spec: mujoco.MjSpec) -> None:
        b = spec.body("bottle")
        b.geoms[0].friction = [1.0, 0.005, ROLLING_FRICTION]
        b.geoms[0].condim = 6
        b.add_geom(
            name="bottle_neck",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[NECK_RADIUS, NECK_HALF, 0],
            pos=[0, 0, BOTTLE_HALF + NECK_HALF],
            rgba=[0.55, 0.8, 0.95, 1.0],
            mass=0.01,
            condim=6,
            friction=[1.0, 0.005, ROLLING_FRICTION],
        )
        b.add_geom(
            name="bottle_liquid",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.012, 0, 0],
            pos=list(LIQUID_POS),
            rgba=[0.2, 0.4, 0.9, 0.0],
            mass=LIQUID_MASS,
            contype=0,
            conaffinity=0,
        )
        bin_ = spec.worldbody.add_body(name="bin", pos=[*BIN_CENTRE, TABLE_HEIGHT])
        (ix, iy), (t, h) = BIN_INNER, BIN_WALL
        box = mujoco.mjtGeom.mjGEOM_BOX
        colour = [0.35, 0.35, 0.4, 1.0]
        bin_.add_geom(
            name="bin_floor",
            type=box,
            size=[ix + 2 * t, iy + 2 * t, 0.003],
            pos=[0, 0, 0.003],
            rgba=colour,
        )
        for sx in (-1, 1):
            bin_.add_geom(
                name=f"bin_wall_x{sx:+d}",
                type=box,
                size=[t, iy + 2 * t, h],
                pos=[sx * (ix + t), 0, h],
                rgba=colour,
            )
        for sy in (-1, 1):
            bin_.add_geom(
                name=f"bin_wall_y{sy:+d}",
                type=box,
                size=[ix, t, h],
                pos=[0, sy * (iy + t), h],
                rgba=colour,
            )

    def _bind(self) -> None:
        j = self.model.joint("bottle_free")
        self._qadr, self._vadr = j.qposadr[0], j.dofadr[0]
        self._body = self.model.body("bottle").id

    def _sample(self, rng: np.random.Generator) -> None:
        c = self.config
        self.side = float(rng.choice([-1.0, 1.0]))  # +1: thrown from +y towards -y
        self.lane_x = float(rng.uniform(*c.lane_x))
        self.height = float(rng.uniform(*c.height))
        self.speed = float(rng.uniform(*c.speed))
        self.angle = float(np.deg2rad(rng.uniform(-c.angle_deg, c.angle_deg)))
        self.flip = bool(rng.integers(2))  # which way the neck points
        self._slosh = np.zeros(2)
        # Pre-draw the sloshing noise (one value per physics step) so the episode is a pure
        # function of the seed whatever the policy does.
        n = int(np.ceil(c.timeout_s / c.sim.physics_dt)) + 10
        self._noise = rng.standard_normal((n, 2))
        self._k = 0
        self._held_once = False
        self._lost_since: float | None = None
        self._rest_since: float | None = None

    def _place(self) -> None:
        a, v = self._qadr, self._vadr
        d = self.data
        R = rot_z(self.angle) @ rot_x(np.pi / 2) @ (rot_x(np.pi) if self.flip else np.eye(3))
        R = rot_z(np.pi / 2) @ R  # axis roughly along x: rolls along y
        d.qpos[a : a + 3] = (
            self.lane_x,
            self.side * 0.55,
            TABLE_HEIGHT + BOTTLE_RADIUS + self.height,
        )
        d.qpos[a + 3 : a + 7] = mat_to_quat(R)
        direction = np.array([np.sin(self.angle) * self.side, -self.side * np.cos(self.angle), 0.0])
        d.qvel[v : v + 3] = self.speed * direction
        # Spin about its axis as if already rolling (w = z × v / r, contact point at rest);
        # a free joint's angular velocity is in the body frame, where the axis is z.
        w = np.cross([0.0, 0.0, 1.0], self.speed * direction) / BOTTLE_RADIUS
        d.qvel[v + 3 : v + 6] = (0.0, 0.0, float(np.dot(w, R[:, 2])))

    def _physics_step(self) -> None:
        c = self.config
        dt = c.sim.physics_dt
        k = min(self._k, len(self._noise) - 1)
        a = dt / c.slosh_tau
        self._slosh += -a * self._slosh + c.slosh_force * np.sqrt(2 * a) * self._noise[k]
        self._k += 1
        self.data.xfrc_applied[self._body, :2] = self._slosh

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        return make_T(R_TOP_DOWN, np.array([-0.1, 0.0, TABLE_HEIGHT + 0.3]))

    def in_bin(self) -> bool:
        """True when the bottle's centre is inside the bin, below the wall tops."""
        p = self.target_pose()[:3, 3]
        return bool(
            abs(p[0] - BIN_CENTRE[0]) < BIN_INNER[0]
            and abs(p[1] - BIN_CENTRE[1]) < BIN_INNER[1]
            and p[2] < TABLE_HEIGHT + 2 * BIN_WALL[1]
        )

    def _score(self) -> tuple | None:
        t = self.time
        p = self.target_pose()[:3, 3]
        held = self.holding()
        inside = self.in_bin()
        self._info = {"held": bool(held), "in_bin": inside}
        if held:
            self._held_once = True
            self._lost_since = None
        elif self._held_once and self._lost_since is None:
            self._lost_since = t
        if inside and not held and np.linalg.norm(self.target_velocity()[:3]) < 0.05:
            self._rest_since = t if self._rest_since is None else self._rest_since
            if t - self._rest_since >= self.config.rest_s:
                return True, None, self._rest_since
        else:
            self._rest_since = None
        if (
            not inside
            and self._lost_since is not None
            and t - self._lost_since >= self.config.drop_s
        ):
            return False, "dropped"
        if not self._held_once and (abs(p[1]) > LEAVE_Y or p[2] < TABLE_HEIGHT - 0.05):
            return False, "missed"
        return None
