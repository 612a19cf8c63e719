"""Rotations as 6-D vectors (Zhou et al. 2019) and poses relative to an anchor, as UMI does.

A rotation matrix ``R`` is written as its first two columns, ``d6 = [R[:, 0], R[:, 1]]``; the
way back orthonormalises them with Gram-Schmidt, so any 6-vector whose halves are not
parallel maps to a rotation. A pose's 9-D vector is ``[p (3) [m], d6 (6)]``; an action adds
the gripper width, ``[p, d6, width]`` (10-D).

Relative poses (UMI's ``relative`` action space)::

    T_anchor_k = inv(T_odom_anchor) @ T_odom_k        (what the policy sees and outputs)
    T_odom_k   = T_odom_anchor @ T_anchor_k           (what the runtime executes)

Numpy only, batched over leading dimensions.
"""

from __future__ import annotations

import numpy as np


class PoseError(ValueError):
    """An array that is not the pose, rotation or 6-D vector it should be."""


def _check(a: np.ndarray, tail: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.shape[a.ndim - len(tail) :] != tail:
        raise PoseError(f"{name} must end in shape {tail}, got {a.shape}")
    return a


def axis_angle_to_matrix(w: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle [rad] -> (..., 3, 3) rotation matrices (Rodrigues)."""
    w = _check(w, (3,), "axis-angle")
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    k = w / np.where(th > 1e-12, th, 1.0)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    z = np.zeros_like(kx)
    K = np.stack([z, -kz, ky, kz, z, -kx, -ky, kx, z], axis=-1).reshape(*w.shape[:-1], 3, 3)
    s, c = np.sin(th)[..., None], np.cos(th)[..., None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def matrix_to_rot6d(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 6): the first two columns, column after column."""
    r = _check(r, (3, 3), "rotation")
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two halves.

    Raises:
        PoseError: a half has zero length, or the halves are parallel.
    """
    d6 = _check(d6, (6,), "rot6d")
    a, b = d6[..., :3], d6[..., 3:]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(na < 1e-9):
        raise PoseError("rot6d first column has zero length")
    x = a / na
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-9):
        raise PoseError("rot6d columns are parallel")
    y = b / nb
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def pose_to_matrix(pos: np.ndarray, axis_angle: np.ndarray) -> np.ndarray:
    """(..., 3) position [m] and (..., 3) axis-angle [rad] -> (..., 4, 4) transforms."""
    pos = _check(pos, (3,), "position")
    T = np.zeros(pos.shape[:-1] + (4, 4))
    T[..., :3, :3] = axis_angle_to_matrix(axis_angle)
    T[..., :3, 3] = pos
    T[..., 3, 3] = 1.0
    return T


def inv_transform(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms -> their inverses."""
    T = _check(T, (4, 4), "transform")
    out = np.zeros_like(T)
    rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def relative(T_odom_anchor: np.ndarray, T_odom_k: np.ndarray) -> np.ndarray:
    """``inv(T_odom_anchor) @ T_odom_k``: anchor (..., 4, 4) broadcast over (..., N, 4, 4)."""
    return inv_transform(T_odom_anchor)[..., None, :, :] @ _check(T_odom_k, (4, 4), "poses")


def absolute(T_odom_anchor: np.ndarray, T_anchor_k: np.ndarray) -> np.ndarray:
    """``T_odom_anchor @ T_anchor_k``: the inverse of :func:`relative`."""
    return _check(T_odom_anchor, (4, 4), "anchor")[..., None, :, :] @ _check(
        T_anchor_k, (4, 4), "poses"
    )


def matrix_to_pose9(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 9) ``[p, rot6d]``."""
    T = _check(T, (4, 4), "transform")
    return np.concatenate([T[..., :3, 3], matrix_to_rot6d(T[..., :3, :3])], axis=-1)


def pose9_to_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 9) ``[p, rot6d]`` -> (..., 4, 4)."""
    v = _check(v, (9,), "pose9")
    T = np.zeros(v.shape[:-1] + (4, 4))
    T[..., :3, :3] = rot6d_to_matrix(v[..., 3:])
    T[..., :3, 3] = v[..., :3]
    T[..., 3, 3] = 1.0
    return T


__all__ = [
    "PoseError",
    "absolute",
    "axis_angle_to_matrix",
    "inv_transform",
    "matrix_to_pose9",
    "matrix_to_rot6d",
    "pose9_to_matrix",
    "pose_to_matrix",
    "relative",
    "rot6d_to_matrix",
]
