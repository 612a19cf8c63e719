"""policy.rot6d: 6-D rotations and anchor-relative poses round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from policy import rot6d


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return rot6d.pose_to_matrix(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))


def test_axis_angle_gives_rotations():
    r = rot6d.axis_angle_to_matrix(np.random.default_rng(0).normal(size=(50, 3)))
    np.testing.assert_allclose(
        r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot6d.axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    # a quarter turn about z maps x to y
    np.testing.assert_allclose(
        rot6d.axis_angle_to_matrix(np.array([0, 0, np.pi / 2])) @ [1, 0, 0], [0, 1, 0], atol=1e-12
    )


def test_rot6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(1)
    r = rot6d.axis_angle_to_matrix(rng.normal(size=(100, 3)))
    np.testing.assert_allclose(rot6d.rot6d_to_matrix(rot6d.matrix_to_rot6d(r)), r, atol=1e-12)
    # a perturbed 6-vector still maps to a proper rotation close to the original
    d6 = rot6d.matrix_to_rot6d(r) + 0.01 * rng.normal(size=(100, 6))
    q = rot6d.rot6d_to_matrix(d6)
    np.testing.assert_allclose(np.linalg.det(q), 1.0, atol=1e-9)
    assert np.abs(q - r).max() < 0.1
    with pytest.raises(rot6d.PoseError, match="parallel"):
        rot6d.rot6d_to_matrix(np.array([1.0, 0, 0, 2.0, 0, 0]))
    with pytest.raises(rot6d.PoseError, match="shape"):
        rot6d.rot6d_to_matrix(np.zeros(5))


def test_relative_absolute_round_trip():
    rng = np.random.default_rng(2)
    anchor = _random_poses(rng, 1)[0]
    poses = _random_poses(rng, 16)
    rel = rot6d.relative(anchor, poses)
    np.testing.assert_allclose(rot6d.absolute(anchor, rel), poses, atol=1e-12)
    np.testing.assert_allclose(rot6d.relative(anchor, anchor[None])[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(
        rot6d.pose9_to_matrix(rot6d.matrix_to_pose9(poses)), poses, atol=1e-12
    )
    np.testing.assert_allclose(
        rot6d.inv_transform(poses) @ poses, np.broadcast_to(np.eye(4), poses.shape), atol=1e-12
    )
