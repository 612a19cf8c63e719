"""The inference modes of the paper, as what each gives the policy and does with its chunk.

Timing of one chunk in each mode (H = ceil(Δ/δt) = 4 at the paper's latency)::

    sync         obs ─Δ─▶ (robot holds) ▶ a_0 a_1 … a_{n_action_steps-1}, stamped from resume
    naive_async  obs(t) ─Δ─▶ a_0…a_3 stale, dropped │ a_4 a_5 … (stamps t + k·δt)
    mf_umi       as naive_async with a longer frame history (6 frames)
    rtc          as naive_async; a_0…a_{overlap-1} guided towards the running chunk
    vlash        anchor s(t+H) from the running chunk, image o(t): a_0 is for t+H
    f2f          as vlash, plus ô(t+H) from the future-observation provider
    oracle       as f2f, with the true o(t+H)

Only the naive modes (naive_async, mf_umi) aggregate overlapping actions (LeRobot's
``latest`` / ``weighted``); the future-aware modes replace (F2F: "no discarding, no
blending"), and RTC's continuity comes from its guidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legs_f2f.runtime.action_queue import AGGREGATIONS, LEROBOT_WEIGHT_NEW, ActionQueue, stamp
from legs_f2f.runtime.latency import LatencyModel
from legs_f2f.runtime.obs_buffer import ObservationWindow
from legs_f2f.runtime.policy_interface import (
    FutureObservation,
    FutureObservationProvider,
    Guidance,
    PolicyInput,
)
from legs_f2f.runtime.rtc import soft_prefix_weights

MODES = ("sync", "naive_async", "vlash", "rtc", "mf_umi", "f2f", "oracle")
NAIVE_MODES = ("naive_async", "mf_umi")
FUTURE_STATE_MODES = ("vlash", "f2f", "oracle")
DEFAULT_OBS_STEPS = 2  # UMI's T_obs
MF_UMI_OBS_STEPS = 6  # the paper's multi-frame baseline uses the same history as T_pred


class ModeError(ValueError):
    """Unknown mode or inconsistent mode settings."""


def _pos_int(v: object, name: str, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
        raise ModeError(f"ModeConfig.{name} must be an int >= {lo}, got {v!r}")
    return int(v)


@dataclass(frozen=True, kw_only=True)
class ModeConfig:
    """One inference mode and its settings.

    Attributes:
        name: one of :data:`MODES`.
        dt: action interval δt [s] (10 Hz in the paper).
        chunk_len: N, actions per chunk.
        n_action_steps: ``sync``: actions executed before the next observation.
        replan_steps: async modes: least action steps between two observations used.
        n_obs_steps: frames in the observation window (None: 6 for mf_umi, else 2).
        aggregation: for the naive modes, one of :data:`AGGREGATIONS`; others use ``latest``.
        weight_new: weight of the new action in ``weighted`` aggregation.
        plan_horizon: the H the mode plans with, whatever the latency is (None: the latency's
            nominal H). A policy trained for one latency deployed at another: its anchor
            s(t+H) and its actions' stamps keep the trained H, while the chunk takes effect
            after the true delay (actions stamped in the past are dropped, a gap is filled by
            the running chunk).
    """

    name: str
    dt: float = 0.1
    chunk_len: int = 16
    n_action_steps: int = 8
    replan_steps: int = 1
    n_obs_steps: int | None = None
    aggregation: str = "latest"
    weight_new: float = LEROBOT_WEIGHT_NEW
    plan_horizon: int | None = None

    def __post_init__(self) -> None:
        if self.name not in MODES:
            raise ModeError(f"unknown mode {self.name!r}; valid modes: {', '.join(MODES)}")
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ModeError(f"ModeConfig.dt must be finite and > 0 s, got {self.dt!r}")
        _pos_int(self.chunk_len, "chunk_len")
        _pos_int(self.n_action_steps, "n_action_steps")
        _pos_int(self.replan_steps, "replan_steps")
        if self.plan_horizon is not None and (
            isinstance(self.plan_horizon, bool)
            or not isinstance(self.plan_horizon, int)
            or self.plan_horizon < 0
        ):
            raise ModeError(
                f"ModeConfig.plan_horizon must be an int >= 0 or None, got {self.plan_horizon!r}"
            )
        if self.n_action_steps > self.chunk_len:
            raise ModeError(
                f"n_action_steps ({self.n_action_steps}) exceeds chunk_len ({self.chunk_len})"
            )
        if self.n_obs_steps is None:
            n = MF_UMI_OBS_STEPS if self.name == "mf_umi" else DEFAULT_OBS_STEPS
            object.__setattr__(self, "n_obs_steps", n)
        _pos_int(self.n_obs_steps, "n_obs_steps")
        if self.aggregation not in AGGREGATIONS:
            raise ModeError(
                f"unknown aggregation {self.aggregation!r}; valid: {', '.join(AGGREGATIONS)}"
            )
        if self.aggregation != "latest" and self.name not in NAIVE_MODES:
            raise ModeError(
                f"aggregation {self.aggregation!r} is for the naive modes "
                f"({', '.join(NAIVE_MODES)}), not {self.name!r}"
            )
        if not (isinstance(self.weight_new, int | float) and 0.0 <= self.weight_new <= 1.0):
            raise ModeError(f"ModeConfig.weight_new must be in [0, 1], got {self.weight_new!r}")

    @property
    def blocking(self) -> bool:
        """True for ``sync``: the robot holds still while inference runs."""
        return self.name == "sync"

    @property
    def future_state(self) -> bool:
        """Conditioned on s(t+H) and outputs actions from t+H on."""
        return self.name in FUTURE_STATE_MODES

    @property
    def needs_future_obs(self) -> bool:
        return self.name in ("f2f", "oracle")


class Mode:
    """The mode logic: builds a :class:`PolicyInput` and stamps the resulting chunk.

    Args:
        config: the mode.
        latency: the latency model (its nominal H is what the mode plans with).
        provider: the future-observation provider, required for ``f2f``.

    Raises:
        ModeError: ``f2f`` without a provider, or a chunk too short for the latency
            (the async modes need ``chunk_len > H``).
    """

    def __init__(
        self,
        config: ModeConfig,
        latency: LatencyModel,
        provider: FutureObservationProvider | None = None,
    ) -> None:
        self.config = config
        self.latency = latency
        #: the H of the latency (what a chunk's delay really is, nominally)
        self.H_latency = latency.horizon(config.dt)
        #: the H the mode plans with (``plan_horizon``, else the latency's)
        self.H = self.H_latency if config.plan_horizon is None else config.plan_horizon
        if config.name == "f2f" and provider is None:
            raise ModeError("mode 'f2f' needs a future-observation provider")
        self.provider = provider
        if not config.blocking and not config.future_state and config.chunk_len <= self.H:
            raise ModeError(
                f"mode {config.name!r}: chunk_len {config.chunk_len} <= H = {self.H}; "
                "every action would be stale"
            )

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def offset(self) -> int:
        """Steps from t_obs to action 0: H for the future-state modes, else 0."""
        return self.H if self.config.future_state else 0

    @property
    def n_obs_steps(self) -> int:
        """Frames to ask of the observation buffer (the provider may want more)."""
        n = int(self.config.n_obs_steps)
        if self.config.needs_future_obs and self.provider is not None:
            n = max(n, int(self.provider.n_frames))
        return n

    def t_anchor(self, t_obs: float) -> float:
        """The time action 0 is planned for [s]."""
        return t_obs + self.offset * self.config.dt

    def build_input(
        self,
        window: ObservationWindow,
        queue: ActionQueue,
        true_future: FutureObservation | None = None,
        T_odom_world: np.ndarray | None = None,
    ) -> PolicyInput:
        """What the policy sees for an observation window.

        Args:
            window: the delivered window (t_obs = ``window.t``).
            queue: the running actions (for s(t+H) and RTC guidance).
            true_future: the true o(t+H), required for ``oracle``.
            T_odom_world: (4, 4) the odom the observation is expressed in (that of its
                capture time; the oracle's: t_obs + H·δt), default identity.
        """
        c = self.config
        t_anchor = self.t_anchor(window.t)
        anchor_T = window.T_odom_tcp[-1]
        anchor_g = float(window.gripper_width[-1])
        if c.future_state:
            s = queue.state_at(t_anchor)
            if s is not None:
                anchor_T, anchor_g = s
        future = None
        if c.name == "f2f":
            future = self.provider(window, t_anchor)
        elif c.name == "oracle":
            if true_future is None:
                raise ModeError("mode 'oracle' needs the true future observation")
            future = true_future
        guidance = None
        if c.name == "rtc":
            ts = stamp(window.t, c.chunk_len, c.dt, 0.0)
            got = queue.actions_at(ts)
            if got is not None:
                tf, g, inside = got
                w = soft_prefix_weights(c.chunk_len, self.H, int(inside.sum()))
                guidance = Guidance(T_odom_tcp=tf, gripper_width=g, weights=w)
        return PolicyInput(
            mode=c.name,
            obs=window,
            dt=c.dt,
            horizon=self.H,
            chunk_len=c.chunk_len,
            t_anchor=t_anchor,
            anchor_T_odom_tcp=np.array(anchor_T),
            anchor_gripper_width=anchor_g,
            future=future,
            guidance=guidance,
            T_odom_world=np.eye(4) if T_odom_world is None else np.array(T_odom_world, float),
        )

    def stamps(self, t_obs: float, n: int, t_resume: float | None = None) -> np.ndarray:
        """Robot-clock stamps of an n-action chunk: ``t_obs + (k + offset)·δt``; for ``sync``
        ``t_resume + k·δt`` (the robot was held, so the chunk starts when it resumes), cut to
        ``n_action_steps``."""
        if self.config.blocking:
            if t_resume is None:
                raise ModeError("sync stamps need the resume time")
            return stamp(t_resume, min(n, self.config.n_action_steps), self.config.dt, 0.0)
        return stamp(t_obs, n, self.config.dt, self.offset)

    def make_queue(self) -> ActionQueue:
        return ActionQueue(
            aggregation=self.config.aggregation, weight_new=self.config.weight_new, match_tol=1e-6
        )
