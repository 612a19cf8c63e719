"""The privileged expert of ``carrot_handover``: meet the carrot, clamp it, pull it in."""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.handover import HandoverExpert
from legs_f2f.scenes.base import R_APPROACH_FORWARD
from legs_f2f.scenes.carrot_handover import GRASP_BELOW_CENTRE

# Reach box of the Saber's TCP in front of the Go2 (arm base at x 0.085 m, z 0.38 m) [m].
REACH_LO = np.array([0.25, -0.30, 0.20])
REACH_HI = np.array([0.70, 0.30, 0.70])
PAST_AXIS = 0.01  # [m] TCP beyond the carrot's axis along the approach, fingers around it
RETREAT = np.array([-0.12, 0.0, 0.05])  # [m] where the carrot is pulled after the release


class CarrotHandoverExpert(HandoverExpert):
    """Handover with a horizontal approach; after the release, pulls the carrot in."""

    scene_name = "carrot_handover"
    rotation = R_APPROACH_FORWARD
    reach_lo, reach_hi = REACH_LO, REACH_HI

    def grasp_point(self, T_world_obj: np.ndarray) -> np.ndarray:
        return (
            T_world_obj[:3, 3]
            - GRASP_BELOW_CENTRE * T_world_obj[:3, 2]
            + PAST_AXIS * self.rotation[:, 2]
        )

    def _after(self, t: float, times: np.ndarray):
        if self._t_after == t:
            self._retreat_to = np.clip(self.commanded_position(t) + RETREAT, REACH_LO, REACH_HI)
        return self.pursue(t, times, lambda tk: self._retreat_to, 0.3), self.rotation, 0.0
