from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zjhvo.errors import ShapeError
from zjhvo.geometry import (
    interpolate_poses,
    make_T,
    planar_T,
    pose3_of,
    quat_to_rotmat,
    relative_pose,
    rotmat_to_quat,
    se3_inverse,
    slerp,
    yaw_from_quat,
)


def _q(yaw):
    return np.array([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_quaternion_roundtrip(v):
    q = np.array(v) / np.linalg.norm(v)
    r = quat_to_rotmat(q)
    np.testing.assert_allclose(quat_to_rotmat(rotmat_to_quat(r)), r, atol=1e-12)
    if np.hypot(r[1, 0], r[0, 0]) > 1e-6:  # yaw is defined (not looking straight up or down)
        d = yaw_from_quat(q) - np.arctan2(r[1, 0], r[0, 0])
        assert abs(np.angle(np.exp(1j * d))) < 1e-9


def test_relative_pose_convention():
    # robot at origin facing +x, then 1 m ahead turned 90 deg left: a point 1 m ahead of frame i
    # is at the origin of frame j
    Ti = planar_T(0, 0, 0)
    Tj = planar_T(1, 0, np.pi / 2)
    T_rel = relative_pose(Ti, Tj)
    np.testing.assert_allclose(T_rel @ [1, 0, 0, 1], [0, 0, 0, 1], atol=1e-12)
    tx, ty, yaw = pose3_of(T_rel)
    assert yaw == pytest.approx(-np.pi / 2)
    np.testing.assert_allclose(se3_inverse(T_rel) @ T_rel, np.eye(4), atol=1e-12)


def test_interpolation_is_exact_for_constant_rate_and_flags_gaps():
    t = np.array([0, 100, 200, 10_000], dtype=np.int64)
    yaw = np.array([0.0, 0.2, 0.4, 0.6])
    xyz = np.stack([t / 100.0, np.zeros(4), np.zeros(4)], 1)
    q = np.stack([_q(a) for a in yaw])
    tq = np.array([-1, 0, 50, 150, 200, 300, 10_000, 10_001])
    pxyz, pq, has = interpolate_poses(t, xyz, q, tq, max_gap_ns=150)
    assert has.tolist() == [False, True, True, True, True, False, True, False]
    np.testing.assert_allclose(pxyz[2], [0.5, 0, 0])
    assert yaw_from_quat(pq[3]) == pytest.approx(0.3, abs=1e-12)
    assert np.isnan(pxyz[5]).all()


def test_slerp_takes_short_arc():
    q0, q1 = _q(0.1), -_q(0.3)  # same rotation as _q(0.3), other hemisphere
    assert yaw_from_quat(slerp(q0[None], q1[None], np.array([0.5]))[0]) == pytest.approx(0.2)


def test_shape_errors_are_value_errors():
    with pytest.raises(ShapeError, match="last axis 4"):
        quat_to_rotmat(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        rotmat_to_quat(np.zeros((2, 4)))
    assert make_T(np.zeros(3), _q(0)).shape == (4, 4)
