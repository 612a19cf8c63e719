"""Turns one episode's per-step observations into the arrays of a replay-buffer episode.

Per step (N steps, H×W images, K keypoints), in UMI's names and ours:

    camera0_rgb                (N, H, W, 3) uint8   wrist camera
    camera0_rgb_nogripper      (N, H, W, 3) uint8   the same instant, robot hidden
    object_mask                (N, H, W)    bool    target object, robot hidden
    gripper_mask               (N, H, W)    bool    robot pixels of camera0_rgb
    robot0_eef_pos             (N, 3)       float32 TCP position [m]
    robot0_eef_rot_axis_angle  (N, 3)       float32 TCP rotation as a rotation vector [rad]
    robot0_gripper_width       (N, 1)       float32 measured finger opening [m]
    action_gripper_width       (N, 1)       float32 width the expert commanded at the step's
                                                    instant (its chunk's target at t, not the
                                                    measured opening) [m]
    robot0_demo_start_pose     (N, 6)       float32 first pose of the episode (pos, rotvec)
    robot0_demo_end_pose       (N, 6)       float32 last pose of the episode (pos, rotvec)
    timestamp                  (N,)         float64 robot clock [s]
    object_pose                (N, 7)       float64 target object pos [m] + quat wxyz
    flow_keypoints             (N, K, 2)    float32 [px] (x, y) (policy.flow_labels)
    flow                       (N, K, 2)    float32 [px] keypoint displacement to t + H
    flow_valid                 (N, K)       bool
    flow_tracked               (N, K)       bool    keypoint measured at t
    expert_chunk               (N, L, 10)   float32 only in relabelled (DAgger) episodes: the
                                                    expert's plan from the step's measured
                                                    pose (position, rot6d, width)
    expert_future              (N, H+1+L, 10) float32 only in DAgger episodes of a future-
                                                    anchored learner: the running command to
                                                    t+H, then the expert's plan from its
                                                    s(t+H) (legs_f2f.data.dagger)

The keys, shapes, dtypes and frames are declared in :mod:`policy.obs_schema` (``STORE``); an
array not declared there is refused. Poses are in the frame the scene gives them in (world
for the floating gripper, where odom and world coincide). Flow labels come from
``object_mask`` and are computed when the episode is finished, before it is stored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from legs_f2f.data.frames import CameraFrame
from policy.flow_labels import FlowLabelConfig, label_episode
from policy.obs_schema import STORE_KEYS
from wbc.se3 import mat_to_quat, so3_log


class RecorderError(ValueError):
    """An observation that does not fit the episode."""


@dataclass(frozen=True, kw_only=True)
class RecorderConfig:
    """How episodes are turned into arrays.

    Attributes:
        flow_horizon: H, steps between a keypoint and its flow label's end (the paper's 4).
        flow: labeller settings.
    """

    flow_horizon: int = 4
    flow: FlowLabelConfig = field(default_factory=FlowLabelConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.flow_horizon, int) or self.flow_horizon < 1:
            raise RecorderError(f"flow_horizon must be an integer >= 1, got {self.flow_horizon}")
        if not isinstance(self.flow, FlowLabelConfig):
            raise RecorderError("flow must be a FlowLabelConfig")


def _pose6(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


class EpisodeRecorder:
    """Collects the steps of one episode; :meth:`finish` returns the episode's arrays.

    Args:
        config: recorder settings (defaults to :class:`RecorderConfig`).
    """

    def __init__(self, config: RecorderConfig | None = None) -> None:
        self.config = config or RecorderConfig()
        self._steps: list[tuple[float, np.ndarray, float, float, CameraFrame, np.ndarray]] = []
        self._labels: list[dict[str, np.ndarray]] = []  # per step: label key -> (L, 10)

    def __len__(self) -> int:
        return len(self._steps)

    def add(
        self,
        *,
        t: float,
        T_tcp: np.ndarray,
        gripper_width: float,
        action_gripper_width: float,
        frame: CameraFrame,
        T_object: np.ndarray,
        expert_chunk: np.ndarray | None = None,
        expert_future: np.ndarray | None = None,
    ) -> None:
        """Record one step.

        Args:
            t: timestamp [s], strictly after the previous step's.
            T_tcp: (4, 4) TCP pose.
            gripper_width: measured finger opening [m].
            action_gripper_width: the width commanded at ``t`` (the target of the chunk being
                executed from ``t``) [m], >= 0.
            frame: the camera frame taken at ``t``.
            T_object: (4, 4) target object pose.
            expert_chunk: (L, 10) the expert's plan from this step (position, rot6d, width),
                for relabelled (DAgger) episodes; every step of an episode has one or none.
            expert_future: (H + 1 + L, 10) the running command to t+H and the expert's plan
                from there (DAgger with a future-anchored learner); every step or none.
        """
        T_tcp, T_object = np.asarray(T_tcp, float), np.asarray(T_object, float)
        if T_tcp.shape != (4, 4) or T_object.shape != (4, 4):
            raise RecorderError(f"poses must be (4, 4), got {T_tcp.shape} and {T_object.shape}")
        if not (
            np.isfinite(T_tcp).all()
            and np.isfinite(T_object).all()
            and np.isfinite(gripper_width)
            and np.isfinite(action_gripper_width)
            and np.isfinite(t)
        ):
            raise RecorderError(f"non-finite observation at t = {t}")
        if action_gripper_width < 0.0:
            raise RecorderError(
                f"action_gripper_width must be >= 0 m, got {action_gripper_width} at t = {t}"
            )
        if self._steps:
            if t <= self._steps[-1][0]:
                raise RecorderError(f"timestamps must increase: {t} after {self._steps[-1][0]}")
            first = self._steps[0][4]
            if frame.rgb.shape != first.rgb.shape:
                raise RecorderError(f"frame size {frame.rgb.shape} != {first.rgb.shape}")
        labels = {}
        for name, x in (("expert_chunk", expert_chunk), ("expert_future", expert_future)):
            if self._steps and (x is None) != (name not in self._labels[0]):
                raise RecorderError(f"every step of an episode has an {name}, or none does")
            if x is None:
                continue
            x = np.asarray(x, dtype=np.float32)
            if x.ndim != 2 or x.shape[1] != 10 or len(x) < 2:
                raise RecorderError(f"{name} must be (L >= 2, 10), got {x.shape}")
            if not np.isfinite(x).all():
                raise RecorderError(f"non-finite {name} at t = {t}")
            if self._labels and x.shape != self._labels[0][name].shape:
                raise RecorderError(
                    f"{name} {x.shape} != the episode's {self._labels[0][name].shape}"
                )
            labels[name] = x
        self._labels.append(labels)
        self._steps.append(
            (float(t), T_tcp, float(gripper_width), float(action_gripper_width), frame, T_object)
        )

    def finish(self) -> dict[str, np.ndarray]:
        """The episode's arrays (see the module docstring); the recorder is then emptied."""
        if not self._steps:
            raise RecorderError("cannot finish an episode with no steps")
        ts, tcps, widths, actions, frames, objs = zip(*self._steps, strict=True)
        labels = self._labels
        self._steps, self._labels = [], []
        n = len(ts)
        pose = np.stack([_pose6(T) for T in tcps]).astype(np.float32)  # (N, 6)
        masks = np.stack([f.object_mask for f in frames])
        lab = label_episode(
            masks,
            self.config.flow_horizon,
            config=self.config.flow,
            rng=np.random.default_rng(self.config.flow.seed),
        )
        out = {
            "camera0_rgb": np.stack([f.rgb for f in frames]),
            "camera0_rgb_nogripper": np.stack([f.rgb_nogripper for f in frames]),
            "object_mask": masks.astype(bool),
            "gripper_mask": np.stack([f.gripper_mask for f in frames]).astype(bool),
            "robot0_eef_pos": pose[:, :3].copy(),
            "robot0_eef_rot_axis_angle": pose[:, 3:].copy(),
            "robot0_gripper_width": np.array(widths, dtype=np.float32)[:, None],
            "action_gripper_width": np.array(actions, dtype=np.float32)[:, None],
            "robot0_demo_start_pose": np.repeat(pose[:1], n, axis=0),
            "robot0_demo_end_pose": np.repeat(pose[-1:], n, axis=0),
            "timestamp": np.array(ts, dtype=np.float64),
            "object_pose": np.stack(
                [np.concatenate([T[:3, 3], mat_to_quat(T[:3, :3])]) for T in objs]
            ),
            "flow_keypoints": lab.keypoints,
            "flow": lab.flow,
            "flow_valid": lab.valid,
            "flow_tracked": lab.tracked,
        }
        for name in labels[0]:
            out[name] = np.stack([x[name] for x in labels])
        undeclared = sorted(set(out) - set(STORE_KEYS))
        if undeclared:
            raise RecorderError(f"arrays {undeclared} are not declared in policy.obs_schema.STORE")
        return out


__all__ = ["EpisodeRecorder", "RecorderConfig", "RecorderError"]
