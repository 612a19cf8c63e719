"""Contact queries of the scenes: is the gripper holding an object, is an object touching a
surface. Grasps are detected from MuJoCo's own contacts, never assumed."""

from __future__ import annotations

import mujoco
import numpy as np

from legs_f2f.models.gripper import FINGER_JOINTS

FINGER_PADS = ("finger_left_pad", "finger_right_pad")
MIN_GRIP_FORCE = 0.2  # [N] normal force below which a finger is not counted as touching
#: [m] finger opening (sum of the two finger joints) under which the fingers are shut: pads
#: that touch the object then touch it with their edges, in front of it or beside it, not
#: with the object between them (every handover object is 24 mm or more across the fingers)
MIN_HELD_OPENING = 0.008


class ContactSensor:
    """Normal forces between groups of geoms, read from ``data.contact``.

    Args:
        model: the compiled model.
        object_geoms: geom ids of the object to watch.
    """

    def __init__(self, model: mujoco.MjModel, object_geoms: np.ndarray) -> None:
        self._m = model
        self._left = model.geom(FINGER_PADS[0]).id
        self._right = model.geom(FINGER_PADS[1]).id
        self._obj = frozenset(int(g) for g in object_geoms)
        self._f6 = np.zeros(6)
        self._finger_q = [int(model.joint(j).qposadr[0]) for j in FINGER_JOINTS]

    def finger_forces(self, data: mujoco.MjData) -> tuple[float, float]:
        """Normal force of the left and right finger pad on the object [N]."""
        fl = fr = 0.0
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self._obj:
                other = g2
            elif g2 in self._obj:
                other = g1
            else:
                continue
            if other not in (self._left, self._right):
                continue
            mujoco.mj_contactForce(self._m, data, i, self._f6)
            if other == self._left:
                fl += abs(self._f6[0])
            else:
                fr += abs(self._f6[0])
        return fl, fr

    def holding(self, data: mujoco.MjData, min_force: float = MIN_GRIP_FORCE) -> bool:
        """True when both finger pads press on the object with at least ``min_force`` [N]."""
        fl, fr = self.finger_forces(data)
        return fl >= min_force and fr >= min_force

    def opening(self, data: mujoco.MjData) -> float:
        """The fingers' opening: the sum of the two finger joints [m]."""
        return float(sum(data.qpos[a] for a in self._finger_q))

    def held_between(
        self,
        data: mujoco.MjData,
        min_force: float = MIN_GRIP_FORCE,
        min_opening: float = MIN_HELD_OPENING,
    ) -> bool:
        """True when both pads press on the object (``min_force`` [N]) with the object between
        the fingers: their opening is at least ``min_opening`` [m]. Shut fingers whose pads
        brush the object (a close in front of it or beside it) do not hold it."""
        return self.opening(data) >= min_opening and self.holding(data, min_force)

    def touching(self, data: mujoco.MjData, geoms: np.ndarray | frozenset[int]) -> bool:
        """True when the object is in contact with any of ``geoms``."""
        other = frozenset(int(g) for g in geoms)
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in self._obj and g2 in other) or (g2 in self._obj and g1 in other):
                return True
        return False
