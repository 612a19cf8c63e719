"""The privileged expert of ``pullback_car``: hover over the car, match its motion, drop
onto the cabin, clamp, lift.

The car's future is predicted from what a camera shows, its pose and velocity now, and the
motor's decay law with the mean time constant of the scene's config (the episode's own
``v0``, ``tau`` and launch time are hidden): ``p(t+Δ) = p(t) + dir · v·τ̄·(1 − e^{−Δ/τ̄})``
with ``v`` the seen speed along the car's heading; refreshed every chunk, so the fingers
arrive around the cabin while it moves. Before the launch the car is seen at rest.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.experts.intercept import InterceptExpert, top_down_across

LIFT = 0.15  # [m]


class PullbackCarExpert(InterceptExpert):
    """Intercepts the toy car from above."""

    scene_name = "pullback_car"

    def grasp_rotation(self) -> np.ndarray:
        return top_down_across(self.scene.target_pose()[:3, 0], near=self.scene.tcp_pose()[:3, :3])

    def grasp_now(self) -> np.ndarray:
        return self.scene.target_pose()[:3, 3]

    def predict(self, t: float, tk: float) -> np.ndarray:
        s = self.scene
        T = s.target_pose()
        if s.holding():
            return T[:3, 3]
        fwd = T[:3, 0].copy()
        fwd[2] = 0.0
        fwd /= max(np.linalg.norm(fwd), 1e-9)

        v = max(float(fwd @ s.target_velocity()[:3]), 0.0)  # the seen speed along the heading
        tau = 0.5 * sum(s.config.tau)  # the mean decay time constant (static config) [s]
        return T[:3, 3] + fwd * (v * tau * (1.0 - np.exp(-max(tk - t, 0.0) / tau)))

    def _after(self, t: float, times: np.ndarray):
        if self._t_phase == t:
            self._lift_to = self.commanded_position(t) + np.array([0.0, 0.0, LIFT])
        return self.pursue(t, times, lambda tk: self._lift_to, 0.4), self.rotation, 0.0
