"""Exact behaviour, each checked against a value computed another way (by hand, with scipy, by a
plain loop): the bugs a mutation run planted and the earlier tests let through."""

from __future__ import annotations

import os

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.conversion.sync import CameraMsg, FrameSynchronizer
from zjhvo.evaluation import Trajectory, associate, evaluate_pair
from zjhvo.evaluation.metrics import dead_reckoning_lateral, scale_first_distance
from zjhvo.geometry import planar_T
from zjhvo.synth import Faults, RigOptions, make_trajectory, synthesize

OPT = ConvertOptions(progress=False)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from zjhvo.pairs import build_pairs

    d = tmp_path_factory.mktemp("exact")
    synthesize(d / "r.mcap", "mcap-ros2", RigOptions(duration_s=30.0, width=96, height=60, seed=2))
    convert([d / "r.mcap"], d / "out", OPT)
    build_pairs(d / "out", progress=False, plots=False)
    return d / "out"


def _pose(frames: dict, k: int) -> np.ndarray:
    """``T_map_ego`` of row ``k`` with scipy's quaternion conversion (not zjhvo's)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([frames[c][k] for c in ("qx", "qy", "qz", "qw")]).as_matrix()
    T[:3, 3] = [frames[c][k] for c in ("x", "y", "z")]
    return T


def test_stored_relative_poses_match_the_frames(root):
    seq_dir = next(p for p in root.iterdir() if p.is_dir())
    fr = pq.read_table(seq_dir / "frames.parquet").to_pydict()
    pairs = pq.read_table(seq_dir / "pairs.parquet").to_pydict()
    n = len(pairs["i"])
    assert n > 50 and "high" in pairs["kind"]
    for k in np.linspace(0, n - 1, 40).astype(int):
        i, j = pairs["i"][k], pairs["j"][k]
        T_rel = np.linalg.inv(_pose(fr, j)) @ _pose(fr, i)  # ego i -> ego j, DESIGN
        yaw = np.arctan2(T_rel[1, 0], T_rel[0, 0])
        assert pairs["dyaw"][k] == pytest.approx(yaw, abs=1e-9)
        assert pairs["tx"][k] == pytest.approx(T_rel[0, 3], abs=1e-9)
        assert pairs["ty"][k] == pytest.approx(T_rel[1, 3], abs=1e-9)
        assert pairs["yaw_deg"][k] == pytest.approx(abs(np.degrees(yaw)), rel=2**-23)  # float32
        assert (pairs["kind"][k] == "high") == (abs(np.degrees(yaw)) >= 15 - 1e-9)


def test_a_gap_just_over_the_limit_is_flagged(tmp_path, make_recording):
    """0.5 s is the limit; a 0.7 s gap between localisation samples must flag the frames in it."""
    truth = make_recording("ros1", Faults(loc_gap_s=(2.0, 0.7)), duration_s=4.0)
    convert([truth.path], tmp_path / "out", OPT)
    fr = pq.read_table(
        next(p for p in (tmp_path / "out").iterdir() if p.is_dir()) / "frames.parquet"
    )
    t = (fr.column("t_ns").to_numpy() - truth.trajectory.t0_ns) / 1e9
    has = fr.column("has_pose").to_numpy()
    loc = (truth.loc_t_ns - truth.trajectory.t0_ns) / 1e9
    before, after = loc[loc < 2.0 + 1e-9].max(), loc[loc > 2.0].min()  # the samples around the gap
    assert after - before > 0.5
    inside = (t > before) & (t < after)
    assert inside.sum() >= 8 and not has[inside].any() and has[~inside].all()


def _m(cam: str, t: int) -> CameraMsg:
    return CameraMsg(cam, t, t, b"")


def test_sync_joins_the_nearest_group_not_the_first():
    s = FrameSynchronizer(("a", "b"), tolerance_ns=5, reorder_window_ns=100)
    out = []
    for m in (_m("a", 0), _m("a", 8), _m("b", 5)):  # b@5 is within 5 ns of both; 8 is nearer
        out += list(s.push(m))
    out += list(s.flush())
    assert [f.stamp_ns for f in out] == [8]
    assert dict(s.missing_by_camera) == {"b": 1} and s.dropped == {"incomplete": 1}
    s = FrameSynchronizer(("a", "b"), tolerance_ns=5, reorder_window_ns=1000)
    for m in (_m("a", 100), _m("b", 101), _m("a", 50), _m("b", 49), _m("a", 10), _m("b", 11)):
        list(s.push(m))
    assert s.messages["out_of_order"] == 4  # exactly the four that came after a newer stamp


def test_camera_footprint_by_projection():
    from zjhvo.flow.render import camera_footprint_np
    from zjhvo.synth import default_rig_calibration

    cam = default_rig_calibration(96, 60)["cam_front_left"]
    K, T = np.asarray(cam.K), np.asarray(cam.T_ego_cam)

    def ground_point(u: float, v: float) -> np.ndarray:
        """The ego ground point (z = 0) seen at pixel (u, v): the ray intersected with the plane."""
        ray_c = np.linalg.solve(K, [u, v, 1.0])
        o, d = T[:3, 3], T[:3, :3] @ ray_c
        s = -o[2] / d[2]
        return np.append(o + s * d, 1.0)

    v = cam.height - 2.0  # a row low in the image: looks at the ground in front
    pts = np.stack(
        [
            ground_point(u, v)
            for u in (
                0.0,
                cam.width - 1.0,
                cam.width - 0.6,
                cam.width + 0.5,
                cam.width + 10.0,
                -0.6,
                -10.0,
            )
        ]
    )
    np.testing.assert_array_equal(
        camera_footprint_np(pts, cam), [True, True, True, False, False, False, False]
    )
    behind = np.array([[-2.0, 0.0, 0.0, 1.0]])  # behind the robot: never in a front camera
    assert not camera_footprint_np(behind, cam)[0]


def _gt(seconds: float = 120.0) -> Trajectory:
    tr = make_trajectory(seconds + 1, seed=5, quantum_s=0)
    t = tr.t0_ns + np.arange(int(seconds * 10)) * 100_000_000
    return Trajectory(t, tr.T_map_ego(t), "gt")


def test_dead_reckoning_is_anchored_at_the_true_start():
    gt = _gt()
    far = gt.transformed(planar_T(100.0, -40.0, 1.2))  # the same motion in another frame
    dr = dead_reckoning_lateral(gt, far, (5.0, 10.0))
    assert dr.median_m[10.0] == pytest.approx(0.0, abs=1e-6)
    assert dr.availability[10.0]["0.25"] == 1.0


def test_scale_first_scales_down_a_doubled_estimate():
    gt = _gt()
    twice = gt.transformed(np.eye(4), 2.0)
    assert scale_first_distance(gt, twice, 10.0) == pytest.approx(0.5, rel=1e-9)
    from zjhvo.evaluation.run import EvalOptions

    m = evaluate_pair(gt, twice, EvalOptions(preset="short", scale_first_m=10.0)).metrics
    assert m["scale_first_applied"] == pytest.approx(0.5) and m["ate_se3_m"] < 1e-6


def test_association_keeps_one_estimate_per_reference_pose():
    gt = _gt(30.0)
    t = np.sort(np.concatenate([gt.t_ns, gt.t_ns[::2] + 2_000_000]))  # every other pose twice
    est = Trajectory(t, np.repeat(gt.T[:1], len(t), 0))
    ref, e = associate(gt, est)
    assert len(ref) == len(gt) and np.unique(ref.t_ns).size == len(ref)
    assert np.all(np.abs(e.t_ns - ref.t_ns) <= 2_000_000)


def test_a_live_draft_of_another_process_is_left_alone(tmp_path):
    from zjhvo.layout import host_id
    from zjhvo.layout.draft import remove_stale as _remove_stale

    live = tmp_path / f".tmp-seq-{host_id()}-{os.getppid()}-abcdef"  # our parent: alive
    live.mkdir()
    _remove_stale(live)
    assert live.exists()
    mine = tmp_path / f".tmp-seq-{host_id()}-{os.getpid()}-abcdef"  # ourselves: a leftover
    mine.mkdir()
    _remove_stale(mine)
    assert not mine.exists()


def test_keys_carry_their_epoch(root):
    from zjhvo import PairDataset
    from zjhvo.flow import BevGrid

    ds = PairDataset(root, split=None, cameras=("cam_left",), size=(30, 48), grid=BevGrid(16, 0.25))
    ks = list(range(0, len(ds), max(1, len(ds) // 12)))
    at5 = ds.__getitems__([(k, 5) for k in ks]).batch
    want = [ds.partner(k, epoch=5)[2] for k in ks]
    assert [int(j) for j in at5["j"]] == want
    at0 = [ds.partner(k, epoch=0)[2] for k in ks]
    assert want != at0  # the epoch changes the draw, so ignoring it would show


def test_cli_demo_build_pairs_render_flow_end_to_end(tmp_path):
    import json

    import h5py
    from click.testing import CliRunner

    from zjhvo.cli import main

    run = CliRunner()
    r = run.invoke(main, ["demo", str(tmp_path / "d"), "--seconds", "6", "--format", "ros1"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "d" / "demo.png").stat().st_size > 10_000 and "[6/6]" in r.output
    r = run.invoke(
        main,
        ["build-pairs", str(tmp_path / "d" / "data"), "--stride", "2", "--overwrite", "--json"],
    )
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["options"]["stride"] == 2 and rep["options"]["window_s"] == 60.0
    assert rep["options"]["max_dist_m"] == 4.0 and rep["sequences"][0]["anchors"] > 10
    out = tmp_path / "f" / "flow.h5"
    r = run.invoke(
        main,
        [
            "render-flow",
            str(tmp_path / "d" / "data"),
            "--pairs",
            "5",
            "--size",
            "16",
            "--resolution-m",
            "0.1",
            "--png",
            "1",
            "-o",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    with h5py.File(out) as h:
        assert h["flow"].shape == (5, 2, 16, 16) and h.attrs["resolution_m"] == 0.1
    assert (tmp_path / "f" / "flow_preview_000.png").is_file() and "preview:" in r.output
