"""The privileged expert of ``hammer_handover``: top-down clamp on the handle next to the
head (close to the centre of mass), then lift."""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.handover import HandoverExpert
from legs_f2f.scenes.base import R_TOP_DOWN
from legs_f2f.scenes.hammer_handover import COM_Z
from legs_f2f.sim.composer import TABLE_HEIGHT

# Reach box of the UR5e's TCP over the table (base at x -0.45 m) [m].
REACH_LO = np.array([-0.25, -0.45, TABLE_HEIGHT + 0.03])
REACH_HI = np.array([0.35, 0.45, TABLE_HEIGHT + 0.5])
GRASP_Z = COM_Z - 0.02  # [m] grasp point on the handle axis, just short of the COM
PAST_AXIS = 0.006  # [m] TCP below the handle's axis
LIFT = np.array([0.0, 0.0, 0.10])  # [m] after the release


class HammerHandoverExpert(HandoverExpert):
    """Handover from above; after the release, lifts the hammer."""

    scene_name = "hammer_handover"
    rotation = R_TOP_DOWN
    reach_lo, reach_hi = REACH_LO, REACH_HI
    standoff = 0.10

    def grasp_point(self, T_world_obj: np.ndarray) -> np.ndarray:
        return T_world_obj[:3, 3] + GRASP_Z * T_world_obj[:3, 2] + PAST_AXIS * self.rotation[:, 2]

    def _after(self, t: float, times: np.ndarray):
        if self._t_after == t:
            self._lift_to = np.clip(self.commanded_position(t) + LIFT, REACH_LO, REACH_HI)
        return self.pursue(t, times, lambda tk: self._lift_to, 0.3), self.rotation, 0.0
