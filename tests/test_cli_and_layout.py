"""The CLI end to end, validation findings, schema versions, calibration and profiles."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from conftest import SMALL, copy_of, recording_path, seq_name

from zjhvo.calibration import CameraCalibration, RigCalibration, read_release_calibration
from zjhvo.cli import main
from zjhvo.conversion.sync import CameraMsg, FrameSynchronizer
from zjhvo.errors import CalibrationError, LayoutError, ProfileError, SchemaVersionError
from zjhvo.layout.root import Root
from zjhvo.profiles import Profile, load_profile
from zjhvo.read.jpeg import jpeg_size
from zjhvo.synth import RigOptions, default_rig_calibration, synthesize


@pytest.fixture(scope="module")
def converted_template(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    truth = synthesize(
        recording_path(d, "ros1"), "ros1", RigOptions(**{**SMALL, "duration_s": 2.0})
    )
    r = CliRunner().invoke(
        main, ["convert", str(truth.path), "-o", str(d / "out"), "--no-progress"]
    )
    assert r.exit_code == 0, r.output
    return d / "out", truth


@pytest.fixture
def converted(tmp_path, converted_template):
    """A root converted by the CLI from a 2 s ROS1 bag: (root, sequence name, truth)."""
    template, truth = converted_template
    return copy_of(template, tmp_path), seq_name(truth.path), truth


def test_cli_convert_info_validate_export(converted):
    root, name, truth = converted
    run = CliRunner()
    r = run.invoke(main, ["info", str(root)])
    assert r.exit_code == 0 and name in r.output and "frames" in r.output
    r = run.invoke(main, ["info", str(root), "--json"])
    assert json.loads(r.output)["sequences"][0]["frames"] == len(truth.frame_t_ns)
    r = run.invoke(main, ["validate", str(root), "--decode", "-j", "2"])
    assert r.exit_code == 0, r.output
    r = run.invoke(main, ["export-tum", str(root), name])
    lines = [x for x in r.output.splitlines() if not x.startswith("#")]
    assert len(lines) == len(truth.frame_t_ns)
    sec, ns = lines[0].split()[0].split(".")
    assert int(sec) * 10**9 + int(ns) == truth.frame_t_ns[0]
    for cmd in ("convert", "info", "validate", "demo", "export-tum"):
        assert run.invoke(main, [cmd, "--help"]).exit_code == 0


def test_validate_finds_tampering(converted):
    root, name, _ = converted
    p = root / name / "frames.parquet"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    (root / name / "stray.txt").write_text("x")
    r = CliRunner().invoke(main, ["validate", str(root)])
    assert r.exit_code == 1
    assert "frames.parquet: sha256 does not match" in r.output
    assert "stray.txt: not covered" in r.output


def test_validate_decode_finds_bad_jpeg(converted):
    from conftest import overwrite_image

    root, name, _ = converted
    overwrite_image(root / name, "cam_left", 3, b"\xff\xd8\xff" + b"garbage" * 1000 + b"\xff\xd9")
    from zjhvo.validation import validate

    found = [str(f) for f in validate(root, decode=True, jobs=1)]
    assert any("images.h5: sha256 does not match" in f for f in found)
    assert any("camera cam_left frame 3: does not decode" in f for f in found)


def test_cli_errors_name_the_file(tmp_path):
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"not a bag at all")
    r = CliRunner().invoke(main, ["convert", str(bad), "-o", str(tmp_path / "o"), "--no-progress"])
    assert r.exit_code == 1 and "x.bag" in r.output
    r = CliRunner().invoke(main, ["info", str(tmp_path)])
    assert r.exit_code == 2 and "no zjhvo.json" in r.output
    r = CliRunner().invoke(
        main, ["convert", str(bad), "-o", str(tmp_path / "o"), "--topic", "nonsense"]
    )
    assert r.exit_code != 0 and "KEY=VALUE" in r.output


def test_topic_override_from_cli(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0)
    r = CliRunner().invoke(
        main,
        [
            "convert",
            str(truth.path),
            "-o",
            str(tmp_path / "o"),
            "--no-progress",
            "--topic",
            "localisation.topic=/nope",
        ],
    )
    assert r.exit_code == 1 and "/nope" in r.output


def test_newer_schema_is_refused_older_names_migration(converted):
    root, name, _ = converted
    m = json.loads((root / "zjhvo.json").read_text())
    m["schema_version"] = 3
    (root / "zjhvo.json").write_text(json.dumps(m))
    with pytest.raises(SchemaVersionError, match="upgrade zjhvo"):
        Root(root)
    m["schema_version"] = 0
    (root / "zjhvo.json").write_text(json.dumps(m))
    with pytest.raises(SchemaVersionError, match="no migration from version 0 exists; re-convert"):
        Root(root)


def test_dataset_reads_back(converted):
    root, name, truth = converted
    ds = Root(root)
    s = ds[name]
    assert len(s) == len(truth.frame_t_ns) and s.cameras == truth.calibration.names
    np.testing.assert_allclose(s.T_map_ego, truth.T_map_ego, atol=1e-3)
    assert s.jpeg("cam_left", 2) == truth.jpegs["cam_left"][2]
    assert s.image("cam_left", 2).shape == (120, 192, 3)
    with pytest.raises(LayoutError, match="no sequence"):
        ds["nope"]


# ------------------------------------------------------------------------- calibration
def _release_yaml(tmp_path, mutate):
    rig = default_rig_calibration(192, 120)
    doc = {"image_size": [192, 120]}
    for c in rig.cameras:
        doc[c.name] = {
            "K": c.K.reshape(-1).tolist(),
            "D": [0, 0, 0, 0, 0],
            "distortion_model": "plumb_bob",
            "T_ego_cam": c.T_ego_cam.tolist(),
        }
    mutate(doc, rig)
    p = tmp_path / "calibration.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p, rig


def test_release_calibration_is_read_tolerantly(tmp_path):
    def wxyz(doc, rig):
        from zjhvo.geometry import rotmat_to_quat

        for c in rig.cameras:
            q = rotmat_to_quat(c.T_ego_cam[:3, :3])
            doc[c.name]["rotation"] = [float(q[3]), float(q[0]), float(q[1]), float(q[2])]
            doc[c.name]["translation"] = c.T_ego_cam[:3, 3].tolist()
            del doc[c.name]["D"]
            doc[c.name]["K"] = {
                "fx": float(c.K[0, 0]),
                "fy": float(c.K[1, 1]),
                "cx": float(c.K[0, 2]),
                "cy": float(c.K[1, 2]),
            }

    p, rig = _release_yaml(tmp_path, wxyz)
    got = read_release_calibration(p)
    assert got.allclose(rig, atol=1e-9)
    assert any("w,x,y,z order" in w for w in got.warnings)
    assert any("no distortion key" in w for w in got.warnings)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (
            lambda d, r: d["cam_left"].__setitem__("K", [-500, 0, 95, 0, 500, 60, 0, 0, 1]),
            "focal lengths must be positive",
        ),
        (
            lambda d, r: d["cam_left"].__setitem__("K", [500, 0, 900, 0, 500, 60, 0, 0, 1]),
            "principal point",
        ),
        (lambda d, r: d["cam_left"]["T_ego_cam"][0].__setitem__(0, 2.0), "not orthonormal"),
        (lambda d, r: d.pop("cam_right"), "no entry for camera 'cam_right'"),
        (lambda d, r: d["cam_left"].pop("T_ego_cam"), "no extrinsics"),
    ],
)
def test_bad_calibration_is_refused(tmp_path, mutate, match):
    p, _ = _release_yaml(tmp_path, mutate)
    with pytest.raises(CalibrationError, match=match) as ei:
        read_release_calibration(p)
    assert "calibration.yaml" in str(ei.value)


def test_calibration_roundtrip_and_resize():
    rig = default_rig_calibration(1152, 720)
    d = rig.to_dict()
    cam = CameraCalibration.from_dict("cam_left", d["cameras"]["cam_left"])
    assert cam.allclose(rig["cam_left"])
    with pytest.raises(CalibrationError, match="unknown keys"):
        CameraCalibration.from_dict("cam_left", {**d["cameras"]["cam_left"], "extra": 1})
    half = cam.resized(576, 360)
    assert half.K[0, 0] == pytest.approx(cam.K[0, 0] / 2)
    assert half.K[0, 2] == pytest.approx((cam.K[0, 2] + 0.5) / 2 - 0.5)
    with pytest.raises(ValueError, match="read-only"):
        cam.K[0, 0] = 1
    assert isinstance(rig, RigCalibration)


def test_profiles_are_strict():
    p = load_profile("zjhvo-robot")
    assert p.camera_names[0] == "cam_front_left"
    with pytest.raises(ProfileError, match="unknown keys"):
        Profile.from_dict({**p.to_dict(), "colour": "red"})
    with pytest.raises(ProfileError, match="unknown profile"):
        load_profile("nope")
    with pytest.raises(ProfileError, match="no key"):
        p.with_overrides({"sync.speed": "1"})
    assert p.with_overrides({"cam_left.image_topic": "/x"}).cameras[2].image_topic == "/x"
    with pytest.raises(ProfileError, match="localisation type"):
        p.with_overrides({"localisation.type": "Magic"})


# ------------------------------------------------------------------------- sync and jpeg
def _m(cam, s, bad=None):
    return CameraMsg(cam, s, s, b"", bad)


def test_sync_groups_reorders_and_counts():
    cams = ("a", "b")
    s = FrameSynchronizer(cams, tolerance_ns=5, reorder_window_ns=250)
    out = []
    for m in [
        _m("a", 0),
        _m("b", 200),
        _m("a", 200),
        _m("b", 2),
        _m("b", 2),
        _m("a", 400),
        _m("b", 401),
        _m("a", 600, "corrupt_jpeg"),
        _m("b", 600),
        _m("a", 800),
        _m("b", 1),
    ]:
        out += list(s.push(m))
    out += list(s.flush())
    assert [f.stamp_ns for f in out] == [0, 200, 400]
    assert out[2].skew_ns == 1
    assert (
        s.messages["duplicate"] == 1 and s.messages["late"] == 1 and s.messages["out_of_order"] == 2
    )
    assert s.dropped == {"corrupt_jpeg": 1, "incomplete": 1}


def test_jpeg_check():
    import cv2

    ok, b = cv2.imencode(".jpg", np.zeros((12, 20, 3), np.uint8))
    b = b.tobytes()
    assert jpeg_size(b) == (20, 12)
    assert "end-of-image" in jpeg_size(b[:-10])
    assert "start-of-image" in jpeg_size(b"\x00" + b)
    assert jpeg_size(b + b"\x00\x00") == (20, 12)


def test_opencv_filestorage_and_inverse_extrinsics(tmp_path):
    from zjhvo.geometry import se3_inverse

    rig = default_rig_calibration(192, 120)
    lines = ["%YAML:1.0", "---"]
    for c in rig.cameras:
        Tinv = se3_inverse(c.T_ego_cam)
        lines += [
            f"{c.name}:",
            "  image_width: 192",
            "  image_height: 120",
            "  camera_matrix: !!opencv-matrix",
            "    rows: 3",
            "    cols: 3",
            "    dt: d",
            f"    data: {c.K.reshape(-1).tolist()}",
            "  distortion_coefficients: [0, 0, 0, 0, 0]",
            "  distortion_model: plumb_bob",
            f"  T_cam_base: {Tinv.tolist()}",
        ]
    p = tmp_path / "calibration.yaml"
    p.write_text("\n".join(lines) + "\n")
    got = read_release_calibration(p)
    assert got.allclose(rig, atol=1e-9)
    assert any("inverted to T_ego_cam" in w for w in got.warnings)


def test_rounded_rotations_and_other_camera_spellings_are_accepted(tmp_path):
    def mutate(doc, rig):
        for c in rig.cameras:
            e = doc.pop(c.name)
            e["T_ego_cam"] = np.round(np.array(e["T_ego_cam"]), 6).tolist()
            doc[c.name.replace("cam_", "")] = e

    p, rig = _release_yaml(tmp_path, mutate)
    got = read_release_calibration(p)
    assert any("orthonormal only to" in w for w in got.warnings)
    assert any("read from entry 'front_left'" in w for w in got.warnings)
    assert np.allclose(
        got["cam_front_left"].T_ego_cam, np.round(rig["cam_front_left"].T_ego_cam, 6), atol=1e-12
    )
