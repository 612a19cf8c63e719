"""What the wrist camera has shown: the experts act on an object only once it has been seen.

A privileged expert reads the object's pose from the simulator, so it could move towards an
object the camera has not shown yet; a policy that learns from the camera's images alone
cannot, and would have to guess (which side a platform comes from, where a human will
appear). The experts therefore behave as a person looking through the wrist camera: until
the object's centre is inside the camera's view (with a margin) they go to the scene's look
pose (:meth:`~legs_f2f.scenes.base.Scene.tcp_start`, where the floating gripper starts, so
it does not move; a robot starting elsewhere makes the same move in every episode) and wait
there; once seen, the object counts as seen for the rest of the episode.

The test is geometric (the object's origin projected through the pinhole model of the
wrist camera at :data:`~legs_f2f.models.gripper.T_TCP_CAM`, square image, vertical field of
view :data:`~legs_f2f.models.gripper.WRIST_FOVY_DEG`), so it needs only the poses the
experts are given (it holds for the runtime's privileged planners as well).
"""

from __future__ import annotations

import numpy as np

from legs_f2f.models.gripper import T_TCP_CAM, WRIST_FOVY_DEG
from wbc.se3 import inv_T, so3_exp, so3_log

VIEW_MARGIN = 0.1  # [-] fraction of the half image kept free at the border
MIN_DEPTH = 0.05  # [m] nearer than this in front of the lens does not count as seen
LOOK_SPEED = 0.3  # [m/s] TCP speed towards the look pose
LOOK_TURN = 1.0  # [rad/s] TCP turn rate towards the look pose


def in_wrist_view(
    T_world_tcp: np.ndarray, p_world: np.ndarray, margin: float = VIEW_MARGIN
) -> bool:
    """Whether the point ``p_world`` (3,) [m] projects inside the wrist camera's square image,
    at least ``margin`` of the half image away from its border, seen from the TCP pose
    ``T_world_tcp`` (4, 4)."""
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    T_cam_world = inv_T(np.asarray(T_world_tcp, float) @ T_TCP_CAM)
    x, y, z = T_cam_world[:3, :3] @ np.asarray(p_world, float) + T_cam_world[:3, 3]
    if z < MIN_DEPTH:
        return False
    half = (1.0 - margin) * np.tan(np.radians(WRIST_FOVY_DEG) / 2.0)
    return bool(abs(x / z) <= half and abs(y / z) <= half)


class Gaze:
    """Remembers whether the target has been in the wrist view this episode, and the look
    pose the expert goes to and waits at until then."""

    def __init__(self) -> None:
        self.seen = False
        self.T_look = np.eye(4)

    def reset(self, T_world_look: np.ndarray) -> None:
        """Start an episode; ``T_world_look`` (4, 4) is the TCP pose to wait at."""
        self.seen = False
        self.T_look = np.asarray(T_world_look, float).copy()

    def look(self, T_world_tcp: np.ndarray, p_world: np.ndarray) -> bool:
        """Look from ``T_world_tcp`` (4, 4) for the target at ``p_world`` (3,); True from the
        first look that sees it on."""
        self.seen = self.seen or in_wrist_view(T_world_tcp, p_world)
        return self.seen

    def wait(
        self, p_from: np.ndarray, R_from: np.ndarray, times: np.ndarray, width: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The plan while the target is unseen: from ``p_from`` (3,) [m] and ``R_from`` (3, 3)
        at ``times[0]`` straight to the look pose at :data:`LOOK_SPEED` and
        :data:`LOOK_TURN`, then still; positions (N, 3), rotations (N, 3, 3), ``width``."""
        dt = np.asarray(times, float) - times[0]
        d = self.T_look[:3, 3] - np.asarray(p_from, float)
        dist = float(np.linalg.norm(d))
        s = np.ones_like(dt) if dist < 1e-9 else np.minimum(1.0, LOOK_SPEED * dt / dist)
        pos = p_from + s[:, None] * d
        w = so3_log(np.asarray(R_from, float).T @ self.T_look[:3, :3])
        ang = float(np.linalg.norm(w))
        f = np.ones_like(dt) if ang < 1e-9 else np.minimum(1.0, LOOK_TURN * dt / ang)
        rot = np.stack([R_from @ so3_exp(fk * w) for fk in f])
        return pos, rot, width


__all__ = ["LOOK_SPEED", "LOOK_TURN", "MIN_DEPTH", "VIEW_MARGIN", "Gaze", "in_wrist_view"]
