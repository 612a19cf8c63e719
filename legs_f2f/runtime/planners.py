"""Privileged planners: each scene's scripted expert, seeing only what the mode gives it.

The expert normally reads the live simulation. Here it reads a *view* built from the
policy input, so its only handicap is latency::

    variant        mode(s)                         object state it plans from     tcp / time
    stale          sync, naive_async, mf_umi, rtc  true state at t_obs            o(t), t_obs
    future_state   vlash                           true state at t_obs            s(t+H), t+H
    extrapolated   f2f                             constant velocity from the     s(t+H), t+H
                                                   pose history -> t+H
    oracle         oracle                          true state at t+H              s(t+H), t+H

The expert believes what it sees is current: that is the failure the paper describes (a
policy trained without latency takes o(t) for the present). Its plan starts from the anchor
pose (measured in o(t), or s(t+H) from the running chunk), not from its own last plan, and
the other privileged signal it reads (the human hand's phase) is as old as the observation
(the oracle's is true at t+H); so is "holding"; a platform's velocity is the target's
velocity as observed, never the scene's plan of it. A view raises on anything else an
expert tries to read, so nothing from "now" leaks in.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import SimpleNamespace

import numpy as np

from legs_f2f.experts import ExpertConfig, ExpertPolicy, make_expert
from legs_f2f.runtime.future_providers import ConstantVelocityProvider
from legs_f2f.runtime.policy_interface import ActionChunk, FutureObservationProvider, PolicyInput
from legs_f2f.runtime.rtc import apply_guidance
from legs_f2f.scenes.base import Scene

VARIANTS = ("stale", "future_state", "extrapolated", "oracle")
VARIANT_OF_MODE = {
    "sync": "stale",
    "naive_async": "stale",
    "mf_umi": "stale",
    "rtc": "stale",
    "vlash": "future_state",
    "f2f": "extrapolated",
    "oracle": "oracle",
}


class PlannerError(ValueError):
    """Unknown variant, or a policy input the variant cannot use."""


class _SceneView:
    """What an expert may read of the world: a snapshot, in world coordinates."""

    def __init__(
        self,
        scene: Scene,
        t: float,
        T_world_target: np.ndarray,
        v_world_target: np.ndarray,
        T_world_tcp: np.ndarray,
        privileged: Mapping[str, object],
    ) -> None:
        self.name = scene.name
        self.robot = scene.robot
        self.target = scene.target
        self.time = t
        self._T = T_world_target
        self._v = v_world_target
        self._tcp = T_world_tcp
        self.config = scene.config  # static settings, known before the episode
        self._holding = bool(privileged.get("holding", False))
        if "hand_phase" in privileged:
            self.hand = SimpleNamespace(phase=privileged["hand_phase"])
        if hasattr(scene, "platform_velocity"):
            # the platform's velocity as seen (the target rides on it), not its future plan
            vy = float(v_world_target[1])
            self.platform_velocity = lambda t: vy  # noqa: ARG005

    def target_pose(self) -> np.ndarray:
        return self._T.copy()

    def target_velocity(self) -> np.ndarray:
        return self._v.copy()

    def tcp_pose(self) -> np.ndarray:
        return self._tcp.copy()

    def holding(self) -> bool:
        """Both finger pads on the target, as observed."""
        return self._holding

    def __getattr__(self, name: str) -> object:
        raise AttributeError(
            f"the privileged planner's view has no {name!r}: an expert may read only the "
            "target's pose and velocity, the tcp pose, holding, the hand phase, the platform "
            "velocity (as observed), the scene config and the time"
        )


class PrivilegedPlanner:
    """A scene's expert as a :class:`~legs_f2f.runtime.policy_interface.Policy`.

    Args:
        scene: the scene (the runner resets it before :meth:`reset`).
        variant: one of :data:`VARIANTS`.
        expert: the expert (default: the scene's, with ``period_s = dt`` and ``horizon``).
        dt: action interval [s].
        horizon: actions per chunk.

    Raises:
        PlannerError: for an unknown variant.
    """

    def __init__(
        self,
        scene: Scene,
        variant: str,
        expert: ExpertPolicy | None = None,
        dt: float = 0.1,
        horizon: int = 16,
    ) -> None:
        if variant not in VARIANTS:
            raise PlannerError(f"unknown planner variant {variant!r}; valid: {', '.join(VARIANTS)}")
        self.scene = scene
        self.variant = variant
        self.expert = expert or make_expert(scene.name, ExpertConfig(period_s=dt, horizon=horizon))
        self._T_odom_world = np.eye(4)

    def reset(self, seed: int) -> None:  # noqa: ARG002 - the expert is deterministic
        self.expert.reset(self.scene, self._T_odom_world)

    def set_odom(self, T_odom_world: np.ndarray) -> None:
        """Where odom puts the world (identity for the floating gripper)."""
        self._T_odom_world = np.asarray(T_odom_world, dtype=float)

    def _view(self, inp: PolicyInput) -> _SceneView:
        w, name = inp.obs, self.scene.target
        T_wo = np.linalg.inv(self._T_odom_world)
        if self.variant in ("stale", "future_state"):
            T, v = w.objects[name][-1], w.object_vel[name][-1]
            privileged = w.privileged
        else:
            f = inp.future
            if f is None or name not in f.objects:
                raise PlannerError(
                    f"variant {self.variant!r} needs a future observation of "
                    f"{name!r} (mode {inp.mode!r} gave none)"
                )
            want = "true" if self.variant == "oracle" else "predicted"
            if f.source != want:
                raise PlannerError(
                    f"variant {self.variant!r} expects a {want} future, got {f.source}"
                )
            T, v = f.objects[name], f.object_vel[name]
            privileged = f.privileged if self.variant == "oracle" else w.privileged
        if self.variant == "stale" and inp.t_anchor != w.t:
            raise PlannerError(
                f"variant 'stale' plans from t_obs; mode {inp.mode!r} anchors "
                "later (use future_state)"
            )
        R = T_wo[:3, :3]
        v_world = np.concatenate([R @ v[:3], R @ v[3:]])
        return _SceneView(
            self.scene, inp.t_anchor, T_wo @ T, v_world, T_wo @ inp.anchor_T_odom_tcp, privileged
        )

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        view = self._view(inp)
        ex = self.expert
        real = ex.scene
        ex.scene = view
        ex._last = None  # plan from the anchor the mode gives, not from the last own plan
        try:
            chunk = ex.act(inp.t_anchor)
        finally:
            ex.scene = real
        n = inp.chunk_len
        out = ActionChunk(T_odom_tcp=chunk.T_odom_tcp[:n], gripper_width=chunk.gripper_width[:n])
        return apply_guidance(out, inp.guidance)


def make_provider(mode: str) -> FutureObservationProvider | None:
    """The state-space future provider the privileged planners use for ``f2f``."""
    return ConstantVelocityProvider() if mode == "f2f" else None


def make_planner(scene: Scene, mode: str, dt: float = 0.1, horizon: int = 16) -> PrivilegedPlanner:
    """The privileged planner variant that mode ``mode`` gives its inputs to."""
    if mode not in VARIANT_OF_MODE:
        raise PlannerError(f"unknown mode {mode!r}; valid: {', '.join(VARIANT_OF_MODE)}")
    return PrivilegedPlanner(scene, VARIANT_OF_MODE[mode], dt=dt, horizon=horizon)
