"""The one policy interface every inference mode drives.

A policy maps what the mode gives it to a chunk of tcp poses and gripper widths::

    PolicyInput                                        ActionChunk
      obs: ObservationWindow  (T frames, t_obs = newest)    T_odom_tcp     (N, 4, 4)
      t_anchor, anchor pose / width (the mode's anchor)  ─▶ gripper_width  (N,) [m]
      future: FutureObservation | None  (f2f, oracle)       a_k is the target at
      guidance: Guidance | None         (rtc)               t_anchor + k·δt
      T_odom_world  (the odom of the observation)

The runtime stamps the chunk on the robot clock (``t_k = t_obs + (k + offset)·δt``, see
:mod:`legs_f2f.runtime.action_queue`); the policy never sees the clock it will run on, only
``t_anchor``, the time it is asked to plan from.

Anchors per mode (H = ceil(Δ/δt)):

    sync, naive_async, mf_umi, rtc   t_anchor = t_obs        anchor = robot state in o(t)
    vlash, f2f, oracle               t_anchor = t_obs + H·δt anchor = s(t+H) from the queue
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from legs_f2f.runtime.obs_buffer import ObservationWindow
from policy.obs_schema import BY_KEY
from wbc.se3 import so3_log


class PolicyOutputError(ValueError):
    """A policy returned something that is not a valid chunk."""


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, kw_only=True)
class ActionChunk:
    """A policy's output, unstamped.

    Attributes:
        T_odom_tcp: (N, 4, 4) target tcp poses in odom; a_k is for t_anchor + k·δt.
        gripper_width: (N,) target widths [m], >= 0.
    """

    T_odom_tcp: np.ndarray
    gripper_width: np.ndarray

    def __post_init__(self) -> None:
        tf, g = _ro(self.T_odom_tcp), _ro(self.gripper_width)
        n = g.shape[0] if g.ndim == 1 else -1
        if n < 1 or tf.shape != (n, 4, 4):
            raise PolicyOutputError(
                f"chunk must be T_odom_tcp (N, 4, 4) and gripper_width (N,) "
                f"with N >= 1, got {tf.shape} and {g.shape}"
            )
        if not (np.all(np.isfinite(tf)) and np.all(np.isfinite(g))):
            raise PolicyOutputError("chunk has non-finite values")
        if np.any(g < 0.0):
            raise PolicyOutputError(f"gripper widths must be >= 0, min is {g.min():.4g}")
        object.__setattr__(self, "T_odom_tcp", tf)
        object.__setattr__(self, "gripper_width", g)

    def __len__(self) -> int:
        return int(self.gripper_width.shape[0])


@dataclass(frozen=True, kw_only=True)
class FutureObservation:
    """ô(t+H): what the future-observation provider says the world will look like at ``t``.

    Attributes:
        t: the future time t_obs + H·δt [s].
        source: ``"predicted"`` (a provider's guess) or ``"true"`` (the oracle).
        image: (H, W, 3) uint8 future image (F2F paints flow on o(t)), or None.
        objects: privileged, name -> (4, 4) object pose in odom at ``t``.
        object_vel: privileged, name -> (6,) velocity [m/s, rad/s] in odom at ``t``.
        privileged: other privileged state at ``t`` (only the oracle knows it).
        keypoints: (K, 2) predicted keypoints (x, y) at t_obs [px of ``image``], or None.
        flow: (K, 2) their predicted displacement to ``t`` [px], or None.
        flow_valid: (K,) bool which predicted vectors are valid, or None.
        mask_timestamps: (M,) capture times [s] of every wrist frame of the episode up to
            ``t`` (the first at 0, the last at ``t``), increasing; the oracle's, when the
            runtime renders images, else None.
        object_masks: (M, H, W) bool the target object (the robot hidden) in each of those
            frames: what the dataset's flow labels are computed from
            (:func:`policy.flow_labels.label_episode`), so the oracle can label the true flow
            j → j+H of its frames exactly as the demonstrations were labelled.
    """

    t: float
    source: str
    image: np.ndarray | None = None
    objects: Mapping[str, np.ndarray] = field(default_factory=dict)
    object_vel: Mapping[str, np.ndarray] = field(default_factory=dict)
    privileged: Mapping[str, object] = field(default_factory=dict)
    keypoints: np.ndarray | None = None
    flow: np.ndarray | None = None
    flow_valid: np.ndarray | None = None
    mask_timestamps: np.ndarray | None = None
    object_masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.source not in ("predicted", "true"):
            raise ValueError(f"source must be 'predicted' or 'true', got {self.source!r}")
        if (self.mask_timestamps is None) != (self.object_masks is None):
            raise ValueError("mask_timestamps and object_masks come together, or neither")
        if self.object_masks is not None:
            ts = np.asarray(self.mask_timestamps, dtype=np.float64)
            m = np.asarray(self.object_masks, dtype=bool)
            if ts.ndim != 1 or m.ndim != 3 or len(ts) != len(m) or len(ts) < 1:
                raise ValueError(
                    f"object_masks must be (M >= 1, H, W) with mask_timestamps (M,), got "
                    f"{m.shape} and {ts.shape}"
                )
            if np.any(np.diff(ts) <= 0):
                raise ValueError("mask_timestamps must increase")
            object.__setattr__(self, "mask_timestamps", ts)
            object.__setattr__(self, "object_masks", m)


@dataclass(frozen=True, kw_only=True)
class Guidance:
    """RTC guidance: the running chunk at the new chunk's stamps, with soft prefix weights.

    Attributes:
        T_odom_tcp: (N, 4, 4) the queued (running) targets at t_anchor + k·δt.
        gripper_width: (N,) [m].
        weights: (N,) in [0, 1]; 1 freezes the action to the running chunk, 0 leaves it free.
    """

    T_odom_tcp: np.ndarray
    gripper_width: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True, kw_only=True)
class PolicyInput:
    """Everything a policy may read for one inference.

    Attributes:
        mode: the inference mode's name.
        obs: the observation window (t_obs = ``obs.t``).
        dt: action interval δt [s].
        horizon: H, the latency in action steps.
        chunk_len: N, the number of actions wanted.
        t_anchor: the time action 0 is for [s].
        anchor_T_odom_tcp: (4, 4) tcp pose the chunk starts from.
        anchor_gripper_width: width the chunk starts from [m].
        future: ô(t+H) for ``f2f`` and ``oracle``, else None.
        guidance: for ``rtc``, else None.
        T_odom_world: (4, 4) where the odom the observation is expressed in puts the world:
            the robot's odom at the capture time t_obs (the oracle's: t_anchor, when its true
            observation is taken). Identity where odom is the world (floating gripper, UR5e);
            on the Go2 it drifts. Privileged (the true drift): only the privileged planners
            read it, to map the world-frame expert through the same odom as the frame.
    """

    mode: str
    obs: ObservationWindow
    dt: float
    horizon: int
    chunk_len: int
    t_anchor: float
    anchor_T_odom_tcp: np.ndarray
    anchor_gripper_width: float
    future: FutureObservation | None = None
    guidance: Guidance | None = None
    T_odom_world: np.ndarray = field(default_factory=lambda: np.eye(4))


def store_observation(window: ObservationWindow) -> dict[str, np.ndarray]:
    """The window under the demonstration store's keys (:data:`policy.obs_schema.
    POLICY_OBSERVATION`), with the store's dtypes: what a learned policy reads at inference
    is what it read in training.

    Returns:
        ``robot0_eef_pos`` (T, 3) float32 [m, odom], ``robot0_eef_rot_axis_angle`` (T, 3)
        float32 [rad, odom], ``robot0_gripper_width`` (T, 1) float32 [m], ``timestamp`` (T,)
        float64 [s] and, when the window has images, ``camera0_rgb`` (T, H, W, 3) uint8.
    """
    T = window.T_odom_tcp
    out = {
        "robot0_eef_pos": T[:, :3, 3],
        "robot0_eef_rot_axis_angle": np.stack([so3_log(R) for R in T[:, :3, :3]]),
        "robot0_gripper_width": window.gripper_width[:, None],
        "timestamp": window.timestamps,
    }
    if window.images is not None:
        out["camera0_rgb"] = window.images
    return {k: np.ascontiguousarray(v, dtype=BY_KEY[k].dtype) for k, v in out.items()}


@runtime_checkable
class Policy(Protocol):
    """A chunking policy (learned, or a privileged planner)."""

    def reset(self, seed: int) -> None:
        """Start an episode (clear internal state; any randomness from ``seed``)."""

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        """Plan ``inp.chunk_len`` actions from ``inp.t_anchor`` on."""


@runtime_checkable
class FutureObservationProvider(Protocol):
    """Turns the frame history into ô(t+H) (the Flow2Future module fills this in)."""

    n_frames: int
    """Frames of history it wants (the paper's T_pred = 6)."""

    def __call__(self, window: ObservationWindow, t_future: float) -> FutureObservation:
        """Predict the observation at ``t_future`` from ``window``."""
