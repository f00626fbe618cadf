"""Behaviours of the redesigned conversion path that the snapshot cannot see (it converts one
way each): a source closes its reader however its block ends; an undecided localisation finds
tf in a recording without an index; the calibration file is recorded as an absolute path; a
frame exactly at ``--end`` is kept; a re-run with other excluded topics is refused; an option
default from a ``default_factory`` is the factory's value."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.profiles import load_profile
from zjhvo.read import open_recording
from zjhvo.sources.base import OpenOptions
from zjhvo.sources.recording import open_source
from zjhvo.synth import Faults, RigOptions, synthesize

OPT = ConvertOptions(progress=False)
SMALL = {"duration_s": 2.0, "width": 96, "height": 64}


def test_a_source_closes_its_reader_however_the_block_ends(tmp_path):
    rec = synthesize(tmp_path / "r.mcap", "mcap-ros2", RigOptions(**SMALL)).path
    for fail in (False, True):
        src = open_source(rec, load_profile("zjhvo-robot"), OpenOptions())
        closed = []
        real = src.reader.close
        src.reader.close = lambda real=real, closed=closed: (closed.append(True), real())[1]
        try:
            with src:
                next(iter(src.images()))
                if fail:
                    raise RuntimeError("a failure inside the block")
        except RuntimeError:
            pass
        assert closed == [True], fail


def test_an_undecided_localisation_reads_tf_from_a_recording_without_an_index(tmp_path):
    rec = synthesize(
        tmp_path / "cut.mcap",
        "mcap-ros2",
        RigOptions(**{**SMALL, "duration_s": 4.0}),
        Faults(loc_type="tf"),
    ).path
    data = rec.read_bytes()
    rec.write_bytes(data[: int(len(data) * 0.8)])  # no summary: topics are not known up front
    reader = open_recording(rec)
    assert reader.topics() is None
    reader.close()
    res = convert([rec], tmp_path / "out", OPT)
    assert res[0].status == "converted", res[0].error
    doc = json.loads((tmp_path / "out" / "cut" / "sequence.json").read_text())
    assert doc["topics"]["localisation"] == {"topic": "/tf", "type": "tf"}
    assert doc["counts"]["frames_with_pose"] > 0


def test_the_calibration_file_is_recorded_as_its_absolute_path(tmp_path, make_release, monkeypatch):
    make_release()
    calib = tmp_path / "ZJH-VO" / "calibration.yaml"
    monkeypatch.chdir(calib.parent)
    for opt in (OPT, ConvertOptions(progress=False, calibration="calibration.yaml")):
        out = tmp_path / f"out{opt.calibration is not None}"
        res = convert([Path(".")], out, opt)  # relative: the release root itself
        assert res[0].status == "converted", res[0].error
        doc = json.loads(next(out.glob("*/sequence.json")).read_text())
        assert doc["source"]["calibration_file"] == str(calib.resolve())
        assert os.path.isabs(doc["source"]["path"])


def test_a_frame_exactly_at_the_end_of_the_window_is_kept(tmp_path):
    rec = synthesize(tmp_path / "w.mcap", "mcap-ros2", RigOptions(**SMALL)).path
    whole = tmp_path / "whole"
    convert([rec], whole, OPT)
    import pyarrow.parquet as pq

    log = pq.read_table(whole / "w" / "frames.parquet").column("log_t_ns").to_pylist()
    reader = open_recording(rec)
    span = reader.log_span()
    reader.close()
    assert span is not None
    end_s = (log[5] - span[0]) / 1e9  # the same arithmetic as the window's
    res = convert([rec], tmp_path / "cut", ConvertOptions(progress=False, end_s=end_s))
    assert res[0].status == "converted", res[0].error
    assert res[0].frames == 6
    doc = json.loads((tmp_path / "cut" / "w" / "sequence.json").read_text())
    assert doc["source"]["window"]["frames_outside"] == len(log) - 6


def test_a_rerun_with_other_excluded_topics_is_refused_not_skipped(tmp_path):
    rec = synthesize(tmp_path / "x.mcap", "mcap-ros2", RigOptions(**SMALL)).path
    root = tmp_path / "root"
    first = convert([rec], root, ConvertOptions(progress=False, exclude_topics=("/tf",)))
    assert first[0].status == "converted", first[0].error
    again = convert([rec], root, ConvertOptions(progress=False, exclude_topics=("/tf",)))
    assert again[0].status == "skipped"
    for other in ((), ("/odom",)):
        res = convert([rec], root, ConvertOptions(progress=False, exclude_topics=other))
        assert res[0].status == "failed" and "excluded topics" in (res[0].error or ""), other


def test_an_option_default_from_a_factory_is_the_factorys_value():
    from zjhvo.cli.app import default_of
    from zjhvo.flow.grid import BevGrid
    from zjhvo.view.options import ViewOptions

    assert default_of(ViewOptions, "grid") == BevGrid()
    with pytest.raises(TypeError, match="has no default"):
        default_of(ViewOptions, "no_such_field")
