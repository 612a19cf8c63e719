"""The privileged expert interface: true object state in, EE pose chunks out.

An expert is reset with the scene it plays (it may read anything in it: object poses and
velocities, the human's plan) and, every ``period_s`` (10 Hz), returns an
:class:`~wbc.messages.EEChunk` of ``horizon`` points stamped ``t, t + period_s, …`` in the
odom frame, with gripper widths. It has no latency: the chunk computed at ``t`` is meant
to be executed from ``t``. Timing::

    t            t+0.1        t+0.2   …   t+(horizon-1)·0.1
    act(t) ──>   [p0,          p1,     …   p_{N-1}]      (then act(t+0.1) replaces it)

Subclasses implement :meth:`ExpertPolicy._plan`, which returns world-frame targets; the base
class maps them to odom (``T_odom_world``, identity for the floating gripper) and packs them.

Two ways to run an expert:

- live (demonstrations): ``reset(scene)``, then ``act(t)`` every period; it reads the live
  scene and continues from its own last chunk;
- from snapshots (the runtime's privileged planners, :mod:`legs_f2f.runtime.planners`):
  ``reset(view)`` with the first snapshot, then ``plan(view, t_anchor, anchor)`` per
  inference; it reads only the snapshot (any object with the scene's read-only methods) and
  starts from ``anchor``, and returns world-frame targets (the caller maps them to its odom).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from legs_f2f.models.gripper import STROKE
from legs_f2f.scenes.base import Scene
from wbc.messages import EEChunk


class ExpertConfigError(ValueError):
    """Invalid expert settings or an expert / scene mismatch."""


@dataclass(frozen=True, kw_only=True)
class ExpertConfig:
    """Settings shared by the experts.

    Attributes:
        period_s: time between chunks and between points of a chunk [s] (10 Hz).
        horizon: points per chunk.
        max_speed: TCP speed limit of the plans [m/s].
        reach_margin: how far inside the workspace box the plans stay [m].
        phase_tolerance: multiplies the distance at which an expert counts its waiting point
            as reached and moves in (handover: the pre-grasp; interception: aligned above the
            object); 1 for demonstrations. A labeller of a learner's states (DAgger) takes
            more: a learner that hovers a few centimetres off the pre-grasp never meets the
            demonstrations' 2.4 cm, and its labels would then say "stay at the pre-grasp"
            for ever, when the expert would be there in a step and then move in. Where the
            fingers close stays the demonstrations' (labels closing 2.4 cm short of the grasp
            taught the learner to close in front of the carrot).
        planned_close: the plan closes the fingers at the point where it reaches the grasp,
            instead of at the first plan made after the tcp got there (False for
            demonstrations: their recorded commands already close on time). A labeller of a
            learner's states takes True: otherwise every label made on the way in says "open
            for the whole chunk", so a learner that predicts from t+H, or that stops a
            centimetre short, is never told to close.
        adopt_grasp: a grasp the fingers already hold counts as the expert's own: it keeps
            them shut (and goes on with the task) instead of planning from a phase that says
            "open" (False for demonstrations, where the fingers shut only when the expert
            shut them). A labeller of a learner's states takes True: otherwise a learner that
            closed a centimetre off the grasp point, holding the object all the same, is
            told to open its fingers and drops it.
        regrasp: a close that holds nothing once the fingers have had time to shut (a close
            in front of the object or beside it) is given up: the plan opens the fingers and
            goes back to the pre-grasp to approach again (handover experts; False for
            demonstrations, whose closes hold). A labeller of a learner's states takes True:
            otherwise a learner that shut its fingers in front of the carrot is told to keep
            them shut there.
    """

    period_s: float = 0.1
    horizon: int = 10
    max_speed: float = 0.8
    reach_margin: float = 0.0
    phase_tolerance: float = 1.0
    planned_close: bool = False
    adopt_grasp: bool = False
    regrasp: bool = False

    def __post_init__(self) -> None:
        if not 0.01 <= self.period_s <= 1.0:
            raise ExpertConfigError(f"period_s must be in [0.01, 1] s, got {self.period_s}")
        if (
            isinstance(self.horizon, bool)
            or not isinstance(self.horizon, int)
            or not (2 <= self.horizon <= 64)
        ):
            raise ExpertConfigError(f"horizon must be an int in [2, 64], got {self.horizon!r}")
        if not 0.05 <= self.max_speed <= 3.0:
            raise ExpertConfigError(f"max_speed must be in [0.05, 3] m/s, got {self.max_speed}")
        if not 0.0 <= self.reach_margin <= 0.2:
            raise ExpertConfigError(f"reach_margin must be in [0, 0.2] m, got {self.reach_margin}")
        if not 1.0 <= self.phase_tolerance <= 5.0:
            raise ExpertConfigError(
                f"phase_tolerance must be in [1, 5], got {self.phase_tolerance}"
            )
        if not isinstance(self.planned_close, bool):
            raise ExpertConfigError(f"planned_close must be a bool, got {self.planned_close!r}")
        if not isinstance(self.adopt_grasp, bool):
            raise ExpertConfigError(f"adopt_grasp must be a bool, got {self.adopt_grasp!r}")
        if not isinstance(self.regrasp, bool):
            raise ExpertConfigError(f"regrasp must be a bool, got {self.regrasp!r}")


class ExpertPolicy(ABC):
    """A scripted privileged expert for one scene.

    Args:
        config: shared settings (default :class:`ExpertConfig`).
    """

    scene_name: ClassVar[str]

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = ExpertConfig() if config is None else config
        if not isinstance(self.config, ExpertConfig):
            raise ExpertConfigError(
                f"config must be an ExpertConfig, got {type(self.config).__name__}"
            )
        self.scene: Scene | None = None
        self.T_odom_world = np.eye(4)
        self._odom: Callable[[float], np.ndarray] | None = None
        self._seq = 0
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (times (N,), pos (N, 3))
        self._anchor: np.ndarray | None = None  # (4, 4) world, while plan() runs

    @property
    def period_s(self) -> float:
        """Time between chunks [s]."""
        return self.config.period_s

    def reset(
        self,
        scene: Scene,
        T_odom_world: np.ndarray | Callable[[float], np.ndarray] | None = None,
    ) -> None:
        """Start an episode of ``scene`` (already reset).

        Args:
            scene: the scene to play; must be the expert's scene.
            T_odom_world: (4, 4) where the robot's odom frame puts the world (identity when
                odom and world agree, as for the floating gripper), or a function of time
                ``t [s] -> (4, 4)`` for an odom that drifts (the privileged truth of the
                legged robot's pose sensor); it is read at every :meth:`act`.
        """
        if scene.name != self.scene_name:
            raise ExpertConfigError(
                f"{type(self).__name__} plays {self.scene_name!r}, not {scene.name!r}"
            )
        self.scene = scene
        self._odom = T_odom_world if callable(T_odom_world) else None
        if self._odom is not None:
            self.T_odom_world = np.asarray(self._odom(scene.time), dtype=float)
        else:
            self.T_odom_world = np.eye(4) if T_odom_world is None else np.asarray(T_odom_world)
        self._seq = 0
        self._last = None
        self._reset()

    def _reset(self) -> None:
        """Per-episode state of the subclass."""
        return None

    def act(self, t: float) -> EEChunk:
        """The chunk to execute from ``t`` on.

        Args:
            t: robot time [s].

        Returns:
            ``horizon`` points at ``t + k·period_s``: T_odom_tcp (N, 4, 4), widths (N,) [m].
        """
        if self.scene is None:
            raise ExpertConfigError("call reset(scene) before act(t)")
        if self._odom is not None:
            self.T_odom_world = np.asarray(self._odom(t), dtype=float)
        times, T_world, width = self._targets(t)
        chunk = EEChunk(
            seq=self._seq,
            timestamps=times,
            T_odom_tcp=self.T_odom_world @ T_world,
            gripper_width=width,
        )
        self._seq += 1
        return chunk

    def plan(
        self, view: Scene, t_anchor: float, anchor: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plan from a snapshot of the world instead of the live scene.

        Args:
            view: what the expert may read (the scene's read-only methods, as of the
                snapshot); it replaces the scene the expert was reset with.
            t_anchor: the time action 0 is for [s].
            anchor: (4, 4) world-frame tcp pose the plan starts from (not the last own plan).

        Returns:
            times (N,) [s] ``t_anchor + k·period_s``, T_world_tcp (N, 4, 4), widths (N,) [m].
        """
        if self.scene is None:
            raise ExpertConfigError("call reset(view) before plan(view, t_anchor, anchor)")
        self.scene = view
        self._last = None
        self._anchor = np.asarray(anchor, dtype=float)
        try:
            out = self._targets(t_anchor)
        finally:
            self._anchor = None
        self._seq += 1
        return out

    def _targets(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """times (N,), world-frame T_world_tcp (N, 4, 4) and widths (N,) of the plan from t."""
        times = t + self.config.period_s * np.arange(self.config.horizon)
        pos, rot, width = self._plan(t, times)
        n = len(times)
        rot = np.broadcast_to(rot, (n, 3, 3))
        T_world = np.zeros((n, 4, 4))
        T_world[:, :3, :3] = rot
        T_world[:, :3, 3] = pos
        T_world[:, 3, 3] = 1.0
        self._last = (times, np.asarray(pos, float).copy())
        return times, T_world, np.broadcast_to(np.asarray(width, float), (n,)).copy()

    def reach_widths(
        self,
        pos: np.ndarray,
        times: np.ndarray,
        grasp: Callable[[float], np.ndarray],
        within: float,
    ) -> np.ndarray:
        """(N,) widths of a plan moving onto the grasp: open, or with
        :attr:`ExpertConfig.planned_close` shut from its first point within ``within`` [m] of
        the grasp point (where the live expert switches to closing).

        Args:
            pos: (N, 3) the plan's positions [m].
            times: (N,) their times [s].
            grasp: the grasp point at a time, ``t [s] -> (3,)`` [m] (only read with
                ``planned_close``).
            within: the expert's close distance [m].
        """
        w = np.full(len(pos), STROKE)
        if self.config.planned_close:
            g = np.stack([grasp(tk) for tk in times])
            at = np.flatnonzero(np.linalg.norm(pos - g, axis=1) < within)
            if at.size:
                w[at[0] :] = 0.0
        return w

    def commanded_position(self, t: float) -> np.ndarray:
        """(3,) where the last chunk put the TCP at ``t`` (linear between its points), or the
        measured TCP before the first chunk, or the anchor of :meth:`plan` [m, world]."""
        if self._last is None:
            if self._anchor is not None:
                return self._anchor[:3, 3].copy()
            return self.scene.tcp_pose()[:3, 3].copy()
        times, pos = self._last
        return np.array([np.interp(t, times, pos[:, i]) for i in range(3)])

    def pursue(
        self, t: float, times: np.ndarray, goal, max_speed: float | None = None
    ) -> np.ndarray:
        """(N, 3) positions that start where the TCP is commanded to be at ``t`` and move
        towards ``goal(t_k)`` (a (3,) position for each time) at most ``max_speed`` [m/s]."""
        vmax = self.config.max_speed if max_speed is None else max_speed
        p = self.commanded_position(t)
        out = np.zeros((len(times), 3))
        out[0] = p
        for k in range(1, len(times)):
            d = np.asarray(goal(times[k])) - out[k - 1]
            step = vmax * (times[k] - times[k - 1])
            n = float(np.linalg.norm(d))
            out[k] = out[k - 1] + (d if n <= step else d * (step / n))
        return out

    @abstractmethod
    def _plan(
        self, t: float, times: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """World-frame targets at ``times`` (N,): positions (N, 3) [m], rotations (3, 3) or
        (N, 3, 3), gripper widths (N,) or a scalar [m]."""
