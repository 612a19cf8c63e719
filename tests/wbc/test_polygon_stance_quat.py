"""wbc.polygon geometry, and the hot path's quaternion (se3.quat_to_rows) against se3."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbc.polygon import convex_hull, project_into_polygon, shrink_polygon
from wbc.se3 import mat_to_quat, quat_to_mat, quat_to_rows, so3_exp


def test_hull_is_ccw_and_drops_inner_points() -> None:
    pts = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.5, 0.5)]
    hull = convex_hull(pts)
    assert sorted(hull) == sorted(pts[:4])
    area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(hull, hull[1:] + hull[:1], strict=True))
    assert area2 > 0.0  # counter-clockwise


def test_projection_and_shrink() -> None:
    sq = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    assert project_into_polygon(0.5, 0.5, sq) == (0.5, 0.5, 0.0)
    x, y, d = project_into_polygon(2.0, 0.5, sq)
    assert (x, y) == pytest.approx((1.0, 0.5)) and d == pytest.approx(1.0)
    small = shrink_polygon(sq, 0.1 * math.sqrt(2))
    assert small[0] == pytest.approx((0.1, 0.1))


def test_quat_to_rows_matches_quat_to_mat() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.1, 10.0)  # not normalised
        np.testing.assert_allclose(np.array(quat_to_rows(q)), quat_to_mat(q), atol=1e-12)
    R = so3_exp(np.array([0.3, -1.2, 2.5]))
    np.testing.assert_allclose(np.array(quat_to_rows(mat_to_quat(R))), R, atol=1e-12)
    for bad in (np.zeros(4), np.array([np.nan, 0, 0, 1.0])):
        with pytest.raises(ValueError, match="zero or not finite"):
            quat_to_rows(bad)
