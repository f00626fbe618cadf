"""Conversion, pairs and evaluation write what they wrote before: a root converted from one
source of each kind, its pairs and an evaluation report are compared, document by document and
table by table, with ``tests/data/conversion_snapshot.json`` (see ``conversion_snapshot``), as
the same results: integers, strings, bytes, keys and their order exact, computed floats within
the tolerance of their kind, so that the test passes on any CPU and fails on any real change.
A change of the output that is meant is recorded by ``ZJHVO_UPDATE_SNAPSHOT=1 pytest
tests/test_conversion_snapshot.py`` and reviewed as a diff of that file."""

from __future__ import annotations

import copy
import json
import os
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conversion_snapshot import differences, snapshot, write_sources

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.evaluation.options import EvalOptions
from zjhvo.evaluation.run import evaluate
from zjhvo.inspection import inspect, write_profile
from zjhvo.pairs import build_pairs

SNAPSHOT = Path(__file__).parent / "data" / "conversion_snapshot.json"


def kept_files(base: Path) -> dict[str, Path]:
    """The other files the snapshot keeps: the drifted ground truth the evaluation scored."""
    return {"pred.tum": base / "pred.tum"}


def _drifted_tum(seq: Path, out: Path) -> Path:
    """The sequence's ground truth, scaled by 1.03 and turning 0.5 degrees a metre more."""
    fr = pq.read_table(seq / "frames.parquet").to_pydict()
    keep = np.asarray(fr["has_pose"])
    t = np.asarray(fr["t_ns"])[keep] / 1e9
    xy = np.stack([np.asarray(fr["x"]), np.asarray(fr["y"])], 1)[keep] * 1.03
    yaw = np.asarray(fr["yaw"])[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    yaw = yaw + np.radians(0.5) * s
    lines = [
        f"{tk:.9f} {x:.6f} {y:.6f} 0 0 0 {np.sin(a / 2):.9f} {np.cos(a / 2):.9f}"
        for tk, (x, y), a in zip(t, xy, yaw, strict=True)
    ]
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> tuple[Path, dict]:
    base = tmp_path_factory.mktemp("snapshot")
    groups = write_sources(base / "src")
    root = base / "root"
    quiet = ConvertOptions(progress=False)
    runs = [convert(groups["default"], root, quiet)]
    runs.append(
        convert(
            groups["window"],
            root,
            ConvertOptions(progress=False, start_s=0.5, end_s=2.2, exclude_topics=("/tf",)),
        )
    )
    (rep,) = inspect(groups["other-rig"])
    prof = write_profile(rep, base / "other.yaml")
    runs.append(
        convert(groups["other-rig"], root, ConvertOptions(profile=str(prof), progress=False))
    )
    for res in runs:
        assert [r.status for r in res] == ["converted"] * len(res), [r.error for r in res]
    build_pairs(root, progress=False, plots=False)
    seq = "Floor_01_traj_2"
    report = evaluate(
        [(f"{root}::{seq}", _drifted_tum(root / seq, base / "pred.tum"))],
        EvalOptions(preset="short"),
    )
    return base, report


def test_conversion_pairs_and_eval_write_what_they_wrote_before(converted):
    base, report = converted
    got = json.loads(json.dumps(snapshot(base / "root", base, report, kept_files(base))))
    if os.environ.get("ZJHVO_UPDATE_SNAPSHOT") == "1":
        SNAPSHOT.write_text(json.dumps(got, indent=1) + "\n")
    want = json.loads(SNAPSHOT.read_text())
    diff = differences(got, want)
    assert not diff, "\n".join(diff[:40])


def _values(snap: dict, seq: str, table: str, column: str) -> list:
    return snap[seq][table]["columns"][column]["values"]


def test_the_comparison_takes_the_last_bits_and_nothing_more():
    """The stored snapshot against copies of itself: a float one or two ulps away (what another
    CPU does) is the same, and so is an image cell 0.5 grey levels away (another OpenCV); a pose
    off by 1e-6 m, a yaw off by 1e-9 rad, a metric off by 1e-7 of itself, a dropped row, a
    number in a text, a key order, an image cell 2.5 grey levels away are not."""
    want = json.loads(SNAPSHOT.read_text())
    seq = "oxford_2019-01-11-12-26-55"  # positions in a map frame of millions of metres

    def changed(edit) -> list[str]:
        got = copy.deepcopy(want)
        edit(got)
        return differences(got, want)

    def nudge(values: list, ulps: int) -> None:
        for k, v in enumerate(values):
            values[k] = float(np.nextafter(v, np.inf) if ulps == 1 else v + ulps * np.spacing(v))

    assert differences(want, want) == []
    assert changed(lambda s: nudge(_values(s, seq, "frames.parquet", "x"), 1)) == []
    assert changed(lambda s: nudge(_values(s, seq, "frames.parquet", "yaw"), 2)) == []
    assert changed(lambda s: nudge(_values(s, seq, "pairs.parquet", "dist_m"), 1)) == []
    assert max(abs(v) for v in _values(want, seq, "poses.parquet", "x")) > 1e5

    def codec(s):
        for cell in s["rec_ros1"]["images.h5"]["cam_left"]["images"][7]["cells"]:
            cell[0] += 0.5

    assert changed(codec) == []

    def moved(s):
        _values(s, seq, "poses.parquet", "x")[3] += 1e-6

    def turned(s):
        _values(s, "rec_ros1", "frames.parquet", "yaw")[5] += 1e-9

    def metric(s):
        s["eval"]["sequences"]["Floor_01_traj_2"]["ate_se3_m"] *= 1 + 1e-7

    def dropped(s):
        del _values(s, seq, "frames.parquet", "x")[-1]

    def calib(s):
        lines = s["kitti_05"]["calibration.yaml"]
        k = next(n for n, line in enumerate(lines) if re.search(r"\d\.\d{6}", line))
        lines[k] = re.sub(r"(\d\.\d{5})(\d)", lambda m: m[1] + str((int(m[2]) + 1) % 10), lines[k])

    def reordered(s):
        doc = s["rec_ros1"]["sequence.json"]
        first = next(iter(doc))
        doc[first] = doc.pop(first)

    def image(s):
        cells = s["rec_ros1"]["images.h5"]["cam_left"]["images"][7]["cells"]
        cells[3][1] += 2.5  # a cell 2.5 grey levels brighter

    for edit in (moved, turned, metric, dropped, calib, reordered, image):
        assert changed(edit), edit.__name__
