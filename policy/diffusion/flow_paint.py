"""Painting flow vectors on o(t) to make ô(t+H), as the policy's training and runtime see it.

Each valid keypoint ``p`` (x, y) [px] gets a line from ``p`` to ``p + flow`` and a dot at its
tip, drawn with anti-aliasing in one colour (``pink``, the paper's; ``green`` for the
ablation). The line width scales with the image (2 px at 96²)::

    o(t) ──paint(kp, flow)──▶ ô(t+H):   •────●   (from where the object is to where it will be)

This module has the same call as the Flow2Future package's painter
(``paint(image, keypoints, flow, *, style, valid)``, whose colour also encodes the vector) so
that the policy can be trained with either; the checkpoint records which painter and style it
was trained with, and the runtime paints with the same one (:func:`painter`).

A variant that paints fewer keypoints than its flow source gives (``two_points``: K = 2 of
the 4 that Flow2Future predicts or the labeller tracks) paints the **first K in the source's
order** (:func:`select_keypoints`): the order is deterministic in both sources (Flow2Future:
its weighted farthest-point seeding, the heatmap's peak first, or the ``w/o heatmap`` model's
output slots; the labeller: track identity, seeded in (y, x) order), so keypoint k is the
same part of the object from frame to frame, as if the source had K outputs. (A choice by
confidence would need a score the labeller does not have.) Training
(:func:`policy.diffusion.dataset.paint_frames`) and the runtime
(``legs_f2f.runtime.learned_policy``) both select with it; the checkpoint records
``flow.keypoint_selection = "first"``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import cv2
import numpy as np

PAINTER = "policy.diffusion.flow_paint/1"
FLOW2FUTURE_PAINTER = "policy.flow2future.paint"
PAINTERS = {PAINTER: "policy.diffusion.flow_paint", FLOW2FUTURE_PAINTER: "policy.flow2future.paint"}
"""Painter name (recorded in checkpoints) -> the module whose ``paint`` it is."""
COLORS = {"pink": (255, 0, 255), "green": (0, 255, 0)}  # RGB


def paint(
    image: np.ndarray,
    keypoints: np.ndarray,
    flow: np.ndarray,
    *,
    style: str = "pink",
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """A copy of ``image`` with the flow drawn on it.

    Args:
        image: (H, W, 3) uint8 RGB.
        keypoints: (K, 2) (x, y) [px].
        flow: (K, 2) displacement to t+H [px].
        style: ``pink`` or ``green``.
        valid: (K,) bool, keypoints to draw (default all finite ones).

    Returns:
        (H, W, 3) uint8.
    """
    if style not in COLORS:
        raise ValueError(f"style must be one of {tuple(COLORS)}, got {style!r}")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    fl = np.asarray(flow, dtype=np.float64).reshape(-1, 2)
    if kp.shape != fl.shape:
        raise ValueError(f"keypoints {kp.shape} and flow {fl.shape} differ")
    ok = np.all(np.isfinite(kp), axis=1) & np.all(np.isfinite(fl), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).reshape(-1)
    out = np.ascontiguousarray(image.copy())
    th = max(1, round(image.shape[0] / 48))
    shift = 4  # sub-pixel precision of cv2's fixed-point coordinates
    sc = 1 << shift
    for (x, y), (dx, dy) in zip(kp[ok], fl[ok], strict=True):
        a = (round(x * sc), round(y * sc))
        b = (round((x + dx) * sc), round((y + dy) * sc))
        cv2.line(out, a, b, COLORS[style], th, cv2.LINE_AA, shift)
        cv2.circle(out, b, th * sc, COLORS[style], -1, cv2.LINE_AA, shift)
    return out


KEYPOINT_SELECTION = "first"
"""How :func:`select_keypoints` picks K of a source's keypoints (recorded in checkpoints)."""


def select_keypoints(
    keypoints: np.ndarray, flow: np.ndarray, valid: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first ``k`` keypoints of a flow source, in its order (:data:`KEYPOINT_SELECTION`).

    Args:
        keypoints: (..., K_src, 2) [px].
        flow: (..., K_src, 2) [px].
        valid: (..., K_src) bool.
        k: keypoints to keep, 1 <= k <= K_src.

    Returns:
        (keypoints (..., k, 2), flow (..., k, 2), valid (..., k)).

    Raises:
        ValueError: ``k`` out of range, or shapes that disagree.
    """
    keypoints, flow, valid = np.asarray(keypoints), np.asarray(flow), np.asarray(valid)
    n = keypoints.shape[-2] if keypoints.ndim >= 2 else 0
    if keypoints.shape != flow.shape or keypoints.shape[:-1] != valid.shape:
        raise ValueError(
            f"keypoints {keypoints.shape}, flow {flow.shape} and valid {valid.shape} disagree"
        )
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= n:
        raise ValueError(f"cannot paint {k!r} of the source's {n} keypoints")
    return keypoints[..., :k, :], flow[..., :k, :], valid[..., :k]


def painter(name: str) -> Callable[..., np.ndarray]:
    """The ``paint`` function of the painter ``name`` (:data:`PAINTERS`).

    Raises:
        ValueError: an unknown painter.
    """
    if name not in PAINTERS:
        raise ValueError(f"unknown painter {name!r}; known: {', '.join(PAINTERS)}")
    return importlib.import_module(PAINTERS[name]).paint


__all__ = [
    "COLORS",
    "FLOW2FUTURE_PAINTER",
    "KEYPOINT_SELECTION",
    "PAINTER",
    "PAINTERS",
    "paint",
    "painter",
    "select_keypoints",
]
