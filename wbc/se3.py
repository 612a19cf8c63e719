"""Rigid-body math on plain numpy arrays: rotations, quaternions (wxyz) and 4x4 transforms.

Conventions: quaternions are stored ``w, x, y, z`` (MuJoCo order) and converted to
Pinocchio's ``x, y, z, w`` only through :func:`quat_wxyz_to_xyzw` / :func:`quat_xyzw_to_wxyz`.
A transform ``T_a_b`` maps coordinates in frame ``b`` into frame ``a``.

Nothing here imports mujoco, torch or pinocchio.
"""

from __future__ import annotations

import math

import numpy as np

_EPS = 1e-12


def skew(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix, ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> unit quaternion with w >= 0."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (..., 4) x (..., 4) -> (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), wxyz."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz (..., 4) -> rotation matrix (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def quat_to_rows(q: np.ndarray) -> list[list[float]]:
    """Unit quaternion wxyz (4,) -> the rows of its (3, 3) matrix as Python floats.

    :func:`quat_to_mat` for one quaternion, in scalar arithmetic (the controller's hot path:
    a few µs cheaper than numpy on (4,)); normalised first.

    Raises:
        ValueError: a zero or non-finite quaternion.
    """
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"quaternion {q!r} is zero or not finite")
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion wxyz (4,) with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        )
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array(
            [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        )
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array(
            [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array(
            [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
        )
    return quat_normalize(q)


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """The one place where MuJoCo order (wxyz) becomes Pinocchio order (xyzw)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """The one place where Pinocchio order (xyzw) becomes MuJoCo order (wxyz)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` [rad], (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` [rad], (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` [rad], (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_mat(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, then y, then z) -> (3, 3): ``Rz(y) @ Ry(p) @ Rx(r)``."""
    r, p, y = rpy
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def mat_to_rpy(r: np.ndarray) -> np.ndarray:
    """(3, 3) -> URDF roll-pitch-yaw (3,), the inverse of :func:`rpy_to_mat`."""
    r = np.asarray(r, dtype=float)
    pitch = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    if np.hypot(r[0, 0], r[1, 0]) < 1e-9:  # gimbal lock: put all of the yaw into roll
        roll = np.arctan2(-r[1, 2], r[1, 1])
        yaw = 0.0
    else:
        roll = np.arctan2(r[2, 1], r[2, 2])
        yaw = np.arctan2(r[1, 0], r[0, 0])
    return np.array([roll, pitch, yaw])


def make_T(r: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    """Rotation (3, 3) and translation (3,) -> homogeneous transform (4, 4)."""
    t = np.eye(4)
    if r is not None:
        t[:3, :3] = r
    if p is not None:
        t[:3, 3] = p
    return t


def inv_T(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (..., 4, 4)."""
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad] -> rotation matrix (3, 3) (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w)
    k = skew(w)
    if th < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + np.sin(th) / th * k + (1.0 - np.cos(th)) / th**2 * k @ k


def so3_log(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) [rad] with norm in [0, pi]."""
    q = mat_to_quat(r)
    v = q[1:]
    s = np.linalg.norm(v)
    if s < _EPS:
        return 2.0 * v  # first order, exact in the limit
    th = 2.0 * np.arctan2(s, q[0])
    return th * v / s


def rotation_angle(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Geodesic angle [rad] between two rotations (3, 3)."""
    return float(np.linalg.norm(so3_log(r_a.T @ r_b)))


def mat_to_quat_batch(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions wxyz (..., 4) with w >= 0.

    The vectorised form of :func:`mat_to_quat`: for each matrix the largest of the four
    candidate denominators (Shepperd's method) is used, so it is exact near 180° as well.
    """
    r = np.asarray(r, dtype=float)
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # Four times the squares of w, x, y, z; pick the largest per matrix.
    d = np.stack(
        [
            1.0 + r00 + r11 + r22,
            1.0 + r00 - r11 - r22,
            1.0 - r00 + r11 - r22,
            1.0 - r00 - r11 + r22,
        ],
        axis=-1,
    )
    k = np.argmax(d, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(d, k[..., None], axis=-1)[..., 0], _EPS))
    cand = np.stack(
        [
            np.stack([0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s], axis=-1),
            np.stack([(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s], axis=-1),
            np.stack([(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s], axis=-1),
            np.stack([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s], axis=-1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def quat_exp(w: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad] -> unit quaternion wxyz (4,) of the same rotation."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    if th < 1e-8:
        q = np.concatenate([[1.0], 0.5 * w])  # second-order exact: cos(th/2) ~ 1 - th²/8
        return q / np.linalg.norm(q)
    return np.concatenate([[np.cos(0.5 * th)], np.sin(0.5 * th) / th * w])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz (4,) -> rotation vector (3,) [rad], norm in [0, pi].

    ``q`` and ``-q`` give the same result (the shorter way round is taken).
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    if q[0] < 0.0:
        q = -q
    v = q[1:]
    s = float(np.linalg.norm(v))
    if s < _EPS:
        return 2.0 * v
    return 2.0 * np.arctan2(s, q[0]) / s * v


def quat_slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions wxyz (4,), shortest path.

    Args:
        q0: (4,) start, returned at ``s = 0``.
        q1: (4,) end, returned (up to sign) at ``s = 1``.
        s: interpolation parameter [-], usually in [0, 1].

    Returns:
        (4,) ``q0 ⊗ exp(s · log(q0⁻¹ ⊗ q1))``: constant angular velocity from q0 to q1.
    """
    return quat_mul(q0, quat_exp(s * quat_log(quat_mul(quat_conj(q0), q1))))


def so3_slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation of rotations (3, 3): ``r0 @ exp(s · log(r0ᵀ r1))``."""
    r0 = np.asarray(r0, dtype=float)
    return r0 @ so3_exp(s * so3_log(r0.T @ np.asarray(r1, dtype=float)))


def so3_right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3) (3, 3) at rotation vector ``w`` (3,) [rad].

    ``so3_exp(w + dw) ≈ so3_exp(w) @ so3_exp(so3_right_jacobian(w) @ dw)``.
    """
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    k = skew(w)
    if th < 1e-6:
        return np.eye(3) - 0.5 * k + k @ k / 6.0
    return np.eye(3) - (1.0 - np.cos(th)) / th**2 * k + (th - np.sin(th)) / th**3 * k @ k


def so3_right_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_right_jacobian` (3, 3), for ``|w| < pi`` [rad].

    ``so3_log(so3_exp(w) @ so3_exp(dw)) ≈ w + so3_right_jacobian_inv(w) @ dw``.
    """
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    k = skew(w)
    if th < 1e-6:
        return np.eye(3) + 0.5 * k + k @ k / 12.0
    c = 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * k + c * k @ k


def mat_to_rot6d(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> 6-D representation (..., 6).

    UMI / pytorch3d convention: the first two *rows* of the matrix, concatenated.
    """
    r = np.asarray(r, dtype=float)
    return r[..., :2, :].reshape(r.shape[:-2] + (6,)).copy()


def rot6d_to_mat(d6: np.ndarray) -> np.ndarray:
    """6-D representation (..., 6) -> rotation matrices (..., 3, 3) (Gram-Schmidt).

    The inverse of :func:`mat_to_rot6d` on rotations; any (..., 6) whose two halves are not
    parallel maps to the nearest rotation in the Gram-Schmidt sense (a network output).
    """
    d6 = np.asarray(d6, dtype=float)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-2)
