"""``tape_measure_hold`` (Go2 + Saber): take a tape measure from the human, press it onto
a graphics card lying on a low stand, and hold it still while the human pulls the tape.

The handover is as in :mod:`legs_f2f.scenes.handover`. The measuring pose: the tape's centre
over ``MEASURE_XY`` on the card (within ``place_tol``), its base on the card (touching it).
Once it is there and held for ``settle_s``, the human pulls the tape out of the case's mouth
for ``pull_s`` with a force ``F0 + A·sin(2π f t + φ)`` (all drawn per episode) at a random
yaw around +x.

Success: clamped, placed within tolerance, and stable for the whole pull: the case moves
less than ``still_m`` (1 cm — a tape read to its centimetre marks must not move by one) and
turns less than ``still_deg`` (3°) from where the pull started. Failures: ``missed``,
``dropped``, ``slipped`` (it moved more during the pull), ``misplaced`` (held but never
placed before the timeout), ``timeout``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_APPROACH_FORWARD, check_range
from legs_f2f.scenes.handover import HandoverConfig, HandoverScene
from legs_f2f.scenes.human_hand import HandPhase
from legs_f2f.sim.composer import ObjectSpec
from wbc.se3 import make_T, rotation_angle

TAPE_HALF = (0.035, 0.02, 0.035)  # [m] case half extents (4 cm across the fingers)
TAPE_MASS = 0.2  # [kg]
MOUTH = np.array([TAPE_HALF[0], 0.0, -TAPE_HALF[2] + 0.008])  # [m] tape exit, case frame
_R_WORLD_HAND = np.column_stack([(0.0, 0.0, -1.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)])
T_HAND_TAPE = make_T(_R_WORLD_HAND.T, np.array([TAPE_HALF[2] + 0.015, 0.0, 0.0]))
STAND_XY = (0.5, -0.22)  # [m] the stand under the card
STAND_HALF = (0.14, 0.1, 0.14)  # [m]
CARD_HALF = (0.12, 0.06, 0.01)  # [m] the graphics card
CARD_TOP = 2 * STAND_HALF[2] + 2 * CARD_HALF[2]  # [m] height of the card's top
MEASURE_XY = (0.5, -0.22)  # [m] where the case's centre must go


@dataclass(frozen=True, kw_only=True)
class TapeMeasureHoldConfig(HandoverConfig):
    """Settings of :class:`TapeMeasureHold`.

    Attributes:
        place_tol: horizontal tolerance of the measuring pose [m].
        settle_s: placed and held this long before the pull [s].
        pull_s: duration of the pull [s].
        pull_force: range of the mean pull F0 [N].
        pull_amp: range of its oscillation A [N].
        pull_freq: range of its frequency f [Hz].
        pull_yaw_deg: largest yaw of the pull around +x [deg].
        still_m, still_deg: the stability limits [m], [deg].
    """

    timeout_s: float = 20.0
    hold_s: float = 0.3
    place_tol: float = 0.02
    settle_s: float = 0.3
    pull_s: float = 3.0
    pull_force: tuple[float, float] = (2.0, 5.0)
    pull_amp: tuple[float, float] = (0.5, 2.0)
    pull_freq: tuple[float, float] = (0.5, 1.5)
    pull_yaw_deg: float = 20.0
    still_m: float = 0.01
    still_deg: float = 3.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("(0.001, place_tol)", (0.001, self.place_tol), 0.001, 0.2)
        check_range(
            "(settle_s, pull_s)",
            (min(self.settle_s, self.pull_s), max(self.settle_s, self.pull_s)),
            0.01,
            30.0,
        )
        check_range("pull_force", self.pull_force, 0.0, 30.0)
        check_range("pull_amp", self.pull_amp, 0.0, 30.0)
        check_range("pull_freq", self.pull_freq, 0.0, 10.0)
        check_range("(0, pull_yaw_deg)", (0.0, self.pull_yaw_deg), 0.0, 90.0)
        check_range("(0, still_m)", (0.0, self.still_m), 0.0, 0.1)
        check_range("(0, still_deg)", (0.0, self.still_deg), 0.0, 45.0)


class TapeMeasureHold(HandoverScene):
    """The tape measure hold (see the module docstring)."""

    name = "tape_measure_hold"
    robots = ("go2_saber", "gripper")
    config_cls = TapeMeasureHoldConfig
    target = "tape"
    T_hand_obj = T_HAND_TAPE
    R_world_obj = np.eye(3)
    look_at = (0.45, -0.05, 0.4)

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="tape",
                shape="box",
                size=TAPE_HALF,
                mass=TAPE_MASS,
                rgba=(0.95, 0.8, 0.1, 1.0),
                pos=(1.2, 0.0, 0.6),
                friction=1.0,
            ),
        )

    def _table(self) -> bool | None:
        return False

    def _extend(self, spec: mujoco.MjSpec) -> None:
        spec.body("tape").add_geom(
            name="tape_mouth",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.002, 0.008, 0.004],
            pos=MOUTH.tolist(),
            rgba=[0.1, 0.1, 0.1, 1.0],
            contype=0,
            conaffinity=0,
            mass=0.001,
        )
        stand = spec.worldbody.add_body(name="stand", pos=[*STAND_XY, 0.0])
        stand.add_geom(
            name="stand_box",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(STAND_HALF),
            pos=[0, 0, STAND_HALF[2]],
            rgba=[0.5, 0.4, 0.3, 1.0],
        )
        stand.add_geom(
            name="gpu_card",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(CARD_HALF),
            pos=[0, 0, 2 * STAND_HALF[2] + CARD_HALF[2]],
            rgba=[0.1, 0.3, 0.15, 1.0],
        )
        self._extend_hand(spec)

    def _bind(self) -> None:
        super()._bind()
        self._card = np.array([self.model.geom("gpu_card").id])
        self._body = self.model.body("tape").id

    def _sample(self, rng: np.random.Generator) -> None:
        super()._sample(rng)
        c = self.config
        self.F0 = float(rng.uniform(*c.pull_force))
        self.amp = float(rng.uniform(*c.pull_amp))
        self.freq = float(rng.uniform(*c.pull_freq))
        self.phase0 = float(rng.uniform(0.0, 2 * np.pi))
        yaw = np.deg2rad(rng.uniform(-c.pull_yaw_deg, c.pull_yaw_deg))
        self.pull_dir = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        self._placed_since: float | None = None
        self.t_pull: float | None = None
        self._T_pull0: np.ndarray | None = None
        self._worst = (0.0, 0.0)

    def pull_force(self, t: float) -> float:
        """The human's pull at ``t`` [N] (0 outside the pull)."""
        if self.t_pull is None or not 0.0 <= t - self.t_pull <= self.config.pull_s:
            return 0.0
        u = t - self.t_pull
        return max(0.0, self.F0 + self.amp * np.sin(2 * np.pi * self.freq * u + self.phase0))

    def _physics_step(self) -> None:
        super()._physics_step()
        d = self.data
        d.xfrc_applied[self._body] = 0.0
        f = self.pull_force(self.time)
        if f > 0.0:
            T = self.target_pose()
            mouth = T[:3, :3] @ MOUTH + T[:3, 3]
            F = f * self.pull_dir
            d.xfrc_applied[self._body, :3] = F
            d.xfrc_applied[self._body, 3:] = np.cross(mouth - d.xipos[self._body], F)

    def placed(self) -> bool:
        """The case is in the measuring pose: over the mark, on the card, held."""
        p = self.target_pose()[:3, 3]
        over = np.linalg.norm(p[:2] - np.array(MEASURE_XY)) <= self.config.place_tol
        return bool(over and self.contacts.touching(self.data, self._card) and self.holding())

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        return make_T(R_APPROACH_FORWARD, np.array([0.35, 0.0, 0.45]))

    def _score(self) -> tuple | None:
        c, t, h = self.config, self.time, self.hand
        self._info = {
            "hand_phase": h.phase.value,
            "t_pull": self.t_pull,
            "pull_motion_m": round(self._worst[0], 5),
            "pull_rotation_deg": round(self._worst[1], 3),
        }
        if h.phase != HandPhase.RELEASED:
            return self._released_and_held()
        if self.target_pose()[2, 3] < c.drop_height:
            return False, "dropped"
        if self.holding():
            self._lost_since = None
        elif self._lost_since is None:
            self._lost_since = t
        if self._lost_since is not None and t - self._lost_since >= c.drop_s:
            return False, "dropped"
        if self.t_pull is None:
            if self.placed():
                self._placed_since = t if self._placed_since is None else self._placed_since
                if t - self._placed_since >= c.settle_s:
                    self.t_pull, self._T_pull0 = t, self.target_pose()
            else:
                self._placed_since = None
            if t >= c.timeout_s - 0.01:
                return False, "misplaced"
            return None
        T = self.target_pose()
        moved = float(np.linalg.norm(T[:3, 3] - self._T_pull0[:3, 3]))
        turned = float(np.rad2deg(rotation_angle(T[:3, :3], self._T_pull0[:3, :3])))
        self._worst = (max(self._worst[0], moved), max(self._worst[1], turned))
        if moved > c.still_m or turned > c.still_deg:
            return False, "slipped"
        if t - self.t_pull >= c.pull_s:
            return True, None
        return None
