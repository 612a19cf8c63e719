"""Privileged planners: each scene's scripted expert, seeing only what the mode gives it.

The expert normally reads the live simulation. Here it reads a *view* built from the
policy input, so its only handicap is latency. One image o(t) shows where the object is,
not how it moves, so a variant knows a velocity only where its mode has a frame history to
estimate it from (or, for the oracle, the truth)::

    variant        mode(s)                  object pose      object velocity       tcp / time
    stale          sync, naive_async, rtc   o(t)             0 (at rest)           o(t), t_obs
    multi_frame    mf_umi                   o(t)             least squares over    o(t), t_obs
                                                             the window's frames
    future_state   vlash                    o(t)             0 (at rest)           s(t+H), t+H
    extrapolated   f2f                      CV-predicted     least squares over    s(t+H), t+H
                                            at t+H           the window's frames
    oracle         oracle                   true at t+H      true at t+H           s(t+H), t+H

The velocity estimator is :meth:`ConstantVelocityProvider.velocity` (least-squares slope
over its ``n_fit`` newest distinct frames) for both multi_frame and extrapolated; the
multi-frame baseline anchors it at t_obs (velocity-aware, but stale in pose and robot
state), F2F extrapolates it to t+H. The frames' true instantaneous velocity is never read
(except by the oracle, from the true future).

The expert believes what it sees is current: that is the failure the paper describes (a
policy trained without latency takes o(t) for the present; without a velocity the expert
takes the object to be at rest where it was seen, so naive async grasps where the object
was). Its plan starts from the anchor pose (measured in o(t), or s(t+H) from the running
chunk), not from its own last plan, and the other privileged signal it reads (the human
hand's phase) is as old as the observation (the oracle's is true at t+H); so is "holding";
a platform's velocity is the target's velocity as the view has it, never the scene's plan
of it. A view raises on anything else an expert tries to read, so nothing from "now" leaks
in.

The expert is started on the first view of the episode (``expert.reset(view)``) and then
asked ``expert.plan(view, t_anchor, anchor)`` at every inference: it never holds the live
scene, and nothing of its own is overwritten.

Odom: :attr:`PolicyInput.T_odom_world` is the odom the robot believed in when the
observation was captured (``T_odom_world`` at t_obs; the oracle's at t+H, when its true
observation is taken); the view maps the observation from that odom to the world for the
expert and the plan is mapped back with the same transform, so a plan and the frame it came
from share one odom.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import SimpleNamespace

import numpy as np

from legs_f2f.experts import ExpertConfig, ExpertPolicy, make_expert
from legs_f2f.runtime.future_providers import ConstantVelocityProvider
from legs_f2f.runtime.policy_interface import ActionChunk, FutureObservationProvider, PolicyInput
from legs_f2f.runtime.rtc import apply_guidance
from legs_f2f.scenes import SCENES
from legs_f2f.scenes.base import Scene, SceneConfig

VARIANTS = ("stale", "multi_frame", "future_state", "extrapolated", "oracle")
VARIANT_OF_MODE = {
    "sync": "stale",
    "naive_async": "stale",
    "mf_umi": "multi_frame",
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
        scene: str,
        config: SceneConfig,
        t: float,
        T_world_target: np.ndarray,
        v_world_target: np.ndarray,
        T_world_tcp: np.ndarray,
        privileged: Mapping[str, object],
    ) -> None:
        self.name = scene
        self.target = SCENES[scene].target
        self.time = t
        self._T = T_world_target
        self._v = v_world_target
        self._tcp = T_world_tcp
        self.config = config  # static settings, known before the episode
        self._holding = bool(privileged.get("holding", False))
        if "hand_phase" in privileged:
            self.hand = SimpleNamespace(phase=privileged["hand_phase"])

    def target_pose(self) -> np.ndarray:
        return self._T.copy()

    def target_velocity(self) -> np.ndarray:
        return self._v.copy()

    def tcp_pose(self) -> np.ndarray:
        return self._tcp.copy()

    def holding(self) -> bool:
        """Both finger pads on the target, as observed."""
        return self._holding

    def tcp_start(self) -> np.ndarray:
        """(4, 4) the scene's start / look pose: static scene knowledge, like the config."""
        return SCENES[self.name].tcp_start()

    def platform_velocity(self, t: float) -> float:  # noqa: ARG002 - seen now, not planned
        """The y velocity of what the target rides on, as seen: the target's [m/s]."""
        return float(self._v[1])

    def __getattr__(self, name: str) -> object:
        raise AttributeError(
            f"the privileged planner's view has no {name!r}: an expert may read only the "
            "target's pose and velocity, the tcp pose, holding, the hand phase, the platform "
            "velocity (as observed), the scene's start pose, the scene config and the time"
        )


class PrivilegedPlanner:
    """A scene's expert as a :class:`~legs_f2f.runtime.policy_interface.Policy`.

    Args:
        scene: the scene's name.
        variant: one of :data:`VARIANTS`.
        expert: the expert (default: the scene's, with ``period_s = dt`` and ``horizon``).
        dt: action interval [s].
        horizon: actions per chunk.
        scene_config: the scene's static settings the expert may read (default: the scene's
            default config).

    Raises:
        PlannerError: for an unknown scene or variant.
    """

    def __init__(
        self,
        scene: str,
        variant: str,
        expert: ExpertPolicy | None = None,
        dt: float = 0.1,
        horizon: int = 16,
        scene_config: SceneConfig | None = None,
    ) -> None:
        if scene not in SCENES:
            raise PlannerError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES)}")
        if variant not in VARIANTS:
            raise PlannerError(f"unknown planner variant {variant!r}; valid: {', '.join(VARIANTS)}")
        self.scene = scene
        self.scene_config = SCENES[scene].config_cls() if scene_config is None else scene_config
        self.variant = variant
        self.expert = expert or make_expert(scene, ExpertConfig(period_s=dt, horizon=horizon))
        self._estimator = ConstantVelocityProvider()  # multi_frame: the same estimator as f2f
        self._started = False

    def reset(self, seed: int) -> None:  # noqa: ARG002 - the expert is deterministic
        """Start an episode: the expert starts on the first view it is given."""
        self._started = False

    def _view(self, inp: PolicyInput) -> _SceneView:
        w, name = inp.obs, SCENES[self.scene].target
        T_wo = np.linalg.inv(inp.T_odom_world)
        if self.variant in ("stale", "multi_frame", "future_state"):
            if name not in w.objects:
                raise PlannerError(f"the observation window has no pose of {name!r}")
            T = w.objects[name][-1]  # o(t): the pose in the newest frame
            v = np.zeros(6)  # one image shows no motion: at rest where it was seen
            if self.variant == "multi_frame":  # velocity from the frame history only
                v = self._estimator.velocity(w.timestamps, w.objects[name])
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
        if self.variant in ("stale", "multi_frame") and inp.t_anchor != w.t:
            raise PlannerError(
                f"variant {self.variant!r} plans from t_obs; mode {inp.mode!r} anchors "
                "later (use future_state)"
            )
        R = T_wo[:3, :3]
        v_world = np.concatenate([R @ v[:3], R @ v[3:]])
        return _SceneView(
            self.scene,
            self.scene_config,
            inp.t_anchor,
            T_wo @ T,
            v_world,
            T_wo @ inp.anchor_T_odom_tcp,
            privileged,
        )

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        view = self._view(inp)
        if not self._started:
            self.expert.reset(view)
            self._started = True
        _, T_world, width = self.expert.plan(view, inp.t_anchor, view.tcp_pose())
        n = inp.chunk_len
        out = ActionChunk(T_odom_tcp=(inp.T_odom_world @ T_world)[:n], gripper_width=width[:n])
        return apply_guidance(out, inp.guidance)


def make_provider(mode: str) -> FutureObservationProvider | None:
    """The state-space future provider the privileged planners use for ``f2f``."""
    return ConstantVelocityProvider() if mode == "f2f" else None


def make_planner(
    scene: str | Scene, mode: str, dt: float = 0.1, horizon: int = 16
) -> PrivilegedPlanner:
    """The privileged planner variant that mode ``mode`` gives its inputs to.

    Args:
        scene: the scene's name, or a scene (its name and static config are used).
        mode: an inference mode.
        dt: action interval [s].
        horizon: actions per chunk.
    """
    if mode not in VARIANT_OF_MODE:
        raise PlannerError(f"unknown mode {mode!r}; valid: {', '.join(VARIANT_OF_MODE)}")
    if isinstance(scene, Scene):
        return PrivilegedPlanner(
            scene.name, VARIANT_OF_MODE[mode], dt=dt, horizon=horizon, scene_config=scene.config
        )
    return PrivilegedPlanner(scene, VARIANT_OF_MODE[mode], dt=dt, horizon=horizon)
