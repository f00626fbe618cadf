"""Recording bombs, round three (issue 32, class 5): crafted recordings of a few KB to a few MB
that cost far more than their size to read, each built once for the module from a recording the
real rosbags / mcap writers made, with the hostile part patched in by bytes or SQL.

- ROS2 ``.db3`` files whose schema is not rosbag2's: ``messages.data`` a generated column (a
  900 MB zeroblob per row), ``messages.timestamp`` a generated column costing ~0.5 s a row, and
  ``message_definitions`` a view over an endless recursive query;
- bag folders whose ``.db3`` or ``metadata.yaml`` is a symbolic link out of the folder (and a
  split bag whose part is one);
- MCAP files whose summary section holds a zstd chunk declaring 1.5 GiB, whose data section holds
  a 255 MiB chunk of 8.6 M minimal records, eight 255 MiB zstd chunks of zeros or one 255 MiB lz4
  chunk of zeros; an unindexed ROS1 bag of four bz2 chunks of 255 MiB of zeros;
- message definitions of 200,000 fields (ROS1, MCAP, db3);
- a db3 with 100,000 extra topics (refused), and db3s at the limits of topics and definitions
  (read in seconds).

Each runs ``zjhvo convert`` and ``zjhvo inspect`` in its own forked process (``forkcases``, with
``check_convert`` of ``test_untrusted_recordings``: the same contract, ``_check_bounds``): under
20 s and 1 GiB, a clear error naming the file (exit 2) or a conversion that counts what it
skipped, the good sequence of the root still valid.
"""

from __future__ import annotations

import bz2
import os
import re
import shutil
import sqlite3
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import forkcases
import lz4.frame
import pytest
import zstandard
from test_untrusted_input import _rec, _s, _zstd_rle
from test_untrusted_recordings import (
    _check_bounds,
    _db3_of,
    _error,
    _mcap_with,
    _rewrite_mcap,
    _rewrite_ros1,
    _size,
    _sql,
    _synth,
    check_convert,
)

import zjhvo.inspection.recording  # noqa: F401 - loaded once, before the cases fork
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.read.base import MAX_TOPICS
from zjhvo.read.rosbag2_sqlite import MAX_DEFINITIONS

__all__ = ["check_convert"]  # the check the cases run, by this module's name

LIMIT_S = 20
GIB = forkcases.GIB
MIB = 1 << 20
CHUNK = 255 * MIB  # under the default ceiling of 256 MiB: only the ratio can refuse it
POSE = "geometry_msgs/msg/PoseStamped"
FIELDS = 200_000
# ~0.5 s of SQLite a row, and 0 (of the row's own column: never folded into a constant)
SLOW = "instr(zeroblob(150000000 + stored % 2), x'01')"


# ------------------------------------------------------------------------------ db3 schemas
def _rebuild_messages(db: Path, columns: str, insert: str, index: bool = True) -> None:
    """``db``'s messages table made again with ``columns``, filled by ``insert`` from the old
    (``index``: with rosbag2's index on the timestamp)."""
    con = sqlite3.connect(db)
    con.executescript(
        "ALTER TABLE messages RENAME TO old_messages;"
        f"CREATE TABLE messages({columns});"
        f"{insert};"
        "DROP TABLE old_messages;"
        + ("CREATE INDEX timestamp_idx ON messages (timestamp ASC);" if index else "")
    )
    con.commit()
    con.execute("VACUUM")
    con.close()


def db3_generated_data(src: Path) -> Path:
    """A bag folder whose ``messages.data`` is ``zeroblob(900000000)`` on every row."""
    p = _synth(src, "gen_data", "ros2-db3")
    _rebuild_messages(
        _db3_of(p),
        "id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, "
        "data BLOB GENERATED ALWAYS AS (zeroblob(900000000)) VIRTUAL",
        "INSERT INTO messages (id, topic_id, timestamp) "
        "SELECT id, topic_id, timestamp FROM old_messages",
    )
    return p


def db3_generated_timestamp(src: Path) -> Path:
    """A bag folder whose ``messages.timestamp`` costs ~0.5 s of SQLite on every read of a row."""
    p = _synth(src, "gen_time", "ros2-db3")
    db = _db3_of(p)
    _rebuild_messages(
        db,
        "id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, stored INTEGER NOT NULL, "
        "data BLOB NOT NULL, timestamp INTEGER GENERATED ALWAYS AS (stored) VIRTUAL",
        "INSERT INTO messages (id, topic_id, stored, data) "
        "SELECT id, topic_id, timestamp, data FROM old_messages",
        index=False,  # an index would store the values (and be read instead)
    )
    # the slow expression written into the schema afterwards (an INSERT would evaluate it)
    con = sqlite3.connect(db)
    con.execute("PRAGMA writable_schema = ON")
    con.execute(
        "UPDATE sqlite_master SET sql = replace(sql, 'AS (stored)', ?) WHERE name = 'messages'",
        (f"AS (stored + {SLOW})",),
    )
    con.commit()
    con.close()
    return p


def db3_view_definitions(src: Path) -> Path:
    """A bare db3 whose ``message_definitions`` is a view over a recursive query that never
    ends (no row until it counts to 10^15)."""
    p = _synth(src, "view_defs", "ros2-db3")
    out = src / "view_defs.db3"
    shutil.move(_db3_of(p), out)
    con = sqlite3.connect(out)
    con.executescript(
        "DROP TABLE message_definitions;"
        "CREATE VIEW message_definitions AS WITH RECURSIVE c(x) AS "
        "(SELECT 1 UNION ALL SELECT x + 1 FROM c WHERE x < 1000000000000000) "
        "SELECT x AS id, 'a/msg/B' AS topic_type, 'ros2msg' AS encoding, "
        "'int32 x' AS encoded_message_definition, '' AS type_description_hash "
        "FROM c WHERE x = 1000000000000000;"
    )
    con.commit()
    con.close()
    return out


def db3_with_topics(src: Path, n: int, own_types: int = 0) -> Path:
    """A bare db3 with ``n`` extra topics of one message each: std_msgs/msg/Int32, but the first
    ``own_types`` each of a type of its own that the db3 defines (``int32 x``)."""
    p = _synth(src, f"topics_{n}_{own_types}", "ros2-db3")
    out = src / f"topics_{n}_{own_types}.db3"
    shutil.move(_db3_of(p), out)
    con = sqlite3.connect(out)
    (t0,) = con.execute("SELECT MIN(timestamp) FROM messages").fetchone()
    types = [f"own{k}/msg/T" if k < own_types else "std_msgs/msg/Int32" for k in range(n)]
    con.executemany(
        "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles, "
        "type_description_hash) VALUES (?, ?, ?, 'cdr', '', '')",
        ((1000 + k, f"/extra/topic_{k}", types[k]) for k in range(n)),
    )
    con.executemany(
        "INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
        "type_description_hash) VALUES (?, 'ros2msg', 'int32 x', '')",
        ((types[k],) for k in range(own_types)),
    )
    con.executemany(
        "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
        ((1000 + k, t0 + k, b"\x00\x01\x00\x00\x05\x00\x00\x00") for k in range(n)),
    )
    con.commit()
    con.close()
    return out


# --------------------------------------------------------------------------------- links out
def link_out(src: Path, name: str, member: str) -> tuple[Path, Path]:
    """A bag folder whose ``member`` (``"db3"`` or ``"metadata.yaml"``) is a symbolic link to
    the same file moved outside the folder (the canary); returns (folder, canary)."""
    p = _synth(src, name, "ros2-db3")
    inside = _db3_of(p) if member == "db3" else p / "metadata.yaml"
    canary = src / f"{name}_outside{inside.suffix}"
    shutil.move(inside, canary)
    inside.symlink_to(canary)
    return p, canary


def split_link_out(src: Path) -> tuple[Path, Path]:
    """A split bag (``x_0.db3``, ``x_1.db3``, no metadata.yaml) whose second part links out."""
    folder = src / "split_link"
    folder.mkdir()
    for k in range(2):
        p = _synth(src, f"split_part{k}", "ros2-db3")
        shutil.move(_db3_of(p), folder / f"x_{k}.db3")
    canary = src / "split_outside.db3"
    shutil.move(folder / "x_1.db3", canary)
    (folder / "x_1.db3").symlink_to(canary)
    return folder, canary


# ------------------------------------------------------------------------------------- MCAP
def _chunk(data: bytes, declared: int, compression: str, crc: int = 0) -> bytes:
    body = struct.pack("<QQQI", 0, 0, declared, crc) + _s(compression)
    return _rec(0x06, body + struct.pack("<Q", len(data)) + data)


def _summary_of(raw: bytes) -> bytes:
    """The summary section of a complete MCAP (from its footer's summary start to the footer)."""
    start = struct.unpack_from("<Q", raw, len(raw) - 8 - 20)[0]
    return raw[start : len(raw) - 8 - 29]


def mcap_summary_chunk(src: Path, base: Path) -> Path:
    """The summary section starts with a zstd chunk declaring (and expanding to) 1.5 GiB."""
    raw = base.read_bytes()
    bomb = _chunk(_zstd_rle(3 * GIB // 2, None), 3 * GIB // 2, "zstd")
    p = src / "summary_chunk.mcap"
    p.write_bytes(_mcap_with(raw, summary=bomb + _summary_of(raw)))
    return p


def _minimal_records_chunk(total: int) -> bytes:
    """A zstd chunk of ``total`` bytes of 31-byte message records (channel 999: no channel)."""
    rec = _rec(0x05, struct.pack("<HIQQ", 999, 0, 1, 1))
    block = rec * (MIB // len(rec))
    n_blocks = total // len(block)
    comp = zstandard.ZstdCompressor(level=3).compressobj()
    out, crc = [], 0
    for _ in range(n_blocks):
        out.append(comp.compress(block))
        crc = zlib.crc32(block, crc)
    out.append(comp.flush())
    return _chunk(b"".join(out), n_blocks * len(block), "zstd", crc)


def mcap_minimal_records(src: Path, base: Path) -> Path:
    p = src / "minimal_records.mcap"
    p.write_bytes(_mcap_with(base.read_bytes(), _minimal_records_chunk(CHUNK)))
    return p


def mcap_zero_chunks(src: Path, base: Path) -> Path:
    """Eight zstd chunks of 255 MiB of zeros (RLE blocks: ~8 KB each in the file)."""
    bomb = _chunk(_zstd_rle(CHUNK, None), CHUNK, "zstd")
    p = src / "zero_chunks.mcap"
    p.write_bytes(_mcap_with(base.read_bytes(), bomb * 8))
    return p


def mcap_lz4_zeros(src: Path, base: Path) -> Path:
    """One lz4 chunk of 255 MiB of zeros (~1 MB: lz4 expands at most ~255 times)."""
    c = lz4.frame.LZ4FrameCompressor()
    piece = bytes(16 * MIB)
    data = c.begin() + b"".join(c.compress(piece) for _ in range(CHUNK // len(piece)))
    data += c.compress(bytes(CHUNK % len(piece))) + c.flush()
    p = src / "lz4_zeros.mcap"
    p.write_bytes(_mcap_with(base.read_bytes(), _chunk(data, CHUNK, "lz4")))
    return p


# ------------------------------------------------------------------------------------- ROS1
def _ros1_record(fields: dict[str, bytes], data: bytes) -> bytes:
    head = b"".join(
        struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items()
    )
    return struct.pack("<I", len(head)) + head + struct.pack("<I", len(data)) + data


def ros1_unindexed_bz2_zeros(src: Path, good: Path) -> Path:
    """An unindexed ROS1 bag (index_pos 0) of four bz2 chunks declaring 255 MiB of zeros (~1 KB
    in all), then the good bag's own chunks. Each holds 64 MiB of zeros (8 M empty records
    before the fix: over 20 s a chunk), which bz2 makes four times faster than 255 MiB."""
    raw = good.read_bytes()
    magic = b"#ROSBAG V2.0\n"
    hl = struct.unpack_from("<I", raw, len(magic))[0]
    first = len(magic) + 4 + hl + 4 + struct.unpack_from("<I", raw, len(magic) + 4 + hl)[0]
    index_pos = struct.unpack_from("<Q", raw, raw.index(b"index_pos=") + len(b"index_pos="))[0]
    c = bz2.BZ2Compressor(9)
    piece = bytes(16 * MIB)
    zeros = b"".join(c.compress(piece) for _ in range(4)) + c.flush()
    chunk = _ros1_record(
        {"op": b"\x05", "compression": b"bz2", "size": struct.pack("<I", CHUNK)}, zeros
    )
    header = _ros1_record(
        {
            "op": b"\x03",
            "index_pos": struct.pack("<Q", 0),
            "conn_count": struct.pack("<I", 0),
            "chunk_count": struct.pack("<I", 0),
        },
        b" " * 4000,
    )
    p = src / "bz2_zeros.bag"
    p.write_bytes(magic + header + chunk * 4 + raw[first:index_pos])
    return p


# ------------------------------------------------------------------------------ definitions
def _fields(n: int) -> str:
    return "".join(f"int32 f{k}\n" for k in range(n))


def _widen(text: str) -> str:
    """``text`` (a stored definition) with ``FIELDS`` int32 fields added to its own type."""
    own, sep, deps = text.partition("=" * 80 + "\n")
    return own.rstrip("\n") + "\n" + _fields(FIELDS) + sep + deps


def db3_wide_definition(src: Path) -> Path:
    p = _synth(src, "wide_def", "ros2-db3")
    out = src / "wide_def.db3"
    shutil.move(_db3_of(p), out)
    _sql(
        out,
        (
            "UPDATE message_definitions SET encoded_message_definition = ? WHERE topic_type = ?",
            (_widen(_definition_of(out)), POSE),
        ),
    )
    return out


def _definition_of(db: Path) -> str:
    con = sqlite3.connect(db)
    (text,) = con.execute(
        "SELECT encoded_message_definition FROM message_definitions WHERE topic_type = ?", (POSE,)
    ).fetchone()
    con.close()
    return text


# ------------------------------------------------------------------------------ the cases
def build(d: Path) -> tuple[dict[str, dict], dict[str, tuple[Path, Path]]]:
    """Every crafted recording of this module; case name -> ``check_convert`` arg, and the
    link cases' (recording, canary outside it)."""
    src = d / "src"
    src.mkdir()
    good = _synth(src, "good.bag", "ros1")
    res = convert([good], d / "good_root", ConvertOptions(progress=False))
    assert res[0].status == "converted", res[0].error
    cases: dict[str, dict] = {}

    def case(name: str, path: Path, expect: str = "error", **kw: object) -> None:
        cases[name] = {
            "src": str(path),
            "args": [],
            "root": str(d / "roots" / name),
            "tmp": str(d / "tmps" / name),
            "expect": expect,
            "input_bytes": _size(path),
            **kw,
        }
        shutil.copytree(d / "good_root", d / "roots" / name)

    case("db3-generated-data-900MB", db3_generated_data(src))
    case("db3-generated-timestamp-slow", db3_generated_timestamp(src))
    case("db3-view-definitions-endless", db3_view_definitions(src))
    links: dict[str, tuple[Path, Path]] = {
        "bag-db3-links-out": link_out(src, "link_db3", "db3"),
        "bag-metadata-links-out": link_out(src, "link_meta", "metadata.yaml"),
        "split-part-links-out": split_link_out(src),
    }
    for name, (path, _) in links.items():
        case(name, path)
    base = _synth(src, "base.mcap", "mcap-ros2")
    case("mcap-summary-chunk-1.5GiB", mcap_summary_chunk(src, base), "any")
    case("mcap-chunk-of-8.6M-records", mcap_minimal_records(src, base), "any")
    case("mcap-8-zstd-chunks-of-zeros", mcap_zero_chunks(src, base), "any")
    case("mcap-lz4-chunk-of-zeros", mcap_lz4_zeros(src, base), "any")
    case("ros1-unindexed-4-bz2-chunks-of-zeros", ros1_unindexed_bz2_zeros(src, good), "any")
    ros1 = _synth(src, "wide.bag", "ros1")
    wide = _rewrite_ros1(ros1, src / "wide_def.bag", msgdefs={POSE: _widen})
    case("ros1-definition-200000-fields", wide, "any")
    wide = _rewrite_mcap(
        base, src / "wide_def.mcap", schemas={POSE: lambda b: _widen(b.decode()).encode()}
    )
    case("mcap-definition-200000-fields", wide, "any")
    case("db3-definition-200000-fields", db3_wide_definition(src), "any")
    case("db3-100000-topics", db3_with_topics(src, 100_000))
    # at the limits: 10,000 topics (with the recording's own 10), 996 of their own types (with
    # the 4 types the recording defines, 1,000 definitions)
    case("db3-10000-topics", db3_with_topics(src, MAX_TOPICS - 10), "any")
    case(
        "db3-10000-topics-996-types",
        db3_with_topics(src, MAX_TOPICS - 10, MAX_DEFINITIONS - 4),
        "any",
    )
    return cases, links


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[dict[str, dict], dict[str, tuple[Path, Path]]]:
    return build(tmp_path_factory.mktemp("bombs"))


@pytest.fixture(scope="module")
def outcomes(built) -> dict[str, dict]:
    cases, _ = built
    res = forkcases.run_cases(cases, "test_untrusted_bombs:check_convert", LIMIT_S)
    return {k: {**res[k], "case": cases[k]} for k in cases}


# ------------------------------------------------------------------------------------ tests
SCHEMAS = {
    "db3-generated-data-900MB": "messages.data is a generated column",
    "db3-generated-timestamp-slow": "messages.timestamp is a generated column",
    "db3-view-definitions-endless": "message_definitions is a view",
}


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_a_db3_whose_schema_is_not_rosbag2s_is_refused_before_a_row_is_read(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    for cmd in ("convert", "inspect"):
        msg = _error(r, cmd)
        assert "not a rosbag2 database" in msg and SCHEMAS[name] in msg, (cmd, msg)
    assert r["maxrss_bytes"] < 600 * MIB, r["maxrss_bytes"] >> 20


LINKS = ["bag-db3-links-out", "bag-metadata-links-out", "split-part-links-out"]


@pytest.mark.parametrize("name", LINKS)
def test_a_bag_file_that_links_out_of_its_folder_is_refused(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    for cmd in ("convert", "inspect"):
        msg = _error(r, cmd)
        assert "is a symbolic link out of the bag folder" in msg, (cmd, msg)


def _strace() -> list[str] | None:
    if shutil.which("strace") is None:
        return None
    probe = subprocess.run(["strace", "-f", "-o", "/dev/null", "true"], capture_output=True)
    return ["strace", "-f", "-e", "trace=open,openat,openat2"] if probe.returncode == 0 else None


@pytest.mark.parametrize("name", LINKS)
def test_the_file_a_bag_links_to_is_never_opened(name, built, tmp_path):
    """``zjhvo inspect`` and ``convert`` under ``strace``: no ``open`` of the link (which would
    follow it) or of the canary it points to succeeds."""
    strace = _strace()
    if strace is None:
        pytest.skip("strace cannot trace here")
    cases, links = built
    folder, canary = links[name]
    targets = [str(canary)] + [str(p) for p in folder.iterdir() if p.is_symlink()]
    for cmd in (["inspect", str(folder)], ["convert", str(folder), "-o", str(tmp_path / "r")]):
        log = tmp_path / "trace.log"
        run = subprocess.run(
            [*strace, "-o", str(log), sys.executable, "-m", "zjhvo", *cmd, "--no-progress"]
            if cmd[0] == "convert"
            else [*strace, "-o", str(log), sys.executable, "-m", "zjhvo", *cmd],
            capture_output=True,
            text=True,
            timeout=120,
        )
        # convert reports the failed sequence (exit 1), inspect the bad input (exit 2)
        assert run.returncode == (1 if cmd[0] == "convert" else 2), (
            cmd,
            run.stdout[-2000:],
            run.stderr[-2000:],
        )
        assert "is a symbolic link out of the bag folder" in run.stderr, run.stderr[-2000:]
        opened = [
            x
            for x in log.read_text(errors="replace").splitlines()
            if re.search(r"\bopen(at2?)?\(", x)
            and any(f'"{t}"' in x for t in targets)
            and not re.search(r"= -1 E", x)
        ]
        assert opened == [], (cmd, opened[:5])


def test_an_mcap_summary_is_read_without_decompressing_a_chunk_in_it(outcomes):
    name = "mcap-summary-chunk-1.5GiB"
    r = outcomes[name]
    _check_bounds(name, r)
    assert r["convert"]["exit"] == 0, r["convert"]["output"][-2000:]
    assert r["inspect"]["exit"] == 0, r["inspect"]["output"][-2000:]
    assert r["maxrss_bytes"] < 600 * MIB, r["maxrss_bytes"] >> 20


CHUNKS = {  # case: how many chunks are skipped and counted
    "mcap-chunk-of-8.6M-records": 1,
    "mcap-8-zstd-chunks-of-zeros": 8,
    "mcap-lz4-chunk-of-zeros": 1,
    "ros1-unindexed-4-bz2-chunks-of-zeros": 4,
}


@pytest.mark.parametrize("name", sorted(CHUNKS))
def test_chunks_that_expand_into_no_records_are_counted_damage_at_little_cost(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    out = r["convert"]["output"]
    assert r["convert"]["exit"] == 0, out[-2000:]
    assert f"{CHUNKS[name]} corrupt records skipped" in out, out[-2000:]
    assert r["inspect"]["exit"] == 0, r["inspect"]["output"][-2000:]
    assert r["seconds"] < 10, r["seconds"]


WIDE = ["ros1-definition-200000-fields", "mcap-definition-200000-fields"]
WIDE += ["db3-definition-200000-fields"]


@pytest.mark.parametrize("name", WIDE)
def test_a_definition_of_200000_fields_is_not_parsed(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    out = r["convert"]["output"]
    assert r["convert"]["exit"] == 0, out[-2000:]
    assert f"definition of {POSE} was not used" in out and "fields, over the limit" in out, out
    assert r["maxrss_bytes"] < 600 * MIB, r["maxrss_bytes"] >> 20


def test_a_db3_of_100000_topics_is_refused_in_seconds_naming_the_limit(outcomes):
    name = "db3-100000-topics"
    r = outcomes[name]
    _check_bounds(name, r)
    for cmd in ("convert", "inspect"):
        msg = _error(r, cmd)
        assert f"holds 100010 topics, over the limit of {MAX_TOPICS}" in msg, (cmd, msg)
    assert r["seconds"] < 10, r["seconds"]


@pytest.mark.parametrize("name", ["db3-10000-topics", "db3-10000-topics-996-types"])
def test_a_db3_at_the_topic_limit_is_inspected_and_converted_in_seconds(name, outcomes):
    r = outcomes[name]
    _check_bounds(name, r)
    assert r["convert"]["exit"] == 0, r["convert"]["output"][-2000:]
    assert r["inspect"]["exit"] == 0, r["inspect"]["output"][-2000:]
    assert "/extra/topic_9989 " in r["inspect"]["output"], r["inspect"]["output"][-2000:]
    assert r["seconds"] < 10, r["seconds"]


if __name__ == "__main__":  # a case by hand: python tests/test_untrusted_bombs.py DIR NAME...
    import json

    Path(sys.argv[1]).mkdir(parents=True)
    cases, _ = build(Path(sys.argv[1]))
    pick = {k: v for k, v in cases.items() if not sys.argv[2:] or k in sys.argv[2:]}
    res = forkcases.run_cases(pick, "test_untrusted_bombs:check_convert", LIMIT_S)
    for k, v in res.items():
        short = {
            "seconds": round(v["seconds"], 1),
            "rss_mib": v["maxrss_bytes"] >> 20,
            **{c: (v[c]["exit"], v[c]["output"][-300:]) for c in ("convert", "inspect") if c in v},
            **({"crash": v["crash"]} if "crash" in v else {}),
        }
        print(k, json.dumps(short, indent=1))
    os._exit(0)
