"""Crafted roots (a few KB each, on one small valid root): each must end within seconds, with its
peak memory under 1 GiB, as a ``validate`` finding naming the file (exit 1) and, read through the
Python API, as a ``ZjhvoError`` (never a hang, a traceback, exit 3 or "ok").

Each case runs in its own forked process (``forkcases``): its peak memory and time are its own,
and a case still running after ``LIMIT_S`` is killed and reported as a hang.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import forkcases
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from conftest import converted_recording

import zjhvo.evaluation.run  # noqa: F401 - loaded once, before the cases fork
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.layout.root import Root
from zjhvo.validation import validate

SEQ = "rec"
N = 30  # frames of the root below
LIMIT_S = 20
GIB = forkcases.GIB


# the checks each case runs in its own forked process (forkcases.run_cases)
def _api(root: Path, seq: str) -> None:
    """What a user's loader does: open, calibration, poses, every camera's last image."""
    s = Root(root)[seq]
    s.calibration  # noqa: B018
    s.T_map_ego  # noqa: B018
    s.poses  # noqa: B018
    for c in s.cameras:
        s.encoded(c, len(s) - 1)


def check_root(root: str) -> dict:
    try:
        out: dict = {"validate": [str(f) for f in validate(Path(root))]}
    except ZjhvoError as err:  # not a root at all: an error, as for any folder
        out = {"validate": [], "validate_error": str(err)}
    out["exit"] = CliRunner().invoke(main, ["validate", root]).exit_code
    try:
        _api(Path(root), SEQ)
        out["api"] = "ok"
    except ZjhvoError as err:
        out["api"] = f"{type(err).__name__}: {err}"
    return out


def check_eval(args: list[str]) -> dict:
    res = CliRunner().invoke(main, ["eval", *args, "--preset", "short"])
    return {"exit": res.exit_code, "output": res.output[-2000:]}


def run_cases(cases: dict[str, object], check: str) -> dict[str, dict]:
    return forkcases.run_cases(cases, f"test_untrusted_roots:check_{check}", LIMIT_S)


# ------------------------------------------------------------------------------------ damages
def _fifo(name: str) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        (seq / name).unlink()
        os.mkfifo(seq / name)

    return damage


def _manifest_fifo(root: Path, seq: Path) -> None:
    (root / "zjhvo.json").unlink()
    os.mkfifo(root / "zjhvo.json")


def _parquet_bomb(root: Path, seq: Path) -> None:
    """frames.parquet: 4 million copies of row 0 (a few MB on disk, 600 MB in memory)."""
    p = seq / "frames.parquet"
    t = pq.read_table(p)
    row = t.slice(0, 1)
    block = pa.Table.from_arrays(
        [pa.repeat(col[0], 1_000_000) for col in row.columns], schema=t.schema
    )
    with pq.ParquetWriter(p, t.schema, compression="zstd") as w:
        for _ in range(4):
            w.write_table(block)


def _h5(edit: Callable[[h5py.File], None]) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        with h5py.File(seq / "images.h5", "a") as h:
            edit(h)

    return damage


def _last_image_claims_gigabytes(h: h5py.File) -> None:
    """The last image's end moved to 1.5 GB: the bytes dataset resized, nothing written."""
    b, off = h["cam_left/bytes"], h["cam_left/offsets"]
    b.resize((1_500_000_000,))
    off[-1] = 1_500_000_000


def _replace(h: h5py.File, name: str, **kw: object) -> None:
    attrs = dict(h[name].attrs)
    del h[name]
    ds = h.create_dataset(name, **kw)
    ds.attrs.update(attrs)


def _far_position(root: Path, seq: Path) -> None:
    """frames.parquet: frame 5 at x = 1e300 m (finite: past the NaN check)."""
    p = seq / "frames.parquet"
    t = pq.read_table(p)
    k = t.schema.get_field_index("x")
    x = t.column("x").to_numpy().copy()
    x[5] = 1e300
    pq.write_table(t.set_column(k, t.schema.field(k), pa.array(x, pa.float64())), p)


def _json(name: str, text: bytes, in_root: bool = False) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        ((root if in_root else seq) / name).write_bytes(text)

    return damage


def _sequence_value(key: str, literal: str) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        text = (seq / "sequence.json").read_text()
        doc = json.loads(text)
        doc[key] = "@@"
        (seq / "sequence.json").write_text(json.dumps(doc).replace('"@@"', literal))

    return damage


def _checksum_line(name: str) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        with (seq / "checksums.sha256").open("a") as f:
            f.write(f"{'0' * 64}  {name}\n")

    return damage


NESTED = b'{"a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"

# name: (damage, the file the finding names, a part of its text); resummed: checksums rewritten
CASES: dict[str, tuple[Callable[[Path, Path], None], str, str]] = {
    "fifo-calibration": (_fifo("calibration.yaml"), "calibration.yaml", "FIFO"),
    "fifo-frames": (_fifo("frames.parquet"), "frames.parquet", "FIFO"),
    "fifo-poses": (_fifo("poses.parquet"), "poses.parquet", "FIFO"),
    "fifo-images": (_fifo("images.h5"), "images.h5", "FIFO"),
    "fifo-sequence-json": (_fifo("sequence.json"), "sequence.json", "not a regular file"),
    "fifo-checksums": (_fifo("checksums.sha256"), "checksums.sha256", "not a regular file"),
    "fifo-manifest": (_manifest_fifo, "zjhvo.json", "not a regular file"),
    "parquet-bomb": (_parquet_bomb, "frames.parquet", "declares 4000000 rows, more than the 30"),
    "image-claims-1.5-GB": (
        _h5(_last_image_claims_gigabytes),
        "images.h5",
        "chunks of its bytes were never written",
    ),
    "t_ns-declares-3e8": (
        _h5(lambda h: _replace(h, "cam_left/t_ns", shape=(300_000_000,), dtype="i8", chunks=True)),
        "images.h5",
        "300000000 stamps for 30 frames",
    ),
    "offsets-declare-5e7": (
        _h5(
            lambda h: _replace(
                h, "cam_left/offsets", shape=(50_000_001,), dtype="i8", chunks=(1 << 16,)
            )
        ),
        "images.h5",
        "offsets declare 50000000 images, more than the 30 frames",
    ),
    "offsets-2d": (
        _h5(lambda h: _replace(h, "cam_left/offsets", data=np.zeros((31, 2), np.int64))),
        "images.h5",
        "offsets are (31, 2) int64, not 1-D integers",
    ),
    "offsets-scalar": (
        _h5(lambda h: _replace(h, "cam_left/offsets", data=np.int64(0))),
        "images.h5",
        "offsets are () int64, not 1-D integers",
    ),
    "offsets-half-integer-floats": (
        _h5(
            lambda h: _replace(
                h, "cam_left/offsets", data=h["cam_left/offsets"][:].astype(float) + 0.5
            )
        ),
        "images.h5",
        "float64, not 1-D integers",
    ),
    "t_ns-strings": (
        _h5(lambda h: _replace(h, "cam_left/t_ns", data=np.array([b"x"] * N))),
        "images.h5",
        "t_ns is (30,) |S1, not 1-D integers",
    ),
    "images-version-not-integer": (
        _h5(lambda h: h.attrs.__setitem__("schema_version", "two")),
        "images.h5",
        "schema_version attribute is 'two', not an integer",
    ),
    "checksums-escape-the-folder": (
        _checksum_line("../../../../etc/hostname"),
        "checksums.sha256",
        "names '../../../../etc/hostname', not a file of this folder",
    ),
    "checksums-absolute-path": (
        _checksum_line("/proc/self/environ"),
        "checksums.sha256",
        "names '/proc/self/environ', not a file of this folder",
    ),
    "sequence-json-nested": (_json("sequence.json", NESTED), "sequence.json", "nested too deeply"),
    "sequence-json-long-integer": (
        _sequence_value("path_length_m", "9" * 5000),
        "sequence.json",
        "holds a number zjhvo does not read",
    ),
    "sequence-json-nan": (
        _sequence_value("path_length_m", "NaN"),
        "sequence.json",
        "holds NaN",
    ),
    "sequence-json-infinite": (
        _sequence_value("path_length_m", "1e999"),
        "sequence.json",
        "holds 1e999, which overflows",
    ),
    "frames-position-1e300": (
        _far_position,
        "frames.parquet",
        "rows with has_pose hold positions beyond 1e+09 m",
    ),
    "manifest-nested": (_json("zjhvo.json", NESTED, True), "zjhvo.json", "nested too deeply"),
    "manifest-not-utf8": (
        _json("zjhvo.json", b'{"format": "zjhvo\xff"}', True),
        "zjhvo.json",
        "is not UTF-8 text",
    ),
}
MANIFEST_CASES = {"manifest-nested", "manifest-not-utf8"}
#: damages the Python API does not read (it checks no checksums and no camera stamps)
VALIDATE_ONLY = {
    "fifo-checksums",
    "t_ns-declares-3e8",
    "t_ns-strings",
    "checksums-escape-the-folder",
    "checksums-absolute-path",
    "frames-position-1e300",  # the API reads it; eval refuses it (test_crafted_pose_inputs)
}


def _resum(seq: Path) -> None:
    import hashlib

    lines = []
    for line in (seq / "checksums.sha256").read_text().splitlines():
        digest, _, name = line.partition("  ")
        p = seq / name
        if "/" not in name and p.is_file():
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        lines.append(f"{digest}  {name}")
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    base = tmp_path_factory.mktemp("crafted")
    valid = converted_recording(
        base / f"{SEQ}.mcap", base / "valid", duration_s=2.0, width=96, height=64
    )
    roots = {}
    for name, (damage, _, _) in CASES.items():
        root = base / name
        shutil.copytree(valid, root)
        seq = root / SEQ
        damage(root, seq)
        if not name.startswith(("fifo", "checksums")) and name not in MANIFEST_CASES:
            _resum(seq)  # the damage's own finding, not a checksum mismatch
        roots[name] = str(root)
    return {**run_cases(roots, "root"), "__base__": str(base)}


@pytest.mark.parametrize("name", list(CASES))
def test_a_crafted_root_is_a_finding_and_an_error_within_bounds(name, outcomes):
    out = outcomes[name]
    _, file, text = CASES[name]
    assert "crash" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["api"] != "ok" or name in VALIDATE_ONLY, out  # a ZjhvoError (else a crash)
    if name.startswith("fifo") and name not in VALIDATE_ONLY:  # the API says why, too
        assert "FIFO" in out["api"] or "not a regular file" in out["api"], out
    if name == "fifo-manifest":  # not a root: validate's error for a folder that is none
        assert "zjhvo.json" in out["validate_error"] and text in out["validate_error"], out
        assert out["exit"] == 2, out
        return
    where = file if name in MANIFEST_CASES else f"{SEQ}/{file}"
    assert any(f.startswith(f"{where}: ") and text in f for f in out["validate"]), out
    assert out["exit"] == 1, out


# ------------------------------------------------------------------------- pose files for eval
def _tum(path: Path, rows: list[str]) -> Path:
    path.write_text("".join(f"{k * 0.1:.1f} {r} 0 0 0 1\n" for k, r in enumerate(rows)))
    return path


@pytest.fixture(scope="module")
def eval_outcomes(tmp_path_factory: pytest.TempPathFactory, outcomes) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("poses")
    gt = _tum(d / "gt.tum", [f"{0.5 * k} 0 0" for k in range(200)])
    far = _tum(d / "far.tum", [f"{0.5 * k} 0 0" for k in range(100)] + ["1e308 0 0"] * 100)
    kitti = d / "far_kitti.txt"
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 5 + "1 0 0 1e308 0 1 0 0 0 0 1 0\n")
    line = d / "one_line.txt"
    with line.open("w") as f:  # 200 MB without a newline
        chunk = "0.1 " * 250_000
        for _ in range(200):
            f.write(chunk)
    fifo = d / "fifo.tum"
    os.mkfifo(fifo)
    root = outcomes["__base__"]
    cases = {
        "tum-1e308": [str(gt), str(far)],
        "kitti-1e308": [str(gt), str(kitti)],
        "one-200-MB-line": [str(gt), str(line)],
        "a-fifo-prediction": [str(gt), str(fifo)],
        "root-position-1e300": [f"{root}/frames-position-1e300::{SEQ}", str(gt)],
    }
    return run_cases(cases, "eval")


EVAL_EXPECT = {
    "tum-1e308": ("far.tum", "line 101: 1e+308 is beyond 1e+09 in magnitude"),
    "kitti-1e308": ("far_kitti.txt", "line 6: 1e+308 is beyond 1e+09 in magnitude"),
    "one-200-MB-line": ("one_line.txt", "line 1 is longer than 4096 characters"),
    "a-fifo-prediction": ("fifo.tum", "a FIFO (named pipe), not a regular file"),
    "root-position-1e300": ("frames.parquet", "frame 5's pose is not finite or beyond 1e+09 m"),
}


@pytest.mark.parametrize("name", list(EVAL_EXPECT))
def test_crafted_pose_inputs_are_refused_with_the_line_within_bounds(name, eval_outcomes):
    out = eval_outcomes[name]
    file, text = EVAL_EXPECT[name]
    assert "crash" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["exit"] == 2, out
    assert file in out["output"] and text in out["output"], out
