"""The privileged expert of ``rolling_bottle``: chase the bottle from above (constant
deceleration prediction from its true velocity and the known rolling resistance), wait for
it to slow down, clamp it across its body near the centre of mass, carry it to the bin,
lower it in and let go.

Two things keep a fast throw from getting away (seeds whose bottle was still above ``SLOW``
when it rolled out of the reach box were lost):

- last chance: once the predicted grasp point would leave the reach box within
  ``LAST_CHANCE_S``, the descent starts whatever the speed, with a looser alignment
  (``FAST_ALIGN``, the hover's tracking lag at that speed);
- retry: if the bottle is not held while lifting (the fingers closed on nothing or knocked
  it away), open and go back to hovering over it.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.intercept import REACH_HI, REACH_LO, InterceptExpert, Phase, top_down_across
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
LAST_CHANCE_S = 0.8  # [s] descend at any speed when the bottle leaves the reach this soon
FAST_ALIGN = 0.02  # [m] horizontal alignment that starts a last-chance descent
LOOKAHEAD_S = 1.5  # [s] how far ahead the exit from the reach box is looked for
LOST_S = 0.1  # [s] not held for this long while lifting: the grasp failed, retry


class RollingBottleExpert(InterceptExpert):
    """Catches the rolling bottle and puts it in the bin."""

    scene_name = "rolling_bottle"

    def _reset(self) -> None:
        self.rotation = None  # grasp_rotation() must not see the last episode's rotation
        super()._reset()
        self._step = 0
        self._t_open: float | None = None
        self._t_lost: float | None = None
        self.retries = 0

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

    def time_to_exit(self, t: float) -> float:
        """Time until the predicted grasp point leaves the reach box horizontally [s]
        (``inf`` if not within ``LOOKAHEAD_S``; 0 if it is outside now)."""
        for dt in np.arange(0.0, LOOKAHEAD_S + 1e-9, self.period_s):
            p = self.predict(t, t + dt)
            if np.any(p[:2] < REACH_LO[:2]) or np.any(p[:2] > REACH_HI[:2]):
                return float(dt)
        return float("inf")

    def _plan(self, t: float, times: np.ndarray):
        s = self.scene
        if self.phase == Phase.AFTER and self._step <= 1 and self._t_open is None:
            # Lifting: is the bottle in the fingers? If not, open and chase it again.
            if s.holding():
                self._t_lost = None
            elif self._t_lost is None:
                self._t_lost = t
            elif t - self._t_lost >= LOST_S:
                self.phase, self._step, self._t_lost = Phase.HOVER, 0, None
                self.retries += 1
        if self.phase == Phase.HOVER:
            self.rotation = self.grasp_rotation()
            if np.linalg.norm(s.target_velocity()[:3]) <= SLOW:
                self.align = 0.01
            elif self.time_to_exit(t) < LAST_CHANCE_S:
                self.align = FAST_ALIGN
            else:
                self.align = -1.0  # never aligned: keep hovering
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
