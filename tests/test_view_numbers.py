"""The numbers ``zjhvo view`` puts in its .rrd against an independent computation: every
camera's world-from-camera pose (from ``calibration.yaml`` and ``frames.parquet``, read here with
yaml and pyarrow) and the BEV flow of a pair (DESIGN's formula from the two poses), including
which way it points. The .rrd is read back with Rerun's own reader; how Rerun stores a 3x3
matrix and an orientation is pinned by logging known ones first. Rerun keeps float32, hence
tolerances of a few 1e-6 (rotations) and 1e-5 m / cells."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from conftest import converted_recording

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from zjhvo.flow.grid import BevGrid  # noqa: E402
from zjhvo.view import ViewOptions, streams, view  # noqa: E402


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("viewnum")
    return converted_recording(d / "rec.mcap", d / "data", duration_s=4.0, width=64, height=40)


def rows(path: Path) -> dict[str, list[dict]]:
    """Every row of every entity of an .rrd by entity path (static rows under ``static:PATH``)."""
    out: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream():
        key = ("static:" if ch.is_static else "") + ch.entity_path
        out.setdefault(key, []).extend(ch.to_record_batch().to_pylist())
    return out


def quat_xyzw_to_R(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def se3(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def mat3(flat) -> np.ndarray:
    """A ``Transform3D:mat3x3`` as read back: nine coefficients, column after column."""
    return np.asarray(flat, float).reshape(3, 3).T


def frame_poses(seq_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(T_map_ego (N, 4, 4), has_pose (N,))`` from frames.parquet (DESIGN's columns)."""
    import pyarrow.parquet as pq

    f = pq.read_table(seq_dir / "frames.parquet").to_pydict()
    T = np.stack(
        [
            se3(
                quat_xyzw_to_R([f["qx"][k], f["qy"][k], f["qz"][k], f["qw"][k]]),
                [f["x"][k], f["y"][k], f["z"][k]],
            )
            for k in range(len(f["frame"]))
        ]
    )
    assert f["frame"] == list(range(len(T)))
    return T, np.asarray(f["has_pose"], bool)


def test_reading_back_pins_rerun_s_storage(tmp_path):
    """A known non-symmetric matrix and a known quaternion come back as this file decodes them."""
    A = np.array([[0.0, -1.0, 0.0], [0.6, 0.0, -0.8], [0.8, 0.0, 0.6]])
    q = np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
    rec = rr.RecordingStream("pin")
    rec.save(tmp_path / "pin.rrd")
    rec.log("a", rr.Transform3D(translation=[1, 2, 3], mat3x3=A), static=True)
    rec.log(
        "b", rr.Transform3D(translation=[0, 0, 0], quaternion=rr.Quaternion(xyzw=q)), static=True
    )
    rec.flush()
    rec.disconnect()
    r = rows(tmp_path / "pin.rrd")
    np.testing.assert_allclose(mat3(r["static:/a"][0]["Transform3D:mat3x3"][0]), A, atol=1e-7)
    np.testing.assert_allclose(r["static:/b"][0]["Transform3D:quaternion"][0], q, atol=1e-7)


def test_every_camera_pose_is_world_from_camera_of_the_calibration_and_the_frame_pose(
    root: Path, tmp_path: Path
):
    seq_dir = root / "rec"
    cal = yaml.safe_load((seq_dir / "calibration.yaml").read_text())["cameras"]
    T_map_ego, ok = frame_poses(seq_dir)
    origin = T_map_ego[np.flatnonzero(ok)[0], :3, 3]
    out = tmp_path / "cams.rrd"
    view(root, "rec", ViewOptions(save=out, pairs=False))
    r = rows(out)
    ego = {x["frame"]: x for x in r["/map/ego"]}
    assert sorted(ego) == np.flatnonzero(ok).tolist()
    # the optical frame under each pinhole: x right, y down, z forward (DESIGN)
    rdf = rr.ViewCoordinates.RDF.as_arrow_array().to_pylist()[0]
    for cam, c in cal.items():
        T_ego_cam = np.array(c["T_ego_cam"], float)
        # the calibration's two forms of the extrinsics agree (read here, not by zjhvo)
        xyz_q = np.array(c["T_ego_cam_xyz_qxyzw"], float)
        np.testing.assert_allclose(se3(quat_xyzw_to_R(xyz_q[3:]), xyz_q[:3]), T_ego_cam, atol=1e-12)
        mount = r[f"static:/map/ego/{cam}"][0]
        M = se3(mat3(mount["Transform3D:mat3x3"][0]), mount["Transform3D:translation"][0])
        np.testing.assert_allclose(M, T_ego_cam, atol=2e-7)
        assert r[f"static:/map/ego/{cam}/image"][0]["Pinhole:camera_xyz"] == [rdf]
        for k, row in ego.items():
            logged = (
                se3(
                    quat_xyzw_to_R(row["Transform3D:quaternion"][0]),
                    row["Transform3D:translation"][0],
                )
                @ M
            )  # map from ego (per frame), ego from camera (static)
            want = T_map_ego[k] @ T_ego_cam
            want[:3, 3] -= origin  # map positions are relative to the first pose (README)
            np.testing.assert_allclose(
                logged[:3, :3], want[:3, :3], atol=3e-6, err_msg=f"{cam} {k}"
            )
            np.testing.assert_allclose(logged[:3, 3], want[:3, 3], atol=2e-5, err_msg=f"{cam} {k}")
    # what that means on the rig: the front cameras look along the heading, tilted down; the
    # side cameras to their side
    k = max(ego)
    for cam, side in (("cam_front_left", 0), ("cam_left", 1), ("cam_right", -1)):
        W = T_map_ego[k] @ np.array(cal[cam]["T_ego_cam"], float)
        look = T_map_ego[k, :3, :3].T @ W[:3, 2]  # optical axis in ego axes
        assert look[2] < -0.2  # down
        assert (look[0] > 0.8) if side == 0 else (side * look[1] > 0.5)


def bev_flow(T_rel: np.ndarray, size: int, r: float, convention: str, region: str = "full"):
    """DESIGN's BEV flow ``(2, h, w)`` and its validity (target inside the region, cells centred
    on whole numbers), cell by cell."""
    o = size / 2
    sign = 1.0 if convention == "paper" else -1.0
    u0, v0, w, h = {
        "full": (0, 0, size, size),
        "front": (size // 4, 0, size // 2, size // 2),
    }[region]
    flow = np.zeros((2, h, w))
    valid = np.zeros((h, w), bool)
    for vl in range(h):
        for ul in range(w):
            u, v = u0 + ul, v0 + vl
            p = np.array([(o - v) * r, sign * (u - o) * r, 0.0, 1.0])
            q = T_rel @ p
            du = o + sign * q[1] / r - u
            dv = o - q[0] / r - v
            flow[:, vl, ul] = du, dv
            valid[vl, ul] = -0.5 <= ul + du < w - 0.5 and -0.5 <= vl + dv < h - 0.5
    return flow, valid


def logged_flow(r: dict, shape: tuple[int, int]):
    """``(rgb (h, w, 3), valid (h, w), arrow origins (K, 2), arrow vectors (K, 2))`` of an .rrd."""
    h, w = shape
    img = r["static:/bev/flow"][0]
    fmt = img["Image:format"][0]
    assert (fmt["width"], fmt["height"]) == (w, h)
    rgb = np.array(img["Image:buffer"][0], np.uint8).reshape(h, w, 3)
    valid = np.array(r["static:/bev/valid"][0]["SegmentationImage:buffer"][0]).reshape(h, w)
    a = r["static:/bev/arrows"][0]
    return rgb, valid.astype(bool), np.array(a["Arrows2D:origins"]), np.array(a["Arrows2D:vectors"])


def check_arrows(origins, vectors, flow, valid, step):
    """One arrow every ``step`` cells where the flow is valid, from the cell's pixel centre
    (Rerun's pixel (u, v) spans [u, u + 1)), along the flow."""
    want = {
        (u + 0.5, v + 0.5): flow[:, v, u]
        for v in range(0, flow.shape[1], step)
        for u in range(0, flow.shape[2], step)
        if valid[v, u]
    }
    got = {tuple(np.round(o, 6)): vec for o, vec in zip(origins, vectors, strict=True)}
    assert set(got) == set(want) and want
    for key, vec in want.items():
        np.testing.assert_allclose(got[key], vec, atol=2e-5, err_msg=str(key))


@pytest.mark.parametrize(
    ("convention", "region"), [("paper", "full"), ("top-view", "full"), ("paper", "front")]
)
def test_the_flow_of_a_pair_is_the_one_of_its_two_poses(
    root: Path, tmp_path: Path, convention, region
):
    from zjhvo.flow.viz import flow_to_rgb

    T_map_ego, _ = frame_poses(root / "rec")
    i, j = 0, 40
    T_rel = np.linalg.inv(T_map_ego[j]) @ T_map_ego[i]  # maps ego i into ego j (DESIGN)
    assert T_rel[0, 3] < -0.3  # the robot drove forward between them
    size, res, step = 32, 0.05, 4
    flow, valid = bev_flow(T_rel, size, res, convention, region)
    out = tmp_path / "flow.rrd"
    grid = BevGrid(size, res, convention=convention)
    s = view(
        root,
        "rec",
        ViewOptions(save=out, pairs=False, flow=(i, j), grid=grid, region=region, arrow_step=step),
    )
    assert s.flow == {"i": i, "j": j, "valid_cells": int(valid.sum())}
    rgb, v_log, origins, vectors = logged_flow(rows(out), valid.shape)
    np.testing.assert_array_equal(v_log, valid)
    check_arrows(origins, vectors, flow, valid, step)
    # the picture is the colour wheel of that flow (within a unit of rounding), black where invalid
    assert np.abs(rgb.astype(int) - flow_to_rgb(flow, valid).astype(int)).max() <= 1
    assert not rgb[~valid].any()
    # forward motion: the ground moves backward, down the image (+v), in either convention
    assert np.median(vectors[:, 1]) > 0.3 / res * 0.9


def log_flow_of(tmp_path: Path, T_i: np.ndarray, T_j: np.ndarray, grid: BevGrid, step: int):
    """The flow entities ``streams.log_flow`` writes for two given poses, read back."""
    out = tmp_path / f"f{grid.convention}.rrd"
    rec = rr.RecordingStream("flow")
    rec.save(out)
    seq = SimpleNamespace(T_map_ego=np.stack([T_i, T_j]))
    streams.log_flow(rec, seq, (0, 1), grid, "full", step, np.zeros(3))  # type: ignore[arg-type]
    rec.flush()
    rec.disconnect()
    return logged_flow(rows(out), (grid.size, grid.size))


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return se3(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), [x, y, 0.0])


@pytest.mark.parametrize("convention", ["paper", "top-view"])
def test_forward_motion_moves_the_ground_backward_and_a_left_turn_moves_it_right(
    tmp_path: Path, convention: str
):
    size, res, step = 32, 0.1, 4
    grid = BevGrid(size, res, convention=convention)
    T_i = pose(3.0, -2.0, 0.7)  # anywhere on the map, any heading
    # 0.3 m straight ahead: every ground point is 0.3 m further back in ego j, i.e. 3 cells down
    rgb, valid, origins, vectors = log_flow_of(tmp_path, T_i, T_i @ pose(0.3, 0, 0), grid, step)
    np.testing.assert_allclose(vectors, np.tile([0.0, 3.0], (len(vectors), 1)), atol=2e-5)
    rows_ok = np.flatnonzero(valid.all(axis=1))
    assert rows_ok.max() == size - 4 and not valid[size - 3 :].any()  # targets below the grid
    # the colour wheel (Baker et al.): flow down the image (+v) is orange-yellow, up is blue
    c = rgb[valid]
    assert (c == c[0]).all() and c[0][0] > 200 and c[0][1] > 150 and c[0][2] < 60, c[0]
    rgb_b, _, _, vec_b = log_flow_of(tmp_path, T_i, T_i @ pose(-0.3, 0, 0), grid, step)
    np.testing.assert_allclose(vec_b, np.tile([0.0, -3.0], (len(vec_b), 1)), atol=2e-5)
    cb = rgb_b[rgb_b.any(axis=2)][0]
    assert cb[2] > 200 and cb[1] < 60, cb
    # a left turn in place: a point straight ahead ends up to the robot's right, which is -u in
    # the paper convention (+u is the left) and +u in the top view
    th = np.radians(10)
    _, _, origins, vectors = log_flow_of(tmp_path, T_i, T_i @ pose(0, 0, th), grid, step)
    o = size / 2
    ahead = [(k, o - v) for k, (u, v) in enumerate(origins - 0.5) if u == o and v < o]
    assert len(ahead) >= 3
    right = -1 if convention == "paper" else 1
    for k, d_cells in ahead:
        a = d_cells * res  # metres ahead of the robot
        want_u = right * a * np.sin(th) / res
        want_v = (a - a * np.cos(th)) / res  # and a little closer: down the image
        np.testing.assert_allclose(vectors[k], [want_u, want_v], atol=2e-5)
