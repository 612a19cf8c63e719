"""The privileged expert of ``rolling_bottle``: chase the bottle from above (constant
deceleration prediction from its true velocity and the known rolling resistance), wait for
it to slow down, clamp it across its body near the centre of mass, carry it to the bin,
lower it in and let go."""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.intercept import InterceptExpert, Phase, top_down_across
from legs_f2f.models.gripper import STROKE
from legs_f2f.scenes.rolling_bottle import (
    BIN_CENTRE,
    BOTTLE_RADIUS,
    LIQUID_MASS,
    LIQUID_POS,
    ROLLING_FRICTION,
    SHELL_MASS,
)
from legs_f2f.sim.composer import TABLE_HEIGHT
from wbc.se3 import rot_z

GRASP_AXIAL = LIQUID_POS[2] * LIQUID_MASS / (LIQUID_MASS + SHELL_MASS)  # [m] COM on the axis
PAST_AXIS = 0.005  # [m] TCP below the axis
DECEL = 9.81 * ROLLING_FRICTION / BOTTLE_RADIUS  # [m/s²] rolling resistance
SLOW = 0.35  # [m/s] the descent starts under this speed
CARRY_Z = TABLE_HEIGHT + 0.17  # [m]
DROP_Z = TABLE_HEIGHT + 0.05  # [m] TCP height when letting go in the bin
AT = 0.015  # [m]


class RollingBottleExpert(InterceptExpert):
    """Catches the rolling bottle and puts it in the bin."""

    scene_name = "rolling_bottle"

    def _reset(self) -> None:
        super()._reset()
        self._step = 0
        self._t_open: float | None = None

    def grasp_rotation(self) -> np.ndarray:
        R = top_down_across(self.scene.target_pose()[:3, 2])
        prev = getattr(self, "rotation", None)
        if prev is not None:
            alt = rot_z(np.pi) @ R
            if np.trace(prev.T @ alt) > np.trace(prev.T @ R):
                R = alt
        return R

    def grasp_now(self) -> np.ndarray:
        T = self.scene.target_pose()
        return T[:3, 3] + GRASP_AXIAL * T[:3, 2] - np.array([0.0, 0.0, PAST_AXIS])

    def predict(self, t: float, tk: float) -> np.ndarray:
        s = self.scene
        if s.holding():
            return self.grasp_now()
        v = s.target_velocity()[:3].copy()
        v[2] = 0.0
        speed = float(np.linalg.norm(v))
        if speed < 1e-6:
            return self.grasp_now()
        dt = min(tk - t, speed / DECEL)
        return self.grasp_now() + v / speed * (speed * dt - 0.5 * DECEL * dt * dt)

    def _plan(self, t: float, times: np.ndarray):
        s = self.scene
        if self.phase == Phase.HOVER:
            self.rotation = self.grasp_rotation()
            if np.linalg.norm(s.target_velocity()[:3]) > SLOW:
                self.align = -1.0  # never aligned: keep hovering
            else:
                self.align = 0.01
        return super()._plan(t, times)

    def _after(self, t: float, times: np.ndarray):
        p = self.commanded_position(t)
        tcp = self.scene.tcp_pose()[:3, 3]
        bin_xy = np.array(BIN_CENTRE)
        waypoints = [
            np.array([p[0], p[1], CARRY_Z]) if self._step == 0 else None,
            np.array([*bin_xy, CARRY_Z]),
            np.array([*bin_xy, DROP_Z]),
        ]
        if self._step == 0:
            self._lift = waypoints[0]
            self._step = 1
        goals = [self._lift, waypoints[1], waypoints[2]]
        k = self._step - 1
        if k < 3 and np.linalg.norm(tcp - goals[k]) < AT:
            self._step += 1
            k += 1
        if k < 3:
            return self.pursue(t, times, lambda tk: goals[k], 0.5), self.rotation, 0.0
        if self._t_open is None:
            self._t_open = t
        if t - self._t_open < 0.4:
            return self.pursue(t, times, lambda tk: goals[2], 0.5), self.rotation, STROKE
        up = goals[2] + np.array([0.0, 0.0, 0.12])
        return self.pursue(t, times, lambda tk: up, 0.4), self.rotation, STROKE
