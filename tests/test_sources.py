"""Any rig, one road: recordings unlike ZJH-VO's converted with the profile ``inspect`` proposes.

The recordings are written by rosbags' and mcap's own writers, with other topic names, one to
three cameras of other names and sizes, raw and compressed images, a custom 2D pose type that
exists only inside the recording, ROS1 ``tf/tfMessage`` and a static tree through a mount frame.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import cv2
import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner
from conftest import SUFFIX

from zjhvo import Dataset, sources
from zjhvo.calibration import RigCalibration
from zjhvo.cli import main
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import ProfileError, SourceError, TopicError, ZjhvoError
from zjhvo.inspection import inspect, write_profile
from zjhvo.read.types import builtin_store
from zjhvo.synth import RigOptions, synthesize
from zjhvo.synth.other_rig import OtherCamera, OtherRig, synthesize_other_rig
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)

FRONT = OtherCamera("front", "/sensors/front/img/compressed", "/sensors/front/calib")
REAR_RGB = OtherCamera("rear", "/rear_cam/image", "/rear_cam/camera_info", "rgb8", 144, 96)
SIDE_MONO = OtherCamera("side", "/x/side_camera/image_raw", "/x/side_camera/camera_info", "mono8")
TOP_BGR = OtherCamera("top", "/top/image", "/top/camera_info", "bgr8", 128, 80)

RIGS = {
    "ros1-pose2d-2cams": ("ros1", OtherRig(cameras=(FRONT, REAR_RGB))),
    "ros1-tfmessage-3cams": (
        "ros1",
        OtherRig(cameras=(FRONT, SIDE_MONO, REAR_RGB), localisation="tfmessage"),
    ),
    "db3-pose2d-1cam": ("ros2-db3", OtherRig(cameras=(SIDE_MONO,))),
    "ros2mcap-odometry-2cams": (
        "ros2-mcap",
        OtherRig(cameras=(FRONT, TOP_BGR), localisation="Odometry", loc_topic="/robot/gt_odom"),
    ),
    "mcap-pose2d-3cams": ("mcap-ros2", OtherRig(cameras=(FRONT, REAR_RGB, SIDE_MONO))),
    "mcap1-tfmessage-1cam": ("mcap-ros1", OtherRig(cameras=(TOP_BGR,), localisation="tfmessage")),
    "db3-transformstamped-png": (
        "ros2-db3",
        OtherRig(
            cameras=(OtherCamera("down", "/down/compressed", "/down/info", "png", 112, 72), FRONT),
            localisation="TransformStamped",
            loc_topic="/vicon/robot",
        ),
    ),
}


def write_rig(tmp_path: Path, key: str, **changes):
    fmt, rig = RIGS[key]
    rig = replace(rig, **changes)
    path = tmp_path / f"{key}{SUFFIX[fmt]}"
    return synthesize_other_rig(path, fmt, rig), rig


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def check_against_truth(root: Path, truth, rig: OtherRig, min_psnr: float) -> None:
    """Poses within 1 mm / 0.01 deg at every frame, calibration within 1e-9, compressed images
    byte-identical, raw images within ``min_psnr`` (inf: equal)."""
    ds = Dataset(root)
    (name,) = ds.names
    seq = ds[name]
    fr = pq.read_table(root / name / "frames.parquet").to_pydict()
    assert np.array_equal(np.asarray(fr["t_ns"]), truth.frame_t_ns)
    T = truth.T_map_ego
    assert np.asarray(fr["has_pose"]).all()
    err = np.hypot(np.asarray(fr["x"]) - T[:, 0, 3], np.asarray(fr["y"]) - T[:, 1, 3])
    assert err.max() < 1e-3
    assert np.abs(np.asarray(fr["z"])).max() < 1e-3
    dyaw = np.angle(np.exp(1j * (np.asarray(fr["yaw"]) - np.arctan2(T[:, 1, 0], T[:, 0, 0]))))
    assert np.degrees(np.abs(dyaw)).max() < 0.01
    got = RigCalibration.load(root / name / "calibration.yaml")
    by_topic = json.loads((root / name / "sequence.json").read_text())["topics"]["cameras"]
    for oc in rig.cameras:
        cam = next(c for c, t in by_topic.items() if t == oc.topic)
        want = truth.calibration[oc.name]
        assert (got[cam].width, got[cam].height) == (oc.width, oc.height)
        assert np.allclose(got[cam].K, want.K, atol=1e-9, rtol=0)
        assert np.allclose(got[cam].T_ego_cam, want.T_ego_cam, atol=1e-9, rtol=0)
    for oc in rig.cameras:
        cam = next(c for c, t in by_topic.items() if t == oc.topic)
        for k in range(len(seq)):
            if oc.encoding in (None, "png"):  # CompressedImage: the recorded bytes
                assert seq.jpeg(cam, k) == truth.jpegs[oc.name][k], (cam, k)
            else:
                assert psnr(seq.image(cam, k)[..., ::-1], truth.raw[oc.name][k]) >= min_psnr
    assert validate(root, decode=True) == []


@pytest.mark.parametrize("key", list(RIGS))
def test_other_rigs_convert_unedited_with_the_proposed_profile(tmp_path, key):
    truth, rig = write_rig(tmp_path, key)
    (report,) = inspect([truth.path])
    prof = write_profile(report, tmp_path / "proposed.yaml")
    res = convert([truth.path], tmp_path / "out", ConvertOptions(profile=str(prof), progress=False))
    assert res[0].status == "converted", res[0].error
    # JPEG q95 without chroma subsampling, on noise-like synthetic ground texture (the hardest
    # case; natural images score higher): measured 39.0-39.9 dB colour, 46.8 dB mono
    check_against_truth(tmp_path / "out", truth, rig, min_psnr=38.5)
    doc = json.loads((tmp_path / "out" / truth.path.stem / "sequence.json").read_text())
    assert set(doc["topics"]["definitions"].values()) == {"recording"}
    if rig.localisation == "pose2d":
        assert rig.pose2d_type not in builtin_store("ros1").types
        assert rig.pose2d_type not in builtin_store("cdr").types  # only the recording defines it
        assert doc["topics"]["localisation"]["type"] == "fields"


@pytest.mark.parametrize("fmt", ["ros1", "mcap-ros2"])
def test_a_pose_without_header_is_stamped_by_log_time(tmp_path, fmt):
    rig = OtherRig(cameras=(FRONT,), pose2d_type="acme_msgs/msg/Pose2D", pose2d_header=False)
    truth = synthesize_other_rig(tmp_path / f"bare{SUFFIX[fmt]}", fmt, rig)
    (r,) = inspect([truth.path])
    assert r.candidates[0]["fields"] == {"x": "x", "y": "y", "yaw": "theta"}
    prof = write_profile(r, tmp_path / "p.yaml")
    res = convert([truth.path], tmp_path / "out", ConvertOptions(profile=str(prof), progress=False))
    assert res[0].status == "converted", res[0].error
    check_against_truth(tmp_path / "out", truth, rig, min_psnr=38.5)


def test_compressed_png_is_stored_as_recorded(tmp_path):
    truth, _ = write_rig(tmp_path, "db3-transformstamped-png")
    (r,) = inspect([truth.path])
    res = convert(
        [truth.path],
        tmp_path / "out",
        ConvertOptions(profile=str(write_profile(r, tmp_path / "p.yaml")), progress=False),
    )
    assert res[0].status == "converted", res[0].error
    seq = tmp_path / "out" / truth.path.name
    cams = json.loads((seq / "sequence.json").read_text())["topics"]["cameras"]
    by_topic = {t: c for c, t in cams.items()}
    with h5py.File(seq / "images.h5") as h:
        down, front = h[by_topic["/down/compressed"]], h[by_topic[FRONT.topic]]
        assert down.attrs["codec"] == "png" and down.attrs["encoded_by"] == "source"
        assert front.attrs["codec"] == "jpeg" and front.attrs["encoded_by"] == "source"


def test_idl_definitions_are_read():
    from rosbags.typesys import Stores, get_types_from_idl, get_typestore

    from zjhvo.read.types import Definition, TypeRegistry

    idl = (
        "module acme_msgs { module msg { struct Pose2D { double x; double y; double theta; }; }; };"
    )
    writer = get_typestore(Stores.EMPTY)
    writer.register(get_types_from_idl(idl))
    data = writer.serialize_cdr(
        writer.types["acme_msgs/msg/Pose2D"](x=1.5, y=-2.0, theta=0.25), "acme_msgs/msg/Pose2D"
    )
    reg = TypeRegistry("cdr")
    assert reg.origin("acme_msgs/msg/Pose2D") == "unknown"
    with pytest.raises(SourceError, match="no definition"):
        reg.deserialize(data, "acme_msgs/msg/Pose2D", "/pose")
    sep = "=" * 80 + "\n"
    reg.learn(Definition("acme_msgs/msg/Pose2D", "idl", f"{sep}IDL: acme_msgs/msg/Pose2D\n{idl}"))
    msg = reg.deserialize(data, "acme_msgs/msg/Pose2D", "/pose")
    assert (msg.x, msg.y, msg.theta) == (1.5, -2.0, 0.25)
    assert reg.origin("acme_msgs/msg/Pose2D") == "recording"


def test_inspect_reports_what_the_recording_holds(tmp_path):
    truth, rig = write_rig(tmp_path, "ros1-tfmessage-3cams")
    (r,) = inspect([truth.path])
    topics = {t.topic: t for t in r.topics}
    assert topics["/tf"].msgtype == "tf/msg/tfMessage" and topics["/tf"].definition == "recording"
    assert topics["/rear_cam/image"].sample == {
        "kind": "image",
        "frame_id": "rear_optical",
        "codec": "raw",
        "encoding": "rgb8",
        "width": 144,
        "height": 96,
    }
    assert topics["/sensors/front/img/compressed"].sample["width"] == 160
    assert topics["/sensors/front/img/compressed"].count == len(truth.frame_t_ns)
    assert topics["/sensors/front/img/compressed"].rate_hz == pytest.approx(10.0, rel=1e-6)
    assert ("base_link", "camera_mount") in r.tf_static
    assert set(r.tf_dynamic) == {("map", "odom"), ("odom", "base_link")}
    assert r.candidates[0]["profile"]["tf_parent"] == "map"
    assert [c.image_topic for c in r.profile.cameras] == sorted(c.topic for c in rig.cameras)
    out = CliRunner().invoke(main, ["inspect", str(truth.path), "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["sources"][0]["tf_dynamic"] == [
        ["map", "odom"],
        ["odom", "base_link"],
    ]


def test_inspect_walks_an_unindexed_mcap(tmp_path):
    truth = synthesize(
        tmp_path / "u.mcap",
        "mcap-ros2",
        RigOptions(duration_s=2.0, width=96, height=64, mcap_index=False),
    )
    (r,) = inspect([truth.path])
    counts = {t.topic: t.count for t in r.topics}
    assert counts["/cam_left/image_raw/compressed"] == truth.n_camera_frames
    assert r.profile.localisation.topic == "/localization"
    assert [c.name for c in r.profile.cameras] == sorted(truth.calibration.names)


def test_cli_inspect_then_convert(tmp_path):
    truth, rig = write_rig(tmp_path, "mcap-pose2d-3cams")
    run = CliRunner()
    r = run.invoke(main, ["inspect", str(truth.path), "--write-profile", str(tmp_path / "p.yaml")])
    assert r.exit_code == 0, r.output
    assert "acme_msgs/msg/Pose2DStamped" in r.output and "def: recording" in r.output
    r = run.invoke(
        main,
        [
            "convert",
            str(truth.path),
            "-o",
            str(tmp_path / "out"),
            "--profile",
            str(tmp_path / "p.yaml"),
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    check_against_truth(tmp_path / "out", truth, rig, min_psnr=38.5)


def test_a_custom_type_without_fields_says_how_to_read_it(tmp_path):
    truth, rig = write_rig(tmp_path, "ros1-pose2d-2cams")
    (r,) = inspect([truth.path])
    prof = r.profile.to_dict()
    prof["localisation"] = {"topic": rig.loc_topic}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(prof))
    res = convert(
        [truth.path],
        tmp_path / "out",
        ConvertOptions(profile=str(tmp_path / "p.yaml"), progress=False),
    )
    assert res[0].status == "failed"
    assert isinstance(res[0].exception, TopicError)
    assert "acme_msgs/msg/Pose2DStamped" in res[0].error and "localisation.fields" in res[0].error
    with pytest.raises(TopicError, match="localisation.fields"):
        convert(
            [truth.path],
            tmp_path / "out",
            ConvertOptions(profile=str(tmp_path / "p.yaml"), progress=False, strict=True),
        )


# --------------------------------------------------------------------------------- raw images
def profile_for(tmp_path: Path, truth, **camera_keys) -> str:
    (r,) = inspect([truth.path])
    d = r.profile.to_dict()
    for c in d["cameras"].values():
        c.update(camera_keys)
    p = tmp_path / "p.yaml"
    p.write_text(yaml.safe_dump(d))
    return str(p)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "bayer_rggb8", "mono16"])
def test_raw_images_as_png_on_request_are_lossless(tmp_path, encoding):
    cam = OtherCamera("cam", "/cam/image", "/cam/camera_info", encoding, 96, 64)
    truth, rig = write_rig(tmp_path, "db3-pose2d-1cam", cameras=(cam,))
    prof = profile_for(tmp_path, truth, codec="png")
    res = convert([truth.path], tmp_path / "out", ConvertOptions(profile=prof, progress=False))
    assert res[0].status == "converted", res[0].error
    seq = Dataset(tmp_path / "out")[truth.path.name]
    assert seq.codec("cam") == "png"
    with h5py.File(tmp_path / "out" / truth.path.name / "images.h5") as h:
        assert (
            h["cam"].attrs["encoded_by"] == "zjhvo" and h["cam"].attrs["raw_encoding"] == encoding
        )
    for k in range(len(seq)):
        got = seq.image("cam", k)[..., ::-1]
        want = truth.raw["cam"][k]
        if (
            encoding == "bayer_rggb8"
        ):  # demosaiced: compare with OpenCV's own demosaic of the mosaic
            mosaic = np.zeros(want.shape[:2], np.uint8)
            mosaic[0::2, 0::2] = want[0::2, 0::2, 2]
            mosaic[0::2, 1::2] = want[0::2, 1::2, 1]
            mosaic[1::2, 0::2] = want[1::2, 0::2, 1]
            mosaic[1::2, 1::2] = want[1::2, 1::2, 0]
            want = cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2BGR)
        assert np.array_equal(got, want), (encoding, k)


def test_raw_jpeg_quality_is_the_profiles_and_recorded(tmp_path):
    cam = OtherCamera("cam", "/cam/image", "/cam/camera_info", "rgb8", 96, 64)
    truth, _ = write_rig(tmp_path, "db3-pose2d-1cam", cameras=(cam,))
    sizes = {}
    for q in (60, 95):
        out = tmp_path / f"out{q}"
        convert(
            [truth.path],
            out,
            ConvertOptions(profile=profile_for(tmp_path, truth, quality=q), progress=False),
        )
        with h5py.File(out / truth.path.name / "images.h5") as h:
            assert h["cam"].attrs["codec"] == "jpeg" and h["cam"].attrs["quality"] == q
            sizes[q] = h["cam"]["bytes"].shape[0]
    assert sizes[60] < 0.7 * sizes[95]
    r = CliRunner().invoke(main, ["info", str(tmp_path / "out95"), "--json"])
    assert json.loads(r.stdout)["sequences"][0]["codecs"] == {"cam": "jpeg (encoded by zjhvo, q95)"}


# -------------------------------------------------------------------------------- profile keys
def convert_with(tmp_path: Path, truth, edit, name: str = "out") -> tuple[Path, object]:
    (r,) = inspect([truth.path])
    d = r.profile.to_dict()
    edit(d)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(d))
    res = convert([truth.path], tmp_path / name, ConvertOptions(profile=str(p), progress=False))
    return tmp_path / name / truth.path.stem, res[0]


def test_ego_frame_key_changes_the_extrinsics(tmp_path):
    from zjhvo.geometry import se3_inverse
    from zjhvo.synth.other_rig import T_BASE_MOUNT

    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(
        tmp_path, truth, lambda d: d["calibration"].update(ego_frame="camera_mount")
    )
    assert res.status == "converted", res.error
    got = RigCalibration.load(seq / "calibration.yaml")
    topics = json.loads((seq / "sequence.json").read_text())["topics"]["cameras"]
    for oc in RIGS["ros1-pose2d-2cams"][1].cameras:
        cam = next(c for c, t in topics.items() if t == oc.topic)
        want = se3_inverse(T_BASE_MOUNT) @ truth.calibration[oc.name].T_ego_cam
        assert np.allclose(got[cam].T_ego_cam, want, atol=1e-9)


def test_tf_parent_and_child_keys_choose_the_chain(tmp_path):
    from zjhvo.geometry import make_T, se3_inverse
    from zjhvo.synth.record import T_MAP_ODOM

    truth, _ = write_rig(tmp_path, "ros1-tfmessage-3cams")
    seq, res = convert_with(tmp_path, truth, lambda d: d["localisation"].update(tf_parent="odom"))
    assert res.status == "converted", res.error
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    want = se3_inverse(T_MAP_ODOM) @ truth.T_map_ego
    assert np.abs(np.asarray(fr["x"]) - want[:, 0, 3]).max() < 1e-3
    assert make_T is not None


def test_tf_topic_key(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(
        tmp_path,
        truth,
        lambda d: d["localisation"].update(type="tf", tf_topic="/no_such_tf", fields=None),
    )
    assert res.status == "failed" and "/no_such_tf" in res.error


def test_stamp_key_log_time_moves_the_poses(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq_h, _ = convert_with(tmp_path, truth, lambda d: None, "h")
    seq_l, res = convert_with(tmp_path, truth, lambda d: d["localisation"].update(stamp="log"), "l")
    assert res.status == "converted"
    xh = np.asarray(pq.read_table(seq_h / "frames.parquet")["x"])
    xl = np.asarray(pq.read_table(seq_l / "frames.parquet")["x"])
    assert np.nanmax(np.abs(xh - xl)) > 1e-3  # logged 5 ms after their stamps: poses shift


def test_fields_key_reads_any_message(tmp_path):
    truth, rig = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(
        tmp_path,
        truth,
        lambda d: d["localisation"].update(fields={"x": "y", "y": "x", "yaw": "theta"}),
    )
    assert res.status == "converted", res.error
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    assert np.abs(np.asarray(fr["x"]) - truth.T_map_ego[:, 1, 3]).max() < 1e-3


def test_image_topic_and_info_topic_keys(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")

    def swap(d):
        a, b = list(d["cameras"])
        d["cameras"][a]["info_topic"], d["cameras"][b]["info_topic"] = (
            d["cameras"][b]["info_topic"],
            d["cameras"][a]["info_topic"],
        )

    seq, res = convert_with(tmp_path, truth, swap)
    assert res.status == "failed" and "calibration says" in res.error  # sizes of the other camera


def test_max_gap_and_sync_keys(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(tmp_path, truth, lambda d: d["localisation"].update(max_gap_s=0.001))
    assert res.frames_with_pose < res.frames
    seq, res = convert_with(tmp_path, truth, lambda d: d["sync"].update(stamp="log"), "s")
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    assert np.array_equal(np.asarray(fr["t_ns"]), truth.frame_t_ns + 15_000_000)


def test_profile_keys_are_checked(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    for bad in (
        lambda d: d["localisation"].update(fields={"x": "x", "y": "y"}),
        lambda d: d["localisation"].update(
            fields={"x": "x", "y": "y", "yaw": "theta", "roll": "r"}
        ),
        lambda d: next(iter(d["cameras"].values())).update(codec="webp"),
        lambda d: next(iter(d["cameras"].values())).update(quality=0),
    ):
        with pytest.raises(ProfileError) as e:
            convert_with(tmp_path, truth, bad)
        assert isinstance(e.value, ValueError)


# ----------------------------------------------------------------------------------- trees
def test_release_tree_with_the_readmes_file_names(tmp_path, make_release):
    truths = make_release({"Floor_01/traj_2": {"duration_s": 2.0}})
    rel = tmp_path / "ZJH-VO"
    (rel / "Floor_01/traj_2/tum_gt.txt").rename(rel / "Floor_01/traj_2/poses.txt")
    (rel / "calibration.yaml").rename(rel / "calibration.txt")
    res = convert([rel], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    (truth,) = truths.values()
    fr = pq.read_table(tmp_path / "out" / "Floor_01_traj_2" / "frames.parquet").to_pydict()
    assert np.array_equal(np.asarray(fr["t_ns"]), truth.frame_t_ns)
    assert np.abs(np.asarray(fr["x"]) - truth.T_map_ego[:, 0, 3]).max() < 1e-3
    doc = json.loads((tmp_path / "out" / "Floor_01_traj_2" / "sequence.json").read_text())
    assert doc["source"]["calibration_file"].endswith("calibration.txt")
    assert doc["topics"]["localisation"]["file"] == "poses.txt"


def test_renamed_camera_folders_and_pose_file_through_the_profile(tmp_path, make_release):
    truths = make_release({"Floor_00/traj_1": {"duration_s": 2.0}})
    (truth,) = truths.values()
    traj = tmp_path / "ZJH-VO" / "Floor_00/traj_1"
    short = {"cam_front_left": "FL", "cam_front_right": "FR", "cam_left": "L", "cam_right": "R"}
    for cam, d in short.items():
        (traj / cam).rename(traj / d)
    (traj / "tum_gt.txt").rename(traj / "gt.txt")
    (tmp_path / "ZJH-VO" / "calibration.yaml").rename(tmp_path / "ZJH-VO" / "rig_calib.yaml")
    with pytest.raises(SourceError, match="holds no recordings"):
        convert([tmp_path / "ZJH-VO"], tmp_path / "out", OPT)
    prof = {
        "name": "renamed",
        "kind": "release",
        "cameras": {cam: {"image_dir": d} for cam, d in short.items()},
        "localisation": {"file": "gt.txt"},
        "calibration": {"source": "file", "file": "rig_calib.yaml"},
    }
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(prof))
    res = convert(
        [tmp_path / "ZJH-VO"],
        tmp_path / "out",
        ConvertOptions(profile=str(tmp_path / "p.yaml"), progress=False),
    )
    assert res[0].status == "converted", res[0].error
    seq = Dataset(tmp_path / "out")["Floor_00_traj_1"]
    assert seq.jpeg("cam_left", 0) == truth.jpegs["cam_left"][0]
    assert seq.calibration.allclose(truth.calibration, atol=1e-9)


def test_image_folder_tree_with_png_images(tmp_path, make_release):
    truths = make_release({"run": {"duration_s": 1.5}})
    (truth,) = truths.values()
    traj = tmp_path / "ZJH-VO" / "run"
    for cam in truth.calibration.names:
        for f in sorted((traj / cam).glob("*.jpg")):
            img = cv2.imdecode(np.frombuffer(f.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
            cv2.imwrite(str(f.with_suffix(".png")), img)
            f.unlink()
    (r,) = inspect([tmp_path / "ZJH-VO"])
    assert r.kind == "tree" and {t.msgtype for t in r.topics if t.msgtype.startswith("images")} == {
        "images/png"
    }
    prof = write_profile(r, tmp_path / "p.yaml")
    res = convert(
        [tmp_path / "ZJH-VO"], tmp_path / "out", ConvertOptions(profile=str(prof), progress=False)
    )
    assert res[0].status == "converted", res[0].error
    seq = Dataset(tmp_path / "out")["run"]
    assert seq.codec("cam_left") == "png"
    want = cv2.imdecode(np.frombuffer(truth.jpegs["cam_left"][0], np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(seq.image("cam_left", 0)[..., ::-1], want)
    assert validate(tmp_path / "out", decode=True) == []


# --------------------------------------------------------------------------- damaged inputs
def _end_of_complete_records(data: bytes) -> int:
    """Where the first top-level record of a ROS1 bag that runs past the end starts, walked
    independently of zjhvo (``<u32 header len><header><u32 data len><data>``)."""
    pos, n = 13, len(data)
    while pos + 4 <= n:
        hl = int.from_bytes(data[pos : pos + 4], "little")
        if pos + 8 + hl > n:
            break
        dl = int.from_bytes(data[pos + 4 + hl : pos + 8 + hl], "little")
        if pos + 8 + hl + dl > n:
            break
        pos += 8 + hl + dl
    return pos


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_truncated_ros1_bag_recovers_every_complete_chunk(tmp_path, compression):
    truth = synthesize(
        tmp_path / "cut.bag",
        "ros1",
        RigOptions(duration_s=3.0, width=96, height=64, compression=compression, chunk_kb=32),
    )
    data = truth.path.read_bytes()
    cut = data[: int(len(data) * 0.6)]
    truth.path.write_bytes(cut)
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    doc = json.loads((tmp_path / "out" / "cut" / "sequence.json").read_text())
    rec = doc["recovery"]
    complete_end = _end_of_complete_records(cut)
    assert rec["complete"] is False and rec["truncated"]["at_byte"] == complete_end
    assert rec["truncated"]["bytes_lost"] == len(cut) - complete_end
    assert rec["chunks_recovered"] >= 3
    if compression == "none":  # bz2 and lz4 decode whole blocks only: a cut block holds nothing
        assert rec["truncated"]["salvaged_records_from_cut_chunk"] > 0
    fr = pq.read_table(tmp_path / "out" / "cut" / "frames.parquet").to_pydict()
    t = np.asarray(fr["t_ns"])
    idx = np.searchsorted(truth.frame_t_ns, t)
    assert np.array_equal(truth.frame_t_ns[idx], t) and len(t) >= 0.4 * len(truth.frame_t_ns)
    has = np.asarray(fr["has_pose"])  # frames after the last recovered pose sample have none
    assert has[: len(t) - 2].all()
    assert np.abs(np.asarray(fr["x"])[has] - truth.T_map_ego[idx[has], 0, 3]).max() < 1e-3
    assert rec["truncated"]["start_ns"] >= t[-1]
    seq = Dataset(tmp_path / "out")["cut"]
    assert all(seq.jpeg("cam_left", k) == truth.jpegs["cam_left"][i] for k, i in enumerate(idx))
    assert any("damaged ROS1 bag" in w for w in doc["warnings"])


def _split_db3(src: Path, folder: Path, parts: int) -> None:
    """Rewrite a ROS2 bag as ``parts`` bags by time, then keep only their .db3 files (as a copy
    that lost its metadata.yaml) named ``<base>_<k>.db3``."""
    from rosbags.rosbag2 import Reader, Writer

    from zjhvo.read.types import builtin_store

    ts = builtin_store("cdr")
    with Reader(src) as r:
        msgs = list(r.messages())
        conns = list(r.connections)
    t = np.array([m[1] for m in msgs])
    edges = np.quantile(t, np.linspace(0, 1, parts + 1))
    folder.mkdir()
    for k in range(parts):
        part = folder / f"tmp_{k}"
        with Writer(part, version=9) as w:
            new = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in conns}
            for conn, log, data in msgs:
                if edges[k] <= log < edges[k + 1] or (k == parts - 1 and log == edges[-1]):
                    w.write(new[conn.id], log, data)
        (db,) = part.glob("*.db3")
        db.rename(folder / f"rec_{k}.db3")
        for f in part.iterdir():
            f.unlink()
        part.rmdir()


def test_split_ros2_bag_without_metadata_is_one_sequence(tmp_path, make_recording, caplog):
    truth = make_recording("ros2-db3", duration_s=3.0)
    _split_db3(truth.path, tmp_path / "split", 3)
    res = convert([tmp_path / "split"], tmp_path / "out", OPT)
    assert [r.status for r in res] == ["converted"], res
    assert any("split bag" in w for w in res[0].warnings)
    fr = pq.read_table(tmp_path / "out" / "split" / "frames.parquet").to_pydict()
    assert np.array_equal(np.asarray(fr["t_ns"]), truth.frame_t_ns)


# ------------------------------------------------------------------ one root, several writers
WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from zjhvo import layout
    from zjhvo.layout import manifest
    from zjhvo.conversion.convert import ConvertOptions, convert
    root, src, role, flags = Path(sys.argv[1]), sys.argv[2], sys.argv[3], Path(sys.argv[4])
    if role == "A":  # has listed the root for its manifest; writes it only once B is updating
        real_write = manifest.write_manifest
        def slow_write(r, names):
            (flags / "a_listed").write_text("")
            deadline = time.time() + 30
            while not (flags / "b_started").exists() and time.time() < deadline:
                time.sleep(0.02)
            time.sleep(1.0)  # B, unless it waits for the lock, writes its manifest meanwhile
            manifest.write_manifest = real_write
            real_write(r, names)
        manifest.write_manifest = slow_write
    else:
        real_refresh = layout.refresh_manifest
        def signalled(r):
            (flags / "b_refreshing").write_text("")
            real_refresh(r)
        layout.refresh_manifest = signalled
        (flags / "b_started").write_text("")  # (it waits for A's lock from its first step)
    convert([src], root, ConvertOptions(progress=False))
    """
)


def test_two_converts_into_one_root_keep_every_sequence(tmp_path, make_recording):
    import time

    a = make_recording("mcap-ros2", duration_s=1.0, stem="a")
    b = make_recording("mcap-ros2", duration_s=1.0, stem="b")
    root, flags = tmp_path / "root", tmp_path / "flags"
    root.mkdir()
    flags.mkdir()
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    # A publishes, lists the root and stalls before writing the manifest; B publishes and
    # updates the manifest meanwhile: without a lock A's stale listing would drop B's sequence
    pa = subprocess.Popen([sys.executable, str(script), str(root), str(a.path), "A", str(flags)])
    deadline = time.time() + 60
    while not (flags / "a_listed").exists() and time.time() < deadline:
        time.sleep(0.02)
    assert (flags / "a_listed").exists(), "the race was not staged (A never reached its write)"
    pb = subprocess.Popen([sys.executable, str(script), str(root), str(b.path), "B", str(flags)])
    assert pb.wait(120) == 0 and pa.wait(120) == 0
    assert (flags / "b_refreshing").exists()
    manifest = json.loads((root / "zjhvo.json").read_text())
    assert manifest["sequences"] == sorted([a.path.stem, b.path.stem])


def test_tf_chain_walked_against_its_direction(tmp_path):
    from zjhvo.geometry import se3_inverse

    truth, _ = write_rig(tmp_path, "ros1-tfmessage-3cams")
    seq, res = convert_with(
        tmp_path,
        truth,
        lambda d: d["localisation"].update(tf_parent="base_link", tf_child="map"),
    )
    assert res.status == "converted", res.error
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    want = se3_inverse(truth.T_map_ego)  # T_base_map: both hops inverted
    has = np.asarray(fr["has_pose"])
    assert has.sum() >= len(has) - 1
    assert np.abs(np.asarray(fr["x"])[has] - want[has, 0, 3]).max() < 1e-3
    assert np.abs(np.asarray(fr["y"])[has] - want[has, 1, 3]).max() < 1e-3


# --------------------------------------------------------------------------------- registry
class ToySource:
    """A format that is not a recording: ``frames.json`` (stamps, poses, calibration file) and
    ``img/<k>.jpg`` per camera; written only to show that a new format is one module."""

    kind = "toy"
    hashes_files = False

    def __init__(self, path, profile, options):
        self.path = Path(path)
        self.profile = profile
        self.doc = json.loads((self.path / "frames.json").read_text())

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def files(self):
        return sorted(p for p in self.path.rglob("*") if p.is_file())

    def progress_total(self):
        return len(self.doc["frames"])

    def images(self):
        for f in self.doc["frames"]:
            for cam in self.profile.camera_names:
                data = (self.path / cam / f"{f['k']}.jpg").read_bytes()
                yield sources.CameraImage(cam, f["t_ns"], f["t_ns"], data)

    def log_start_ns(self):
        return None

    def finish(self, sizes):
        from zjhvo.layout.documents import Topics
        from zjhvo.poses import PoseStream

        p = PoseStream("frames.json")
        for f in self.doc["frames"]:
            p.add(f["t_ns"], tuple(f["xyz"]), tuple(f["q"]))
        return sources.SourceResult(
            kind="toy",
            poses=p,
            calibration=RigCalibration.load(self.path / "calibration.yaml"),
            topics=Topics(extra={"frames": "frames.json"}),
        )


def test_a_new_format_is_one_source_and_one_registry_line(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    toy = tmp_path / "toy"
    toy.mkdir()
    frames = []
    for k, t in enumerate(truth.frame_t_ns):
        for cam in truth.calibration.names:
            (toy / cam).mkdir(exist_ok=True)
            (toy / cam / f"{k}.jpg").write_bytes(truth.jpegs[cam][k])
        from zjhvo.geometry import rotmat_to_quat

        T = truth.T_map_ego[k]
        frames.append(
            {
                "k": k,
                "t_ns": int(t),
                "xyz": T[:3, 3].tolist(),
                "q": rotmat_to_quat(T[:3, :3]).tolist(),
            }
        )
    (toy / "frames.json").write_text(json.dumps({"frames": frames}))
    truth.calibration.save(toy / "calibration.yaml")
    kind = sources.SourceKind(
        "toy",
        "bag",
        "zjhvo-robot",
        lambda p, prof: [p] if (p / "frames.json").is_file() else [],
        ToySource,
    )
    sources.register(kind, first=True)
    try:
        res = convert([toy], tmp_path / "out", OPT)
    finally:
        sources.KINDS.remove(kind)
    assert res[0].status == "converted", res[0].error
    seq = Dataset(tmp_path / "out")["toy"]
    assert len(seq) == len(truth.frame_t_ns)
    assert np.abs(seq.T_map_ego[:, :3, 3] - truth.T_map_ego[:, :3, 3]).max() < 1e-9
    assert validate(tmp_path / "out") == []


# ----------------------------------------------------------------------- errors keep type
def test_failures_carry_their_exception_and_strict_raises_it(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    bad = ConvertOptions(progress=False, overrides=(("cam_left.image_topic", "/nope"),))
    (res,) = convert([truth.path], tmp_path / "out", bad)
    assert res.status == "failed" and isinstance(res.exception, TopicError)
    assert res.exception.path == str(truth.path) and "exception" not in res.to_dict()
    with pytest.raises(TopicError, match="/nope"):
        convert([truth.path], tmp_path / "out", replace(bad, strict=True))
    assert not (tmp_path / "out").exists()
    with pytest.raises(ProfileError) as e:
        ConvertOptions(jobs=0)
    assert isinstance(e.value, ValueError) and isinstance(e.value, ZjhvoError)


def test_tf_static_topic_key(tmp_path):
    truth, _ = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(
        tmp_path, truth, lambda d: d["calibration"].update(tf_static_topic="/tf_static_other")
    )
    assert res.status == "failed" and "/tf_static_other" in res.error
    assert isinstance(res.exception, ZjhvoError)


def test_calibration_source_file_key_on_a_recording(tmp_path):
    truth, rig = write_rig(tmp_path, "ros1-pose2d-2cams")
    (r,) = inspect([truth.path])
    names = {c.image_topic: c.name for c in r.profile.cameras}
    cams = []
    for oc in rig.cameras:
        c = truth.calibration[oc.name]
        K = c.K.copy()
        K[0, 0] *= 1.01  # not what CameraInfo says: the file must be the one used
        cams.append(replace(c, name=names[oc.topic], K=K))
    RigCalibration(tuple(cams), source="test").save(tmp_path / "rig.yaml")

    def use_file(d):
        d["calibration"].update(source="file", file=str(tmp_path / "rig.yaml"))

    seq, res = convert_with(tmp_path, truth, use_file)
    assert res.status == "converted", res.error
    got = RigCalibration.load(seq / "calibration.yaml")
    assert got.allclose(RigCalibration(tuple(cams), source="x"), atol=1e-12)


def test_localisation_type_key_is_obeyed(tmp_path):
    truth, rig = write_rig(tmp_path, "ros1-pose2d-2cams")
    seq, res = convert_with(
        tmp_path, truth, lambda d: d["localisation"].update(type="Odometry", fields=None)
    )
    assert (
        res.status == "failed" and "pose.pose.position" in res.error and rig.loc_topic in res.error
    )


def test_sync_tolerance_and_reorder_window_keys(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=2.0)  # cameras 0..0.2 ms apart
    out = {}
    for label, kv in {
        "default": (),
        "tight": (("sync.tolerance_ms", "0.01"),),
        "no window": (("sync.reorder_window_s", "0.000001"),),
    }.items():
        (res,) = convert(
            [truth.path], tmp_path / label.replace(" ", "_"), replace(OPT, overrides=kv)
        )
        out[label] = res
    assert out["default"].frames == len(truth.frame_t_ns)
    assert out["tight"].frames == 0 and "incomplete" in out["tight"].error  # no group completes
    assert out["no window"].frames < out["default"].frames


def test_a_bag_without_stored_definitions_falls_back_to_the_built_in_types(tmp_path):
    import sqlite3

    truth = synthesize(tmp_path / "v8", "ros2-db3", RigOptions(duration_s=1.5, width=96, height=64))
    (db,) = truth.path.glob("*.db3")
    with sqlite3.connect(db) as c:  # as recorded by rosbag2 before Iron: no definitions stored
        c.execute("delete from message_definitions")
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    doc = json.loads((tmp_path / "out" / "v8" / "sequence.json").read_text())
    assert set(doc["topics"]["definitions"].values()) == {"built-in"}
    (r,) = inspect([truth.path])
    assert {t.definition for t in r.topics} == {"built-in"}


def test_an_undecodable_message_names_the_file_and_topic(tmp_path):
    from rosbags.rosbag1 import Writer

    ts = builtin_store("ros1")
    path = tmp_path / "garbage.bag"
    with Writer(path) as w:
        img = w.add_connection(
            "/cam/image/compressed", "sensor_msgs/msg/CompressedImage", typestore=ts
        )
        loc = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        w.write(img, 1_000, b"\x01\x02\x03")
        w.write(loc, 2_000, b"\x00")
    prof = {
        "name": "g",
        "kind": "bag",
        "cameras": {"cam": {"image_topic": "/cam/image/compressed"}},
        "localisation": {"topic": "/pose"},
    }
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(prof))
    (res,) = convert(
        [path], tmp_path / "out", ConvertOptions(profile=str(tmp_path / "p.yaml"), progress=False)
    )
    assert res.status == "failed" and isinstance(res.exception, SourceError)
    assert res.exception.path == str(path) and res.exception.where == "topic /cam/image/compressed"
    assert "cannot deserialise" in res.error


def test_proposed_profiles_convert_readme_named_trees_and_cut_bags(tmp_path, make_release):
    truths = make_release({"Floor_04/traj_3": {"duration_s": 2.0}})
    (truth,) = truths.values()
    rel = tmp_path / "ZJH-VO"
    (rel / "Floor_04/traj_3/tum_gt.txt").rename(rel / "Floor_04/traj_3/poses.txt")
    (rel / "calibration.yaml").rename(rel / "calibration.txt")
    (r,) = inspect([rel])
    assert r.profile.localisation.file == "poses.txt"
    assert r.profile.calibration.file == "calibration.txt"
    prof = write_profile(r, tmp_path / "tree.yaml")
    (res,) = convert([rel], tmp_path / "out", ConvertOptions(profile=str(prof), progress=False))
    assert res.status == "converted", res.error
    seq = Dataset(tmp_path / "out")["Floor_04_traj_3"]
    assert np.array_equal(seq.t_ns, truth.frame_t_ns)
    assert np.abs(seq.T_map_ego[:, :3, 3] - truth.T_map_ego[:, :3, 3]).max() < 1e-3
    assert all(seq.jpeg(c, 3) == truth.jpegs[c][3] for c in truth.calibration.names)
    assert seq.calibration.allclose(truth.calibration, atol=1e-9)

    cut = synthesize(
        tmp_path / "cut.bag", "ros1", RigOptions(duration_s=3.0, width=96, height=64, chunk_kb=32)
    )
    data = cut.path.read_bytes()
    cut.path.write_bytes(data[: int(len(data) * 0.7)])
    (r,) = inspect([cut.path])
    assert any("damaged" in n for n in r.notes)
    prof = write_profile(r, tmp_path / "cut.yaml")
    (res,) = convert(
        [cut.path], tmp_path / "out2", ConvertOptions(profile=str(prof), progress=False)
    )
    assert res.status == "converted", res.error
    seq = Dataset(tmp_path / "out2")["cut"]
    idx = np.searchsorted(cut.frame_t_ns, seq.t_ns)
    assert np.array_equal(cut.frame_t_ns[idx], seq.t_ns) and len(seq) > 0.5 * len(cut.frame_t_ns)
    assert all(seq.jpeg("cam_left", k) == cut.jpegs["cam_left"][i] for k, i in enumerate(idx))
