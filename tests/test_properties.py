"""Property-based tests (hypothesis) of three contracts that everything else leans on:

1. geometry: the quaternion / SE(3) conventions of ``zjhvo.geometry`` (and the rotation angles of
   ``zjhvo.evaluation.metrics``), checked against independent formulas written here (a Hamilton
   product, a quaternion sandwich, 2D rigid motions, ``2 atan2(|v|, |w|)``), never against the
   module's own helpers;
2. the image store ``images.h5`` (schema 2 as DESIGN.md lays it out, and schema 1 for reading and
   migrating): arbitrary byte blobs come back exactly, through zjhvo's reader and through plain h5py;
3. the pose-file readers of ``zjhvo eval`` (TUM, KITTI with and without ``times.txt``, relative
   3-DoF): files written here, with varied formatting, read back to the same poses and stamps; a
   malformed line gives a ``ZjhvoError`` naming its line number.
"""

from __future__ import annotations

import json
import math
import re
import tempfile
from decimal import Decimal
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from zjhvo.errors import ZjhvoError
from zjhvo.evaluation.metrics import rotation_angle, so3_angle
from zjhvo.evaluation.trajectory import read_trajectory
from zjhvo.geometry import (
    interpolate_poses,
    is_rotation,
    make_T,
    planar_T,
    pose3_of,
    quat_to_rotmat,
    relative_pose,
    rotmat_to_quat,
    se3_inverse,
    slerp,
    yaw_from_quat,
    yaw_of,
)
from zjhvo.layout.images import ImageReader, ImageWriter, camera_images, check_store

FAST = settings(max_examples=50, deadline=None)
IO = settings(max_examples=20, deadline=None)


# ================================================================== independent reference maths
def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q v q*`` for a unit quaternion: the rotated vector."""
    return hamilton(hamilton(q, np.array([*v, 0.0])), conj(q))[:3]


def sandwich_matrix(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of unit ``q`` whose columns are the rotated unit axes."""
    return np.stack([rotate(q, e) for e in np.eye(3)], axis=1)


def quat_angle(q: np.ndarray) -> float:
    """Rotation angle in [0, pi] of a unit quaternion, ``2 atan2(|v|, |w|)`` (exact near 0, pi)."""
    return 2.0 * math.atan2(float(np.linalg.norm(q[:3])), abs(float(q[3])))


def quat_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation between two unit quaternions."""
    return quat_angle(hamilton(conj(a), b))


def wrap(a: float) -> float:
    """An angle into (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# ======================================================================= strategies: rotations
coord = st.floats(-1.0, 1.0, allow_nan=False)
raw_quat = (
    st.tuples(coord, coord, coord, coord).map(np.array).filter(lambda v: np.linalg.norm(v) >= 1e-3)
)
axis = st.tuples(coord, coord, coord).map(np.array).filter(lambda v: np.linalg.norm(v) >= 1e-3)
#: angles where formulas lose digits: near 0 and near pi (either side of pi: q and -q)
edge_angle = st.one_of(
    st.floats(0.0, 1e-4),
    st.floats(math.pi - 1e-4, math.pi),
    st.sampled_from([0.0, 1e-300, 1e-12, math.pi, math.nextafter(math.pi, 0.0)]),
    st.floats(0.0, math.pi),
)


@st.composite
def unit_quat(draw) -> np.ndarray:
    """Unit quaternions: uniform-ish from a box, or from an axis and an angle near 0 or pi."""
    if draw(st.booleans()):
        v = draw(raw_quat)
        return v / np.linalg.norm(v)
    a = draw(axis)
    a = a / np.linalg.norm(a)
    th = draw(edge_angle)
    q = np.array([*(a * math.sin(th / 2)), math.cos(th / 2)])
    q = q / np.linalg.norm(q)
    return -q if draw(st.booleans()) else q


translation = st.tuples(*[st.floats(-1e3, 1e3, allow_nan=False)] * 3).map(np.array)


@st.composite
def pose(draw) -> np.ndarray:
    return make_T(draw(translation), draw(unit_quat()))


# ============================================================================ 1. geometry
@FAST
@given(unit_quat())
def test_quat_to_rotmat_is_the_hamilton_sandwich_and_a_rotation(q):
    R = quat_to_rotmat(q)
    np.testing.assert_allclose(R, sandwich_matrix(q), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1.0) < 1e-12
    assert is_rotation(R)


@FAST
@given(unit_quat())
def test_rotmat_to_quat_round_trip_up_to_sign_with_qw_non_negative(q):
    back = rotmat_to_quat(quat_to_rotmat(q))
    assert back.shape == (4,)
    assert back[3] >= 0.0
    assert abs(np.linalg.norm(back) - 1.0) < 1e-12
    s = 1.0 if float(np.dot(back, q)) >= 0 else -1.0
    np.testing.assert_allclose(back, s * q, atol=1e-12)
    # and from the independent matrix too
    np.testing.assert_allclose(
        sandwich_matrix(rotmat_to_quat(sandwich_matrix(q))), sandwich_matrix(q), atol=1e-12
    )


@settings(max_examples=20, deadline=None)
@given(st.lists(unit_quat(), min_size=1, max_size=6))
def test_rotation_helpers_vectorise_over_leading_axes(qs):
    Q = np.stack(qs)
    R = quat_to_rotmat(Q)
    assert R.shape == (len(qs), 3, 3)
    for k, q in enumerate(qs):
        np.testing.assert_allclose(R[k], quat_to_rotmat(q), atol=0)
    back = rotmat_to_quat(R.reshape(1, len(qs), 3, 3))
    assert back.shape == (1, len(qs), 4)
    for k in range(len(qs)):
        np.testing.assert_allclose(back[0, k], rotmat_to_quat(R[k]), atol=1e-15)


@FAST
@given(unit_quat(), unit_quat())
def test_quaternion_product_is_matrix_product(a, b):
    np.testing.assert_allclose(
        quat_to_rotmat(hamilton(a, b)), quat_to_rotmat(a) @ quat_to_rotmat(b), atol=1e-12
    )


@FAST
@given(pose())
def test_se3_inverse_identities(T):
    inv = se3_inverse(T)
    np.testing.assert_allclose(T @ inv, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(inv @ T, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(se3_inverse(inv), T, atol=1e-9)
    # against the written-out inverse [R^T, -R^T t]
    R, t = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(inv, rigid(R.T, -R.T @ t), atol=1e-9)
    np.testing.assert_array_equal(inv[3], [0, 0, 0, 1])


@FAST
@given(translation, unit_quat())
def test_make_T_maps_points_as_the_sandwich(t, q):
    T = make_T(t, q)
    p = np.array([0.3, -1.7, 2.5])
    np.testing.assert_allclose((T @ [*p, 1.0])[:3], rotate(q, p) + t, atol=1e-9)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


@FAST
@given(pose(), pose(), pose(), translation)
def test_relative_pose_maps_ego_i_into_ego_j_and_composes(Ti, Tj, Tk, p):
    rel = relative_pose(Ti, Tj)
    # a point of ego i, seen from ego j: R_j^T (R_i p + t_i - t_j)
    Ri, ti, Rj, tj = Ti[:3, :3], Ti[:3, 3], Tj[:3, :3], Tj[:3, 3]
    want = Rj.T @ (Ri @ p + ti - tj)
    np.testing.assert_allclose((rel @ [*p, 1.0])[:3], want, atol=1e-8)
    np.testing.assert_allclose(Tj @ rel, Ti, atol=1e-8)
    np.testing.assert_allclose(relative_pose(Ti, Ti), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(relative_pose(Ti, Tk), relative_pose(Tj, Tk) @ rel, atol=1e-7)


@FAST
@given(unit_quat())
def test_yaw_is_the_heading_of_the_rotated_x_axis(q):
    x = rotate(q, np.array([1.0, 0.0, 0.0]))
    assume(math.hypot(x[0], x[1]) > 1e-6)  # yaw undefined when x points straight up or down
    want = math.atan2(x[1], x[0])
    got_R = float(yaw_of(quat_to_rotmat(q)))
    got_T = float(yaw_of(make_T(np.zeros(3), q)))
    got_q = float(yaw_from_quat(q))
    for got in (got_R, got_T, got_q):
        assert -math.pi <= got <= math.pi
        assert abs(wrap(got - want)) < 1e-9


@FAST
@given(
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-10, 10),
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-10, 10),
)
def test_planar_relative_pose3_matches_2d_rigid_motion(xi, yi, ai, xj, yj, aj):
    Ti, Tj = planar_T(xi, yi, ai), planar_T(xj, yj, aj)
    for T, a in ((Ti, ai), (Tj, aj)):
        assert is_rotation(T[:3, :3])
        np.testing.assert_allclose(T[2], [0, 0, 1, 0], atol=0)
        assert abs(wrap(float(yaw_of(T)) - a)) < 1e-12
    tx, ty, dyaw = pose3_of(relative_pose(Ti, Tj))
    # the position of ego i in ego j: rotate (p_i - p_j) by -yaw_j
    dx, dy = xi - xj, yi - yj
    c, s = math.cos(aj), math.sin(aj)
    assert abs(tx - (c * dx + s * dy)) < 1e-9
    assert abs(ty - (-s * dx + c * dy)) < 1e-9
    assert abs(wrap(dyaw - (ai - aj))) < 1e-9
    assert -math.pi <= dyaw <= math.pi


@FAST
@given(unit_quat())
def test_so3_angle_against_the_quaternion_angle_near_zero_and_pi(q):
    R = quat_to_rotmat(q)
    want = quat_angle(q)
    got = float(so3_angle(R))
    assert 0.0 <= got <= math.pi
    assert abs(got - want) <= 1e-12 + 1e-9 * want
    # the trace formula (the KITTI devkit's) loses digits near 0 and pi, never more than ~1e-8
    assert abs(float(rotation_angle(R)) - want) < 1e-7
    # vectorised over leading axes
    np.testing.assert_allclose(so3_angle(np.stack([R, R.T])), [got, got], atol=1e-12)


@FAST
@given(unit_quat(), unit_quat(), st.floats(0.0, 1.0))
def test_slerp_walks_the_shorter_arc_at_constant_speed(q0, q1, a):
    out = slerp(q0[None], q1[None], np.array([a]))[0]
    assert abs(np.linalg.norm(out) - 1.0) < 1e-12
    total = quat_distance(q0, q1)  # <= pi: the shorter arc
    assert abs(quat_distance(q0, out) - a * total) < 1e-9
    assert abs(quat_distance(out, q1) - (1.0 - a) * total) < 1e-9
    ends = slerp(np.stack([q0, q0]), np.stack([q1, q1]), np.array([0.0, 1.0]))
    np.testing.assert_allclose(ends[0], q0, atol=1e-12)
    assert quat_distance(ends[1], q1) < 1e-9


@st.composite
def pose_stream(draw):
    m = draw(st.integers(1, 8))
    steps = draw(st.lists(st.integers(1, 1000), min_size=m, max_size=m))
    t = np.cumsum(steps).astype(np.int64)
    xyz = np.array([draw(translation) for _ in range(m)])
    q = np.stack([draw(unit_quat()) for _ in range(m)])
    hits = st.sampled_from(t.tolist())
    queries = draw(st.lists(st.one_of(hits, st.integers(0, int(t[-1]) + 5)), max_size=12))
    gap = draw(st.one_of(st.integers(1, 1000), st.sampled_from(steps)))  # a gap equal to max
    return t, xyz, q, np.array(queries, dtype=np.int64), gap


@settings(max_examples=40, deadline=None)
@given(pose_stream())
def test_interpolate_poses_linear_slerp_and_gap_flags(stream):
    t, xyz, q, tq, gap = stream
    got_xyz, got_q, has = interpolate_poses(t, xyz, q, tq, gap)
    for k, s in enumerate(tq.tolist()):
        if s in t.tolist():  # on a sample: that sample, whatever the gaps around it
            m = t.tolist().index(s)
            assert has[k]
            np.testing.assert_allclose(got_xyz[k], xyz[m], atol=1e-9)
            assert quat_distance(got_q[k], q[m]) < 1e-9
            continue
        inside = t[0] < s < t[-1]
        if not inside or (t[np.searchsorted(t, s)] - t[np.searchsorted(t, s) - 1]) > gap:
            assert not has[k]
            assert np.all(np.isnan(got_xyz[k])) and np.all(np.isnan(got_q[k]))
            continue
        b = int(np.searchsorted(t, s))
        a = b - 1
        alpha = (s - t[a]) / (t[b] - t[a])
        assert has[k]
        np.testing.assert_allclose(got_xyz[k], xyz[a] + alpha * (xyz[b] - xyz[a]), atol=1e-9)
        total = quat_distance(q[a], q[b])
        assert abs(quat_distance(q[a], got_q[k]) - alpha * total) < 1e-9
        assert abs(quat_distance(got_q[k], q[b]) - (1 - alpha) * total) < 1e-9


# ============================================================================ 2. image store
cam_name = st.from_regex(r"[a-z][a-z0-9_]{0,11}", fullmatch=True)
blob = st.binary(min_size=0, max_size=2000)


@st.composite
def image_store(draw):
    cams = draw(st.lists(cam_name, min_size=1, max_size=3, unique=True))
    n = draw(st.integers(0, 30) if draw(st.integers(0, 9)) == 0 else st.integers(1, 30))
    images = {c: draw(st.lists(blob, min_size=n, max_size=n)) for c in cams}
    stamps = {}
    for c in cams:
        t0 = draw(st.integers(-(10**18), 10**18))
        steps = draw(st.lists(st.integers(1, 10**9), min_size=n, max_size=n))
        stamps[c] = (t0 + np.cumsum(np.array(steps, dtype=np.int64))).tolist()
    batch = draw(st.integers(1, 12))
    chunk = draw(st.sampled_from([None, 16, 100, 1000, 4096, 1 << 20]))
    return tuple(cams), n, images, stamps, batch, chunk


def _write_v2(p: Path, cams, n, images, stamps, batch, chunk) -> None:
    w = ImageWriter(p, cams, batch=batch, chunk_bytes=chunk)
    for c in cams:
        w.describe(c, "jpeg" if len(c) % 2 else "png", "source")
    for k in range(n):
        assert w.append({c: images[c][k] for c in cams}, {c: stamps[c][k] for c in cams}) == k
    w.close()


@IO
@given(image_store())
def test_image_store_round_trips_every_blob(store):
    cams, n, images, stamps, batch, chunk = store
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "images.h5"
        _write_v2(p, cams, n, images, stamps, batch, chunk)

        # the layout as DESIGN.md gives it, read with plain h5py
        with h5py.File(p, "r") as h:
            assert int(h.attrs["schema_version"]) == 2
            assert json.loads(h.attrs["cameras"]) == list(cams)
            for c in cams:
                data, off, t = h[c]["bytes"], h[c]["offsets"], h[c]["t_ns"]
                assert data.dtype == np.uint8 and data.ndim == 1
                assert off.dtype == np.int64 and off.shape == (n + 1,)
                assert t.dtype == np.int64 and t.shape == (n,)
                d_, o_ = data[:], off[:]
                assert o_[0] == 0 and o_[-1] == d_.size
                assert [d_[o_[k] : o_[k + 1]].tobytes() for k in range(n)] == images[c]
                assert t[:].tolist() == stamps[c]
                assert h[c].attrs["codec"] == ("jpeg" if len(c) % 2 else "png")

        assert check_store(p, list(cams), n, 2) == []

        r = ImageReader(p)
        try:
            for c in cams:
                assert r.count(c) == n
                assert r.t_ns(c).tolist() == stamps[c]
                assert r.codec(c) == ("jpeg" if len(c) % 2 else "png")
                if n:
                    assert r.camera(c).direct  # the public-call fast path, verified
                # backwards, then forwards: the chunk positions cached on the way stay right
                for k in [*range(n - 1, -1, -1), *range(n)]:
                    got = r.read(c, k)
                    assert got.dtype == np.uint8
                    assert got.tobytes() == images[c][k]
                for k in (n, -1):
                    with pytest.raises(IndexError):
                        r.read(c, k)
        finally:
            r.close()
        for c in cams:
            with camera_images(p, c, 2) as (read, codec):
                assert [read(k).tobytes() for k in range(n)] == images[c]


@settings(max_examples=15, deadline=None)
@given(image_store(), st.data())
def test_check_store_finds_a_repeated_stamp_and_a_wrong_frame_count(store, data):
    cams, n, images, stamps, batch, chunk = store
    assume(n >= 2)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "images.h5"
        _write_v2(p, cams, n, images, stamps, batch, chunk)
        assert check_store(p, list(cams), n, 2) == []
        assert any(f.startswith(f"camera {cams[0]}:") for f in check_store(p, list(cams), n + 1, 2))
        cam, k = data.draw(st.sampled_from(cams)), data.draw(st.integers(1, n - 1))
        with h5py.File(p, "a") as h:
            h[cam]["t_ns"][k] = h[cam]["t_ns"][k - 1]
        assert check_store(p, list(cams), n, 2) == [
            f"camera {cam}: t_ns is not strictly increasing"
        ]


def _write_v1(p: Path, cams, n, images, stamps) -> None:
    """A schema-1 ``images.h5`` as DESIGN.md lays it out (vlen uint8 ``/<cam>/jpeg``)."""
    with h5py.File(p, "w") as f:
        f.attrs["schema_version"] = 1
        for c in cams:
            g = f.create_group(c)
            ds = g.create_dataset("jpeg", (n,), dtype=h5py.vlen_dtype(np.uint8))
            for k in range(n):
                ds[k] = np.frombuffer(images[c][k], np.uint8)
            g.create_dataset("t_ns", data=np.array(stamps[c], dtype=np.int64))


@IO
@given(image_store())
def test_schema_1_store_reads_and_migrates_to_the_same_bytes(store):
    from zjhvo.migration import _images_v1_to_v2

    cams, n, images, stamps, _, _ = store
    with tempfile.TemporaryDirectory() as d:
        v1, v2 = Path(d) / "v1.h5", Path(d) / "v2.h5"
        _write_v1(v1, cams, n, images, stamps)
        assert check_store(v1, list(cams), n, 1) == []
        for c in cams:
            with camera_images(v1, c, 1) as (read, _codec):
                assert [bytes(read(k)) for k in range(n)] == images[c]
        if n == 0:
            return  # the migration copies frames (a converted sequence has at least one)
        count, total = _images_v1_to_v2(v1, v2, cams)
        assert count == n * len(cams)
        assert total == sum(len(b) for c in cams for b in images[c])
        assert check_store(v2, list(cams), n, 2) == []
        r = ImageReader(v2)
        try:
            for c in cams:
                assert [r.read(c, k).tobytes() for k in range(n)] == images[c]
                assert r.t_ns(c).tolist() == stamps[c]
        finally:
            r.close()


# ============================================================================ 3. pose readers
value = st.floats(-1e4, 1e4, allow_nan=False)
FORMATS = (repr, "{:.17e}".format, "{:.17E}".format, "{:.17g}".format, "{:+.17e}".format)


@st.composite
def style(draw):
    """How a file is laid out: separators, blank and comment lines, line ends, number formats."""
    return {
        "sep": draw(st.lists(st.sampled_from([" ", "  ", "\t", " \t "]), min_size=1, max_size=3)),
        "lead": draw(st.sampled_from(["", " ", "\t"])),
        "trail": draw(st.sampled_from(["", " ", "\t "])),
        "eol": draw(st.sampled_from(["\n", "\r\n"])),
        "final_eol": draw(st.booleans()),
        "header": draw(st.sampled_from(["", "# timestamp x y z qx qy qz qw", "  #comment"])),
        "extras": draw(
            st.lists(st.sampled_from(["", "   ", "\t", "# note", " # x 1 2"]), max_size=3)
        ),
        "fmt": draw(st.integers(0, len(FORMATS) - 1)),
        "seed": draw(st.integers(0, 2**31)),
    }


def layout(rows: list[list[str]], s: dict) -> tuple[str, list[int]]:
    """File text of ``rows`` laid out in style ``s``, and the (1-based) line number of each row."""
    rng = np.random.default_rng(s["seed"])
    lines: list[str] = [s["header"]] if s["header"] else []
    where = []
    for r in rows:
        while s["extras"] and rng.random() < 0.3:  # blank or comment lines in between
            lines.append(s["extras"][int(rng.integers(len(s["extras"])))])
        seps = [s["sep"][int(rng.integers(len(s["sep"])))] for _ in r[1:]]
        body = r[0] + "".join(sep + tok for sep, tok in zip(seps, r[1:], strict=True))
        lines.append(s["lead"] + body + s["trail"])
        where.append(len(lines))
    if s["extras"] and rng.random() < 0.5:
        lines.append(s["extras"][0])
    text = s["eol"].join(lines) + (s["eol"] if s["final_eol"] else "")
    return text, where


def write(path: Path, text: str) -> None:
    path.write_bytes(text.encode())  # as given: CRLF stays CRLF


@st.composite
def stamps_ns(draw, n: int):
    """Strictly increasing stamps and how they are written: decimal seconds (1 to 9 fraction
    digits, or none) or integer nanoseconds (17+ digits)."""
    unit = draw(st.sampled_from(["s9", "s", "ns"]))
    lo = 10**17 if unit == "ns" else 0
    t0 = draw(st.integers(lo, 2 * 10**18))
    steps = draw(st.lists(st.integers(1, 10**10), min_size=n, max_size=n))
    t = (t0 + np.cumsum(steps)).tolist()
    if unit == "ns":
        return t, [str(x) for x in t]
    if unit == "s9":
        return t, [f"{x // 10**9}.{x % 10**9:09d}" for x in t]
    out = []
    for x in t:
        sec, frac = divmod(x, 10**9)
        f = f"{frac:09d}".rstrip("0")
        out.append(f"{sec}.{f}" if f else str(sec))
    return t, out


@st.composite
def tum_file(draw):
    n = draw(st.integers(1, 15))
    t, tt = draw(stamps_ns(n))
    xyz = [draw(st.tuples(value, value, value)) for _ in range(n)]
    q = [draw(unit_quat()) for _ in range(n)]
    s = draw(style())
    f = FORMATS[s["fmt"]]
    rows = [[tt[k], *(f(float(v)) for v in (*xyz[k], *q[k]))] for k in range(n)]
    return t, np.array(xyz), q, rows, s


@IO
@given(tum_file())
def test_tum_files_read_back_exactly(case):
    t, xyz, q, rows, s = case
    text, _ = layout(rows, s)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "pred.txt"
        write(p, text)
        tr = read_trajectory(p)
    assert tr.kind == "tum" and tr.stamped and tr.warnings == ()
    assert tr.t_ns.dtype == np.int64 and tr.t_ns.tolist() == t
    np.testing.assert_allclose(tr.T[:, :3, 3], xyz, atol=1e-9, rtol=0)
    for k in range(len(t)):
        np.testing.assert_allclose(tr.T[k, :3, :3], sandwich_matrix(q[k]), atol=1e-9)
        np.testing.assert_array_equal(tr.T[k, 3], [0, 0, 0, 1])


@st.composite
def kitti_file(draw):
    n = draw(st.integers(1, 15))
    T = [
        rigid(sandwich_matrix(draw(unit_quat())), np.array(draw(st.tuples(value, value, value))))
        for _ in range(n)
    ]
    s = draw(style())
    f = FORMATS[s["fmt"]]
    rows = [[f(float(v)) for v in M[:3].reshape(-1)] for M in T]
    return np.stack(T), rows, s


@st.composite
def times_file(draw, n: int):
    """KITTI ``times.txt``: seconds, increasing, in fixed or exponent notation (KITTI writes
    ``1.036129e-01``); the stamp each line means, exactly, from its decimal text."""
    us = np.cumsum(draw(st.lists(st.integers(1, 10**8), min_size=n, max_size=n))).tolist()
    sci = draw(st.booleans())
    texts = [format(Decimal(u).scaleb(-6), "e" if sci else "f") for u in us]
    want = [int(Decimal(x) * 10**9) for x in texts]
    return want, [[x] for x in texts], draw(style())


@IO
@given(kitti_file(), st.data())
def test_kitti_files_read_back_exactly_with_and_without_times(case, data):
    T, rows, s = case
    n = len(T)
    text, _ = layout(rows, s)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "09.txt"
        write(p, text)
        tr = read_trajectory(p)
        assert tr.kind == "kitti" and not tr.stamped
        assert tr.t_ns.tolist() == list(range(n))
        np.testing.assert_allclose(tr.T_as_read, T, atol=1e-9, rtol=0)
        np.testing.assert_allclose(tr.T, T, atol=1e-9, rtol=0)  # projection keeps rotations
        want, trows, ts = data.draw(times_file(n))
        times = Path(d) / "times.txt"
        write(times, layout(trows, ts)[0])
        tr = read_trajectory(p, times=times)
    assert tr.stamped and tr.t_ns.tolist() == want
    np.testing.assert_allclose(tr.T_as_read, T, atol=1e-9, rtol=0)


@st.composite
def relative_file(draw):
    n = draw(st.integers(1, 15))
    t, tt = draw(stamps_ns(n + 1))
    motion = [
        (draw(st.floats(-100, 100)), draw(st.floats(-100, 100)), draw(st.floats(-math.pi, math.pi)))
        for _ in range(n)
    ]
    s = draw(style())
    s["header"] = draw(
        st.sampled_from(["", "# zjhvo-relative", "# zjhvo-relative t_i t_j tx ty yaw"])
    )
    f = FORMATS[s["fmt"]]
    rows = [[tt[k], tt[k + 1], *(f(float(v)) for v in motion[k])] for k in range(n)]
    return t, motion, rows, s


def se2(x: float, y: float, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def se2_inverse(x: float, y: float, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, -(c * x + s * y)], [-s, c, s * x - c * y], [0.0, 0.0, 1.0]])


@IO
@given(relative_file())
def test_relative_files_chain_as_design_says(case):
    """``T_rel`` maps ego i into ego j, so pose j is ``T_i @ inv(T_rel)``, from the identity."""
    t, motion, rows, s = case
    text, _ = layout(rows, s)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "rel.txt"
        write(p, text)
        tr = read_trajectory(p)
    assert tr.kind == "relative" and tr.t_ns.tolist() == t
    P = np.eye(3)
    np.testing.assert_allclose(tr.T[0], np.eye(4), atol=0)
    for k, m in enumerate(motion):
        P = P @ se2_inverse(*m)
        got = tr.T[k + 1]
        np.testing.assert_allclose(got[:2, 3], P[:2, 2], atol=1e-9, rtol=1e-12)
        np.testing.assert_allclose(got[:2, :2], P[:2, :2], atol=1e-9)
        np.testing.assert_allclose(got[2], [0, 0, 1, 0], atol=0)
        # the written motion is the relative pose of the poses read (DESIGN's T_rel)
        tx, ty, dyaw = pose3_of(relative_pose(tr.T[k], got))
        assert abs(tx - m[0]) < 1e-6 and abs(ty - m[1]) < 1e-6 and abs(wrap(dyaw - m[2])) < 1e-9


# ----------------------------------------------------------------------- malformed lines
NOT_NUMBERS = ["abc", "1.2.3", "--1", "1e", "e5", "0x10", "1.0f", "one", "1e5e5", "+-2", "."]
NON_FINITE = ["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e400"]
BAD_COUNTS = (1, 2, 3, 4, 6, 7, 9, 10, 11, 13, 14)  # never a format's own count (5, 8, 12)


@st.composite
def malformed(draw):
    """A valid file of one format with one data line broken: a wrong number of tokens, a token
    that is no number, or one that is not finite (in a stamp column or a value column)."""
    kind = draw(st.sampled_from(["tum", "kitti", "relative"]))
    if kind == "tum":
        _, _, _, rows, s = draw(tum_file())
    elif kind == "kitti":
        _, rows, s = draw(kitti_file())
    else:
        _, _, rows, s = draw(relative_file())
    assume(len(rows) >= 2)  # a broken line among good ones: the good ones tell the format
    bad = draw(st.integers(0, len(rows) - 1))
    how = draw(st.sampled_from(["count", "word", "nonfinite"]))
    r = list(rows[bad])
    if how == "count":
        m = draw(st.sampled_from(BAD_COUNTS))
        r = (r + [r[-1]] * 14)[:m]
    else:
        col = draw(st.integers(0, len(r) - 1))
        r[col] = draw(st.sampled_from(NOT_NUMBERS if how == "word" else NON_FINITE))
    rows = [*rows[:bad], r, *rows[bad + 1 :]]
    return kind, rows, bad, s


@settings(max_examples=60, deadline=None)
@given(malformed())
def test_a_malformed_line_is_a_zjhvo_error_naming_its_line(case):
    kind, rows, bad, s = case
    text, where = layout(rows, s)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "pred.txt"
        write(p, text)
        with pytest.raises(ZjhvoError) as err:
            read_trajectory(p)
    assert re.search(rf"\bline {where[bad]}\b", str(err.value)), (kind, str(err.value))
    assert str(p) in str(err.value)


@settings(max_examples=20, deadline=None)
@given(kitti_file(), st.data())
def test_a_malformed_times_line_is_a_zjhvo_error_naming_its_line(case, data):
    T, rows, s = case
    n = len(T)
    assume(n >= 2)
    _, trows, ts = data.draw(times_file(n))
    bad = data.draw(st.integers(0, n - 1))
    trows[bad] = [data.draw(st.sampled_from(NOT_NUMBERS + NON_FINITE))]
    text, where = layout(trows, ts)
    with tempfile.TemporaryDirectory() as d:
        p, times = Path(d) / "09.txt", Path(d) / "times.txt"
        write(p, layout(rows, s)[0])
        write(times, text)
        with pytest.raises(ZjhvoError) as err:
            read_trajectory(p, times=times)
    assert re.search(rf"\bline {where[bad]}\b", str(err.value)), str(err.value)
    assert str(times) in str(err.value)
