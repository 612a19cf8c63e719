"""paint draws each flow vector where it says, in the colour it says."""

from __future__ import annotations

import numpy as np
import pytest

from policy.flow2future.paint import STYLES, flow_colours, line_width, paint


def _hue(rgb: np.ndarray) -> float:
    import cv2

    return (
        float(cv2.cvtColor(rgb.reshape(1, 1, 3).astype(np.uint8), cv2.COLOR_RGB2HSV)[0, 0, 0]) * 2
    )


def test_paint_draws_along_the_vector_in_its_colour():
    img = np.full((96, 96, 3), 30, np.uint8)
    kp = np.array([[20.0, 30.0], [70.0, 70.0]])
    flow = np.array([[30.0, 0.0], [0.0, -20.0]])
    out = paint(img, kp, flow)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.array_equal(img, np.full((96, 96, 3), 30, np.uint8))  # the input is untouched
    cols = flow_colours(flow, img.shape)
    for k in range(2):
        for a in np.linspace(0.0, 0.6, 7):  # along the shaft, before the arrow head
            x, y = np.round(kp[k] + a * flow[k]).astype(int)
            assert np.array_equal(out[y, x], cols[k]), (k, a)
    changed = (out != img).any(-1)
    yy, xx = np.mgrid[0:96, 0:96]
    near = np.zeros_like(changed)
    for k in range(2):  # every changed pixel lies near one segment (head and dot included)
        p, d = kp[k], flow[k]
        t = np.clip(((xx - p[0]) * d[0] + (yy - p[1]) * d[1]) / (d @ d), 0, 1)
        dist = np.hypot(xx - p[0] - t * d[0], yy - p[1] - t * d[1])
        near |= dist <= 0.3 * np.linalg.norm(d) + line_width(img.shape) + 1
    assert changed.any() and not (changed & ~near).any()
    assert line_width((96, 96)) == 2 and line_width((224, 224)) == 4


def test_colour_encodes_direction_and_magnitude_in_the_style():
    shape = (96, 96, 3)
    right, down, left = np.array([[10.0, 0.0]]), np.array([[0.0, 10.0]]), np.array([[-10.0, 0.0]])
    for style, base in STYLES.items():
        c_right = flow_colours(right, shape, style)[0]
        assert abs(_hue(c_right) - base) <= 2  # rightwards is the base hue
        assert _hue(flow_colours(down, shape, style)[0]) != _hue(c_right)  # direction shows
        assert abs(_hue(flow_colours(left, shape, style)[0]) - _hue(c_right)) >= 28
        slow, fast = flow_colours(np.array([[1.0, 0.0], [24.0, 0.0]]), shape, style)
        assert fast.max() > slow.max() + 80  # magnitude shows as brightness
    pink, green = flow_colours(right, shape, "pink")[0], flow_colours(right, shape, "green")[0]
    assert pink[0] > pink[1] and pink[2] > pink[1]  # pink: red and blue over green
    assert green[1] > green[0] and green[1] > green[2]


def test_valid_mask_and_k_are_respected():
    img = np.zeros((64, 80, 3), np.uint8)
    kp = np.array([[10.0, 10.0], [40.0, 40.0], [60.0, 20.0]])
    flow = np.array([[10.0, 5.0], [5.0, 5.0], [-8.0, 8.0]])
    out = paint(img, kp, flow, style="green", valid=np.array([True, False, True]))
    assert out.shape == (64, 80, 3)
    assert not out[36:45, 36:47].any()  # the invalid vector is not drawn
    assert out[10, 10].any() and out[20, 60].any()
    two = paint(img, kp[:2], flow[:2])  # K = 2: the paper's two-point ablation
    assert two[40, 40].any() and not two[20, 60].any()
    with pytest.raises(ValueError, match="style"):
        paint(img, kp, flow, style="blue")
    with pytest.raises(ValueError, match="uint8"):
        paint(img.astype(np.float32), kp, flow)
    with pytest.raises(ValueError, match="K, 2"):
        paint(img, kp, flow[:2])
