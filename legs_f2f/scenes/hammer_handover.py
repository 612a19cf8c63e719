"""``hammer_handover`` (UR5e): a blind human hand brings a hammer over the table.

The hand holds the hammer by its head, handle level and pointing at the robot, and carries
it from 0.7–0.9 m in front of the UR5e's base along a bowed path at a random mean speed to
a random point over the table (handle centre x −0.05–0.20 m, |y| <= 0.25 m, 0.12–0.30 m
above the top), then behaves as in every handover (:mod:`legs_f2f.scenes.handover`).

Success: clamped and not dropped (the gripper still holds it ``hold_s`` after the release).
The hammer's centre of mass is near the head, so a grasp far down the handle twists out.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import R_TOP_DOWN
from legs_f2f.scenes.handover import HandoverConfig, HandoverScene
from legs_f2f.sim.composer import TABLE_HEIGHT, ObjectSpec
from wbc.se3 import inv_T, make_T, rot_y

HANDLE_RADIUS = 0.014  # [m]
HANDLE_HALF = 0.11  # [m] half length of the handle (along the body z axis)
HANDLE_MASS = 0.2  # [kg]
HEAD_HALF = (0.05, 0.016, 0.018)  # [m] head box, across the handle (body x)
HEAD_Z = 0.13  # [m] head centre along the handle axis
HEAD_MASS = 0.35  # [kg]
COM_Z = HEAD_MASS * HEAD_Z / (HEAD_MASS + HANDLE_MASS)  # [m] centre of mass on the axis
# Carried with the handle along +x world (head towards the human), head vertical.
R_WORLD_HAMMER = np.column_stack([(0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0)])
_R_WORLD_HAND = np.column_stack([(0.0, 0.0, -1.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)])
# Palm on top of the head.
_T_WORLD_HAND = make_T(_R_WORLD_HAND, np.array([HEAD_Z + 0.02, 0.0, HEAD_HALF[0] + 0.013]))
T_HAND_HAMMER = inv_T(_T_WORLD_HAND) @ make_T(R_WORLD_HAMMER, np.zeros(3))
# The start view is tilted from straight down towards +x (the camera 30° below horizontal),
# so the wrist camera shows the human bringing the hammer from the far side of the table.
# Looking straight down, it showed the hammer only near the handover point, 1.3–3.3 s in.
LOOK_PITCH = 1.05  # [rad]


@dataclass(frozen=True, kw_only=True)
class HammerHandoverConfig(HandoverConfig):
    """Settings of :class:`HammerHandover`."""

    handover_x: tuple[float, float] = (-0.05, 0.20)
    handover_y: tuple[float, float] = (-0.25, 0.25)
    handover_z: tuple[float, float] = (TABLE_HEIGHT + 0.12, TABLE_HEIGHT + 0.30)
    start_x: tuple[float, float] = (0.7, 0.9)
    start_y: tuple[float, float] = (-0.5, 0.5)
    start_z: tuple[float, float] = (TABLE_HEIGHT + 0.3, TABLE_HEIGHT + 0.5)
    drop_height: float = TABLE_HEIGHT + 0.02


class HammerHandover(HandoverScene):
    """The hammer handover (see the module docstring)."""

    name = "hammer_handover"
    robots = ("ur5e", "gripper")
    config_cls = HammerHandoverConfig
    target = "hammer"
    T_hand_obj = T_HAND_HAMMER
    R_world_obj = R_WORLD_HAMMER

    def _objects(self) -> tuple[ObjectSpec, ...]:
        return (
            ObjectSpec(
                name="hammer",
                shape="capsule",
                size=(HANDLE_RADIUS, HANDLE_HALF),
                mass=HANDLE_MASS,
                rgba=(0.6, 0.4, 0.2, 1.0),
                pos=(0.8, 0.0, 1.1),
                friction=1.0,
            ),
        )

    def _extend(self, spec: mujoco.MjSpec) -> None:
        spec.body("hammer").add_geom(
            name="hammer_head",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(HEAD_HALF),
            pos=[0.0, 0.0, HEAD_Z],
            rgba=[0.45, 0.47, 0.5, 1.0],
            mass=HEAD_MASS,
            friction=[1.0, 0.005, 0.0001],
            condim=4,
        )
        self._extend_hand(spec)

    @classmethod
    def tcp_start(cls) -> np.ndarray:
        # looking ahead over the table, towards where the human comes from
        return make_T(rot_y(-LOOK_PITCH) @ R_TOP_DOWN, np.array([-0.1, 0.0, TABLE_HEIGHT + 0.3]))
