"""What the handover scenes share: a blind human hand brings the target object along a
random path to a random handover point, and lets go once the gripper holds it.

Subclasses give the object (``_objects`` / ``_extend``), how the hand holds it
(:attr:`HandoverScene.T_hand_obj`, :attr:`HandoverScene.R_world_obj`) and the ranges in
their config. Default rule (carrot, hammer) — success: the hand let go and the gripper still
holds the object ``hold_s`` later (moment of success: the release); ``missed`` if the hand
took it back, ``dropped`` if, after the release, it is not held for ``drop_s`` or falls low.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from legs_f2f.scenes.base import Scene, SceneConfig, check_range
from legs_f2f.scenes.human_hand import HandConfig, HandPhase, HumanHand
from wbc.se3 import inv_T, make_T, mat_to_quat

WITHDRAWN_MISS = 0.1  # [m] the hand carried the object back this far: the handover is missed


@dataclass(frozen=True, kw_only=True)
class HandoverConfig(SceneConfig):
    """Settings of a handover scene.

    Attributes:
        hand: the human's behaviour.
        handover_x, handover_y, handover_z: ranges of the object's handover position [m].
        start_x, start_y, start_z: ranges of its start position [m].
        hold_s: how long it must stay held after the release [s].
        drop_s: time without a two-finger hold after the release that counts as a drop [s].
        drop_height: object height under which it counts as dropped [m].
    """

    hand: HandConfig = field(default_factory=HandConfig)
    handover_x: tuple[float, float] = (0.45, 0.60)
    handover_y: tuple[float, float] = (-0.15, 0.15)
    handover_z: tuple[float, float] = (0.35, 0.55)
    start_x: tuple[float, float] = (1.1, 1.3)
    start_y: tuple[float, float] = (-0.4, 0.4)
    start_z: tuple[float, float] = (0.5, 0.9)
    hold_s: float = 1.0
    drop_s: float = 0.25
    drop_height: float = 0.07

    def __post_init__(self) -> None:
        super().__post_init__()
        for n, v in (
            ("handover_x", self.handover_x),
            ("handover_y", self.handover_y),
            ("handover_z", self.handover_z),
            ("start_x", self.start_x),
            ("start_y", self.start_y),
            ("start_z", self.start_z),
        ):
            check_range(n, v, -3.0, 3.0)
        check_range("(drop_s, hold_s)", (self.drop_s, self.hold_s), 0.01, 10.0)
        check_range("(0, drop_height)", (0.0, self.drop_height), 0.0, 2.0)


class HandoverScene(Scene):
    """Base of the scenes where a human hands the target over (see the module docstring)."""

    config_cls = HandoverConfig
    T_hand_obj: ClassVar[np.ndarray]  # (4, 4) the object in the hand frame
    R_world_obj: ClassVar[np.ndarray]  # (3, 3) the object's orientation while carried
    grip_torquescale: ClassVar[float] = 1.0  # [m] how firmly the hand holds the orientation

    def _extend_hand(self, spec) -> None:
        HumanHand.add_to_spec(spec, self.target, self.T_hand_obj, self.grip_torquescale)

    def _bind(self) -> None:
        self.hand = HumanHand(self.config.hand)
        self.hand.bind(self.model)
        self._obj_qadr = self.model.joint(f"{self.target}_free").qposadr[0]

    @property
    def R_world_hand(self) -> np.ndarray:
        return self.R_world_obj @ self.T_hand_obj[:3, :3].T

    def _sample(self, rng: np.random.Generator) -> None:
        c = self.config
        goal = np.array(
            [rng.uniform(*c.handover_x), rng.uniform(*c.handover_y), rng.uniform(*c.handover_z)]
        )
        start = np.array(
            [rng.uniform(*c.start_x), rng.uniform(*c.start_y), rng.uniform(*c.start_z)]
        )
        off = inv_T(self.T_hand_obj)[:3, 3]  # the hand in the object frame
        off = self.R_world_obj @ off
        self.hand.plan(rng, start + off, goal + off, self.R_world_hand)
        self.goal = goal
        self._lost_since: float | None = None

    def _place(self) -> None:
        self.hand.place(self.data)
        T_obj = make_T(self.R_world_hand, self.hand.p0) @ self.T_hand_obj
        a = self._obj_qadr
        self.data.qpos[a : a + 3] = T_obj[:3, 3]
        self.data.qpos[a + 3 : a + 7] = mat_to_quat(T_obj[:3, :3])

    def _physics_step(self) -> None:
        # The human lets go when the object is held: both pads on it with it between the
        # fingers (shut fingers brushing it with their pads do not hold it).
        self.hand.update(self.time, self.data, self.holding())

    def _released_and_held(self) -> tuple | None:
        """The default rule; returns a verdict, None while undecided, or ``"held"`` once the
        object has been held ``hold_s`` since the release."""
        t, h = self.time, self.hand
        self._info = {"hand_phase": h.phase.value, "t_release": h.t_release}
        if h.phase == HandPhase.WITHDRAW and h.withdrawn_by(t) >= WITHDRAWN_MISS:
            return False, "missed"
        if h.phase != HandPhase.RELEASED:
            return None
        if self.target_pose()[2, 3] < self.config.drop_height:
            return False, "dropped"
        if self.holding():
            self._lost_since = None
        elif self._lost_since is None:
            self._lost_since = t
        if self._lost_since is not None and t - self._lost_since >= self.config.drop_s:
            return False, "dropped"
        if t - h.t_release >= self.config.hold_s and self._lost_since is None:
            return True, None, h.t_release
        return None

    def _score(self) -> tuple | None:
        return self._released_and_held()
