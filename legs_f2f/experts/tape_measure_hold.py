"""The privileged expert of ``tape_measure_hold``: take the case, carry it over the mark on
the card, lower it until it presses on the card and hold that pose through the pull."""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.handover import HandoverExpert
from legs_f2f.scenes.base import R_APPROACH_FORWARD
from legs_f2f.scenes.tape_measure_hold import CARD_TOP, MEASURE_XY, TAPE_HALF

REACH_LO = np.array([0.25, -0.30, 0.20])
REACH_HI = np.array([0.70, 0.30, 0.70])
INTO = 0.02  # [m] TCP beyond the case's centre along the approach
ABOVE = 0.008  # [m] TCP above the case's centre
CLEAR = 0.04  # [m] height above the card while moving over the mark
PRESS = 0.004  # [m] commanded below contact: the press


class TapeMeasureHoldExpert(HandoverExpert):
    """Handover, then place and press."""

    scene_name = "tape_measure_hold"
    rotation = R_APPROACH_FORWARD
    reach_lo, reach_hi = REACH_LO, REACH_HI

    def grasp_point(self, T_world_obj: np.ndarray) -> np.ndarray:
        return T_world_obj[:3, 3] + INTO * self.rotation[:, 2] + ABOVE * T_world_obj[:3, 2]

    def _after(self, t: float, times: np.ndarray):
        s = self.scene
        if self._t_after == t:
            self._offset = s.tcp_pose()[:3, 3] - s.target_pose()[:3, 3]
            self._stage = 0
        rest = np.array([*MEASURE_XY, CARD_TOP + TAPE_HALF[2]]) + self._offset
        over = rest + np.array([0.0, 0.0, CLEAR])
        press = rest - np.array([0.0, 0.0, PRESS])
        tcp = s.tcp_pose()[:3, 3]
        if self._stage == 0 and np.linalg.norm(tcp - over) < 0.01:
            self._stage = 1
        goal = over if self._stage == 0 else press
        return self.pursue(t, times, lambda tk: goal, 0.3), self.rotation, 0.0
