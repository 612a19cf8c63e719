"""Axiom tests of wbc.se3: rotations, quaternions (wxyz) and transforms."""

from __future__ import annotations

import numpy as np
import pytest

from wbc import se3


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    return se3.quat_normalize(rng.normal(size=(n, 4)))


def _random_rotvecs(rng: np.random.Generator, n: int, max_angle: float = np.pi) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def _near_pi_rotations() -> list[np.ndarray]:
    """Rotations at and just below 180° about assorted axes (the hard cases for mat_to_quat)."""
    axes = [
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0),
        np.array([1.0, -2.0, 3.0]) / np.sqrt(14.0),
        np.array([-0.3, 0.1, 0.95]) / np.linalg.norm([-0.3, 0.1, 0.95]),
    ]
    out = []
    for ax in axes:
        for ang in (np.pi, np.pi - 1e-9, np.pi - 1e-6, np.pi - 1e-3):
            out.append(se3.so3_exp(ang * ax))
    return out


def _assert_rotation(r: np.ndarray) -> None:
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_skew_is_cross_product() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(se3.skew(a) @ b, np.cross(a, b), atol=1e-14)


def test_quat_to_mat_is_a_rotation_and_round_trips() -> None:
    rng = np.random.default_rng(1)
    qs = _random_quats(rng, 200)
    rs = se3.quat_to_mat(qs)
    assert rs.shape == (200, 3, 3)
    for q, r in zip(qs, rs, strict=True):
        _assert_rotation(r)
        q2 = se3.mat_to_quat(r)
        assert q2[0] >= 0.0
        np.testing.assert_allclose(q2, q if q[0] >= 0 else -q, atol=1e-12)


def test_mat_to_quat_on_random_and_near_pi_rotations() -> None:
    rng = np.random.default_rng(2)
    rs = [se3.so3_exp(w) for w in _random_rotvecs(rng, 200)] + _near_pi_rotations()
    for r in rs:
        q = se3.mat_to_quat(r)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(se3.quat_to_mat(q), r, atol=1e-12)


def test_mat_to_quat_batch_matches_scalar() -> None:
    rng = np.random.default_rng(3)
    rs = np.array([se3.so3_exp(w) for w in _random_rotvecs(rng, 100)] + _near_pi_rotations())
    qb = se3.mat_to_quat_batch(rs)
    assert qb.shape == (len(rs), 4)
    for r, q in zip(rs, qb, strict=True):
        q1 = se3.mat_to_quat(r)
        # At exactly 180° w = 0 and the sign is a free choice; compare rotations.
        np.testing.assert_allclose(se3.quat_to_mat(q), r, atol=1e-12)
        if q1[0] > 1e-6:
            np.testing.assert_allclose(q, q1, atol=1e-12)
    # Leading batch dimensions are kept.
    qb2 = se3.mat_to_quat_batch(rs[:100].reshape(10, 10, 3, 3))
    np.testing.assert_array_equal(qb2.reshape(100, 4), qb[:100])


def test_quat_mul_matches_matrix_product_and_conj_is_inverse() -> None:
    rng = np.random.default_rng(4)
    a, b = _random_quats(rng, 50), _random_quats(rng, 50)
    ab = se3.quat_mul(a, b)
    np.testing.assert_allclose(
        se3.quat_to_mat(ab), se3.quat_to_mat(a) @ se3.quat_to_mat(b), atol=1e-12
    )
    ident = se3.quat_mul(a, se3.quat_conj(a))
    np.testing.assert_allclose(ident, np.tile([1.0, 0.0, 0.0, 0.0], (50, 1)), atol=1e-12)


def test_wxyz_xyzw_round_trip() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(se3.quat_wxyz_to_xyzw(q), [0.2, 0.3, 0.4, 0.1])
    np.testing.assert_array_equal(se3.quat_xyzw_to_wxyz(se3.quat_wxyz_to_xyzw(q)), q)


def test_rpy_round_trip_and_gimbal_lock() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        rpy = np.array(
            [rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)]
        )
        np.testing.assert_allclose(se3.mat_to_rpy(se3.rpy_to_mat(rpy)), rpy, atol=1e-10)
    for pitch in (np.pi / 2, -np.pi / 2):
        r = se3.rpy_to_mat(np.array([0.3, pitch, -0.7]))
        np.testing.assert_allclose(se3.rpy_to_mat(se3.mat_to_rpy(r)), r, atol=1e-9)
    np.testing.assert_allclose(se3.rpy_to_mat(np.array([0.2, 0.0, 0.0])), se3.rot_x(0.2))
    np.testing.assert_allclose(se3.rpy_to_mat(np.array([0.0, 0.2, 0.0])), se3.rot_y(0.2))
    np.testing.assert_allclose(se3.rpy_to_mat(np.array([0.0, 0.0, 0.2])), se3.rot_z(0.2))


def test_so3_exp_log_are_inverse() -> None:
    rng = np.random.default_rng(6)
    ws = np.concatenate(
        [_random_rotvecs(rng, 200, max_angle=np.pi - 1e-6), _random_rotvecs(rng, 20, 1e-9)]
    )
    for w in ws:
        r = se3.so3_exp(w)
        _assert_rotation(r)
        np.testing.assert_allclose(se3.so3_log(r), w, atol=1e-9)
    for r in _near_pi_rotations() + [se3.so3_exp(w) for w in ws]:
        w = se3.so3_log(r)
        assert np.linalg.norm(w) <= np.pi + 1e-12
        np.testing.assert_allclose(se3.so3_exp(w), r, atol=1e-9)
    assert se3.rotation_angle(np.eye(3), se3.rot_z(0.4)) == pytest.approx(0.4)


def test_inv_T_and_make_T() -> None:
    rng = np.random.default_rng(7)
    ts = np.array(
        [se3.make_T(se3.so3_exp(w), rng.normal(size=3)) for w in _random_rotvecs(rng, 30)]
    )
    inv = se3.inv_T(ts)
    for t, ti in zip(ts, inv, strict=True):
        np.testing.assert_allclose(t @ ti, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(ti @ t, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(se3.inv_T(t), ti, atol=1e-15)
    np.testing.assert_array_equal(se3.make_T(), np.eye(4))


def test_quat_exp_log_match_so3() -> None:
    rng = np.random.default_rng(8)
    for w in np.concatenate([_random_rotvecs(rng, 100), _random_rotvecs(rng, 5, 1e-10)]):
        q = se3.quat_exp(w)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(se3.quat_to_mat(q), se3.so3_exp(w), atol=1e-12)
        if np.linalg.norm(w) < np.pi - 1e-6:
            np.testing.assert_allclose(se3.quat_log(q), w, atol=1e-10)
            np.testing.assert_allclose(se3.quat_log(-q), w, atol=1e-10)


def test_slerp_endpoints_constant_speed_and_shortest_path() -> None:
    rng = np.random.default_rng(9)
    for q0, q1 in zip(_random_quats(rng, 30), _random_quats(rng, 30), strict=True):
        np.testing.assert_allclose(se3.quat_slerp(q0, q1, 0.0), q0, atol=1e-12)
        end = se3.quat_slerp(q0, q1, 1.0)
        np.testing.assert_allclose(se3.quat_to_mat(end), se3.quat_to_mat(q1), atol=1e-12)
        r0, r1 = se3.quat_to_mat(q0), se3.quat_to_mat(q1)
        total = se3.rotation_angle(r0, r1)
        assert total <= np.pi + 1e-12
        for s in (0.25, 0.5, 0.8):
            rs = se3.quat_to_mat(se3.quat_slerp(q0, q1, s))
            assert se3.rotation_angle(r0, rs) == pytest.approx(s * total, abs=1e-9)
            np.testing.assert_allclose(se3.so3_slerp(r0, r1, s), rs, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_right_jacobian_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    w = _random_rotvecs(rng, 1, max_angle=3.0)[0]
    jr, jri = se3.so3_right_jacobian(w), se3.so3_right_jacobian_inv(w)
    np.testing.assert_allclose(jr @ jri, np.eye(3), atol=1e-10)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        # exp(w + d) = exp(w) exp(Jr d)
        fd = se3.so3_log(se3.so3_exp(w).T @ se3.so3_exp(w + d)) / eps
        np.testing.assert_allclose(fd, jr[:, k], atol=1e-5)
        # log(exp(w) exp(d)) = w + Jr⁻¹ d
        fd_inv = (se3.so3_log(se3.so3_exp(w) @ se3.so3_exp(d)) - w) / eps
        np.testing.assert_allclose(fd_inv, jri[:, k], atol=1e-5)
    small = np.array([1e-8, -2e-8, 3e-8])
    np.testing.assert_allclose(se3.so3_right_jacobian(small), np.eye(3), atol=1e-7)
    np.testing.assert_allclose(se3.so3_right_jacobian_inv(small), np.eye(3), atol=1e-7)


def test_rot6d_round_trip_and_projection() -> None:
    rng = np.random.default_rng(11)
    rs = np.array([se3.so3_exp(w) for w in _random_rotvecs(rng, 50)])
    d6 = se3.mat_to_rot6d(rs)
    assert d6.shape == (50, 6)
    np.testing.assert_array_equal(d6[:, :3], rs[:, 0, :])  # first two rows (UMI convention)
    np.testing.assert_allclose(se3.rot6d_to_mat(d6), rs, atol=1e-12)
    noisy = se3.rot6d_to_mat(d6 * 3.0 + rng.normal(scale=0.05, size=d6.shape))
    for r in noisy:
        _assert_rotation(r)
