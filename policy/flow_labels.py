"""Ground-truth object flow from mask sequences (the F2F-AP paper's Algorithm 1).

At the first frame where the object is seen, K-means (K = 4, k-means++ seeding from an
explicit generator) splits the mask's pixels into K clusters whose centroids are the
keypoints. Every later frame runs Lloyd's iterations from the previous frame's keypoints, so
keypoint k follows the same part of the object (track identity). The label at step t is the
keypoints' displacement to t + H::

    frame   t ........ t+H
    kp      p_t        p_{t+H}      flow_t = p_{t+H} - p_t      (K, 2) [px]

A label is valid only when the keypoint is tracked at t and t + H, the object is seen in every
frame between, and t + H is inside the episode. Frames whose mask is too small (out of view,
nearly hidden) are not guessed; a keypoint whose cluster is nearly empty or touches the image
border (truncated, so its centroid would be biased) is not tracked at that frame. When the
object comes back after being lost, K-means is seeded afresh and the new clusters are
matched to the last keypoints by their layout about the mask centroid.

Pixel coordinates are (x, y) = (column, row) with pixel centres at integers (OpenCV's
convention). This module is numpy only: it runs wherever masks come from (simulator
segmentation here, SAM tracking on real videos).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


class FlowLabelError(ValueError):
    """Masks or settings the labeller cannot use."""


@dataclass(frozen=True, kw_only=True)
class FlowLabelConfig:
    """Settings of the labeller.

    Attributes:
        num_keypoints: K, keypoints per object (the paper's 4).
        min_pixels: a frame whose mask has fewer pixels counts as "object not seen" [px].
        min_cluster_pixels: a keypoint whose cluster has fewer pixels is not tracked [px].
        border_margin: a keypoint whose cluster has a pixel this close to the image edge is
            not tracked (the object is cut by the frame) [px]; 0 disables the check.
        max_iter: Lloyd iterations per frame (it stops earlier once assignments settle).
        n_init: k-means++ restarts when (re)initialising; the lowest inertia wins.
        seed: seeds the generator when :func:`label_episode` is not given one.
    """

    num_keypoints: int = 4
    min_pixels: int = 40
    min_cluster_pixels: int = 5
    border_margin: int = 1
    max_iter: int = 100
    n_init: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.num_keypoints <= 64:
            raise FlowLabelError(f"num_keypoints must be in 1..64, got {self.num_keypoints}")
        if self.min_cluster_pixels < 1:
            raise FlowLabelError(f"min_cluster_pixels must be >= 1, got {self.min_cluster_pixels}")
        if self.min_pixels < self.num_keypoints * self.min_cluster_pixels:
            raise FlowLabelError(
                f"min_pixels ({self.min_pixels}) must be >= num_keypoints * "
                f"min_cluster_pixels ({self.num_keypoints * self.min_cluster_pixels})"
            )
        if self.border_margin < 0:
            raise FlowLabelError(f"border_margin must be >= 0, got {self.border_margin}")
        if self.max_iter < 1 or self.n_init < 1:
            raise FlowLabelError("max_iter and n_init must be >= 1")


@dataclass(frozen=True, kw_only=True)
class FlowLabels:
    """Keypoint tracks and flow labels of one episode.

    Attributes:
        keypoints: (T, K, 2) float32 keypoint (x, y) [px]; 0 where not tracked.
        tracked: (T, K) bool, keypoint k is measured at frame t.
        flow: (T, K, 2) float32 displacement from t to t + horizon [px]; 0 where not valid.
        valid: (T, K) bool, ``flow[t, k]`` is a label (tracked at both ends, object seen in
            every frame between, t + horizon < T).
        horizon: H [frames].
    """

    keypoints: np.ndarray
    tracked: np.ndarray
    flow: np.ndarray
    valid: np.ndarray
    horizon: int


def _points(mask: np.ndarray) -> np.ndarray:
    """(P, 2) float64 (x, y) of the mask's pixels."""
    rows, cols = np.nonzero(mask)
    return np.stack([cols, rows], axis=1).astype(np.float64)


def _assign(points: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centre of each point: labels (P,) and squared distances (P,)."""
    d2 = ((points[:, None, :] - centers[None, :, :]) ** 2).sum(-1)  # (P, K)
    labels = d2.argmin(axis=1)
    return labels, d2[np.arange(len(points)), labels]


def kmeans_pp(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding.

    Args:
        points: (P, 2) with P >= k.
        k: number of centres.
        rng: the generator that draws the seeds.

    Returns:
        (k, 2) initial centres (distinct points of ``points`` when P has k distinct points).
    """
    centers = [points[rng.integers(len(points))]]
    d2 = ((points - centers[0]) ** 2).sum(-1)
    for _ in range(1, k):
        total = d2.sum()
        i = rng.choice(len(points), p=d2 / total) if total > 0 else rng.integers(len(points))
        centers.append(points[i])
        d2 = np.minimum(d2, ((points - points[i]) ** 2).sum(-1))
    return np.array(centers)


def lloyd(
    points: np.ndarray, init: np.ndarray, max_iter: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lloyd's K-means iterations from ``init`` until the assignment stops changing.

    Args:
        points: (P, 2).
        init: (K, 2) starting centres.
        max_iter: iteration cap.

    Returns:
        centres (K, 2) (an empty cluster keeps its previous centre), labels (P,), counts (K,).
    """
    centers = np.array(init, dtype=np.float64)
    k = len(centers)
    labels = None
    for _ in range(max_iter):
        new, _ = _assign(points, centers)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, weights=points[:, j], minlength=k) for j in (0, 1)], 1)
        filled = counts > 0
        centers[filled] = sums[filled] / counts[filled, None]
    counts = np.bincount(labels, minlength=k)
    return centers, labels, counts


def _fresh(points: np.ndarray, cfg: FlowLabelConfig, rng: np.random.Generator) -> np.ndarray:
    """Best of ``n_init`` k-means++ runs, keypoints ordered by (y, x)."""
    best, best_inertia = None, np.inf
    for _ in range(cfg.n_init):
        c, _, _ = lloyd(points, kmeans_pp(points, cfg.num_keypoints, rng), cfg.max_iter)
        inertia = _assign(points, c)[1].sum()
        if inertia < best_inertia:
            best, best_inertia = c, inertia
    return best[np.lexsort((best[:, 0], best[:, 1]))]


def _match(new: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Reorder ``new`` (K, 2) so that its layout about its mean best matches ``last``'s."""
    a, b = new - new.mean(0), last - last.mean(0)
    k = len(new)
    if k > 7:  # greedy beyond 5040 permutations
        order, free = [], list(range(k))
        for j in range(k):
            i = min(free, key=lambda i: ((a[i] - b[j]) ** 2).sum())
            order.append(i)
            free.remove(i)
        return new[order]
    best = min(itertools.permutations(range(k)), key=lambda p: ((a[list(p)] - b) ** 2).sum())
    return new[list(best)]


class KeypointTracker:
    """Algorithm 1 one frame at a time: :func:`label_episode` is this tracker run over an
    episode's masks, so a caller that receives the masks as they are rendered (the runtime's
    flow oracle) tracks exactly as the dataset labels.

    Args:
        shape: (H, W) of the masks [px].
        config: labeller settings (defaults to :class:`FlowLabelConfig`).
        rng: generator for k-means++ seeding (default: ``default_rng(config.seed)``).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        *,
        config: FlowLabelConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or FlowLabelConfig()
        self.shape = (int(shape[0]), int(shape[1]))
        self._rng = rng if rng is not None else np.random.default_rng(self.config.seed)
        self._prev: np.ndarray | None = None  # keypoints of the previous frame, None when lost
        self._last: np.ndarray | None = None  # keypoints of the last frame the object was seen
        self._kp: list[np.ndarray] = []
        self._tracked: list[np.ndarray] = []
        self._seen: list[bool] = []

    def __len__(self) -> int:
        return len(self._seen)

    def update(self, mask: np.ndarray) -> None:
        """Track the keypoints into the next frame.

        Args:
            mask: (H, W) object mask of the frame (nonzero = object).
        """
        cfg = self.config
        mask = np.asarray(mask) != 0
        if mask.shape != self.shape:
            raise FlowLabelError(f"mask must be {self.shape}, got {mask.shape}")
        h, w = self.shape
        k, m = cfg.num_keypoints, cfg.border_margin
        if int(mask.sum()) < cfg.min_pixels:
            self._prev = None
            self._kp.append(np.zeros((k, 2)))
            self._tracked.append(np.zeros(k, dtype=bool))
            self._seen.append(False)
            return
        pts = _points(mask)
        if self._prev is None:
            init = _fresh(pts, cfg, self._rng)
            if self._last is not None:
                init = _match(init, self._last)
        else:
            init = self._prev
        centers, labels, counts = lloyd(pts, init, cfg.max_iter)
        ok = counts >= cfg.min_cluster_pixels
        if m > 0:
            edge = (
                (pts[:, 0] < m)
                | (pts[:, 0] > w - 1 - m)
                | (pts[:, 1] < m)
                | (pts[:, 1] > h - 1 - m)
            )
            ok &= np.bincount(labels[edge], minlength=k) == 0
        self._kp.append(np.where(ok[:, None], centers, 0.0))
        self._tracked.append(ok)
        self._seen.append(True)
        self._prev = self._last = centers

    def labels(self, horizon: int) -> FlowLabels:
        """The tracks of the frames so far and their flow labels to t + ``horizon`` (a frame
        whose t + horizon is not tracked yet has no valid label)."""
        if not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise FlowLabelError(f"horizon must be an integer >= 1, got {horizon!r}")
        n, k = len(self), self.config.num_keypoints
        kp = np.stack(self._kp) if n else np.zeros((0, k, 2))
        tracked = np.stack(self._tracked) if n else np.zeros((0, k), dtype=bool)
        seen = np.array(self._seen, dtype=bool)
        flow = np.zeros_like(kp)
        valid = np.zeros((n, k), dtype=bool)
        if n > horizon:
            # seen in every frame of [t, t + H]: a window sum over `seen`
            c = np.concatenate([[0], np.cumsum(seen)])
            run = (c[horizon + 1 :] - c[: n - horizon]) == horizon + 1  # (n - H,)
            valid[: n - horizon] = tracked[: n - horizon] & tracked[horizon:] & run[:, None]
            d = kp[horizon:] - kp[: n - horizon]
            flow[: n - horizon] = np.where(valid[: n - horizon, :, None], d, 0.0)
        return FlowLabels(
            keypoints=kp.astype(np.float32),
            tracked=tracked,
            flow=flow.astype(np.float32),
            valid=valid,
            horizon=int(horizon),
        )


def label_episode(
    masks: np.ndarray,
    horizon: int = 4,
    *,
    config: FlowLabelConfig | None = None,
    rng: np.random.Generator | None = None,
) -> FlowLabels:
    """Track K keypoints through a mask sequence and label their flow to t + horizon.

    Args:
        masks: (T, H, W) bool object masks, one per frame (nonzero = object).
        horizon: H >= 1, frames between a keypoint and its label's end.
        config: labeller settings (defaults to :class:`FlowLabelConfig`).
        rng: generator for k-means++ seeding (default: ``default_rng(config.seed)``).

    Returns:
        The tracks and labels (:class:`FlowLabels`).
    """
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise FlowLabelError(f"masks must be (T, H, W), got shape {masks.shape}")
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise FlowLabelError(f"horizon must be an integer >= 1, got {horizon!r}")
    tracker = KeypointTracker(masks.shape[1:], config=config, rng=rng)
    for mask in masks:
        tracker.update(mask)
    return tracker.labels(horizon)


__all__ = [
    "FlowLabelConfig",
    "FlowLabelError",
    "FlowLabels",
    "KeypointTracker",
    "kmeans_pp",
    "label_episode",
    "lloyd",
]
