"""Crafted Parquet tables and files reached through links, on one small valid root (with pairs):
each ends within seconds, under 1 GiB, as a ``validate`` finding naming the file (exit 1), a
clear error (exit 2, a ``ZjhvoError``), or, where the crafted part is never read, the same result
as the valid root; never a traceback, exit 3 or a read through a link.

- Columns no schema names (1.4 GiB of zeros in a few KB: one dictionary value, zstd) are never
  read; validate reports them.
- A named column whose pages or decoded strings would take more than a table may (from the
  footer and the page headers, before the first page is read), and a footer that lies about
  its pages' sizes, are refused.
- A row count that the table and ``sequence.json`` agree on is bounded too; a count in
  ``sequence.json`` alone decides nothing (the tables say how many frames there are).
- Pairs whose ``i``/``j`` are not frames of the sequence are refused where pairs are read.
- A file of a sequence, ``zjhvo.json`` or a sequence folder that is a symbolic link to a file
  outside the root is refused before it is opened: an ``strace -y`` of the commands shows that
  no file outside the root (the canaries, copies of the real files, so a read through the link
  would work silently) is ever opened.

``zjhvo.ray.read_frames``' rows are read by ``zjhvo.ray._ReadFrames`` and ``read_pairs`` draws
its pairs with ``zjhvo.ray.draw_pairs`` (on the driver, before any task): both are called here
without Ray.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.util
import json
import os
import re
import shutil
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import forkcases
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from conftest import converted_recording

import zjhvo.datasets.pairs  # noqa: F401 - torch: loaded once, before the cases fork
import zjhvo.flow.export  # noqa: F401
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.layout.root import Root
from zjhvo.validation import validate

SEQ = "rec"
LIMIT_S = 20
GIB = forkcases.GIB
BOMB_BYTES = 1400 << 20  # what a crafted column decodes to (written in a few KB)


# ----------------------------------------------------------------------- checks (forked child)
def _cli(args: list[str]) -> dict:
    res = CliRunner().invoke(main, args)
    return {"exit": res.exit_code, "output": res.output[-4000:]}


def _error(fn: Callable[[], object]) -> str:
    try:
        fn()
    except ZjhvoError as err:
        return f"{type(err).__name__}: {err}"
    return "ok"


def _api(root: str) -> None:
    s = Root(root)[SEQ]
    s.calibration  # noqa: B018
    s.T_map_ego  # noqa: B018
    s.poses  # noqa: B018
    for c in s.cameras:
        s.encoded(c, len(s) - 1)


def _read_frames(root: str) -> int:
    """The rows ``zjhvo.ray.read_frames``' tasks make: every frame, in chunks as it cuts them."""
    from zjhvo.ray import CHUNK_FRAMES, _chunks, _ReadFrames

    r = Root(root)
    chunks = _chunks({SEQ: len(r[SEQ])}, CHUNK_FRAMES)
    read = _ReadFrames(root, tuple(r[SEQ].cameras))
    rows = 0
    for c in chunks:
        batch = {k: np.array([c[k]]) for k in ("sequence", "start", "stop")}
        rows += len(read(batch)["frame"])
    return rows


def _draw_pairs(root: str) -> None:
    from zjhvo.ray import draw_pairs

    draw_pairs(Root(root), [SEQ])


def _pair_dataset(root: str) -> None:
    from zjhvo.datasets import PairDataset

    ds = PairDataset(root, split=None, sequences=[SEQ], size=(32, 48))
    ds[0]  # noqa: B018


def _frame_count(root: str) -> dict:
    from zjhvo.datasets import FrameDataset
    from zjhvo.ray import CHUNK_FRAMES, _chunks

    s = Root(root)[SEQ]
    return {
        "len": len(s),
        "ray_chunks": len(_chunks({SEQ: len(s)}, CHUNK_FRAMES)),
        "frame_dataset": len(FrameDataset(root, sequences=[SEQ], cameras=s.cameras[0])),
    }


def check(arg: dict) -> dict:
    """One command on one crafted root (``forkcases``)."""
    root, cmd, out = arg["root"], arg["command"], arg["out"]
    if cmd == "validate":
        res = _cli(["validate", root])
        res["findings"] = [str(f) for f in validate(Path(root))]
        return res
    if cmd == "export-tum":
        return _cli(["export-tum", root, SEQ])
    if cmd == "render-flow":
        return _cli(["render-flow", root, SEQ, "-o", f"{out}/flow.h5", "--pairs", "4"])
    if cmd == "view":
        res = _cli(["view", root, SEQ, "--save", f"{out}/v.rrd", "--no-pairs"])
        res["left"] = sorted(os.listdir(out))
        return res
    if cmd == "frame-count":
        return _frame_count(root)
    fns = {
        "api": _api,
        "read_frames": _read_frames,
        "draw_pairs": _draw_pairs,
        "pair_dataset": _pair_dataset,
    }
    return {"api": _error(lambda: fns[cmd](root))}


# ---------------------------------------------------------------------------------- damages
def _rewrite(path: Path, table: pa.Table, read_as: pa.Schema | None = None) -> None:
    """Write ``table`` to ``path`` with the file's own key-value metadata (the pairs' build
    metadata) and an Arrow schema that says ``read_as`` (pyarrow reads what it says: a column
    written dictionary-encoded, read as plain binary, is every value spelled out)."""
    kv = dict(pq.read_metadata(path).metadata or {})
    kv.pop(b"ARROW:schema", None)
    schema = (read_as or table.schema).remove_metadata()
    kv[b"ARROW:schema"] = base64.b64encode(schema.serialize().to_pybytes())
    plain = table.replace_schema_metadata(None)
    with pq.ParquetWriter(
        path,
        plain.schema,
        compression="zstd",
        store_schema=False,
        dictionary_pagesize_limit=1 << 30,  # one dictionary page (else PLAIN: every value)
        write_statistics=False,
    ) as w:
        w.write_table(plain)
        w.add_key_value_metadata(kv)


def _constant(value: bytes | str, rows: int, type_: pa.DataType) -> pa.DictionaryArray:
    """``rows`` copies of one value: one dictionary entry and ``rows`` zero indices."""
    return pa.DictionaryArray.from_arrays(
        pa.array(np.zeros(rows, np.int32)), pa.array([value], type_)
    )


def _extra_column(name: str) -> Callable[[Path, Path], None]:
    """``name`` with an extra column ``pad``: BOMB_BYTES of zeros, a few KB on disk."""

    def damage(root: Path, seq: Path) -> None:
        p = seq / name
        t = pq.read_table(p)
        cell = -(-BOMB_BYTES // t.num_rows)
        t = t.append_column(
            "pad", pa.chunked_array([_constant(b"\0" * cell, t.num_rows, pa.binary())])
        )
        _rewrite(p, t, t.schema.set(t.schema.get_field_index("pad"), pa.field("pad", pa.binary())))

    return damage


def _poses_source(total: int) -> Callable[[Path, Path], None]:
    """poses.parquet's ``source`` (a named column) as one string repeated: ``total`` bytes."""

    def damage(root: Path, seq: Path) -> None:
        p = seq / "poses.parquet"
        t = pq.read_table(p)
        k = t.schema.get_field_index("source")
        col = _constant("x" * -(-total // t.num_rows), t.num_rows, pa.string())
        _rewrite(p, t.set_column(k, "source", pa.chunked_array([col])), t.schema)

    return damage


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _footer_understates(name: str, column: str, claim: int) -> Callable[[Path, Path], None]:
    """The footer's ``total_uncompressed_size`` of ``column`` patched to ``claim`` bytes (the
    pages still hold what they hold): pyarrow reads the pages by their own headers."""

    def damage(root: Path, seq: Path) -> None:
        p = seq / name
        md = pq.read_metadata(p)
        k = md.schema.to_arrow_schema().get_field_index(column)
        true = md.row_group(0).column(k).total_uncompressed_size
        data = bytearray(p.read_bytes())
        (length,) = struct.unpack("<i", data[-8:-4])
        start = len(data) - 8 - length
        old, new = _varint(2 * true), _varint(2 * claim)  # zigzag i64
        assert len(old) == len(new) and data.count(old, start) == 1, (true, claim)
        at = data.index(old, start)
        data[at : at + len(old)] = new
        p.write_bytes(bytes(data))
        assert pq.read_metadata(p).row_group(0).column(k).total_uncompressed_size == claim

    return damage


def _sequence_counts(**counts: int) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        doc = json.loads((seq / "sequence.json").read_text())
        doc["counts"].update(counts)
        (seq / "sequence.json").write_text(json.dumps(doc, indent=2))

    return damage


def _row_bomb(rows: int) -> Callable[[Path, Path], None]:
    """frames.parquet of ``rows`` copies of row 0, and sequence.json counting them (both agree:
    nothing but the size bounds it); written a million rows at a time."""

    def damage(root: Path, seq: Path) -> None:
        p = seq / "frames.parquet"
        t = pq.read_table(p)
        block = pa.Table.from_arrays(
            [pa.repeat(col[0], 1_000_000) for col in t.slice(0, 1).columns], schema=t.schema
        )
        with pq.ParquetWriter(p, t.schema, compression="zstd", write_statistics=False) as w:
            for _ in range(rows // 1_000_000):
                w.write_table(block)
        _sequence_counts(frames=rows, frames_with_pose=rows)(root, seq)

    return damage


def _pair_value(column: str, row: int, value: int) -> Callable[[Path, Path], None]:
    def damage(root: Path, seq: Path) -> None:
        p = seq / "pairs.parquet"
        t = pq.read_table(p)
        k = t.schema.get_field_index(column)
        x = t.column(column).to_numpy().copy()
        x[row] = value
        _rewrite(p, t.set_column(k, t.schema.field(k), pa.array(x, pa.int32())), t.schema)

    return damage


# name: (damage, {command: expected}); expected: for a CLI command (exit code, text of the output
# or of the finding of ``file`` in validate), for the API ("ok" or the error's text)
Expect = tuple[int, str] | str
CASES: dict[str, tuple[Callable[[Path, Path], None], str, dict[str, Expect]]] = {
    "frames-extra-column": (
        _extra_column("frames.parquet"),
        "frames.parquet",
        {
            "validate": (1, "holds columns ['pad'] that schema/frames.json does not name"),
            "export-tum": (0, "same as the valid root"),
            "read_frames": "ok",
            "api": "ok",
        },
    ),
    "poses-extra-column": (
        _extra_column("poses.parquet"),
        "poses.parquet",
        {
            "validate": (1, "holds columns ['pad'] that schema/poses.json does not name"),
            "api": "ok",
        },
    ),
    "pairs-extra-column": (
        _extra_column("pairs.parquet"),
        "pairs.parquet",
        {
            "validate": (1, "holds columns ['pad'] that schema/pairs.json does not name"),
            "draw_pairs": "ok",
            "pair_dataset": "ok",
        },
    ),
    "poses-source-1.4-GiB": (
        _poses_source(BOMB_BYTES),
        "poses.parquet",
        {
            "validate": (1, "column 'source' would take 1400 MiB"),
            "api": "column 'source' would take 1400 MiB",
        },
    ),
    "poses-footer-understates-its-pages": (
        lambda root, seq: (
            _poses_source(600 << 20)(root, seq),
            _footer_understates("poses.parquet", "source", 2_500_000)(root, seq),
        ),
        "poses.parquet",
        {
            "validate": (1, "unreadable: column 'source': its pages hold"),
            "api": "unreadable: column 'source': its pages hold",
        },
    ),
    "frames-12M-rows-counted-so": (
        _row_bomb(12_000_000),
        "frames.parquet",
        {
            "validate": (1, "more than the"),
            "export-tum": (2, "more than the"),
            "read_frames": "more than the",
            "api": "more than the",
        },
    ),
    "counts-frames-1e9": (
        _sequence_counts(frames=10**9),
        "frames.parquet",
        {
            "validate": (1, "30 rows but sequence.json counts 1000000000 frames"),
            "view": (0, ""),
            "frame-count": "30 frames",
            "read_frames": "ok",
        },
    ),
    "pairs-i-negative": (
        _pair_value("i", 3, -5),
        "pairs.parquet",
        {
            "validate": (1, "pair 3: i is -5, not a frame (0..29)"),
            "render-flow": (2, "pair 3: i is -5, not a frame (0..29)"),
            "pair_dataset": "pair 3: i is -5, not a frame (0..29)",
            "draw_pairs": "pair 3: i is -5, not a frame (0..29)",
        },
    ),
    "pairs-j-past-the-end": (
        _pair_value("j", 0, 130),
        "pairs.parquet",
        {
            "validate": (1, "pair 0: j is 130, not a frame (0..29)"),
            "render-flow": (2, "pair 0: j is 130, not a frame (0..29)"),
            "pair_dataset": "pair 0: j is 130, not a frame (0..29)",
            "draw_pairs": "pair 0: j is 130, not a frame (0..29)",
        },
    ),
    "pairs-i-int32-max": (
        _pair_value("i", 11, 2**31 - 1),
        "pairs.parquet",
        {
            "validate": (1, "pair 11: i is 2147483647, not a frame (0..29)"),
            "pair_dataset": "pair 11: i is 2147483647",
            "draw_pairs": "pair 11: i is 2147483647",
        },
    ),
}


def _resum(seq: Path) -> None:
    """checksums.sha256 rewritten for the damaged files (the damage's own finding, not a
    checksum mismatch)."""
    lines = []
    for line in (seq / "checksums.sha256").read_text().splitlines():
        digest, _, name = line.partition("  ")
        p = seq / name
        if p.is_file() and not p.is_symlink():
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        lines.append(f"{digest}  {name}")
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def valid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("tables")
    return converted_recording(
        base / f"{SEQ}.mcap", base / "valid", pairs=True, duration_s=2.0, width=96, height=64
    )


@pytest.fixture(scope="module")
def outcomes(valid: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    base = valid.parent
    runs: dict[str, dict] = {}
    for name, (damage, _, expected) in CASES.items():
        root = base / name
        shutil.copytree(valid, root)
        damage(root, root / SEQ)
        _resum(root / SEQ)
        for cmd in expected:
            out = tmp_path_factory.mktemp(f"{name}-{cmd}")
            runs[f"{name}/{cmd}"] = {"root": str(root), "command": cmd, "out": str(out)}
    res = forkcases.run_cases(runs, "test_untrusted_tables:check", LIMIT_S)
    res["__valid_tum__"] = {
        "output": CliRunner().invoke(main, ["export-tum", str(valid), SEQ]).output
    }
    return res


def test_the_crafted_files_are_small(valid: Path):
    """The damages write KB, not what they decode to (the bombs are in the encoding)."""
    base = valid.parent
    for name, (_, file, _) in CASES.items():
        p = base / name / SEQ / file
        if p.exists():
            assert p.stat().st_size < 16 << 20, (name, p.stat().st_size)


RUNS = [(name, cmd) for name, (_, _, expected) in CASES.items() for cmd in expected]


@pytest.mark.parametrize(("name", "cmd"), RUNS, ids=[f"{n}/{c}" for n, c in RUNS])
def test_a_crafted_table_is_read_within_bounds_or_refused(name, cmd, outcomes):
    out = outcomes[f"{name}/{cmd}"]
    _, file, expected = CASES[name]
    want = expected[cmd]
    assert "crash" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    if cmd == "validate":
        code, text = want  # type: ignore[misc]
        assert out["exit"] == code, out
        assert any(f.startswith(f"{SEQ}/{file}: ") and text in f for f in out["findings"]), out
    elif cmd == "export-tum" and want[0] == 0:
        assert out["exit"] == 0 and out["output"] == outcomes["__valid_tum__"]["output"], out
    elif cmd == "view":
        if importlib.util.find_spec("rerun") is None:  # the [view] extra (the lowest-versions run)
            pytest.skip("zjhvo view needs rerun-sdk: pip install 'zjhvo[view]'")
        assert out["exit"] == 0, out
        assert out["left"] == ["v.rrd"], out  # no temporary file left beside it
    elif cmd == "frame-count":  # the tables say 30 frames; sequence.json's count decides nothing
        assert out["len"] == 30 and out["ray_chunks"] == 1, out
        assert out["frame_dataset"] == 30, out
    elif isinstance(want, tuple):  # a CLI command: a clear error naming the file
        code, text = want
        assert out["exit"] == code and file in out["output"] and text in out["output"], out
    elif want == "ok":
        assert out["api"] == "ok", out
    else:
        assert out["api"] != "ok" and file in out["api"] and want in out["api"], out


# ---------------------------------------------------------------------------------- links
#: every file of a sequence a reader opens, each replaced in turn by a link to a copy outside
LINKED_FILES = (
    "frames.parquet",
    "poses.parquet",
    "images.h5",
    "sequence.json",
    "calibration.yaml",
    "checksums.sha256",
    "pairs.parquet",
)
LINK_CASES = [*(f"link-{f}" for f in LINKED_FILES), "link-zjhvo.json", "link-sequence-folder"]

#: the files each command reads (the others it must leave alone and succeed)
READS = {
    "info": {"zjhvo.json", "sequence.json", "frames.parquet", "images.h5"},  # pairs: see below
    "validate": {*LINKED_FILES, "zjhvo.json"},
    "export-tum": {"zjhvo.json", "sequence.json", "frames.parquet"},
    "api": {"zjhvo.json", "sequence.json", "frames.parquet", "poses.parquet", "calibration.yaml"}
    | {"images.h5"},
    "read_frames": {"zjhvo.json", "sequence.json", "frames.parquet", "images.h5"},
    "draw_pairs": {"zjhvo.json", "sequence.json", "frames.parquet", "pairs.parquet"},
}

#: run in one process under strace: before each command an open of a path that does not exist
#: marks in the trace which case and command the opens after it belong to
LINK_SCRIPT = r"""
import json, os, sys
import numpy as np
from click.testing import CliRunner
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.layout.root import Root
from zjhvo.ray import _ReadFrames, draw_pairs

SEQ = "rec"


def api(root):  # as _api
    s = Root(root)[SEQ]
    s.calibration, s.T_map_ego, s.poses
    for c in s.cameras:
        s.encoded(c, len(s) - 1)


def read_frames(root):  # as _read_frames (one chunk: 30 frames)
    r = Root(root)
    batch = {"sequence": np.array([SEQ]), "start": np.array([0]), "stop": np.array([len(r[SEQ])])}
    _ReadFrames(root, tuple(r[SEQ].cameras))(batch)


FNS = {"api": api, "read_frames": read_frames, "draw_pairs": lambda r: draw_pairs(Root(r), [SEQ])}
cases, mark = json.loads(sys.argv[1]), sys.argv[2]
out = {}
for case, root in cases.items():
    for cmd in ("info", "validate", "export-tum", "api", "read_frames", "draw_pairs"):
        try:
            os.close(os.open(f"{mark}/{case}/{cmd}", os.O_RDONLY))
        except OSError:
            pass
        if cmd in FNS:
            try:
                FNS[cmd](root)
                r = {"api": "ok"}
            except ZjhvoError as err:
                r = {"api": f"{type(err).__name__}: {err}"}
            except Exception as err:
                r = {"api": f"crash: {type(err).__name__}: {err}"}
        else:
            res = CliRunner().invoke(main, [cmd, root] + ([SEQ] if cmd == "export-tum" else []))
            r = {"exit": res.exit_code, "output": res.output[-3000:]}
            if res.exit_code not in (0, 1, 2):
                r["exception"] = repr(res.exception)
        out[f"{case}/{cmd}"] = r
print(json.dumps(out))
"""


def _strace() -> tuple[list[str], str | None]:
    """The ``strace`` command that sees every open (with the path each fd resolves to, ``-y``)
    of a process and all it starts, or why there is none here."""
    if shutil.which("strace") is None:
        return [], "strace is not on PATH (apt-get install strace)"
    for cmd in (["strace", "-f", "--seccomp-bpf"], ["strace", "-f"]):
        full = [*cmd, "-y", "-e", "trace=open,openat,openat2"]
        probe = subprocess.run([*full, "-o", "/dev/null", "true"], capture_output=True)
        if probe.returncode == 0:
            return full, None
    return [], f"strace cannot trace here: {probe.stderr.decode(errors='replace').strip()}"


def _link_out(root: Path, outside: Path, name: str) -> None:
    """``name`` of the root's sequence (``zjhvo.json``: of the root; ``folder``: the sequence
    itself) moved outside and replaced by a link to it: read through the link, it works."""
    src = (
        root / name
        if name == "zjhvo.json"
        else root / SEQ
        if name == "folder"
        else root / SEQ / name
    )
    dst = outside / src.name
    shutil.move(src, dst)
    src.symlink_to(dst, target_is_directory=dst.is_dir())


@pytest.fixture(scope="module")
def link_runs(valid: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    base = tmp_path_factory.mktemp("links")
    cases = {}
    for case in LINK_CASES:
        root, outside = base / case / "root", base / case / "outside"
        shutil.copytree(valid, root)
        outside.mkdir()
        _link_out(root, outside, case.removeprefix("link-").replace("sequence-folder", "folder"))
        cases[case] = str(root)
    strace, why = _strace()
    trace, mark = base / "open.trace", base / "mark"
    cmd = [sys.executable, "-c", LINK_SCRIPT, json.dumps(cases), str(mark)]
    if strace:
        cmd = [*strace, "-o", str(trace), *cmd]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    outcomes = json.loads(run.stdout.strip().splitlines()[-1])
    opened: dict[str, list[str]] = {k: [] for k in outcomes}
    if strace:
        at = None
        resolved = re.compile(r"= \d+<([^>]*)>")
        for line in trace.read_text(errors="replace").splitlines():
            if f'"{mark}/' in line:
                at = line.split(f'"{mark}/', 1)[1].split('"', 1)[0]
                continue
            m = resolved.search(line)
            if (
                at is not None
                and m
                and "/outside/" in m.group(1)
                and m.group(1).startswith(str(base))
            ):
                opened[at].append(line)
    return {"outcomes": outcomes, "opened": opened, "why_no_trace": why}


LINK_RUNS = [(case, cmd) for case in LINK_CASES for cmd in READS]


@pytest.mark.parametrize(("case", "cmd"), LINK_RUNS, ids=[f"{c}/{m}" for c, m in LINK_RUNS])
def test_no_file_outside_the_root_is_opened_through_a_link(case, cmd, link_runs):
    """The canaries (the linked files, moved outside the root) never appear in the trace."""
    if link_runs["why_no_trace"]:
        pytest.skip(link_runs["why_no_trace"])
    assert link_runs["opened"][f"{case}/{cmd}"] == [], link_runs["opened"][f"{case}/{cmd}"][:3]


@pytest.mark.parametrize(("case", "cmd"), LINK_RUNS, ids=[f"{c}/{m}" for c, m in LINK_RUNS])
def test_a_linked_file_is_refused_naming_it(case, cmd, link_runs):
    out = link_runs["outcomes"][f"{case}/{cmd}"]
    file = case.removeprefix("link-")
    reads = file in READS[cmd] or file == "sequence-folder"
    if file == "sequence-folder":  # refused where zjhvo.json names it (a link out of the root)
        file, text = "zjhvo.json" if cmd == "validate" else SEQ, "link out of the root"
    else:
        text = "symbolic link"
    if "exit" in out:
        assert "exception" not in out, out
        if cmd == "validate":  # a finding of the link itself and of each reader refusing it
            assert out["exit"] == 1 and file in out["output"] and text in out["output"], out
        elif reads:
            assert out["exit"] == 2 and file in out["output"] and text in out["output"], out
        else:
            assert out["exit"] == 0, out
    elif reads:
        assert not out["api"].startswith("crash"), out
        assert out["api"] != "ok" and file in out["api"] and text in out["api"], out
    else:
        assert out["api"] == "ok", out


# ------------------------------------------------------------------------ the reader's edges
def test_empty_tables_read_as_zjhvo_writes_them(tmp_path):
    """A table of no rows (KITTI without ground truth: poses; a sequence without pairs) has only
    a dictionary page per column (``data_page_offset`` 0): read, not refused."""
    from zjhvo.layout.pairs_table import PairsWriter, read_pairs
    from zjhvo.layout.tables import read_columns, write_table

    cols: dict = {c: np.zeros(0) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")}
    write_table(
        tmp_path / "poses.parquet",
        "poses",
        {**cols, "t_ns": np.zeros(0, np.int64)} | {"source": []},
    )
    assert {k: v.size for k, v in read_columns(tmp_path / "poses.parquet").items()}["t_ns"] == 0
    w = PairsWriter(tmp_path / "pairs.parquet")
    w.finish({})
    assert read_pairs(tmp_path / "pairs.parquet", n_frames=0)["i"].size == 0


def _footer_length(p: Path, length: int) -> None:
    data = bytearray(p.read_bytes())
    data[-8:-4] = struct.pack("<i", length)
    p.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("damage", "text"),
    [
        (lambda p: _footer_length(p, 1 << 30), "its footer declares 1073741824 bytes"),
        (lambda p: _footer_length(p, -5), "its footer declares -5 bytes"),
        (lambda p: p.write_bytes(p.read_bytes()[:-1]), "not a Parquet file"),
        (lambda p: p.write_bytes(b"PAR1"), "not a Parquet file"),
    ],
    ids=["footer-1-GiB", "footer-negative", "cut", "four-bytes"],
)
def test_a_damaged_footer_is_refused_before_pyarrow_reads_it(damage, text, valid, tmp_path):
    from zjhvo.errors import LayoutError
    from zjhvo.layout.tables import read_columns

    p = tmp_path / "frames.parquet"
    shutil.copy(valid / SEQ / "frames.parquet", p)
    damage(p)
    with pytest.raises(LayoutError, match=re.escape(text)):
        read_columns(p)


def test_a_page_header_that_runs_on_is_refused(valid, tmp_path):
    """The first page header of a column replaced by a list declaring 10^9 elements: skipped
    within ``MAX_PAGE_HEADER_BYTES``, refused naming the column (never a loop over 10^9)."""
    from zjhvo.errors import LayoutError
    from zjhvo.layout.tables import read_columns

    p = tmp_path / "frames.parquet"
    shutil.copy(valid / SEQ / "frames.parquet", p)
    md = pq.read_metadata(p)
    c = md.row_group(0).column(md.schema.to_arrow_schema().get_field_index("x"))
    at = min(o for o in (c.data_page_offset, c.dictionary_page_offset or 0) if o > 0)
    data = bytearray(p.read_bytes())
    run_on = bytes([0x19, 0xF1]) + _varint(10**9)  # field 1: a list of 10^9 bools
    data[at : at + len(run_on)] = run_on
    p.write_bytes(bytes(data))
    with pytest.raises(LayoutError, match="column 'x': a page header at byte"):
        read_columns(p)
