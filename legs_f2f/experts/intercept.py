"""The top-down interception strategy shared by the table experts (car, banana, bottle).

Phases (``predict(t, tk)`` says where the object will be at ``tk``, from its true state)::

    hover    pursue a point HOVER above the predicted grasp point (clipped to the reach
             box), fingers open; go on once aligned over it and the object is in reach
    descend  pursue the predicted grasp point itself, still open
    close    fingers shut (width 0) while following it, for CLOSE_S
    after    the subclass's task (lift; carry to the bin and let go; …)

Until the object has been in the wrist camera's view the expert goes to the scene's look
pose and waits there (:mod:`legs_f2f.experts.gaze`): it does not move on what the camera has
not shown.
"""

from __future__ import annotations

import enum

import numpy as np

from legs_f2f.experts.base import ExpertPolicy
from legs_f2f.experts.gaze import Gaze
from legs_f2f.models.gripper import STROKE
from legs_f2f.scenes.base import R_TOP_DOWN
from legs_f2f.sim.composer import TABLE_HEIGHT
from wbc.se3 import rot_z, rotation_angle

# Reach box of the UR5e's TCP over the table (base at x -0.45 m) [m].
REACH_LO = np.array([-0.25, -0.45, TABLE_HEIGHT + 0.015])
REACH_HI = np.array([0.35, 0.45, TABLE_HEIGHT + 0.5])
HOVER = 0.07  # [m] above the grasp point while matching the object
ALIGN = 0.008  # [m] horizontal error under which the descent starts
DOWN = 0.01  # [m] distance to the grasp point under which the fingers close
CLOSE_S = 0.12  # [s] fingers closing before the task goes on
SPEED = 1.0  # [m/s] pursuit speed


class Phase(enum.Enum):
    HOVER = "hover"
    DESCEND = "descend"
    CLOSE = "close"
    AFTER = "after"


def top_down_across(axis_world: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) top-down TCP rotation whose fingers open across the horizontal ``axis_world``
    (3,) (the object's long axis).

    The two-finger grasp is symmetric under a turn of π about the approach axis. With
    ``near`` (3, 3), the one of the two closest to it is returned (the TCP's rotation when
    the plan starts: on the UR5e the canonical one can be ~π away about the tool axis, a
    turn the wrist needs > 1 s for); without it, the fingers' x axis points to −x world or,
    for an axis along x, to −y.
    """
    yaw = float(np.arctan2(axis_world[1], axis_world[0]))
    R = rot_z(yaw) @ R_TOP_DOWN  # R_TOP_DOWN opens along -y: across an axis along +x
    if near is not None:
        flipped = rot_z(np.pi) @ R
        return flipped if rotation_angle(near, flipped) < rotation_angle(near, R) else R
    if R[0, 0] > 1e-6 or (abs(R[0, 0]) <= 1e-6 and R[1, 0] > 0.0):
        R = rot_z(np.pi) @ R
    return R


class InterceptExpert(ExpertPolicy):
    """Intercepts a moving object on the table from above (subclasses give the motion)."""

    hover = HOVER
    align = ALIGN

    def _reset(self) -> None:
        self.phase = Phase.HOVER
        self._t_phase = 0.0
        self.gaze = Gaze()
        self.gaze.reset(self.scene.tcp_start())
        self.rotation = self.grasp_rotation()

    def grasp_rotation(self) -> np.ndarray:
        """(3, 3) the TCP rotation of the grasp (fixed for the episode)."""
        raise NotImplementedError

    def grasp_now(self) -> np.ndarray:
        """(3,) the TCP position that grasps the object as it is now [m]."""
        raise NotImplementedError

    def predict(self, t: float, tk: float) -> np.ndarray:
        """(3,) the grasp point predicted at ``tk`` from the state at ``t`` [m]."""
        raise NotImplementedError

    def _after(self, t: float, times: np.ndarray):
        """The plan once the object is clamped."""
        raise NotImplementedError

    def _plan(self, t: float, times: np.ndarray):
        s = self.scene
        if not self.gaze.look(s.tcp_pose(), s.target_pose()[:3, 3]):
            T_tcp = s.tcp_pose()
            return self.gaze.wait(self.commanded_position(t), T_tcp[:3, :3], times, STROKE)
        tcp = s.tcp_pose()[:3, 3]
        g = self.grasp_now()
        up = np.array([0.0, 0.0, self.hover])

        def hover(tk: float) -> np.ndarray:
            return np.clip(self.predict(t, tk) + up, REACH_LO, REACH_HI)

        def grasp(tk: float) -> np.ndarray:
            return np.clip(self.predict(t, tk), REACH_LO, REACH_HI)

        inside = bool(np.all(g >= REACH_LO) and np.all(g <= REACH_HI))
        h = hover(t)
        tol = self.config.phase_tolerance  # 1 in demonstrations (see ExpertConfig)
        if (
            self.phase == Phase.HOVER
            and inside
            and np.linalg.norm((tcp - h)[:2]) < self.align * tol
            and abs(tcp[2] - h[2]) < 0.02 * tol
        ):
            self.phase = Phase.DESCEND
        if self.phase == Phase.DESCEND and not inside:
            self.phase = Phase.HOVER
        if self.phase == Phase.DESCEND and np.linalg.norm(tcp - g) < DOWN:
            self.phase, self._t_phase = Phase.CLOSE, t
        if self.config.adopt_grasp and self.phase in (Phase.HOVER, Phase.DESCEND) and s.holding():
            self.phase, self._t_phase = Phase.CLOSE, t  # the learner's grasp: keep it
        if self.phase == Phase.CLOSE and t - self._t_phase >= CLOSE_S:
            self.phase, self._t_phase = Phase.AFTER, t
        if self.phase == Phase.HOVER:
            return self.pursue(t, times, hover, SPEED), self.rotation, STROKE
        if self.phase == Phase.DESCEND:
            pos = self.pursue(t, times, grasp, SPEED)
            w = self.reach_widths(pos, times, grasp, DOWN)
            return pos, self.rotation, w
        if self.phase == Phase.CLOSE:
            return self.pursue(t, times, grasp, SPEED), self.rotation, 0.0
        return self._after(t, times)
