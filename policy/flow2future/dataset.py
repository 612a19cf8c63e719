"""Training windows from demonstration stores, cached in memory, and the gripper overlay.

A sample is the window of ``n_frames`` frames ending at step t (oldest first; at the start of
an episode the first frame is repeated, as the runtime pads its window) with the flow labels
of step t. Every frame is decoded and resized to the model's S × S once, at load, and kept as
uint8 tensors, so a training step costs compute only.

Split. The LAST 10% of the episodes of every store (at least one) are held out for
validation and evaluation; the rest train. Episodes are recorded from consecutive seeds, so
the held-out ones are unseen seeds of the same scene.

Gripper-overlay augmentation (the paper's appendix). The recorder stores each frame without
the robot (``camera0_rgb_nogripper``) and the robot's pixels (``gripper_mask``). With
probability ``overlay_prob`` a training window is rebuilt from its gripper-free frames with
the gripper instance of a random other step pasted on every frame
(:func:`overlay_gripper`), so the predictor sees the object under other occlusions while its
labels (computed from unoccluded masks) stay exact.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from policy.data.replay_buffer import ReplayBuffer, ReplayBufferError
from policy.data.store_version import check_store_version
from policy.flow2future.predictor import resize_frames

VAL_FRACTION = 0.1
LABEL_KEYS = ("flow_keypoints", "flow", "flow_valid", "flow_tracked")


class DatasetError(ValueError):
    """A store that cannot train or evaluate this model."""


def overlay_gripper(
    nogripper: np.ndarray, gripper_rgb: np.ndarray, gripper_mask: np.ndarray
) -> np.ndarray:
    """Paste a gripper instance onto gripper-free frames.

    Args:
        nogripper: (..., H, W, 3) uint8 frames with the robot hidden.
        gripper_rgb: (..., H, W, 3) uint8 frames the gripper instance is cut from.
        gripper_mask: (..., H, W) bool the gripper's pixels in ``gripper_rgb``.

    Returns:
        (..., H, W, 3) uint8: ``gripper_rgb`` where the mask is set, ``nogripper`` elsewhere
        (broadcast over leading dimensions).
    """
    return np.where(np.asarray(gripper_mask, bool)[..., None], gripper_rgb, nogripper)


def split_episodes(n_episodes: int, val_fraction: float = VAL_FRACTION) -> tuple[range, range]:
    """(train, val) episode indices: the last ``ceil(val_fraction · E)`` (>= 1) are val."""
    if n_episodes < 2:
        raise DatasetError(f"a store needs >= 2 episodes to hold some out, got {n_episodes}")
    n_val = max(1, int(np.ceil(val_fraction * n_episodes - 1e-9)))
    return range(0, n_episodes - n_val), range(n_episodes - n_val, n_episodes)


def open_store(path: str | Path, *, horizon: int) -> tuple[ReplayBuffer, str]:
    """Open a store for training or evaluation: scene version and flow horizon checked.

    Returns:
        The buffer and its scene name.
    """
    buf = ReplayBuffer.open(path)
    scene = check_store_version(buf.attrs, path=str(path))
    missing = [k for k in ("camera0_rgb", *LABEL_KEYS) if k not in buf.keys]
    if missing:
        raise DatasetError(f"{path} lacks {missing}; record it with legs_f2f.collect")
    h = buf.attrs.get("collect", {}).get("flow_horizon")
    if h is not None and h != horizon:
        raise DatasetError(f"{path} has flow labels at H = {h}, the model predicts H = {horizon}")
    return buf, scene


def store_digest(buf: ReplayBuffer) -> str:
    """sha256 of a store's attributes, episode ends and flow labels (what identifies its data)."""
    h = hashlib.sha256()
    h.update(json.dumps(buf.attrs, sort_keys=True, default=str).encode())
    h.update(buf.episode_ends.tobytes())
    for k in LABEL_KEYS:
        h.update(np.ascontiguousarray(buf.get(k)).tobytes())
    return h.hexdigest()


def _resize_masks(masks: np.ndarray, size: int) -> np.ndarray:
    if masks.shape[1:] == (size, size):
        return masks.astype(bool)
    out = [
        cv2.resize(m.astype(np.uint8) * 255, (size, size), interpolation=cv2.INTER_AREA) > 127
        for m in masks
    ]
    return np.stack(out)


@dataclass(frozen=True)
class StepArrays:
    """Every step of some episodes, at the model's size S (N steps, K keypoints).

    Attributes:
        rgb: (N, S, S, 3) uint8.
        nogripper: (N, S, S, 3) uint8, or None when the store has no gripper-free frames.
        gripper_mask: (N, S, S) bool, or None.
        keypoints: (N, K, 2) float32 [model px].
        flow: (N, K, 2) float32 [model px].
        valid: (N, K) bool.
        tracked: (N, K) bool.
        episode_start: (N,) int64 index of each step's episode's first step.
        cv_flow: (N, K, 2) float32 [model px] the constant-velocity baseline (H × the labels'
            last one-step keypoint displacement, 0 where the keypoint was not tracked at t - 1).
        scale: (2,) recorded px per model px, (W / S, H / S).
        scene: per step, index into ``scenes``.
        scenes: scene names.
    """

    rgb: np.ndarray
    nogripper: np.ndarray | None
    gripper_mask: np.ndarray | None
    keypoints: np.ndarray
    flow: np.ndarray
    valid: np.ndarray
    tracked: np.ndarray
    episode_start: np.ndarray
    cv_flow: np.ndarray
    scale: np.ndarray
    scene: np.ndarray
    scenes: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def windows(self, steps: np.ndarray, n_frames: int) -> np.ndarray:
        """(B, n_frames) step indices of the windows ending at ``steps`` (padded at starts)."""
        steps = np.asarray(steps, dtype=np.int64)
        offs = np.arange(-(n_frames - 1), 1)
        return np.maximum(steps[:, None] + offs[None], self.episode_start[steps][:, None])


def constant_velocity_flow(
    keypoints: np.ndarray, tracked: np.ndarray, episode_start: np.ndarray, horizon: int
) -> np.ndarray:
    """(N, K, 2) H · (p_t − p_{t−1}) from the labels' keypoints; 0 where not measurable."""
    prev = np.maximum(np.arange(len(keypoints)) - 1, episode_start)
    ok = tracked & tracked[prev] & (prev < np.arange(len(keypoints)))[:, None]
    cv = horizon * (keypoints - keypoints[prev])
    return np.where(ok[..., None], cv, 0.0).astype(np.float32)


def load_steps(
    paths: list[str | Path],
    *,
    split: str,
    image_size: int,
    horizon: int,
    with_overlay: bool = True,
) -> tuple[StepArrays, dict[str, object]]:
    """Read, resize and concatenate the ``split`` episodes of several stores.

    Args:
        paths: stores (each checked by :func:`open_store`).
        split: ``train``, ``val`` (the held-out last 10%) or ``all``.
        image_size: S.
        horizon: H of the model (must be the labels').
        with_overlay: also cache gripper-free frames and gripper masks.

    Returns:
        The arrays and a description per store (path, scene, episodes, digest).
    """
    if split not in ("train", "val", "all"):
        raise DatasetError(f"split must be train, val or all, got {split!r}")
    parts: dict[str, list[np.ndarray]] = {}
    info: list[dict[str, object]] = []
    scenes: list[str] = []
    record_size = None
    offset = 0
    for si, path in enumerate(paths):
        buf, scene = open_store(path, horizon=horizon)
        train, val = split_episodes(buf.n_episodes)
        eps = {"train": train, "val": val, "all": range(buf.n_episodes)}[split]
        sl = slice(buf.episode_slice(eps[0]).start, buf.episode_slice(eps[-1]).stop)
        try:
            rgb = buf.get("camera0_rgb", sl)
        except ReplayBufferError as e:
            raise DatasetError(str(e)) from e
        size = rgb.shape[1:3]
        if record_size is None:
            record_size = size
        elif size != record_size:
            raise DatasetError(f"{path} has {size} frames, earlier stores {record_size}")
        sx, sy = image_size / size[1], image_size / size[0]
        kp = buf.get("flow_keypoints", sl).astype(np.float32)
        kp = (kp + 0.5) * np.array([sx, sy], np.float32) - 0.5
        lab = {
            "rgb": resize_frames(rgb, image_size),
            "keypoints": kp,
            "flow": buf.get("flow", sl).astype(np.float32) * np.array([sx, sy], np.float32),
            "valid": buf.get("flow_valid", sl).astype(bool),
            "tracked": buf.get("flow_tracked", sl).astype(bool),
            "scene": np.full(sl.stop - sl.start, si, dtype=np.int64),
        }
        if with_overlay:
            if "camera0_rgb_nogripper" not in buf.keys or "gripper_mask" not in buf.keys:
                raise DatasetError(f"{path} has no gripper-free frames for the overlay")
            lab["nogripper"] = resize_frames(buf.get("camera0_rgb_nogripper", sl), image_size)
            lab["gripper_mask"] = _resize_masks(buf.get("gripper_mask", sl), image_size)
        ends = buf.episode_ends[list(eps)] - sl.start
        starts = np.concatenate([[0], ends[:-1]])
        lab["episode_start"] = np.repeat(starts, ends - starts) + offset
        offset += sl.stop - sl.start
        for k, v in lab.items():
            parts.setdefault(k, []).append(v)
        scenes.append(scene)
        info.append(
            {
                "path": str(Path(path).resolve()),
                "scene": scene,
                "scene_version": buf.attrs.get("scene_version"),
                "episodes": buf.n_episodes,
                "split_episodes": [eps[0], eps[-1] + 1],
                "steps": sl.stop - sl.start,
                "digest": store_digest(buf),
            }
        )
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    assert record_size is not None
    steps = StepArrays(
        rgb=cat["rgb"],
        nogripper=cat.get("nogripper"),
        gripper_mask=cat.get("gripper_mask"),
        keypoints=cat["keypoints"],
        flow=cat["flow"],
        valid=cat["valid"],
        tracked=cat["tracked"],
        episode_start=cat["episode_start"],
        cv_flow=constant_velocity_flow(
            cat["keypoints"], cat["tracked"], cat["episode_start"], horizon
        ),
        scale=np.array(
            [record_size[1] / image_size, record_size[0] / image_size], dtype=np.float32
        ),
        scene=cat["scene"],
        scenes=tuple(scenes),
    )
    return steps, {"split": split, "record_size": list(record_size), "stores": info}


class TrainingSampler:
    """Random training batches from cached steps, with the gripper overlay and a mirror flip.

    Args:
        steps: the cached training steps.
        n_frames: window length.
        labelled_fraction: share of each batch drawn from steps with a tracked keypoint.
        overlay_prob: probability of the gripper overlay per window.
        flip_prob: probability of a horizontal mirror per window (keypoints and flow follow).
    """

    def __init__(
        self,
        steps: StepArrays,
        *,
        n_frames: int,
        labelled_fraction: float = 0.75,
        overlay_prob: float = 0.5,
        flip_prob: float = 0.5,
    ) -> None:
        for name, v in (
            ("labelled_fraction", labelled_fraction),
            ("overlay_prob", overlay_prob),
            ("flip_prob", flip_prob),
        ):
            if not 0.0 <= v <= 1.0:
                raise DatasetError(f"{name} must be in [0, 1], got {v}")
        if overlay_prob > 0 and steps.nogripper is None:
            raise DatasetError("the overlay needs gripper-free frames (load with_overlay=True)")
        self.steps, self.n_frames = steps, n_frames
        self.labelled_fraction, self.overlay_prob, self.flip_prob = (
            labelled_fraction,
            overlay_prob,
            flip_prob,
        )
        self.rgb = torch.from_numpy(steps.rgb)
        self.nog = None if steps.nogripper is None else torch.from_numpy(steps.nogripper)
        self.gmask = None if steps.gripper_mask is None else torch.from_numpy(steps.gripper_mask)
        self.kp = torch.from_numpy(steps.keypoints)
        self.flow = torch.from_numpy(steps.flow)
        self.valid = torch.from_numpy(steps.valid)
        self.tracked = torch.from_numpy(steps.tracked)
        self.labelled = torch.from_numpy(np.flatnonzero(steps.tracked.any(1)))
        if len(self.labelled) == 0:
            raise DatasetError("no step of the training data has a tracked keypoint")

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """A batch: ``frames`` (B, T, 3, S, S) uint8, ``keypoints``/``flow`` (B, K, 2) [model
        px], ``valid``/``tracked`` (B, K) bool."""
        n = len(self.steps)
        lab = torch.rand(batch_size, generator=generator) < self.labelled_fraction
        any_step = torch.randint(0, n, (batch_size,), generator=generator)
        pick = torch.randint(0, len(self.labelled), (batch_size,), generator=generator)
        idx = torch.where(lab, self.labelled[pick], any_step)
        win = torch.from_numpy(self.steps.windows(idx.numpy(), self.n_frames))
        frames = self.rgb[win]  # (B, T, S, S, 3)
        if self.overlay_prob > 0:
            donor = torch.randint(0, n, (batch_size,), generator=generator)
            use = torch.rand(batch_size, generator=generator) < self.overlay_prob
            m = self.gmask[donor][:, None, :, :, None] & use[:, None, None, None, None]
            over = torch.where(m, self.rgb[donor][:, None], self.nog[win])
            frames = torch.where(use[:, None, None, None, None], over, frames)
        kp, flow = self.kp[idx].clone(), self.flow[idx].clone()
        flip = torch.rand(batch_size, generator=generator) < self.flip_prob
        if self.flip_prob > 0:
            s = frames.shape[-2]
            frames = torch.where(flip[:, None, None, None, None], frames.flip(-2), frames)
            kp[..., 0] = torch.where(flip[:, None], s - 1 - kp[..., 0], kp[..., 0])
            flow[..., 0] = torch.where(flip[:, None], -flow[..., 0], flow[..., 0])
        return {
            "frames": frames.permute(0, 1, 4, 2, 3).contiguous(),
            "keypoints": kp,
            "flow": flow,
            "valid": self.valid[idx],
            "tracked": self.tracked[idx],
        }


def flow_scale(steps: StepArrays) -> float:
    """The normaliser: RMS of the valid flow components [model px] (>= 0.5)."""
    f = steps.flow[steps.valid]
    return float(max(0.5, np.sqrt(np.mean(f**2)) if f.size else 1.0))


__all__ = [
    "LABEL_KEYS",
    "VAL_FRACTION",
    "DatasetError",
    "StepArrays",
    "TrainingSampler",
    "constant_velocity_flow",
    "flow_scale",
    "load_steps",
    "open_store",
    "overlay_gripper",
    "split_episodes",
    "store_digest",
]
