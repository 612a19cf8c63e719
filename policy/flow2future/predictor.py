"""Numpy frames in, keypoints and flow in pixels of those frames out.

The predictor resizes the recorded frames (any H × W) to the model's S × S and maps its
outputs back: a model pixel (x, y) is the input pixel ((x + 0.5)·W/S − 0.5, (y + 0.5)·H/S −
0.5), a flow (u, v) is (u·W/S, v·H/S).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from policy.flow2future.config import Flow2FutureConfig
from policy.flow2future.model import Flow2Future


class PredictionInputError(ValueError):
    """Frames the predictor cannot use."""


@dataclass(frozen=True)
class FlowPrediction:
    """Predicted keypoint flow, in pixels of the input frames.

    Attributes:
        keypoints: (B, K, 2) float32 start points (x, y) at the current frame [px].
        flow: (B, K, 2) float32 displacement to t + H [px].
        valid: (B, K) bool, predicted validity (probability >= the predictor's threshold).
        valid_prob: (B, K) float32 in [0, 1].
        heatmap: (B, h, h) float32 keypoint probabilities over the current frame (cell (u, v)
            covers the input's rows v·H/h .. (v+1)·H/h), or None for the ``w/o heatmap`` model.
    """

    keypoints: np.ndarray
    flow: np.ndarray
    valid: np.ndarray
    valid_prob: np.ndarray
    heatmap: np.ndarray | None


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(..., H, W, 3) uint8 -> (..., size, size, 3) uint8 (area interpolation when shrinking)."""
    lead, (h, w) = frames.shape[:-3], frames.shape[-3:-1]
    if (h, w) == (size, size):
        return frames
    interp = cv2.INTER_AREA if size < min(h, w) else cv2.INTER_LINEAR
    flat = frames.reshape(-1, h, w, 3)
    out = np.stack([cv2.resize(f, (size, size), interpolation=interp) for f in flat])
    return out.reshape(*lead, size, size, 3)


class Flow2FuturePredictor:
    """A trained model behind numpy in and out (build it with ``load_flow2future``).

    Args:
        model: the network (put in eval mode).
        record_size: (H, W) of the frames it was trained from (informative; any size is taken).
        valid_threshold: validity probability at and above which a vector counts as valid.

    Attributes:
        config: the model's :class:`Flow2FutureConfig` (``image_size``, ``horizon``,
            ``num_keypoints``, ``n_frames``, ...).
        record_size: (H, W).
        flow_scale: the normaliser [model px].
    """

    def __init__(
        self,
        model: Flow2Future,
        *,
        record_size: tuple[int, int] = (96, 96),
        valid_threshold: float = 0.5,
    ) -> None:
        self.model = model.eval()
        self.config: Flow2FutureConfig = model.config
        self.record_size = (int(record_size[0]), int(record_size[1]))
        self.valid_threshold = float(valid_threshold)
        self.flow_scale = float(model.flow_scale)

    @property
    def n_frames(self) -> int:
        return self.config.n_frames

    def predict(self, frames: np.ndarray) -> FlowPrediction:
        """Predict from the last ``n_frames`` frames.

        Args:
            frames: (T, H, W, 3) or (B, T, H, W, 3) uint8 RGB, oldest first, T = n_frames.

        Returns:
            The prediction (always batched: B = 1 for a single window).
        """
        frames = np.asarray(frames)
        if frames.ndim == 4:
            frames = frames[None]
        t = self.config.n_frames
        if frames.ndim != 5 or frames.shape[1] != t or frames.shape[-1] != 3:
            raise PredictionInputError(
                f"frames must be (T={t}, H, W, 3) or (B, {t}, H, W, 3), got {frames.shape}"
            )
        if frames.dtype != np.uint8:
            raise PredictionInputError(f"frames must be uint8, got {frames.dtype}")
        h, w = frames.shape[2:4]
        s = self.config.image_size
        x = torch.from_numpy(np.ascontiguousarray(resize_frames(frames, s))).permute(0, 1, 4, 2, 3)
        raw = self.model.predict(x)
        scale = np.array([w / s, h / s], dtype=np.float32)
        kp = (raw.keypoints.numpy().astype(np.float32) + 0.5) * scale - 0.5
        flow = raw.flow.numpy().astype(np.float32) * scale
        prob = raw.valid_prob.numpy().astype(np.float32)
        heat = None if raw.heatmap is None else raw.heatmap.numpy().astype(np.float32)
        return FlowPrediction(
            keypoints=kp,
            flow=flow,
            valid=prob >= self.valid_threshold,
            valid_prob=prob,
            heatmap=heat,
        )


__all__ = ["FlowPrediction", "Flow2FuturePredictor", "PredictionInputError", "resize_frames"]
