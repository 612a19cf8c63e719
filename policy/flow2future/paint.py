"""Painting predicted flow onto o(t) to give ô(t+H).

Each keypoint's flow is drawn as an arrow from its start point to start + flow, with a dot at
the start. The colour encodes the vector: its hue turns with the direction within ±30° of the
style's base hue (``pink``, the default, at 320°; ``green``, the paper's line-colour ablation,
at 120°), and its brightness grows with the magnitude (value 0.55 at rest to 1.0 at a quarter
of the image side). Line width scales with the image: max(1, round(min(H, W) / 64)) px, so 2
px at 96², 4 px at 224². Lines are drawn without anti-aliasing, so every painted pixel has
exactly its vector's colour. Images are RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

STYLES: dict[str, float] = {"pink": 320.0, "green": 120.0}
"""Base hue [deg] of each style."""
HUE_SPAN = 30.0  # [deg] hue turn from direction -π to π is ±HUE_SPAN
_SHIFT = 4  # fractional bits of the sub-pixel coordinates given to OpenCV


def line_width(shape: tuple[int, ...]) -> int:
    """Line width [px] for an image of ``shape`` (H, W, ...)."""
    return max(1, round(min(shape[0], shape[1]) / 64))


def flow_colours(flow: np.ndarray, image_shape: tuple[int, ...], style: str = "pink") -> np.ndarray:
    """RGB colour of each flow vector.

    Args:
        flow: (K, 2) [px].
        image_shape: (H, W, ...) of the image it is drawn on (sets the magnitude scale).
        style: ``pink`` or ``green``.

    Returns:
        (K, 3) uint8 RGB.
    """
    if style not in STYLES:
        raise ValueError(f"style must be one of {sorted(STYLES)}, got {style!r}")
    flow = np.asarray(flow, dtype=np.float64).reshape(-1, 2)
    ang = np.arctan2(flow[:, 1], flow[:, 0])  # [-π, π]
    hue = (STYLES[style] + HUE_SPAN * ang / np.pi) % 360.0
    mag = np.linalg.norm(flow, axis=1) / (0.25 * min(image_shape[0], image_shape[1]))
    val = 0.55 + 0.45 * np.clip(mag, 0.0, 1.0)
    hsv = np.stack([hue / 2.0, np.full_like(hue, 255.0), val * 255.0], -1)  # OpenCV's ranges
    hsv = np.round(hsv).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def paint(
    image: np.ndarray,
    keypoints: np.ndarray,
    flow: np.ndarray,
    *,
    style: str = "pink",
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Draw flow vectors on a copy of ``image``.

    Args:
        image: (H, W, 3) uint8 RGB, o(t).
        keypoints: (K, 2) start points (x, y) [px of ``image``].
        flow: (K, 2) displacement to t + H [px].
        style: ``pink`` (default) or ``green``.
        valid: (K,) bool, which vectors to draw (default: all).

    Returns:
        (H, W, 3) uint8, ô(t+H).
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    kp = np.asarray(keypoints, dtype=np.float64)
    fl = np.asarray(flow, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 2 or fl.shape != kp.shape:
        raise ValueError(f"keypoints and flow must both be (K, 2), got {kp.shape}, {fl.shape}")
    if valid is None:
        valid = np.ones(kp.shape[0], dtype=bool)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (kp.shape[0],):
        raise ValueError(f"valid must be ({kp.shape[0]},), got {valid.shape}")
    valid = valid & np.isfinite(kp).all(1) & np.isfinite(fl).all(1)
    out = np.ascontiguousarray(image.copy())
    colours = flow_colours(np.where(np.isfinite(fl), fl, 0.0), image.shape, style)
    width = line_width(image.shape)
    scale = 1 << _SHIFT
    for k in np.flatnonzero(valid):
        c = tuple(int(v) for v in colours[k])
        p0 = tuple(int(round(v * scale)) for v in kp[k])
        p1 = tuple(int(round(v * scale)) for v in kp[k] + fl[k])
        if np.hypot(*fl[k]) >= 1.0:
            cv2.arrowedLine(out, p0, p1, c, width, cv2.LINE_8, _SHIFT, tipLength=0.3)
        cv2.circle(out, p0, width * scale, c, -1, cv2.LINE_8, _SHIFT)
    return out


__all__ = ["HUE_SPAN", "STYLES", "flow_colours", "line_width", "paint"]
