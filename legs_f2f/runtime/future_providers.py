"""Future-observation providers in state space (the privileged analogue of Flow2Future).

:class:`ConstantVelocityProvider` predicts each object's pose at t_obs + H·δt from the pose
*history* in the observation window (it never reads the instantaneous velocity), with a
constant-velocity model: the state-space counterpart of flow-to-future, which extrapolates
keypoints from the last frames. The Flow2Future module (a later issue) is another provider
behind the same :class:`~legs_f2f.runtime.policy_interface.FutureObservationProvider`
interface that paints predicted flow onto o(t) instead.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.runtime.obs_buffer import ObservationWindow
from legs_f2f.runtime.policy_interface import FutureObservation
from wbc import se3


class ConstantVelocityProvider:
    """Constant-velocity extrapolation of object poses from the last ``n_fit`` frames.

    Linear velocity is the least-squares slope of position over the last ``n_fit`` distinct
    frames; angular velocity is the rotation between the last two frames over their interval.
    With a single distinct frame the object is predicted to stay put.

    Args:
        n_fit: frames used for the velocity, >= 2.
        n_frames: frames of history asked of the runtime (>= n_fit).
    """

    def __init__(self, n_fit: int = 2, n_frames: int = 6) -> None:
        if isinstance(n_fit, bool) or not isinstance(n_fit, int) or n_fit < 2:
            raise ValueError(f"n_fit must be an int >= 2, got {n_fit!r}")
        if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < n_fit:
            raise ValueError(f"n_frames must be an int >= n_fit = {n_fit}, got {n_frames!r}")
        self.n_fit = n_fit
        self.n_frames = n_frames

    def velocity(self, ts: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """(6,) [m/s, rad/s] estimated from distinct frames ``ts`` (T,), ``poses`` (T, 4, 4)."""
        ts, idx = np.unique(ts, return_index=True)
        poses = poses[idx][-self.n_fit :]
        ts = ts[-self.n_fit :]
        v = np.zeros(6)
        if ts.shape[0] < 2:
            return v
        tc = ts - ts.mean()
        p = poses[:, :3, 3]
        v[:3] = (tc[:, None] * (p - p.mean(axis=0))).sum(axis=0) / (tc @ tc)
        r0, r1 = poses[-2, :3, :3], poses[-1, :3, :3]
        v[3:] = r0 @ se3.so3_log(r0.T @ r1) / (ts[-1] - ts[-2])  # odom frame
        return v

    def __call__(self, window: ObservationWindow, t_future: float) -> FutureObservation:
        """Predict every object in ``window.objects`` at ``t_future`` [s]."""
        tau = float(t_future) - window.t
        objects, vel = {}, {}
        for name, poses in window.objects.items():
            v = self.velocity(window.timestamps, poses)
            T = poses[-1].copy()
            T[:3, 3] += v[:3] * tau
            T[:3, :3] = se3.so3_exp(v[3:] * tau) @ T[:3, :3]
            objects[name], vel[name] = T, v
        return FutureObservation(
            t=float(t_future), source="predicted", objects=objects, object_vel=vel
        )
