"""The privileged expert of ``moving_banana``: hover over the banana's middle, ride along
with the platform (its commanded velocity is known), drop, clamp across the middle, lift."""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.intercept import InterceptExpert, top_down_across

LIFT = 0.15  # [m]
PAST_AXIS = 0.004  # [m] TCP below the banana's axis


class MovingBananaExpert(InterceptExpert):
    """Intercepts the banana from above."""

    scene_name = "moving_banana"

    def grasp_rotation(self) -> np.ndarray:
        return top_down_across(self.scene.target_pose()[:3, 2], near=self.scene.tcp_pose()[:3, :3])

    def grasp_now(self) -> np.ndarray:
        return self.scene.target_pose()[:3, 3] - np.array([0.0, 0.0, PAST_AXIS])

    def predict(self, t: float, tk: float) -> np.ndarray:
        s = self.scene
        if s.holding():
            return self.grasp_now()
        v = np.array([0.0, s.platform_velocity(max(t, s.config.ramp_s)), 0.0])
        return self.grasp_now() + v * (tk - t)

    def _after(self, t: float, times: np.ndarray):
        if self._t_phase == t:
            self._lift_to = self.commanded_position(t) + np.array([0.0, 0.0, LIFT])
        return self.pursue(t, times, lambda tk: self._lift_to, 0.4), self.rotation, 0.0
