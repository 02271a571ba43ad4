"""Numpy SE(3): rigid-transform inverse and midpoint, quaternions (scalar last) and the elementary
rotations. Torch's batched pose maths is mgdepth.geometry."""

from __future__ import annotations

import numpy as np

# --------------------------------------------------------------------------- SE(3) in numpy


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4) via R^T."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def average_rigid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Midpoint of two sets of rigid transforms (n,4,4): mean translation, quaternion midpoint (the
    normalised sum of sign-aligned unit quaternions is the slerp midpoint)."""
    qa, qb = matrix_to_quaternion(a[:, :3, :3]), matrix_to_quaternion(b[:, :3, :3])
    qb = np.where((qa * qb).sum(-1, keepdims=True) < 0, -qb, qb)
    out = np.tile(np.eye(4), (a.shape[0], 1, 1))
    out[:, :3, :3] = quaternion_to_matrix(qa + qb)
    out[:, :3, 3] = 0.5 * (a[:, :3, 3] + b[:, :3, 3])
    return out


# --------------------------------------------------------------------------- quaternions


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (qx, qy, qz, qw) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (qx, qy, qz, qw) with qw >= 0.

    Shepperd's method: each matrix uses the largest of the four pivots, so no branch divides by a
    small number (stable for every rotation, including 180 degrees)."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    M = R.reshape(-1, 3, 3)
    m00, m11, m22 = M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]
    trace = m00 + m11 + m22
    pivots = np.stack([trace, m00, m11, m22], axis=1)
    choice = np.argmax(pivots, axis=1)
    q = np.empty((M.shape[0], 4), dtype=np.float64)
    for k in range(4):  # four formulas, each applied to the matrices whose pivot it is
        sel = choice == k
        if not np.any(sel):
            continue
        m = M[sel]
        if k == 0:
            s = 2.0 * np.sqrt(np.maximum(1.0 + trace[sel], 0.0))
            q[sel] = np.stack(
                [
                    (m[:, 2, 1] - m[:, 1, 2]) / s,
                    (m[:, 0, 2] - m[:, 2, 0]) / s,
                    (m[:, 1, 0] - m[:, 0, 1]) / s,
                    s / 4,
                ],
                axis=1,
            )
        elif k == 1:
            s = 2.0 * np.sqrt(np.maximum(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 0.0))
            q[sel] = np.stack(
                [
                    s / 4,
                    (m[:, 0, 1] + m[:, 1, 0]) / s,
                    (m[:, 0, 2] + m[:, 2, 0]) / s,
                    (m[:, 2, 1] - m[:, 1, 2]) / s,
                ],
                axis=1,
            )
        elif k == 2:
            s = 2.0 * np.sqrt(np.maximum(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 0.0))
            q[sel] = np.stack(
                [
                    (m[:, 0, 1] + m[:, 1, 0]) / s,
                    s / 4,
                    (m[:, 1, 2] + m[:, 2, 1]) / s,
                    (m[:, 0, 2] - m[:, 2, 0]) / s,
                ],
                axis=1,
            )
        else:
            s = 2.0 * np.sqrt(np.maximum(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], 0.0))
            q[sel] = np.stack(
                [
                    (m[:, 0, 2] + m[:, 2, 0]) / s,
                    (m[:, 1, 2] + m[:, 2, 1]) / s,
                    s / 4,
                    (m[:, 1, 0] - m[:, 0, 1]) / s,
                ],
                axis=1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(shape + (4,))


# --------------------------------------------------------------------------- elementary rotations

def rotation_x(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x (right-handed)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
