"""Names that come from files (profiles, calibration, sequence.json, recording file names) become
HDF5 groups, folder and file names and terminal output: hostile ones (slashes, ``..``, newlines,
control characters, megabytes of text) are refused with a short, escaped message, or made safe."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml
from click.testing import CliRunner
from conftest import copy_of

from zjhvo.calibration import RigCalibration
from zjhvo.cli import main
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import CalibrationError, LayoutError, ProfileError
from zjhvo.layout.root import Root
from zjhvo.profiles import Profile, load_profile
from zjhvo.synth import RigOptions, synthesize
from zjhvo.validation import validate

HOSTILE = {
    "slash": "cam/left",
    "dot-dot": "../cam",
    "dot": ".",
    "empty": "",
    "newline": "cam\nleft",
    "nul": "cam\x00x",
    "escape": "cam\x1b[2J",
    "space": "cam left",
    "non-ascii": "kamera_\u00fc",
    "leading-dash": "-cam",
    "long": "c" * 100_000,
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("names")
    return synthesize(
        d / "rec.mcap", "mcap-ros2", RigOptions(duration_s=1.0, width=96, height=64)
    ).path


@pytest.fixture(scope="module")
def root_template(recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("names_root") / "out"
    convert([recording], out, ConvertOptions(progress=False))
    return out


def _profile_with_camera(name: str) -> dict:
    d = load_profile("zjhvo-robot").to_dict()
    d["cameras"] = {(name if k == "cam_left" else k): v for k, v in d["cameras"].items()}
    return d


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_profile_camera_name_that_is_not_a_plain_name_is_refused(case, recording, tmp_path):
    bad = HOSTILE[case]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(_profile_with_camera(bad)))
    with pytest.raises(ProfileError, match="is not allowed") as err:
        load_profile(path)
    assert "p.yaml" in str(err.value)
    res = CliRunner().invoke(
        main, ["convert", str(recording), "-o", str(tmp_path / "out"), "--profile", str(path)]
    )
    assert res.exit_code == 2, res.output
    assert "is not allowed" in res.output and "rename the camera" in res.output
    assert len(res.output) < 600  # 100,000 characters are cut
    assert "\x1b" not in res.output and "\x00" not in res.output  # escaped, never printed raw
    assert not (tmp_path / "out" / "zjhvo.json").exists()


def test_plain_camera_names_of_every_shipped_profile_still_load():
    for name in ("zjhvo-robot", "zjhvo-release", "kitti", "nclt", "nclt-lb3", "oxford"):
        assert load_profile(name).camera_names
    assert Profile.from_dict(_profile_with_camera("Cam_5.rect-2")).camera_names[2] == "Cam_5.rect-2"


@pytest.mark.parametrize(
    "section,key,value",
    [
        ("camera", "image_dir", "../../etc"),
        ("camera", "image_dir", "/etc"),
        ("camera", "image_dir", "lb3/../../x"),
        ("camera", "image_dir", "cam\nleft"),
        ("localisation", "file", "../poses.txt"),
        ("localisation", "file", "/etc/hostname"),
    ],
)
def test_profile_paths_that_leave_the_tree_are_refused(section, key, value):
    d = load_profile("zjhvo-release").to_dict()
    if section == "camera":
        d["cameras"]["cam_left"][key] = value
    else:
        d[section][key] = value
    with pytest.raises(ProfileError, match="leaves the"):
        Profile.from_dict(d)


def test_nested_folders_inside_the_tree_are_still_allowed():
    d = load_profile("nclt").to_dict()
    assert "/" in next(iter(d["cameras"].values()))["image_dir"]  # lb3_u_s_384/Cam5
    Profile.from_dict(d)


@pytest.mark.parametrize("case", ["slash", "dot-dot", "newline", "long"])
def test_a_root_naming_a_hostile_camera_is_a_finding_and_an_error(case, root_template, tmp_path):
    root = copy_of(root_template, tmp_path)
    seq = root / "rec"
    doc = json.loads((seq / "sequence.json").read_text())
    doc["cameras"][0] = HOSTILE[case]
    (seq / "sequence.json").write_text(json.dumps(doc))
    found = [str(f) for f in validate(root)]
    assert any(f.startswith("rec/sequence.json: ") and "camera names" in f for f in found), found
    assert all(len(f) < 1000 for f in found)
    with pytest.raises(LayoutError, match="camera names"):
        Root(root)["rec"]


@pytest.mark.parametrize("case", ["slash", "dot-dot", "escape"])
def test_a_calibration_naming_a_hostile_camera_is_refused(case, root_template, tmp_path):
    root = copy_of(root_template, tmp_path)
    path = root / "rec" / "calibration.yaml"
    doc = yaml.safe_load(path.read_text())
    cams = doc["cameras"]
    doc["cameras"] = {(HOSTILE[case] if k == "cam_left" else k): v for k, v in cams.items()}
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="is not allowed") as err:
        RigCalibration.load(path)
    assert "calibration.yaml" in str(err.value)
    assert any("calibration.yaml" in str(f) for f in validate(root))


@pytest.mark.parametrize(
    "stem,expected",
    [
        ("run\n1", "run_1"),
        ("run\x1b[2J", "run_2J"),
        ("..", None),  # nothing safe is left: an error naming the file
        ("r" * 240, "r" * 120),
    ],
    ids=["newline", "escape", "dots", "long"],
)
def test_recording_file_names_become_safe_sequence_names(stem, expected, recording, tmp_path):
    src = tmp_path / f"{stem}.mcap"
    shutil.copy(recording, src)
    out = tmp_path / "out"
    if expected is None:
        with pytest.raises(LayoutError, match="cannot derive a sequence name"):
            convert([src], out, ConvertOptions(progress=False))
        return
    convert([src], out, ConvertOptions(progress=False))
    assert Root(out).names == [expected]
    assert validate(out) == []


def test_inspect_reports_escape_what_the_recording_names():
    from zjhvo.inspection.model import Inspection, TopicInfo
    from zjhvo.inspection.report import format_text

    evil = "base\x1b[2J\nnote: fake line\x07"
    topic = TopicInfo("/cam", "sensor_msgs/msg/Image", 3, "built-in", sample={"frame": evil})
    insp = Inspection(
        "rec.mcap",
        "bag",
        10,
        None,
        (topic,),
        ((evil, "cam" * 100_000),),
        (),
        (),
        load_profile("zjhvo-robot"),
    )
    text = format_text(insp)
    assert "\x1b" not in text and "\x07" not in text
    assert not any(line.startswith("note: fake") for line in text.splitlines())
    assert "\\x1b[2J\\nnote: fake line" in text  # shown, escaped
    assert max(map(len, text.splitlines())) < 2000  # a 300,000-character name is cut
