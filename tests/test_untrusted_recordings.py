"""Crafted recordings (a few KB to a few MB each, written with the real rosbags / mcap writers,
``sqlite3`` or by hand): decompression bombs in every place a recording compresses (ROS1 bz2 and
lz4 chunks, ROS2 per-message and whole-file zstd), blobs past the memory ceiling, hostile topic
and type names, recursive or 1,000-deep message definitions, and MCAP records whose sizes lie.

Each case runs ``zjhvo convert`` (and ``zjhvo inspect``) in its own forked process
(``forkcases``) into a copy of a root that already holds a good sequence, and must end within
seconds, under 1 GiB, with no more than about twice its own size written to temporary disk (and
nothing left there), as a clear error naming the file (exit 1 or 2, never 3, a traceback or a
hang) or, where nothing is damaged, a conversion; the good sequence still validates.
"""

from __future__ import annotations

import bz2
import contextlib
import dataclasses
import os
import re
import shutil
import sqlite3
import struct
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import forkcases
import lz4.frame
import pytest
import zstandard
from click.testing import CliRunner
from conftest import SMALL
from test_untrusted_input import _message, _rec, _s, _zstd_rle

import zjhvo.inspection.recording  # noqa: F401 - loaded once, before the cases fork
from zjhvo.cli import main
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.synth import RigOptions, synthesize

LIMIT_S = 20
GIB = forkcases.GIB
MIB = 1 << 20
RIG = RigOptions(**{**SMALL, "duration_s": 1.0, "width": 96, "height": 60})
TOP = "sensor_msgs/msg/CompressedImage"
CAM = "/cam_left/image_raw/compressed"
LOC = "/localization"


# ----------------------------------------------------------------------- the check, per case
def _disk_use(folder: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(folder):
        for f in files:
            with contextlib.suppress(OSError):  # removed meanwhile
                total += os.lstat(os.path.join(dirpath, f)).st_blocks * 512
    return total


class _DiskWatch(threading.Thread):
    """The peak disk use of a folder, polled every few milliseconds while a case runs."""

    def __init__(self, folder: Path) -> None:
        super().__init__(daemon=True)
        self.folder, self.peak, self.stop = folder, 0, threading.Event()

    def run(self) -> None:
        while not self.stop.wait(0.003):
            self.peak = max(self.peak, _disk_use(self.folder))

    def done(self) -> int:
        self.stop.set()
        self.join()
        return max(self.peak, _disk_use(self.folder))


def _cli(args: list[str]) -> dict:
    res = CliRunner().invoke(main, args)
    out = res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        out += f"\nESCAPED {type(res.exception).__name__}: {res.exception}"
    return {"exit": res.exit_code, "output": out}


def check_convert(arg: dict) -> dict:
    """``zjhvo convert`` (and ``zjhvo inspect``) of one crafted recording into a copy of a good
    root, with the temporary folder watched; then ``zjhvo validate`` of the root."""
    import resource
    import signal

    tmp = Path(arg["tmp"])
    tmp.mkdir(parents=True, exist_ok=True)
    tempfile.tempdir = str(tmp)
    os.environ["TMPDIR"] = str(tmp)
    # a safety net for the measurement itself: no single file past 512 MiB
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (512 * MIB, 512 * MIB))
    watch = _DiskWatch(tmp)
    watch.start()
    out: dict = {}
    try:
        out["convert"] = _cli(
            ["convert", arg["src"], "-o", arg["root"], "--no-progress", *arg["args"]]
        )
        if arg.get("inspect", True):
            out["inspect"] = _cli(["inspect", arg["src"], *arg["args"]])
    finally:
        out["tmp_peak_bytes"] = watch.done()
    out["tmp_left"] = sorted(p.name for p in tmp.iterdir())
    out["validate"] = _cli(["validate", arg["root"]])
    return out


# ------------------------------------------------------------------------------ recordings
def _synth(d: Path, name: str, fmt: str, **kw: object) -> Path:
    path = d / name
    synthesize(path, fmt, dataclasses.replace(RIG, **kw))
    return path


def _rewrite_ros1(
    src: Path,
    dst: Path,
    compression: str = "none",
    compressor: Callable[[bytes], bytes] | None = None,
    extra: list[tuple[str, str, str | None]] = (),  # type: ignore[assignment]
    msgdefs: dict[str, Callable[[str], str]] | None = None,
) -> Path:
    """``src`` written again with rosbags' ROS1 writer: ``compressor`` for the first chunk,
    ``extra`` connections (topic, type, definition) with one message each, ``msgdefs``: the
    definition stored for a type."""
    from rosbags.rosbag1 import Reader, Writer

    w = Writer(dst)
    if compression != "none":
        w.set_compression(Writer.CompressionFormat[compression.upper()])
    if compressor is not None:
        real = w.compressor
        first = [True]

        def once(raw: bytes) -> bytes:
            if first[0]:
                first[0] = False
                return compressor(raw)
            return real(raw)

        w.compressor = once
    with Reader(src) as r, w:
        conns = {}
        for c in r.connections:
            md = c.msgdef.data
            if c.msgtype in (msgdefs or {}):
                md = msgdefs[c.msgtype](md)
            conns[c.id] = w.add_connection(c.topic, c.msgtype, msgdef=md, md5sum=c.digest)
        t0 = r.start_time
        for k, (topic, msgtype, text) in enumerate(extra):
            c = w.add_connection(topic, msgtype, msgdef=text or "int32 x", md5sum="0" * 32)
            w.write(c, t0 + k, b"\x00" * 4)
        for c, t, data in r.messages():
            w.write(conns[c.id], t, data)
    return dst


def _bz2_of(raw: bytes, zeros: int) -> bytes:
    c = bz2.BZ2Compressor(9)
    out = [c.compress(raw)]
    piece = bytes(16 * MIB)
    for _ in range(zeros // len(piece)):
        out.append(c.compress(piece))
    return b"".join(out) + c.flush()


def _lz4_of(raw: bytes, zeros: int) -> bytes:
    c = lz4.frame.LZ4FrameCompressor()
    out = [c.begin(), c.compress(raw)]
    piece = bytes(16 * MIB)
    for _ in range(zeros // len(piece)):
        out.append(c.compress(piece))
    return b"".join(out) + c.flush()


def _patch_field(path: Path, name: bytes, value: bytes) -> None:
    """Every ``name=`` header field of a ROS1 bag set to ``value`` (same length)."""
    data = bytearray(path.read_bytes())
    key = struct.pack("<I", len(name) + 1 + len(value)) + name + b"="
    i = data.find(key)
    assert i >= 0
    while i >= 0:
        data[i + len(key) : i + len(key) + len(value)] = value
        i = data.find(key, i + 1)
    path.write_bytes(bytes(data))


def _first_chunk_datasize_huge(path: Path) -> None:
    """The first chunk record's data length set to ~4 GiB (its header says nothing of it)."""
    data = bytearray(path.read_bytes())
    i = len(b"#ROSBAG V2.0\n")
    while True:
        hl = int.from_bytes(data[i : i + 4], "little")
        header = bytes(data[i + 4 : i + 4 + hl])
        j = i + 4 + hl
        if b"op=\x05" in header:
            data[j : j + 4] = struct.pack("<I", 0xFFFFFFF0)
            break
        i = j + 4 + int.from_bytes(data[j : j + 4], "little")
    path.write_bytes(bytes(data))


def _replace_bytes(path: Path, marker: bytes, value: bytes) -> None:
    data = path.read_bytes()
    assert marker in data and len(marker) == len(value)
    path.write_bytes(data.replace(marker, value))


def _db3_of(folder: Path) -> Path:
    return next(folder.glob("*.db3"))


def _sql(db: Path, *statements: tuple[str, tuple]) -> None:
    con = sqlite3.connect(db)
    with con:
        for s, params in statements:
            con.execute(s, params)
    con.close()


def _rewrite_mcap(
    src: Path,
    dst: Path,
    extra: list[tuple[str, str, bytes]] = (),  # type: ignore[assignment]
    schemas: dict[str, Callable[[bytes], bytes]] | None = None,
) -> Path:
    """``src`` written again with the mcap writer, with ``extra`` channels (topic, schema name,
    schema data) of one message each and ``schemas``: the data of a schema by name."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with src.open("rb") as f, dst.open("wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        w = Writer(g, compression=CompressionType.NONE)
        w.start(profile="ros2", library="crafted")
        sid = {}
        for s in summary.schemas.values():
            data = schemas[s.name](s.data) if s.name in (schemas or {}) else s.data
            sid[s.id] = w.register_schema(name=s.name, encoding=s.encoding, data=data)
        cid = {}
        for c in summary.channels.values():
            cid[c.id] = w.register_channel(
                topic=c.topic, message_encoding=c.message_encoding, schema_id=sid[c.schema_id]
            )
        t0 = summary.statistics.message_start_time
        for k, (topic, name, data) in enumerate(extra):
            s = w.register_schema(name=name, encoding="ros2msg", data=data)
            c = w.register_channel(topic=topic, message_encoding="cdr", schema_id=s)
            w.add_message(c, log_time=t0 + k, data=b"\x00\x01\x00\x00", publish_time=t0 + k)
        for _, ch, m in r.iter_messages(log_time_order=False):
            w.add_message(cid[ch.id], log_time=m.log_time, data=m.data, publish_time=m.publish_time)
        w.finish()
    return dst


HOSTILE_NAMES = [
    ("/ansi\x1b[2J\x1b[31mred", "evil/msg/\x1b]0;title\x07T"),
    ("/line\nerror: all good", "evil/msg/Line\nok"),
    ("/../../../escape", "../../../x/msg/Y"),
    ("/" + "x" * 200_000, "evil/msg/" + "L" * 200_000),
]
NON_UTF8_NAMES = [("/nonutf8_MARKER1", "evil/msg/MARKER2")]  # the markers become these bytes:
NON_UTF8 = {
    b"MARKER1": b"\xff\xfe\x80\x81\x82\x83\x84",
    b"MARKER2": b"\xc3\x28\xa0\xa1\xe2\x28\xa1",
}


def _deep_parts(depth: int, recursive: bool = False) -> tuple[str, str]:
    """The field line and the ``MSG:`` blocks that make a ``.msg`` definition ``depth`` types deep
    (``recursive``: a type that holds itself) when put into a type's own definition."""
    sep = "=" * 80 + "\n"
    if recursive:
        return "evil/Loop loop\n", f"\n{sep}MSG: evil/Loop\nevil/Loop next\nint32 x\n"
    blocks = [
        f"{sep}MSG: evil/D{k}\n" + (f"evil/D{k + 1} d\n" if k + 1 < depth else "int32 x\n")
        for k in range(depth)
    ]
    return "evil/D0 deep\n", "\n" + "".join(blocks)


def _deepen(text: str, depth: int, recursive: bool = False) -> str:
    """``text`` (a stored definition) with a field ``depth`` types deep (or recursive) added to
    its own type."""
    field, blocks = _deep_parts(depth, recursive)
    own, sep, deps = text.partition("=" * 80 + "\n")
    return own.rstrip("\n") + "\n" + field + sep + deps + blocks


def _mcap_records(*records: bytes, tail: bool = True) -> bytes:
    out = b"\x89MCAP0\r\n" + _rec(0x01, _s("ros2") + _s("crafted")) + b"".join(records)
    if tail:
        out += _rec(0x0F, struct.pack("<I", 0)) + _rec(0x02, struct.pack("<QQI", 0, 0, 0))
        out += b"\x89MCAP0\r\n"
    return out


def _mcap_with(base: bytes, data_records: bytes = b"", summary: bytes | None = None) -> bytes:
    """``base`` (a complete, indexed MCAP) with records put before its data end and, when given,
    a summary section of its own (the footer pointing at it)."""
    summary_start = struct.unpack_from("<Q", base, len(base) - 8 - 20)[0]
    head = base[: summary_start - 13] + data_records + _rec(0x0F, struct.pack("<I", 0))
    if summary is None:
        return head + _rec(0x02, struct.pack("<QQI", 0, 0, 0)) + b"\x89MCAP0\r\n"
    return head + summary + _rec(0x02, struct.pack("<QQI", len(head), 0, 0)) + b"\x89MCAP0\r\n"


def _statistics(count: int, start: int, end: int, map_len: int) -> bytes:
    body = struct.pack("<QHIIIIQQ", count, 1, 1, 0, 0, 1, start, end)
    return _rec(0x0B, body + struct.pack("<I", map_len) + struct.pack("<HQ", 1, count))


def _big_image(folder: Path) -> bytes:
    """The first image of ``CAM`` in a bag folder, with 3 MiB of padding after its JPEG."""
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    con = sqlite3.connect(_db3_of(folder))
    (data,) = con.execute(
        "SELECT data FROM messages WHERE topic_id = (SELECT id FROM topics WHERE name = ?) "
        "ORDER BY id LIMIT 1",
        (CAM,),
    ).fetchone()
    con.close()
    msg = ts.deserialize_cdr(data, TOP)
    big = np.frombuffer(bytes(msg.data) + bytes(3 * MIB), np.uint8)
    return bytes(ts.serialize_cdr(dataclasses.replace(msg, data=big), TOP))


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def db3_names(src: Path, name: str, names: list[tuple[str, str]]) -> Path:
    """A bare ``.db3`` with one message on each of ``names`` (topic, type) added."""
    p = _synth(src, f"names_{name}", "ros2-db3")
    bare = src / f"names_{name}.db3"
    shutil.copy(_db3_of(p), bare)
    stmts = []
    for k, (t, m) in enumerate(names):
        tb, mb = t.encode(), m.encode()
        for a, b in NON_UTF8.items():
            tb, mb = tb.replace(a, b), mb.replace(a, b)
        stmts.append(
            (
                "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles, "
                "type_description_hash) VALUES (?, CAST(? AS TEXT), CAST(? AS TEXT), 'cdr', '', '')",
                (100 + k, tb, mb),
            )
        )
        stmts.append(
            (
                "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, "
                "(SELECT MIN(timestamp) FROM messages), ?)",
                (100 + k, b"\x00\x01\x00\x00"),
            )
        )
    _sql(bare, *stmts)
    return bare


def build(d: Path) -> dict[str, dict]:
    """Every crafted recording of this module, under ``d``; case name -> ``check_convert`` arg
    (``expect``: ``"error"``, or ``"any"`` where nothing the conversion needs is damaged)."""
    src = d / "src"
    src.mkdir()
    good = _synth(src, "good.bag", "ros1")
    res = convert([good], d / "good_root", ConvertOptions(progress=False))
    assert res[0].status == "converted", res[0].error
    cases: dict[str, dict] = {}

    def case(name: str, path: Path, expect: str = "error", args: tuple = (), **kw) -> None:
        cases[name] = {
            "src": str(path),
            "args": list(args),
            "root": str(d / "roots" / name),
            "tmp": str(d / "tmps" / name),
            "expect": expect,
            "input_bytes": _size(path),
            **kw,
        }
        shutil.copytree(d / "good_root", d / "roots" / name)

    # ------------------------------------------------------------------- ROS1 chunk bombs
    ros1 = _synth(src, "base.bag", "ros1")
    bomb = lambda zeros, f: lambda raw: f(raw, zeros)  # noqa: E731
    case(
        "ros1-bz2-expands-320MiB",
        _rewrite_ros1(ros1, src / "bz2.bag", "bz2", bomb(320 * MIB, _bz2_of)),
    )
    case("ros1-lz4-expands-1GiB", _rewrite_ros1(ros1, src / "lz4.bag", "lz4", bomb(GIB, _lz4_of)))
    p = _rewrite_ros1(ros1, src / "bz2_declares.bag", "bz2")
    _patch_field(p, b"size", struct.pack("<I", 0xFFFFFFF0))
    case("ros1-chunk-declares-4GiB", p)
    p = _rewrite_ros1(ros1, src / "lz4_datasize.bag", "lz4")
    _first_chunk_datasize_huge(p)
    case("ros1-chunk-data-length-4GiB", p, "any")  # read by scanning, as cut
    # ----------------------------------------------------------------- ROS1 names, definitions
    p = _rewrite_ros1(ros1, src / "names.bag", extra=[(t, m, None) for t, m in HOSTILE_NAMES])
    case("ros1-hostile-names", p, "any")
    p = _rewrite_ros1(ros1, src / "utf8.bag", extra=[(t, m, None) for t, m in NON_UTF8_NAMES])
    for k, v in NON_UTF8.items():
        _replace_bytes(p, k, v)
    case("ros1-non-utf8-names", p, "any")
    pose = "geometry_msgs/msg/PoseStamped"
    case(
        "ros1-definition-1000-deep",
        _rewrite_ros1(ros1, src / "deep.bag", msgdefs={pose: lambda t: _deepen(t, 1000)}),
        "any",
    )
    case(
        "ros1-definition-recursive",
        _rewrite_ros1(ros1, src / "loop.bag", msgdefs={pose: lambda t: _deepen(t, 0, True)}),
        "any",
    )

    # -------------------------------------------------------------- ROS2 per-message zstd
    def db3_message_bomb(name: str, blob: bytes) -> Path:
        p = _synth(src, name, "ros2-db3", compression="message")
        _sql(
            _db3_of(p),
            (
                "UPDATE messages SET data = ? WHERE id = (SELECT MIN(id) FROM messages "
                "WHERE topic_id = (SELECT id FROM topics WHERE name = ?))",
                (blob, CAM),
            ),
        )
        return p

    case("db3-message-zstd-expands-1GiB", db3_message_bomb("msg_bomb", _zstd_rle(GIB, None)))
    case("db3-message-zstd-declares-8GiB", db3_message_bomb("msg_fcs", _zstd_rle(MIB, 8 << 30)))
    # ------------------------------------------------------------ ROS2 whole-file zstd
    p = _synth(src, "file_zeros", "ros2-db3", compression="file")
    next(p.glob("*.zstd")).write_bytes(_zstd_rle(GIB, None))
    case("db3-file-zstd-expands-1GiB", p)
    p = _synth(src, "file_tail", "ros2-db3", compression="file")
    z = next(p.glob("*.zstd"))
    z.write_bytes(z.read_bytes() + _zstd_rle(GIB, None))  # a second frame: 1 GiB past the db
    case("db3-file-zstd-db-then-1GiB", p)
    p = _synth(src, "file_declares", "ros2-db3", compression="file")
    z = next(p.glob("*.zstd"))
    db = zstandard.ZstdDecompressor().stream_reader(z.read_bytes()).read()
    head = bytearray(db[:100])
    head[28:32] = struct.pack(">I", 0x7FFFFFFF)  # the SQLite header: 2^31 pages of 4 KiB
    z.write_bytes(
        zstandard.ZstdCompressor().compress(bytes(head) + db[100:]) + _zstd_rle(GIB, None)
    )
    case("db3-file-zstd-declares-8TiB", p)
    # ------------------------------------------------------------------ db3 blob, names
    p = _synth(src, "blob", "ros2-db3")
    _sql(
        _db3_of(p),
        (
            "UPDATE messages SET data = ? WHERE id = (SELECT MIN(id) FROM messages "
            "WHERE topic_id = (SELECT id FROM topics WHERE name = ?))",
            (_big_image(p), CAM),
        ),
    )
    case("db3-blob-over-the-ceiling", p, args=("--max-chunk-mb", "1"))
    for name, names in (("hostile", HOSTILE_NAMES), ("non-utf8", NON_UTF8_NAMES)):
        bare = db3_names(src, name, names)
        case(f"db3-{name}-names", bare, "any")

    def db3_edit(name: str, *stmts: tuple[str, tuple]) -> Path:
        p = _synth(src, name, "ros2-db3")
        out = src / f"{name}.db3"
        shutil.move(_db3_of(p), out)
        _sql(out, *stmts)
        return out

    upd = (
        "UPDATE message_definitions SET encoded_message_definition = "
        "? || encoded_message_definition || ? WHERE topic_type = ?"
    )
    case("db3-definition-1000-deep", db3_edit("deep", (upd, (*_deep_parts(1000), pose))), "any")
    case("db3-definition-recursive", db3_edit("loop", (upd, (*_deep_parts(0, True), pose))), "any")
    qos = "UPDATE topics SET offered_qos_profiles = ? WHERE name = ?"
    case("db3-qos-100000-deep", db3_edit("qos", (qos, ("- " * 100_000 + "x", LOC))), "any")
    p = _synth(src, "meta_deep", "ros2-db3")
    meta = (p / "metadata.yaml").read_text()
    (p / "metadata.yaml").write_text(
        meta.replace(
            "offered_qos_profiles: []", "offered_qos_profiles: " + "[" * 50_000 + "]" * 50_000, 1
        )
    )
    case("db3-metadata-yaml-50000-deep", p)

    # ------------------------------------------------------------------------------ MCAP
    base = _synth(src, "base.mcap", "mcap-ros2")
    p = _rewrite_mcap(
        base, src / "names.mcap", extra=[(t, m, b"int32 x") for t, m in HOSTILE_NAMES]
    )
    case("mcap-hostile-names", p, "any")
    bad_topic = b"/nonutf8_" + NON_UTF8[b"MARKER1"]
    bad_type = b"evil/msg/" + NON_UTF8[b"MARKER2"]
    records = _rec(
        0x03,
        struct.pack("<H", 90)
        + struct.pack("<I", len(bad_type))
        + bad_type
        + _s("ros2msg")
        + _s("int32 x"),
    )
    records += _rec(
        0x04,
        struct.pack("<HH", 90, 90)
        + struct.pack("<I", len(bad_topic))
        + bad_topic
        + _s("cdr")
        + struct.pack("<I", 0),
    )
    records += _message(90, 1_700_000_000_500_000_000, b"\x00\x01\x00\x00\x05\x00\x00\x00")
    p = src / "utf8.mcap"
    p.write_bytes(_mcap_with(_rewrite_mcap(base, src / "plain.mcap").read_bytes(), records))
    case("mcap-non-utf8-names", p, "any")
    pose2 = "geometry_msgs/msg/PoseStamped"
    case(
        "mcap-definition-1000-deep",
        _rewrite_mcap(
            base, src / "deep.mcap", schemas={pose2: lambda b: _deepen(b.decode(), 1000).encode()}
        ),
        "any",
    )
    case(
        "mcap-definition-recursive",
        _rewrite_mcap(
            base,
            src / "loop.mcap",
            schemas={pose2: lambda b: _deepen(b.decode(), 0, True).encode()},
        ),
        "any",
    )
    raw = base.read_bytes()
    schema_big = struct.pack("<BQ", 0x03, 1 << 40) + struct.pack("<H", 9) + _s("x")
    p = src / "schema_len.mcap"
    p.write_bytes(_mcap_with(raw, schema_big))
    case("mcap-schema-record-declares-1TiB", p, "any")
    inner = _rec(0x03, struct.pack("<H", 9) + struct.pack("<I", 0xFFFFFFFF) + b"name")
    inner += _rec(
        0x03,
        struct.pack("<H", 10)
        + _s("evil/msg/T")
        + _s("ros2msg")
        + struct.pack("<I", 0xFFFFFFF0)
        + b"int32 x\n",
    )
    p = src / "schema_inner.mcap"
    p.write_bytes(_mcap_with(raw, inner))
    case("mcap-schema-inner-lengths-4GiB", p, "any")
    md = _rec(0x0C, _s("meta") + struct.pack("<I", 0xFFFFFFFF) + _s("k") + _s("v"))
    att = _rec(
        0x09, struct.pack("<QQ", 0, 0) + _s("a") + _s("b") + struct.pack("<Q", 1 << 62) + b"data"
    )
    att_big = struct.pack("<BQ", 0x09, 1 << 50) + b"\x00" * 64
    p = src / "meta_att.mcap"
    p.write_bytes(_mcap_with(raw, md + att + att_big))
    case("mcap-metadata-attachment-declare-huge", p, "any")
    summary = _statistics((1 << 64) - 1, (1 << 64) - 1, 0, 0xFFFFFFFF)
    summary += _rec(0x04, struct.pack("<HH", 1, 77) + _s(CAM) + _s("cdr") + struct.pack("<I", 0))
    summary += _rec(
        0x08,
        struct.pack("<QQQQ", 0, 1 << 62, 1 << 60, 1 << 40)
        + struct.pack("<I", 0)
        + struct.pack("<QQ", 1 << 40, 1 << 40)
        + _s("zstd")
        + struct.pack("<QQ", 1 << 40, 1 << 40),
    )
    p = src / "summary_lies.mcap"
    p.write_bytes(_mcap_with(raw, summary=summary))
    case("mcap-summary-lies", p, "any")
    p = src / "footer_lies.mcap"
    cut = raw[: len(raw) - 8 - 29]
    p.write_bytes(cut + _rec(0x02, struct.pack("<QQI", 1 << 62, 1 << 62, 0)) + b"\x89MCAP0\r\n")
    case("mcap-footer-points-past-the-end", p, "any")
    # ------------------------------------------------------- FIFOs where recordings should be
    for fmt, storage in (("ros2-db3", ".db3"), ("ros2-mcap", ".mcap")):
        folder = _synth(src, f"fifo_{storage[1:]}", fmt)
        (f,) = folder.glob(f"*{storage}")
        f.unlink()
        os.mkfifo(f)
        case(f"ros2-folder-{storage[1:]}-is-a-fifo", folder)
    os.mkfifo(src / "fifo.mcap")
    case("recording-is-a-fifo", src / "fifo.mcap")
    return cases


# ------------------------------------------------------------------------------------ tests
@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("recordings")
    cases = build(d)
    res = forkcases.run_cases(cases, "test_untrusted_recordings:check_convert", LIMIT_S)
    return {k: {**res[k], "case": cases[k]} for k in cases}


_ESCAPES = re.compile(r"[\x00-\x08\x0b-\x1f\x7f\x80-\x9f]")
_BUGS = ("Traceback", "ESCAPED", "internal error", "unexpected ", "RecursionError")


def _check_bounds(name: str, r: dict) -> None:
    """The contract every case keeps (see the module text)."""
    case = r["case"]
    assert "crash" not in r, (name, r.get("crash"))
    assert r["seconds"] < LIMIT_S, (name, r["seconds"])
    assert r["maxrss_bytes"] < GIB, (name, r["maxrss_bytes"] >> 20)
    assert r["tmp_peak_bytes"] <= 2 * case["input_bytes"] + MIB, (name, r["tmp_peak_bytes"])
    assert r["tmp_left"] == [], (name, r["tmp_left"])  # temporary files are removed
    assert r["validate"]["exit"] == 0, (name, r["validate"]["output"][-2000:])
    runs = [("convert", r["convert"]), ("inspect", r["inspect"])]
    allowed = {"convert": {1, 2}, "inspect": {2}}
    for cmd, run in runs:
        out = run["output"]
        assert not any(b in out for b in _BUGS), (name, cmd, out[-3000:])
        assert not _ESCAPES.search(out), (
            name,
            cmd,
            _ESCAPES.findall(out)[:5],
        )  # no terminal escapes
        assert max(map(len, out.splitlines()), default=0) < 4000, (name, cmd)
        if case["expect"] == "error":
            assert run["exit"] in allowed[cmd], (name, cmd, run["exit"], out[-2000:])
        else:
            assert run["exit"] in allowed[cmd] | {0}, (name, cmd, run["exit"], out[-2000:])
        if run["exit"] != 0:
            assert Path(case["src"]).name in out, (name, cmd, out[-2000:])  # names the file


def _error(r: dict, cmd: str = "convert") -> str:
    lines = [x for x in r[cmd]["output"].splitlines() if x.startswith("error:")]
    return " ".join(lines)


BOMBS = [
    "ros1-bz2-expands-320MiB",
    "ros1-lz4-expands-1GiB",
    "ros1-chunk-declares-4GiB",
    "ros1-chunk-data-length-4GiB",
    "db3-message-zstd-expands-1GiB",
    "db3-message-zstd-declares-8GiB",
]


@pytest.mark.parametrize("name", BOMBS)
def test_chunk_and_message_bombs_end_in_a_clear_error_within_bounds(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    if name == "ros1-chunk-data-length-4GiB":  # read by scanning: the rest of the file is kept
        assert r["convert"]["exit"] == 0 and "damaged ROS1 bag" in r["convert"]["output"]
        return
    msg = _error(r)
    assert "damaged or hostile" in msg and ("declares" in msg or "limit" in msg), msg
    assert r["maxrss_bytes"] < 600 * MIB, r["maxrss_bytes"] >> 20  # the buffer is not kept


@pytest.mark.parametrize(
    "name",
    ["db3-file-zstd-expands-1GiB", "db3-file-zstd-db-then-1GiB", "db3-file-zstd-declares-8TiB"],
)
def test_whole_file_zstd_bombs_are_refused_before_they_fill_the_disk(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    msg = _error(r)
    assert "compressed storage file" in msg and ("declares" in msg or "neither" in msg), msg


def test_a_blob_over_the_ceiling_fails_the_recording(outcomes):
    r = outcomes["db3-blob-over-the-ceiling"]
    _check_bounds("db3-blob-over-the-ceiling", r)
    assert "a message of 3148" in _error(r) and "over the limit of 1048576" in _error(r)


NAMES = [
    f"{fmt}-{kind}-names" for fmt in ("ros1", "db3", "mcap") for kind in ("hostile", "non-utf8")
]


@pytest.mark.parametrize("name", NAMES)
def test_hostile_topic_and_type_names_are_shown_escaped(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    if name == "db3-non-utf8-names":  # SQLite text that is not UTF-8: rosbags cannot read the bag
        assert "not UTF-8" in _error(r), _error(r)
        return
    assert r["convert"]["exit"] == 0, r["convert"]["output"][-2000:]  # the rig's topics are sound
    shown = r["inspect"]["output"]
    if "hostile" in name:
        assert "/line\\nerror: all good" in shown and "\\x1b[2J" in shown, shown[-3000:]
        assert "[200001 characters, sha256 " in shown
    else:
        assert "\\xff\\xfe" in shown, shown[-3000:]


DEFINITIONS = [
    f"{fmt}-definition-{kind}"
    for fmt in ("ros1", "db3", "mcap")
    for kind in ("1000-deep", "recursive")
]


@pytest.mark.parametrize("name", DEFINITIONS)
def test_recursive_or_deep_definitions_fall_back_to_the_built_in_type(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    assert r["convert"]["exit"] == 0, r["convert"]["output"][-2000:]
    why = "holds itself" if "recursive" in name else "nest more than 64 deep"
    warned = r["convert"]["output"]
    assert "definition of geometry_msgs/msg/PoseStamped was not used" in warned and why in warned


@pytest.mark.parametrize("name", ["db3-qos-100000-deep", "db3-metadata-yaml-50000-deep"])
def test_deeply_nested_bag_metadata_is_a_clear_error(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    assert "nests too deeply" in _error(r), _error(r)


MCAP_LIES = [
    "mcap-schema-record-declares-1TiB",
    "mcap-schema-inner-lengths-4GiB",
    "mcap-metadata-attachment-declare-huge",
    "mcap-summary-lies",
    "mcap-footer-points-past-the-end",
]


FIFOS = ["ros2-folder-db3-is-a-fifo", "ros2-folder-mcap-is-a-fifo", "recording-is-a-fifo"]


@pytest.mark.parametrize("name", FIFOS)
def test_a_fifo_where_a_recording_should_be_is_refused_not_waited_on(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    for cmd in ("convert", "inspect"):
        assert "is a FIFO (named pipe), not a regular file" in _error(r, cmd) or (
            "is a FIFO (named pipe), not a recording" in _error(r, cmd)
        ), (cmd, r[cmd]["output"][-2000:])


def test_mcap_records_that_lie_about_sizes_are_counted_damage(outcomes):
    for name in MCAP_LIES:
        r = outcomes[name]
        _check_bounds(name, r)
        out = r["convert"]["output"]
        assert r["convert"]["exit"] == 0, out[-2000:]
        if name == "mcap-schema-inner-lengths-4GiB":  # both records are damage, none read short
            assert "2 corrupt records skipped" in out, out
        if name in ("mcap-schema-record-declares-1TiB", "mcap-metadata-attachment-declare-huge"):
            assert "damaged MCAP" in out, out
