"""SE(3) and quaternion helpers, vectorised over leading axes. No I/O.

Convention
----------
- Quaternions are stored ``(qx, qy, qz, qw)`` (ROS order), Hamilton, unit norm.
- ``T_a_b`` is a 4x4 matrix that maps coordinates in frame ``b`` into frame ``a``.
- A pose ``T_map_ego`` maps ego coordinates into the map frame.
- The relative pose of a pair (i, j) is ``T_rel = inv(T_map_ego[j]) @ T_map_ego[i]``: it maps
  points of ego frame i into ego frame j. Its 3-DoF form is ``(tx, ty, yaw)`` with
  ``yaw = atan2(R[1, 0], R[0, 0])``.
"""

from __future__ import annotations

import numpy as np

from .errors import ShapeError

#: The largest magnitude any number of a pose may have (a position in metres, a rotation entry):
#: the Earth's circumference is 4e7 m, and past this an alignment's sums of squares lose every
#: digit (1e308 overflows them to inf). Pose files and converted frames beyond it are refused.
MAX_POSE_VALUE = 1e9


def quat_to_rotmat(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` xyzw -> rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ShapeError(f"quaternions must have last axis 4, got shape {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` xyzw with ``qw >= 0``."""
    r = np.asarray(r, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ShapeError(f"rotation matrices must be (..., 3, 3), got shape {r.shape}")
    flat = r.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    tr = flat[:, 0, 0] + flat[:, 1, 1] + flat[:, 2, 2]
    # Choose, per matrix, the numerically best of the four branches.
    cand = np.stack([tr, flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]], axis=1)
    branch = np.argmax(cand, axis=1)
    for b in range(4):
        m = flat[branch == b]
        if m.size == 0:
            continue
        if b == 0:
            s = np.sqrt(1.0 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]) * 2
            q = np.stack(
                [
                    (m[:, 2, 1] - m[:, 1, 2]) / s,
                    (m[:, 0, 2] - m[:, 2, 0]) / s,
                    (m[:, 1, 0] - m[:, 0, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
        elif b == 1:
            s = np.sqrt(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]) * 2
            q = np.stack(
                [
                    0.25 * s,
                    (m[:, 0, 1] + m[:, 1, 0]) / s,
                    (m[:, 0, 2] + m[:, 2, 0]) / s,
                    (m[:, 2, 1] - m[:, 1, 2]) / s,
                ],
                axis=1,
            )
        elif b == 2:
            s = np.sqrt(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2]) * 2
            q = np.stack(
                [
                    (m[:, 0, 1] + m[:, 1, 0]) / s,
                    0.25 * s,
                    (m[:, 1, 2] + m[:, 2, 1]) / s,
                    (m[:, 0, 2] - m[:, 2, 0]) / s,
                ],
                axis=1,
            )
        else:
            s = np.sqrt(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1]) * 2
            q = np.stack(
                [
                    (m[:, 0, 2] + m[:, 2, 0]) / s,
                    (m[:, 1, 2] + m[:, 2, 1]) / s,
                    0.25 * s,
                    (m[:, 1, 0] - m[:, 0, 1]) / s,
                ],
                axis=1,
            )
        out[branch == b] = q
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1
    return out.reshape(r.shape[:-2] + (4,))


def make_T(xyz: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """Translations ``(..., 3)`` and quaternions ``(..., 4)`` -> homogeneous ``(..., 4, 4)``."""
    xyz = np.asarray(xyz, dtype=np.float64)
    r = quat_to_rotmat(q_xyzw)
    t = np.zeros(r.shape[:-2] + (4, 4))
    t[..., :3, :3] = r
    t[..., :3, 3] = xyz
    t[..., 3, 3] = 1.0
    return t


def se3_inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses R^T, not a general inverse)."""
    t = np.asarray(t, dtype=np.float64)
    r = t[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_pose(T_map_ego_i: np.ndarray, T_map_ego_j: np.ndarray) -> np.ndarray:
    """``T_rel = inv(T_map_ego_j) @ T_map_ego_i`` ``(..., 4, 4)``: ego i -> ego j."""
    return se3_inverse(T_map_ego_j) @ np.asarray(T_map_ego_i, dtype=np.float64)


def yaw_of(t_or_r: np.ndarray) -> np.ndarray:
    """Yaw ``atan2(R[1,0], R[0,0])`` in radians of ``(..., 4, 4)`` or ``(..., 3, 3)``."""
    a = np.asarray(t_or_r, dtype=np.float64)
    return np.arctan2(a[..., 1, 0], a[..., 0, 0])


def yaw_from_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """Yaw (rad) of quaternions ``(..., 4)``, equal to ``yaw_of(quat_to_rotmat(q))``."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def pose3_of(t_rel: np.ndarray) -> np.ndarray:
    """3-DoF ``(tx, ty, yaw)`` ``(..., 3)`` of relative poses ``(..., 4, 4)``."""
    t_rel = np.asarray(t_rel, dtype=np.float64)
    return np.stack([t_rel[..., 0, 3], t_rel[..., 1, 3], yaw_of(t_rel)], axis=-1)


def planar_T(x: np.ndarray, y: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Planar poses ``(...)`` -> ``(..., 4, 4)`` rotations about z."""
    x, y, yaw = np.broadcast_arrays(
        np.asarray(x, float), np.asarray(y, float), np.asarray(yaw_rad, float)
    )
    t = np.zeros(x.shape + (4, 4))
    c, s = np.cos(yaw), np.sin(yaw)
    t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1] = c, -s, s, c
    t[..., 2, 2] = 1.0
    t[..., 3, 3] = 1.0
    t[..., 0, 3], t[..., 1, 3] = x, y
    return t


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of xyzw quaternions ``(N, 4)`` at ``alpha`` ``(N,)``.

    Takes the shorter arc (flips ``q1`` where ``dot < 0``); falls back to normalised linear
    interpolation for nearly equal quaternions.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64).copy()
    a = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def interpolate_poses(
    t_src_ns: np.ndarray,
    xyz: np.ndarray,
    q_xyzw: np.ndarray,
    t_query_ns: np.ndarray,
    max_gap_ns: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate a sorted pose stream at query stamps: linear in translation, SLERP in rotation.

    Args:
        t_src_ns: ``(M,)`` int64, strictly increasing sample stamps.
        xyz: ``(M, 3)`` translations; q_xyzw: ``(M, 4)`` unit quaternions.
        t_query_ns: ``(N,)`` int64 query stamps.
        max_gap_ns: a query whose bracketing samples are further apart than this has no pose.

    Returns:
        ``(xyz (N, 3), q (N, 4), has_pose (N,) bool)``; rows without a pose are NaN.
    """
    t_src = np.asarray(t_src_ns, dtype=np.int64)
    tq = np.asarray(t_query_ns, dtype=np.int64)
    n = tq.shape[0]
    out_xyz = np.full((n, 3), np.nan)
    out_q = np.full((n, 4), np.nan)
    has = np.zeros(n, dtype=bool)
    if t_src.size == 0 or n == 0:
        return out_xyz, out_q, has
    k = np.searchsorted(t_src, tq, side="right") - 1  # t_src[k] <= tq
    exact = (k >= 0) & (t_src[np.clip(k, 0, None)] == tq)
    inside = (k >= 0) & (k < t_src.size - 1)
    k0 = np.clip(k, 0, t_src.size - 2) if t_src.size > 1 else np.zeros_like(k)
    if t_src.size > 1:
        gap = t_src[k0 + 1] - t_src[k0]
        ok = inside & (gap <= max_gap_ns)
        idx = np.nonzero(ok)[0]
        if idx.size:
            a0 = k0[idx]
            alpha = (tq[idx] - t_src[a0]).astype(np.float64) / gap[idx].astype(np.float64)
            out_xyz[idx] = xyz[a0] + alpha[:, None] * (xyz[a0 + 1] - xyz[a0])
            out_q[idx] = slerp(q_xyzw[a0], q_xyzw[a0 + 1], alpha)
            has[idx] = True
    # A query exactly on a sample (including the last one) takes that sample.
    ex = np.nonzero(exact & ~has)[0]
    if ex.size:
        out_xyz[ex] = xyz[k[ex]]
        out_q[ex] = q_xyzw[k[ex]]
        has[ex] = True
    return out_xyz, out_q, has


def is_rotation(r: np.ndarray, tol: float = 1e-6) -> bool:
    """True when ``r`` ``(3, 3)`` is orthonormal with determinant +1 (within ``tol``)."""
    r = np.asarray(r, dtype=np.float64)
    return bool(
        r.shape == (3, 3)
        and np.all(np.isfinite(r))
        and np.allclose(r @ r.T, np.eye(3), atol=tol)
        and abs(np.linalg.det(r) - 1.0) < tol
    )
