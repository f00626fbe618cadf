"""Conversion, pairs and evaluation write what they wrote before: a root converted from one
source of each kind, its pairs and an evaluation report are compared, document by document and
table by table, with ``tests/data/conversion_snapshot.json`` (see ``conversion_snapshot``).
A change of the output that is meant is recorded by ``ZJHVO_UPDATE_SNAPSHOT=1 pytest
tests/test_conversion_snapshot.py`` and reviewed as a diff of that file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conversion_snapshot import snapshot, write_sources

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.evaluation.options import EvalOptions
from zjhvo.evaluation.run import evaluate
from zjhvo.inspection import inspect, write_profile
from zjhvo.pairs import build_pairs

SNAPSHOT = Path(__file__).parent / "data" / "conversion_snapshot.json"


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
    got = json.loads(json.dumps(snapshot(base / "root", base, report)))
    if os.environ.get("ZJHVO_UPDATE_SNAPSHOT") == "1":
        SNAPSHOT.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(SNAPSHOT.read_text())
    assert sorted(got) == sorted(want)
    for key in want:
        if isinstance(want[key], dict) and isinstance(got[key], dict):
            for part in sorted(set(want[key]) | set(got[key])):
                assert got[key].get(part) == want[key].get(part), (key, part)
        assert got[key] == want[key], key
