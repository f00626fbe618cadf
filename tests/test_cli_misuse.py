"""What users really do wrong: each a clear one-line error that says what to do (exit 2), never a
traceback; nothing left behind; every reporting command speaks strict JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from conftest import seq_name

from zjhvo.cli import main
from zjhvo.errors import LayoutError


def strict(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


def run(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line_error(r, *words: str, code: int = 2) -> str:
    assert r.exit_code == code, (r.exit_code, r.output)
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    for w in words:
        assert w in r.output, (w, r.output)
    return r.output


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.pairs import build_pairs
    from zjhvo.synth import RigOptions, synthesize

    d = tmp_path_factory.mktemp("misuse")
    synthesize(
        d / "rec.mcap", "mcap-ros2", RigOptions(duration_s=10.0, width=96, height=60, seed=3)
    )
    convert([d / "rec.mcap"], d / "out", ConvertOptions(progress=False))
    build_pairs(d / "out", progress=False, plots=False)
    return d / "out"


@pytest.mark.parametrize(
    "value,words",
    [
        ("0", ("--pairs", ">= 1")),
        ("-5", ("--pairs", ">= 1")),
        ("ten", ("--pairs", "'ten'", "'all'")),
        ("1.5", ("--pairs",)),
    ],
)
def test_render_flow_pairs_must_be_a_count(root, tmp_path, value, words):
    one_line_error(run("render-flow", root, "--pairs", value, "-o", tmp_path / "f.h5"), *words)
    assert not (tmp_path / "f.h5").exists()


def test_render_flow_says_the_size_and_wants_yes_above_the_limit(root, tmp_path):
    r = run("render-flow", root, "--pairs", "all", "--max-size", "1kB", "-o", tmp_path / "f.h5")
    one_line_error(r, "will write", "--yes")
    assert not (tmp_path / "f.h5").exists()
    r = run(
        "render-flow",
        root,
        "--pairs",
        "4",
        "--size",
        "16",
        "--png",
        "1",
        "--json",
        "-o",
        tmp_path / "n" / "f.h5",
    )
    assert r.exit_code == 0, r.output
    res = strict(r.stdout)
    assert res["pairs"] == 4 and res["checks"][0]["verdict"].split(":")[0] in ("PASS", "FAIL")
    r = run(
        "render-flow",
        root,
        "--pairs",
        "3",
        "--size",
        "16",
        "--max-size",
        "1kB",
        "--yes",
        "-o",
        tmp_path / "y.h5",
    )
    assert r.exit_code == 0 and "will write 3 pairs" in r.output


def test_outputs_into_missing_folders_are_created(root, tmp_path):
    r = run("export-tum", root, "rec", "-o", tmp_path / "a" / "b" / "gt.tum")
    assert r.exit_code == 0, r.output
    gt = tmp_path / "a" / "b" / "gt.tum"
    r = run("eval", gt, gt, "-o", tmp_path / "c" / "d" / "rep.json")
    assert r.exit_code == 0, r.output
    assert strict((tmp_path / "c" / "d" / "rep.json").read_text())["pooled"][
        "ate_se3_m"
    ] == pytest.approx(0, abs=1e-6)
    (tmp_path / "file").write_text("x")
    one_line_error(
        run("export-tum", root, "rec", "-o", tmp_path / "file" / "gt.tum"), "is not a folder"
    )


@pytest.mark.parametrize(
    "override,words",
    [
        ("cam_left.topic=/x", ("cam_left.topic", "no key 'topic'", "image_topic")),
        ("sync.tolerance_ms=abc", ("sync.tolerance_ms", "expected a number", "'abc'")),
        ("sync.tolerance_ms=nan", ("finite",)),
        ("nosuch.key=1", ("unknown section 'nosuch'",)),
        ("novalue", ("KEY=VALUE",)),
        ("localisation.type=Weird", ("localisation type",)),
    ],
)
def test_topic_overrides_are_checked_before_any_work(tmp_path, make_recording, override, words):
    truth = make_recording("ros1", duration_s=1.0)
    one_line_error(run("convert", truth.path, "-o", tmp_path / "out", "--topic", override), *words)
    assert not (tmp_path / "out").exists()


def test_demo_needs_a_few_seconds(tmp_path):
    one_line_error(run("demo", tmp_path / "d", "--seconds", "0"), "--seconds", "5")
    assert not (tmp_path / "d").exists()


def test_a_text_file_named_bag_leaves_nothing_behind(tmp_path):
    (tmp_path / "notes.bag").write_text("these are my notes, not a bag\n")
    r = run("convert", tmp_path / "notes.bag", "-o", tmp_path / "out")
    out = one_line_error(r, "notes.bag", "not a ROS1 bag", code=1)
    assert "reindex" not in out
    assert not (tmp_path / "out").exists()
    (tmp_path / "empty").mkdir()
    r = run("convert", tmp_path / "notes.bag", "-o", tmp_path / "empty")
    assert r.exit_code == 1 and list((tmp_path / "empty").iterdir()) == []


def test_an_empty_root_is_handled_everywhere(tmp_path):
    from zjhvo import FrameDataset, PairDataset
    from zjhvo.layout import write_manifest

    (tmp_path / "r").mkdir()
    write_manifest(tmp_path / "r", [])
    one_line_error(run("build-pairs", tmp_path / "r"), "holds no sequences", "zjhvo convert")
    one_line_error(
        run("render-flow", tmp_path / "r", "-o", tmp_path / "f.h5"), "holds no sequences"
    )
    r = run("info", tmp_path / "r", "--json")
    assert r.exit_code == 0 and strict(r.stdout)["sequences"] == []
    assert run("validate", tmp_path / "r").exit_code == 0
    for cls in (PairDataset, FrameDataset):
        with pytest.raises(LayoutError, match="holds no sequences"):
            cls(tmp_path / "r", split=None)
    one_line_error(run("info", tmp_path / "nothing"), "no such folder")


def test_unsupported_ros2_serialization_gets_its_own_hint(tmp_path, make_recording):
    truth = make_recording("ros2-db3", duration_s=1.0)
    meta_path = truth.path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"]:
        t["topic_metadata"]["serialization_format"] = "json"
    meta_path.write_text(yaml.safe_dump(meta))
    out = one_line_error(
        run("convert", truth.path, "-o", tmp_path / "out"), truth.path.name, "json", "CDR", code=1
    )
    assert "reindex" not in out


def test_a_topic_of_the_wrong_type_names_the_file_and_the_right_override(tmp_path, make_recording):
    truth = make_recording("ros1", duration_s=1.0)
    r = run(
        "convert",
        truth.path,
        "-o",
        tmp_path / "out",
        "--topic",
        "localisation.topic=/cam_left/image_raw/compressed",
    )
    out = one_line_error(r, truth.path.name, "localisation", "--topic localisation.topic=", code=1)
    assert "image_topic" not in out


@pytest.mark.parametrize("kind", ["indexed", "cut"])
def test_every_missing_camera_is_reported(tmp_path, make_recording, kind):
    truth = make_recording("mcap-ros2", duration_s=2.0)
    if kind == "cut":  # no summary: the topics are known only after reading
        data = truth.path.read_bytes()
        truth.path.write_bytes(data[: int(len(data) * 0.8)])
        from zjhvo.read import open_recording

        assert open_recording(truth.path).topics() is None
    r = run(
        "convert",
        truth.path,
        "-o",
        tmp_path / "out",
        "--topic",
        "cam_left.image_topic=/nope/left",
        "--topic",
        "cam_right.image_topic=/nope/right",
    )
    one_line_error(
        r,
        "2 camera image topic(s) missing",
        "cam_left (/nope/left)",
        "cam_right (/nope/right)",
        "--topic cam_left.image_topic=",
        "--topic cam_right.image_topic=",
        code=1,
    )


def test_a_camera_string_is_one_camera(root):
    from zjhvo import FrameDataset, PairDataset
    from zjhvo.flow import BevGrid

    ds = PairDataset(root, split=None, cameras="cam_left", size=(30, 48), grid=BevGrid(16, 0.25))
    assert ds[0]["images"].shape == (2, 1, 3, 30, 48)
    fd = FrameDataset(root, cameras="cam_front_left", size=(30, 48))
    assert fd[0]["images"].shape[0] == 1
    with pytest.raises(LayoutError, match="no camera"):
        PairDataset(root, split=None, cameras=("cam_nope",))


def test_internal_errors_are_one_line_and_debug_shows_the_traceback(root, monkeypatch):
    import zjhvo.overview

    def broken(_root):
        raise RuntimeError("boom")

    monkeypatch.setattr(zjhvo.overview, "info", broken)
    r = run("info", root)
    assert (
        r.exit_code == 3
        and "internal error: RuntimeError: boom" in r.output
        and "--debug" in r.output
    )
    assert len(r.output.strip().splitlines()) == 1
    r = run("--debug", "info", root)
    assert isinstance(r.exception, RuntimeError)


def test_quiet_and_verbose_go_through_logging(tmp_path, make_recording):
    from zjhvo.synth import Faults

    truth = make_recording("mcap-ros2", Faults(drop_frames=(3,)), duration_s=2.0)
    r = run("-v", "convert", truth.path, "-o", tmp_path / "a", "--json")
    assert r.exit_code == 0, r.output
    assert strict(r.stdout)["sequences"][0]["status"] == "converted"
    q = run("-q", "eval", "nope.tum", "nope.tum")
    one_line_error(q, "nope.tum")


@pytest.mark.parametrize(
    "cmd",
    ["convert", "info", "validate", "build-pairs", "render-flow", "eval", "export-tum", "demo"],
)
def test_help_has_examples(cmd):
    r = run(cmd, "--help")
    assert r.exit_code == 0 and "Examples:" in r.output and "zjhvo " in r.output


def test_json_everywhere(root, tmp_path):
    for args in (["info", root], ["validate", root], ["build-pairs", root, "--no-plots"]):
        r = run(*args, "--json")
        assert r.exit_code == 0, r.output
        strict(r.stdout)
    r = run("--help")
    assert "Exit codes" in r.output and "_ZJHVO_COMPLETE" in r.output


def test_bad_eval_inputs(tmp_path):
    (tmp_path / "a.txt").write_text("1 2 3\n")
    one_line_error(run("eval", tmp_path / "a.txt"), "GT PRED pairs")
    one_line_error(run("eval", tmp_path / "a.txt", tmp_path / "a.txt"), "a.txt", "3 columns")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x01" * 10)
    one_line_error(run("eval", tmp_path / "bin.txt", tmp_path / "bin.txt"), "not a text file")
    (tmp_path / "big.txt").write_text("1e400 0 0 0 0 0 0 1\n" * 20)
    one_line_error(run("eval", tmp_path / "big.txt", tmp_path / "big.txt"), "big.txt")
    (tmp_path / "t.tum").write_text("".join(f"{k} 0 0 0 0 0 0 1\n" for k in range(20)))
    one_line_error(
        run(
            "eval",
            tmp_path / "t.tum",
            tmp_path / "t.tum",
            "--rpe-unit",
            "frames",
            "--rpe-delta",
            "1.5",
        ),
        "whole",
    )
    one_line_error(
        run("eval", tmp_path / "t.tum", tmp_path / "t.tum", "--preset", "nope"), "--preset"
    )


def test_convert_twice_and_library_calls_twice(tmp_path, make_recording):
    truth = make_recording("ros1", duration_s=1.0)
    for _ in range(2):
        r = run("convert", truth.path, "-o", tmp_path / "out", "--json")
        assert r.exit_code == 0, r.output
    assert strict(r.stdout)["sequences"][0]["status"] == "skipped"
    name = seq_name(truth.path)
    assert (Path(tmp_path) / "out" / name).is_dir()


def test_errors_carry_the_topic_as_a_field_and_keep_it_across_processes():
    import pickle

    from zjhvo.errors import SourceError, TopicError

    err = TopicError("no such topic", topic="/cam/image", path="rec.mcap", hint="look")
    assert (
        err.topic == "/cam/image"
        and str(err) == "rec.mcap [topic /cam/image]: no such topic -> look"
    )
    back = pickle.loads(pickle.dumps(err))  # convert --jobs sends errors between processes
    assert type(back) is TopicError and back.topic == "/cam/image" and str(back) == str(err)
    assert SourceError("x", where="record 3").topic is None
