"""Each kind of damaged or wrong input: a clean sequence with the drops counted, or a clear error
naming the file and the cause; never a half-written sequence, never damage to what exists."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import SMALL, copy_of, recording_path, seq_name

from zjhvo.conversion.convert import ConvertOptions, convert, plan
from zjhvo.errors import OutputError, SourceError
from zjhvo.synth import Faults, RigOptions, synthesize
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)


@pytest.fixture(scope="module")
def good_root(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    good = synthesize(
        recording_path(d, "ros1", "good"), "ros1", RigOptions(**{**SMALL, "duration_s": 1.0})
    )
    assert convert([good.path], d / "out", OPT)[0].status == "converted"
    return d / "out", good


@pytest.fixture
def root_with_good(tmp_path, good_root):
    """An output root that already holds one good sequence (which must survive every failure)."""
    root, good = copy_of(good_root[0], tmp_path), good_root[1]
    before = (root / seq_name(good.path) / "checksums.sha256").read_text()
    yield root
    assert (root / seq_name(good.path) / "checksums.sha256").read_text() == before
    assert validate(root) == []
    assert not list(root.glob(".tmp-*"))


def meta(root: Path, truth) -> dict:
    return json.loads((root / seq_name(truth.path) / "sequence.json").read_text())


def failed(res, *words):
    assert len(res) == 1 and res[0].status == "failed", res
    for w in words:
        assert w in res[0].error, res[0].error
    return res[0].error


def test_truncated_db3_is_a_clear_error(root_with_good, make_recording):
    truth = make_recording("ros2-db3", duration_s=2.0)
    f = next(truth.path.glob("*.db3"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    err = failed(convert([truth.path], root_with_good, OPT))
    assert err.startswith(f"{truth.path}: rosbags cannot open it: ")
    assert "database disk image is malformed" in err and "`ros2 bag reindex` it" in err
    assert not (root_with_good / seq_name(truth.path)).exists()


def test_a_ros1_bag_cut_before_its_magic_ends_is_still_refused(root_with_good, tmp_path):
    p = tmp_path / "stub.bag"
    p.write_bytes(b"#ROSBAG V2")
    err = failed(convert([p], root_with_good, OPT))
    assert "stub.bag" in err and "ROS1 bag" in err


@pytest.mark.parametrize("fmt", ["mcap-ros2", "mcap-ros1"])
def test_truncated_mcap_recovers_what_is_readable(root_with_good, make_recording, fmt):
    truth = make_recording(fmt, duration_s=4.0)
    data = truth.path.read_bytes()
    truth.path.write_bytes(data[: int(len(data) * 0.6)])
    res = convert([truth.path], root_with_good, OPT)
    assert res[0].status == "converted", res[0].error
    m = meta(root_with_good, truth)
    rec = m["recovery"]
    cut = truth.path.read_bytes()
    pos = 8  # walk the record headers to the first record that runs past the end
    while pos + 9 <= len(cut) and pos + 9 + int.from_bytes(cut[pos + 1 : pos + 9], "little") <= len(
        cut
    ):
        pos += 9 + int.from_bytes(cut[pos + 1 : pos + 9], "little")
    assert rec["complete"] is False and rec["truncated"]["bytes_lost"] == len(cut) - pos
    assert rec["truncated"]["at_byte"] == pos
    assert rec["truncated"]["start_ns"] is not None
    assert any("damaged MCAP" in w for w in m["warnings"])
    fr = pq.read_table(root_with_good / seq_name(truth.path) / "frames.parquet").to_pydict()
    n = len(fr["t_ns"])
    assert 0.3 * len(truth.frame_t_ns) < n < len(truth.frame_t_ns)
    assert np.array_equal(fr["t_ns"], truth.frame_t_ns[:n])  # a prefix, nothing invented


def test_unindexed_mcap_converts(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=2.0, mcap_index=False)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    assert meta(tmp_path / "out", truth)["recovery"] is None
    assert res[0].frames == len(truth.frame_t_ns)


def test_corrupt_jpeg_drops_its_frame(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", Faults(corrupt_jpeg=(3, 10, 11)))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted" and res[0].dropped == {"corrupt_jpeg": 3}
    assert meta(tmp_path / "out", truth)["counts"]["dropped_frames"] == {"corrupt_jpeg": 3}
    fr = pq.read_table(tmp_path / "out" / seq_name(truth.path) / "frames.parquet").to_pydict()
    assert np.array_equal(fr["t_ns"], truth.frame_t_ns)


@pytest.mark.parametrize("fmt", ["mcap-ros2", "release"])
def test_a_jpeg_padded_past_any_image_of_its_size_drops_its_frame(
    tmp_path, make_recording, make_release, fmt
):
    faults = Faults(padded_jpeg=(4,))
    if fmt == "release":
        make_release({"Floor_00/traj_1": {"duration_s": 2.0}}, faults)
        src = tmp_path / "ZJH-VO"
    else:
        truth = make_recording(fmt, faults, duration_s=2.0)
        src = truth.path
    res = convert([src], tmp_path / "out", OPT)
    assert res[0].status == "converted" and res[0].dropped == {"oversized": 1}, res[0]
    assert validate(tmp_path / "out") == []  # what was kept is what validate accepts


def test_no_localisation_topic(root_with_good, make_recording):
    truth = make_recording("ros2-db3", Faults(no_localisation=True))
    failed(
        convert([truth.path], root_with_good, OPT),
        "localisation topic is missing",
        "/localization",
        "--topic",
    )


def test_localisation_gap_flags_frames(tmp_path, make_recording):
    truth = make_recording("ros1", Faults(loc_gap_s=(3.0, 10.0)), duration_s=16.0)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted"
    fr = pq.read_table(tmp_path / "out" / seq_name(truth.path) / "frames.parquet").to_pydict()
    t = (np.asarray(fr["t_ns"]) - truth.trajectory.t0_ns) / 1e9
    has = np.asarray(fr["has_pose"])
    assert not has[(t > 3.0) & (t < 12.95)].any()
    assert has[(t < 2.95) | (t > 13.0)].all()
    assert np.isnan(np.asarray(fr["x"])[~has]).all()
    m = meta(tmp_path / "out", truth)
    assert m["counts"]["frames_without_pose"] == int((~has).sum()) > 100
    assert any("no pose" in w for w in m["warnings"])


def test_duplicated_camera_stamps(tmp_path, make_recording):
    truth = make_recording("mcap-ros1", Faults(duplicate_frames=(2, 5, 9)))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted" and res[0].frames == len(truth.frame_t_ns)
    assert meta(tmp_path / "out", truth)["counts"]["message_events"]["duplicate"] == 3


def test_localisation_out_of_order(tmp_path, make_recording):
    from test_convert import assert_matches_truth

    truth = make_recording("ros2-db3", Faults(loc_shuffle=4))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted"
    assert meta(tmp_path / "out", truth)["counts"]["poses_out_of_order"] == 4
    assert_matches_truth(tmp_path / "out", seq_name(truth.path), truth)


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        (Faults(nan_pose=(4, 9)), "nan"),
        (Faults(zero_quat=(6, 7)), "zero_quaternion"),
        (Faults(loc_repeat=(4, 9)), "duplicate_stamp"),  # the second, 1 m aside, is dropped
    ],
)
def test_bad_pose_samples_are_rejected_and_counted(tmp_path, make_recording, fault, reason):
    from test_convert import assert_matches_truth

    truth = make_recording("mcap-ros2", fault)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted"
    assert meta(tmp_path / "out", truth)["counts"]["poses_rejected"] == {reason: 2}
    assert_matches_truth(tmp_path / "out", seq_name(truth.path), truth)
    # the stored samples are the true ones, at every stamp written (the first of a repeat)
    poses = pq.read_table(tmp_path / "out" / seq_name(truth.path) / "poses.parquet")
    t = poses.column("t_ns").to_numpy()
    rejected = list(fault.nan_pose + fault.zero_quat)
    assert np.array_equal(t, np.delete(truth.loc_t_ns, rejected))
    x, y, _ = truth.trajectory.planar_at(t)
    np.testing.assert_allclose(poses.column("x").to_numpy(), x, atol=1e-9)
    np.testing.assert_allclose(poses.column("y").to_numpy(), y, atol=1e-9)


def test_zero_quaternion_in_tf_localisation(tmp_path, make_recording):
    truth = make_recording("ros1", Faults(loc_type="tf", zero_quat=(3,)))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted"
    assert meta(tmp_path / "out", truth)["counts"]["poses_rejected"] == {"zero_quaternion": 1}


@pytest.mark.parametrize("fmt", ["ros1", "mcap-ros2"])
def test_missing_camera_topic(root_with_good, make_recording, fmt):
    truth = make_recording(fmt, Faults(missing_camera="cam_left"))
    failed(convert([truth.path], root_with_good, OPT), "cam_left", "/cam_left/image_raw/compressed")


def test_missing_camera_topic_in_unindexed_mcap(root_with_good, make_recording):
    truth = make_recording("mcap-ros2", Faults(missing_camera="cam_right"), mcap_index=False)
    failed(convert([truth.path], root_with_good, OPT), "cam_right")


def test_incomplete_frames_are_counted(tmp_path, make_recording):
    truth = make_recording("ros2-mcap", Faults(drop_frames=(1, 2, 30)))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].dropped == {"incomplete": 3}
    assert meta(tmp_path / "out", truth)["counts"]["missing_by_camera"] == {"cam_right": 3}


def test_unknown_message_type(root_with_good, make_recording):
    truth = make_recording("ros2-db3", Faults(loc_msgtype_override="std_msgs/msg/String"))
    failed(convert([truth.path], root_with_good, OPT), "std_msgs/msg/String", "/localization")


def test_path_that_is_not_a_recording(tmp_path, root_with_good):
    junk = tmp_path / "notes.mcap"
    junk.write_text("hello")
    failed(convert([junk], root_with_good, OPT), "notes.mcap", "not an MCAP file")
    with pytest.raises(SourceError, match="unsupported file type"):
        plan([tmp_path / "x.txt"] if (tmp_path / "x.txt").write_text("") is not None else [], OPT)
    with pytest.raises(SourceError, match="no such file"):
        convert([tmp_path / "missing.bag"], root_with_good, OPT)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceError, match="no recordings"):
        convert([empty], root_with_good, OPT)


def test_output_not_writable(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot create the output folder"):
        convert([truth.path], blocker / "sub", OPT)
    with pytest.raises(OutputError, match="not a folder"):
        convert([truth.path], blocker, OPT)
    if os.geteuid() == 0:
        pytest.skip(
            "root ignores permission bits: a read-only folder cannot be shown to refuse root"
        )
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, stat.S_IRUSR | stat.S_IXUSR)
    try:
        with pytest.raises(OutputError, match="not writable"):
            convert([truth.path], ro, OPT)
    finally:
        os.chmod(ro, stat.S_IRWXU)
    assert list(ro.iterdir()) == []


def test_corrupt_chunk_in_the_middle_of_an_mcap_is_skipped_and_counted(tmp_path, make_recording):
    from test_convert import assert_matches_truth

    truth = make_recording("mcap-ros2", duration_s=6.0, compression="zstd")
    data = bytearray(truth.path.read_bytes())
    k = len(data) // 2
    data[k : k + 64] = bytes(64)  # zero a stretch inside a chunk: its CRC or decompression fails
    truth.path.write_bytes(bytes(data))
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    m = meta(tmp_path / "out", truth)
    assert m["recovery"]["corrupt_records"] and m["recovery"]["truncated"] is None
    assert 0 < res[0].frames < len(truth.frame_t_ns)
    assert_matches_truth(tmp_path / "out", seq_name(truth.path), truth, subset=True)


@pytest.mark.parametrize(
    ("fault", "words"),
    [
        (
            Faults(no_camera_info=True),
            (
                "no CameraInfo message for camera cam_front_left",
                "/cam_front_left/camera_info",
                "--calibration",
            ),
        ),
        (
            Faults(no_tf_static=True),
            ("no static transform from 'base_link'", "cam_front_left_optical_frame"),
        ),
    ],
)
def test_missing_calibration_sources(root_with_good, make_recording, fault, words):
    truth = make_recording("ros1", fault, duration_s=1.0)
    failed(convert([truth.path], root_with_good, OPT), *words)


def test_missing_camera_info_is_fine_with_a_calibration_file(tmp_path, make_recording):
    from zjhvo.synth import default_rig_calibration

    truth = make_recording("ros1", Faults(no_camera_info=True, no_tf_static=True), duration_s=1.0)
    cal = tmp_path / "cal.yaml"
    default_rig_calibration(192, 120).save(cal)
    res = convert(
        [truth.path], tmp_path / "out", ConvertOptions(progress=False, calibration=str(cal))
    )
    assert res[0].status == "converted", res[0].error


def test_tf_localisation_with_every_sample_rejected_says_so(root_with_good, make_recording):
    truth = make_recording(
        "ros1", Faults(loc_type="tf", zero_quat=tuple(range(200))), duration_s=2.0
    )
    failed(
        convert([truth.path], root_with_good, OPT),
        "no valid localisation sample",
        "zero_quaternion",
    )
