"""``carrot_handover`` (Go2 + Saber): a blind human hand brings a carrot to the robot.

The hand starts 1.1–1.3 m in front of the robot, carries the carrot (upright, held by its
top) along a bowed path at a random mean speed to a random handover point in front of the
robot (x 0.45–0.60 m, |y| <= 0.15 m, carrot centre 0.35–0.55 m high), holds it there, lets
go once both finger pads press on it for ``confirm_s``, and takes it back if that has not
happened within its patience.

Success: the hand let go and the gripper still holds the carrot ``hold_s`` later; the moment
of success is the release. Failures: ``missed``, ``dropped``, ``timeout`` (see
:mod:`legs_f2f.scenes.handover`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_APPROACH_FORWARD
from legs_f2f.scenes.handover import HandoverConfig, HandoverScene
from legs_f2f.sim.composer import ObjectSpec
from wbc.se3 import make_T

CARROT_RADIUS = 0.014  # [m] (width 2.8 cm, well inside the 8 cm stroke)
CARROT_HALF = 0.07  # [m] half length of the cylindrical part (17 cm long with the caps)
CARROT_MASS = 0.08  # [kg]
# The hand's palm faces down onto the carrot's top, fingers pointing at the robot
# (hand x = -z world, hand z = -x world); the carrot is upright.
_R_WORLD_HAND = np.column_stack([(0.0, 0.0, -1.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)])
T_HAND_CARROT = make_T(_R_WORLD_HAND.T, np.array([CARROT_HALF + CARROT_RADIUS + 0.015, 0.0, 0.02]))
GRASP_BELOW_CENTRE = 0.03  # [m] where the expert grasps, below the carrot's centre
# The hand's grip on the carrot's top holds its orientation with MuJoCo weld torquescale 30.
# At 1 (the weld's default, sized for metre-scale bodies) the grip could not hold the thin
# carrot (axial inertia 7.7e-6 kg·m²) against the friction of a gripper palm sliding across
# it (the scenes' friction is 10x stiffer than other constraints, IMPRATIO): the carrot rolled
# in the hand at the palm's speed over its radius, up to the 50 rad/s divergence check, in a
# fifth of the episodes under latency. Peak spin rate in the hand over seeds 5000-5019
# (naive_async, paper latency): torquescale 1: 54 rad/s, 3: 24, 10: 6.7, 30: 1.6 rad/s.
GRIP_TORQUESCALE = 30.0  # [m]


@dataclass(frozen=True, kw_only=True)
class CarrotHandoverConfig(HandoverConfig):
    """Settings of :class:`CarrotHandover` (ranges as in :class:`HandoverConfig`)."""


class CarrotHandover(HandoverScene):
    """The carrot handover (see the module docstring)."""

    name = "carrot_handover"
    robots = ("go2_saber", "gripper")
    config_cls = CarrotHandoverConfig
    target = "carrot"
    T_hand_obj = T_HAND_CARROT
    R_world_obj = np.eye(3)
    look_at = (0.45, -0.05, 0.4)
    grip_torquescale = GRIP_TORQUESCALE

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="carrot",
                shape="capsule",
                size=(CARROT_RADIUS, CARROT_HALF),
                mass=CARROT_MASS,
                rgba=(0.95, 0.45, 0.08, 1.0),
                pos=(1.2, 0.0, 0.6),
                friction=1.0,
            ),
        )

    def _table(self) -> bool | None:
        return False

    def _extend(self, spec: mujoco.MjSpec) -> None:
        spec.body("carrot").add_geom(
            name="carrot_leaves",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.006, 0.02, 0],
            pos=[0, 0, CARROT_HALF + 0.02],
            rgba=[0.2, 0.6, 0.15, 1.0],
            contype=0,
            conaffinity=0,
            mass=0.001,
        )
        self._extend_hand(spec)

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        return make_T(R_APPROACH_FORWARD, np.array([0.35, 0.0, 0.45]))
