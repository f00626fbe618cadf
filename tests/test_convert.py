"""Conversion of every input format against the synthetic truth, and re-run behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import seq_name, stored_images

from zjhvo import layout
from zjhvo.calibration import RigCalibration
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import ZjhvoError
from zjhvo.layout.schema import check_document, check_table
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)


def assert_matches_truth(root: Path, name: str, truth, *, subset: bool = False) -> None:
    seq = root / name
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    t = np.asarray(fr["t_ns"])
    if subset:
        idx = np.searchsorted(truth.frame_t_ns, t)
        assert np.array_equal(truth.frame_t_ns[idx], t)
    else:
        assert np.array_equal(t, truth.frame_t_ns)
        idx = np.arange(len(t))
    T = truth.T_map_ego[idx]
    has = np.asarray(fr["has_pose"])
    assert has.all()
    pos_err = np.hypot(np.asarray(fr["x"]) - T[:, 0, 3], np.asarray(fr["y"]) - T[:, 1, 3])
    assert pos_err.max() < 1e-3  # 1 mm
    dyaw = np.angle(np.exp(1j * (np.asarray(fr["yaw"]) - np.arctan2(T[:, 1, 0], T[:, 0, 0]))))
    assert np.degrees(np.abs(dyaw)).max() < 0.01
    for cam in truth.calibration.names:
        stored = stored_images(seq, cam)
        assert len(stored) == len(t)
        for k, i in enumerate(idx):
            assert stored[k] == truth.jpegs[cam][i], (cam, k)
    rig = RigCalibration.load(seq / "calibration.yaml")
    assert rig.allclose(truth.calibration, atol=1e-9)


@pytest.mark.parametrize("fmt", ["ros1", "ros2-db3", "ros2-mcap", "mcap-ros2", "mcap-ros1"])
def test_every_bag_format_converts_exactly(tmp_path, make_recording, fmt):
    truth = make_recording(fmt)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert [r.status for r in res] == ["converted"], res[0].error
    name = seq_name(truth.path)
    assert_matches_truth(tmp_path / "out", name, truth)
    assert validate(tmp_path / "out") == []
    meta = json.loads((tmp_path / "out" / name / "sequence.json").read_text())
    assert check_document("sequence", meta) == []
    assert meta["stamp"] == "header"
    assert meta["counts"]["dropped_frames"] == {}
    assert len(meta["source"]["sha256"]) == 64
    for table in ("frames", "poses"):
        assert (
            check_table(table, pq.read_schema(tmp_path / "out" / name / f"{table}.parquet")) == []
        )


@pytest.mark.parametrize(
    ("fmt", "compression"),
    [
        ("ros1", "bz2"),
        ("ros1", "lz4"),
        ("ros2-db3", "file"),
        ("ros2-db3", "message"),
        ("ros2-mcap", "message"),
        ("mcap-ros2", "lz4"),
        ("mcap-ros2", "none"),
        ("mcap-ros1", "zstd"),
    ],
)
def test_compressed_recordings(tmp_path, make_recording, fmt, compression):
    truth = make_recording(fmt, compression=compression, duration_s=2.0)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    assert_matches_truth(tmp_path / "out", seq_name(truth.path), truth)


@pytest.mark.parametrize("loc_type", ["PoseWithCovarianceStamped", "Odometry", "tf", "tf_odom"])
def test_localisation_message_types(tmp_path, make_recording, loc_type):
    from zjhvo.synth import Faults

    truth = make_recording("ros2-db3", Faults(loc_type=loc_type), duration_s=2.0)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    assert_matches_truth(tmp_path / "out", seq_name(truth.path), truth)
    meta = json.loads((tmp_path / "out" / seq_name(truth.path) / "sequence.json").read_text())
    assert meta["topics"]["localisation"]["type"] == loc_type.split("_")[0]
    if loc_type == "tf_odom":
        assert any("map -> odom -> base_link" in w for w in meta["warnings"])


def test_release_tree_finds_every_trajectory(tmp_path, make_release):
    trajs = {
        f"Floor_{f}/traj_{n}": {"duration_s": 1.0, "seed": k}
        for k, (f, n) in enumerate((f, n) for f in ("00", "01", "04", "09") for n in (1, 2, 3))
    }
    truths = make_release(trajs)
    res = convert([tmp_path / "ZJH-VO"], tmp_path / "out", OPT)
    assert sorted(r.name for r in res) == sorted(truths) and len(res) == 12
    assert all(r.status == "converted" for r in res), [r.error for r in res]
    for name, truth in list(truths.items())[:3]:
        assert_matches_truth(tmp_path / "out", name, truth)
    assert validate(tmp_path / "out") == []
    manifest = json.loads((tmp_path / "out" / "zjhvo.json").read_text())
    assert manifest["sequences"] == sorted(truths)


def test_rerun_skips_and_overwrite_replaces(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=2.0)
    root = tmp_path / "out"
    assert convert([truth.path], root, OPT)[0].status == "converted"
    before = (root / seq_name(truth.path) / "checksums.sha256").read_text()
    assert convert([truth.path], root, OPT)[0].status == "skipped"
    res = convert([truth.path], root, ConvertOptions(progress=False, overwrite=True))
    assert res[0].status == "converted"
    assert (root / seq_name(truth.path) / "checksums.sha256").read_text() == before  # deterministic
    assert not list(root.glob(".tmp-*")) and not list(root.glob(".old-*"))


def test_touched_but_identical_source_is_still_skipped(tmp_path, make_recording):
    import os

    truth = make_recording("ros1", duration_s=1.5)
    root = tmp_path / "out"
    convert([truth.path], root, OPT)
    os.utime(truth.path, ns=(1, 1))  # mtime changes, content does not: sha256 decides
    assert convert([truth.path], root, OPT)[0].status == "skipped"


def test_same_name_other_source_needs_overwrite(tmp_path, make_recording):
    a = make_recording("mcap-ros2", duration_s=1.5, stem="a")
    root = tmp_path / "out"
    convert([a.path], root, OPT)
    other = tmp_path / "other"
    other.mkdir()
    b = make_recording("mcap-ros2", duration_s=1.5, stem="b", seed=3)
    b.path.rename(other / a.path.name)
    res = convert([other / a.path.name], root, OPT)
    assert res[0].status == "failed" and "--overwrite" in res[0].error
    assert validate(root) == []


def test_parallel_jobs(tmp_path, make_recording):
    truths = [
        make_recording(f, duration_s=1.5, stem=f"s{k}")
        for k, f in enumerate(["ros1", "mcap-ros1", "ros2-db3"])
    ]
    res = convert(
        [t.path for t in truths], tmp_path / "out", ConvertOptions(progress=False, jobs=2)
    )
    assert [r.status for r in res] == ["converted"] * 3
    for t in truths:
        assert_matches_truth(tmp_path / "out", seq_name(t.path), t)


def test_folder_of_bags(tmp_path, make_recording):
    make_recording("ros1", duration_s=1.0, stem="a")
    make_recording("mcap-ros2", duration_s=1.0, stem="b")
    res = convert([tmp_path], tmp_path / "out", OPT)
    assert sorted(r.name for r in res) == ["a_ros1", "b_mcap_ros2"]


def test_calibration_file_overrides_camera_info(tmp_path, make_recording, make_release):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    make_release({"Floor_00/traj_1": {"duration_s": 0.5}})
    res = convert(
        [truth.path],
        tmp_path / "out",
        ConvertOptions(progress=False, calibration=str(tmp_path / "ZJH-VO" / "calibration.yaml")),
    )
    assert res[0].status == "converted", res[0].error
    meta = json.loads((tmp_path / "out" / seq_name(truth.path) / "sequence.json").read_text())
    assert meta["topics"]["camera_info"] == {}


def test_crash_mid_write_leaves_nothing_that_looks_whole(tmp_path, make_recording, monkeypatch):
    good = make_recording("mcap-ros2", duration_s=1.0, stem="good")
    bad = make_recording("mcap-ros2", duration_s=2.0, stem="bad")
    root = tmp_path / "out"
    convert([good.path], root, OPT)
    from zjhvo.layout import images as writer

    calls = {"n": 0}
    orig = writer.ImageWriter.append

    def boom(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 10:
            raise KeyboardInterrupt("simulated crash")
        return orig(self, *a, **k)

    monkeypatch.setattr(writer.ImageWriter, "append", boom)
    with pytest.raises(KeyboardInterrupt):
        convert([bad.path], root, OPT)
    assert not (root / seq_name(bad.path)).exists()
    assert not list(root.glob(".tmp-*"))
    assert json.loads((root / "zjhvo.json").read_text())["sequences"] == [seq_name(good.path)]
    assert validate(root) == []


def test_layout_sequence_dirs_ignore_drafts(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    root = tmp_path / "out"
    convert([truth.path], root, OPT)
    (root / ".tmp-x-999999-abc").mkdir()
    assert [p.name for p in layout.sequence_dirs(root)] == [seq_name(truth.path)]
    with pytest.raises(ZjhvoError, match="not empty"):
        layout.check_writable_root(tmp_path)


def test_release_rerun_is_skipped_by_digest(tmp_path, make_release):
    import os

    make_release({"Floor_00/traj_1": {"duration_s": 0.5}})
    src = tmp_path / "ZJH-VO"
    assert convert([src], tmp_path / "out", OPT)[0].status == "converted"
    for f in (src / "Floor_00" / "traj_1").rglob("*"):
        os.utime(f, ns=(1, 1))  # every mtime changes, no content does: the sha256 digest decides
    assert convert([src], tmp_path / "out", OPT)[0].status == "skipped"
