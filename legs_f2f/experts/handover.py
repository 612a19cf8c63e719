"""The handover strategy shared by the carrot, tape-measure and hammer experts.

Phases (the object's state is read from the simulator, the hand's plan is not used)::

    track    stay ``standoff`` behind the predicted grasp point, clipped to the reach box,
             fingers open; go on once the object is slow and the pre-grasp is reached
    reach    move onto the grasp point (constant-velocity prediction of the object)
    close    fingers shut (width 0) at the grasp point; go on once the human let go
             (``regrasp``: back to track if the fingers hold nothing CLOSE_WAIT_S after)
    after    the subclass's task with the object (retreat, place, …)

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
from legs_f2f.scenes.human_hand import HandPhase

SLOW = 0.08  # [m/s] object speed under which the hand counts as stopped
AT = 0.012  # [m] distance at which a target counts as reached
CLOSE_WAIT_S = 0.5  # [s] with the fingers shut before the release is expected


class Phase(enum.Enum):
    TRACK = "track"
    REACH = "reach"
    CLOSE = "close"
    AFTER = "after"


class HandoverExpert(ExpertPolicy):
    """Intercepts an object offered by the human hand (subclasses set the geometry).

    Class attributes to set: ``rotation`` (3, 3) TCP orientation in world, ``reach_lo`` and
    ``reach_hi`` (3,) the reach box of the TCP [m], ``standoff`` [m], ``reach_speed`` [m/s].
    """

    rotation: np.ndarray
    reach_lo: np.ndarray
    reach_hi: np.ndarray
    standoff: float = 0.10
    reach_speed: float = 0.5

    def _reset(self) -> None:
        self.phase = Phase.TRACK
        self._t_closed: float | None = None
        self._held_at: np.ndarray | None = None  # an adopted grasp's tcp (adopt_grasp)
        self.gaze = Gaze()
        self.gaze.reset(self.scene.tcp_start())

    def grasp_point(self, T_world_obj: np.ndarray) -> np.ndarray:
        """(3,) TCP position that grasps the object at pose ``T_world_obj`` [m]."""
        raise NotImplementedError

    def _after(self, t: float, times: np.ndarray):
        """Plan of the phase after the human let go (subclasses)."""
        raise NotImplementedError

    def _plan(self, t: float, times: np.ndarray):
        s = self.scene
        T = s.target_pose()
        if not self.gaze.look(s.tcp_pose(), T[:3, 3]):
            T_tcp = s.tcp_pose()
            return self.gaze.wait(self.commanded_position(t), T_tcp[:3, :3], times, STROKE)
        v = s.target_velocity()[:3]
        g0 = self.grasp_point(T)
        approach = self.rotation[:, 2]

        def grasp(tk: float) -> np.ndarray:
            return g0 + v * (tk - t)

        def pre(tk: float) -> np.ndarray:
            return np.clip(grasp(tk) - self.standoff * approach, self.reach_lo, self.reach_hi)

        tcp = s.tcp_pose()[:3, 3]
        at = 2 * AT * self.config.phase_tolerance  # the pre-grasp reached (1: demonstrations)
        if self.phase == Phase.TRACK:
            reachable = np.all(pre(t) == grasp(t) - self.standoff * approach)
            if np.linalg.norm(v) < SLOW and reachable and np.linalg.norm(tcp - pre(t)) < at:
                self.phase = Phase.REACH
        if self.phase == Phase.REACH and np.linalg.norm(tcp - g0) < AT:
            self.phase, self._t_closed = Phase.CLOSE, t
        if self.config.adopt_grasp and self.phase in (Phase.TRACK, Phase.REACH) and s.holding():
            self.phase, self._t_closed = Phase.CLOSE, t  # the learner's grasp: keep it
            self._held_at = tcp.copy()  # where it holds, not where the expert would have
        if (
            self.config.regrasp
            and self.phase == Phase.CLOSE
            and t - self._t_closed > CLOSE_WAIT_S
            and s.hand.phase != HandPhase.RELEASED
            and not s.holding()
        ):
            self.phase, self._held_at = Phase.TRACK, None  # a close that missed: again
        if self.phase == Phase.CLOSE and s.hand.phase == HandPhase.RELEASED:
            self.phase = Phase.AFTER
            self._t_after = t
        if self.phase == Phase.TRACK:
            return self.pursue(t, times, pre), self.rotation, STROKE
        if self.phase == Phase.REACH:
            pos = self.pursue(t, times, grasp, self.reach_speed)
            w = self.reach_widths(pos, times, grasp, AT)
            return pos, self.rotation, w
        if self.phase == Phase.CLOSE:
            if s.hand.phase == HandPhase.WITHDRAW:  # too late: let it go
                return self.pursue(t, times, pre), self.rotation, STROKE
            hold = g0 if self._held_at is None else self._held_at
            return self.pursue(t, times, lambda tk: hold), self.rotation, 0.0
        return self._after(t, times)
