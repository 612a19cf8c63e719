"""The flow labeller recovers known motions of synthetic masks."""

from __future__ import annotations

import numpy as np
import pytest

from policy.flow_labels import (
    FlowLabelConfig,
    FlowLabelError,
    kmeans_pp,
    label_episode,
    lloyd,
)

H, W = 160, 200


def _ellipse(cx: float, cy: float, theta: float, a: float = 40.0, b: float = 14.0) -> np.ndarray:
    """(H, W) bool filled ellipse centred at (cx, cy) [px], major axis at ``theta`` [rad]."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    c, s = np.cos(theta), np.sin(theta)
    u = (x - cx) * c + (y - cy) * s
    v = -(x - cx) * s + (y - cy) * c
    return (u / a) ** 2 + (v / b) ** 2 <= 1.0


def _rigid(cx: np.ndarray, cy: np.ndarray, th: np.ndarray) -> np.ndarray:
    return np.stack([_ellipse(x, y, t) for x, y, t in zip(cx, cy, th, strict=True)])


def _lobes(dx: int, dy: int) -> np.ndarray:
    """Four separate squares of different sizes, shifted by whole pixels."""
    m = np.zeros((H, W), dtype=bool)
    for x0, y0, s in ((20, 20, 10), (70, 25, 14), (30, 80, 12), (90, 90, 16)):
        m[y0 + dy : y0 + dy + s, x0 + dx : x0 + dx + s] = True
    return m


def test_integer_translation_is_recovered_exactly() -> None:
    shifts = [(2 * t, t) for t in range(12)]
    masks = np.stack([_lobes(dx, dy) for dx, dy in shifts])
    lab = label_episode(masks, horizon=3)
    assert lab.valid[:9].all() and not lab.valid[9:].any()
    np.testing.assert_allclose(lab.flow[:9], np.broadcast_to([6.0, 3.0], (9, 4, 2)), atol=1e-4)
    # the keypoints are the lobe centres, ordered by (y, x) at the first frame
    np.testing.assert_allclose(
        lab.keypoints[0], [[24.5, 24.5], [76.5, 31.5], [35.5, 85.5], [97.5, 97.5]], atol=1e-4
    )


def test_translating_rotating_blob_flow_matches_rigid_motion() -> None:
    t = np.arange(25)
    cx, cy, th = 70.0 + 1.7 * t, 60.0 + 0.9 * t, 0.3 + 0.06 * t  # [px], [px], [rad]
    masks = _rigid(cx, cy, th)
    hz = 4
    lab = label_episode(masks, horizon=hz)
    assert lab.valid[: 25 - hz].all()
    # each keypoint, moved rigidly from frame t to t + H, predicts its own label; pixel-level
    # K-means has near-equal optima one pixel row apart, so single labels may be off by ~1 px
    err = []
    for i in range(25 - hz):
        dth = th[i + hz] - th[i]
        rot = np.array([[np.cos(dth), -np.sin(dth)], [np.sin(dth), np.cos(dth)]])
        rel = lab.keypoints[i] - [cx[i], cy[i]]
        expected = rel @ rot.T + [cx[i + hz], cy[i + hz]] - lab.keypoints[i]
        err.append(np.linalg.norm(lab.flow[i] - expected, axis=-1))
    err = np.array(err)
    assert np.median(err) < 0.5 and err.max() < 1.5, (np.median(err), err.max())


def test_identity_is_stable_through_a_half_turn() -> None:
    # A half turn makes the ellipse look the same again: without tracking the keypoints'
    # (y, x) order would swap ends. With tracking each follows its own end of the body.
    n = 40
    th = np.linspace(0.0, np.pi, n)
    masks = _rigid(np.full(n, 100.0), np.full(n, 80.0), th)
    lab = label_episode(masks, horizon=1)
    rel0 = lab.keypoints[0] - [100.0, 80.0]
    for i in range(n):
        rot = np.array([[np.cos(th[i]), -np.sin(th[i])], [np.sin(th[i]), np.cos(th[i])]])
        pred = rel0 @ rot.T + [100.0, 80.0]
        d = np.linalg.norm(lab.keypoints[i][:, None] - pred[None], axis=-1)  # (K, K)
        assert (d.argmin(axis=1) == np.arange(4)).all(), i  # nearest to its own track
        assert np.diag(d).max() < 2.0, (i, np.diag(d))  # keypoints are ~18 px apart
    # after the half turn keypoint 0 sits where keypoint 3 started
    assert np.linalg.norm(lab.keypoints[-1, 0] - lab.keypoints[0, 3]) < 2.0


def test_vanishing_masks_are_invalid_not_guessed() -> None:
    n, hz = 20, 2
    masks = _rigid(70.0 + np.arange(n), np.full(n, 70.0), np.full(n, 0.2))
    masks[8:11] = False  # out of view
    masks[14, :, :] = False
    masks[14, 60:64, 60:64] = True  # 16 px: too small to count
    lab = label_episode(masks, horizon=hz)
    seen = np.ones(n, dtype=bool)
    seen[[8, 9, 10, 14]] = False
    assert not lab.tracked[~seen].any() and lab.tracked[seen].all()
    for t in range(n):
        window_ok = t + hz < n and seen[t : t + hz + 1].all()
        assert lab.valid[t].all() == window_ok and lab.valid[t].any() == window_ok, t
    assert np.all(lab.flow[~lab.valid] == 0.0) and np.all(lab.keypoints[~lab.tracked] == 0.0)
    # after coming back, keypoints keep their identity (matched by layout): flow is ≈ +1 px/frame
    np.testing.assert_allclose(lab.flow[11], [[2.0, 0.0]] * 4, atol=1.0)


def test_border_truncated_clusters_are_not_tracked() -> None:
    masks = _rigid(np.array([100.0, 20.0]), np.array([80.0, 80.0]), np.zeros(2))
    lab = label_episode(masks, horizon=1)
    assert lab.tracked[0].all()
    assert not lab.tracked[1].all() and lab.tracked[1].any()  # the left end is cut by the edge
    assert not lab.valid[0][~lab.tracked[1]].any()


def test_deterministic_for_a_seed() -> None:
    t = np.arange(10)
    masks = _rigid(80.0 + 2 * t, 70.0 + t, 0.1 * t)
    a = label_episode(masks, 4, rng=np.random.default_rng(3))
    b = label_episode(masks, 4, rng=np.random.default_rng(3))
    for f in ("keypoints", "tracked", "flow", "valid"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.keypoints.shape == (10, 4, 2) and a.flow.dtype == np.float32


def test_kmeans_building_blocks() -> None:
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal(c, 0.5, (50, 2)) for c in ((0, 0), (10, 0), (0, 10))])
    init = kmeans_pp(pts, 3, rng)
    centers, labels, counts = lloyd(pts, init, 50)
    assert sorted(counts.tolist()) == [50, 50, 50]
    for c in ((0, 0), (10, 0), (0, 10)):
        assert np.linalg.norm(centers - c, axis=1).min() < 0.3


def test_bad_input_is_refused() -> None:
    with pytest.raises(FlowLabelError, match="masks must be"):
        label_episode(np.zeros((4, 4)), 2)
    with pytest.raises(FlowLabelError, match="horizon"):
        label_episode(np.zeros((4, 4, 4), bool), 0)
    with pytest.raises(FlowLabelError, match="min_pixels"):
        FlowLabelConfig(min_pixels=3)
    empty = label_episode(np.zeros((3, 8, 8), bool), 5)  # shorter than the horizon, never seen
    assert not empty.valid.any() and not empty.tracked.any()
