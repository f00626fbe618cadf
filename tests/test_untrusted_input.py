"""Crafted recordings and roots: decompression stays bounded (measured), nothing is written or read
outside the tree or through a link, names from files cannot escape, one bad recording never
stops the others."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import h5py
import pytest
from conftest import SMALL, copy_of, recording_path

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import LayoutError, SourceError
from zjhvo.read import open_recording
from zjhvo.read.mcap_reader import McapFileReader
from zjhvo.synth import RigOptions, synthesize
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)


# ---------------------------------------------------------------- crafted MCAP, byte by byte
def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _message(channel: int, t: int, data: bytes) -> bytes:
    return _rec(0x05, struct.pack("<HIQQ", channel, 0, t, t) + data)


def _zstd_rle(total: int, fcs: int | None) -> bytes:
    """A zstd frame of RLE blocks that expands to ``total`` zero bytes (4 bytes per 128 KiB);
    ``fcs``: the frame content size it declares (``None``: none, with a 128 KiB window)."""
    if fcs is None:
        head = struct.pack("<IBB", 0xFD2FB528, 0x00, 7 << 3)  # no FCS; window 1 << 17
    else:
        head = struct.pack("<IBQ", 0xFD2FB528, 0xE0, fcs)  # single segment, 8-byte FCS
    blocks, left = [], total
    while left > 0:
        n = min(left, 1 << 17)
        left -= n
        hdr = (left == 0) | (1 << 1) | (n << 3)  # last flag, type RLE, size
        blocks.append(hdr.to_bytes(3, "little") + b"\x00")
    return head + b"".join(blocks)


def crafted_mcap(
    path: Path,
    chunk: bytes | None,
    declared: int,
    compression: str = "zstd",
    good_after: int = 3,
    tail: bytes = b"",
) -> Path:
    """Header, schema, channel, one crafted chunk, ``good_after`` plain messages, end."""
    out = b"\x89MCAP0\r\n" + _rec(0x01, _s("ros2") + _s("crafted"))
    out += _rec(0x03, struct.pack("<H", 1) + _s("std_msgs/msg/String") + _s("ros2msg") + _s(""))
    out += _rec(0x04, struct.pack("<HH", 1, 1) + _s("/chatter") + _s("cdr") + struct.pack("<I", 0))
    if chunk is not None:
        body = (
            struct.pack("<QQQI", 1, 2, declared, 0)
            + _s(compression)
            + struct.pack("<Q", len(chunk))
            + chunk
        )
        out += _rec(0x06, body)
    cdr = b"\x00\x01\x00\x00" + struct.pack("<I", 3) + b"hi\x00"
    for k in range(good_after):
        out += _message(1, 10 + k, cdr)
    if tail:
        out += tail
    else:
        out += (
            _rec(0x0F, struct.pack("<I", 0))
            + _rec(0x02, struct.pack("<QQI", 0, 0, 0))
            + b"\x89MCAP0\r\n"
        )
    path.write_bytes(out)
    return path


# the peak resident memory of this process image (VmHWM; ru_maxrss would carry the parent's
# high-water mark across fork + exec)
PEAK = """
import json, sys
from zjhvo.read.mcap_reader import McapFileReader
r = McapFileReader(sys.argv[1])
n = sum(1 for _ in r.messages({"/chatter"}))
hwm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:"))
print(json.dumps({"messages": n, "recovery": r.recovery, "peak_mib": hwm / 1024}))
"""


def _read_in_child(path: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PEAK, str(path)], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


@pytest.mark.parametrize(
    "case", ["declares-8GiB", "lies-small-expands-1GiB", "no-size-expands-1GiB"]
)
def test_a_zstd_chunk_bomb_is_counted_damage_in_bounded_memory(tmp_path, case):
    if case == "declares-8GiB":
        chunk, declared = _zstd_rle(1 << 20, fcs=8 << 30), 8 << 30
    elif case == "lies-small-expands-1GiB":
        chunk, declared = _zstd_rle(1 << 30, fcs=None), 100
    else:
        chunk, declared = _zstd_rle(1 << 30, fcs=None), 200 << 20  # under the limit, as declared
    path = crafted_mcap(tmp_path / "bomb.mcap", chunk, declared)
    assert path.stat().st_size < 64 << 10  # a small file ...
    res = _read_in_child(path)
    assert res["messages"] == 3  # the records after the bomb are still read
    bad = res["recovery"]["corrupt_records"]
    assert len(bad) == 1 and ("limit" in bad[0]["error"] or "declares" in bad[0]["error"]), bad
    assert res["peak_mib"] < 600, (
        res
    )  # ... never makes a big process (the default limit is 256 MiB)


def test_a_cut_record_never_allocates_its_declared_length(tmp_path):
    tail = (
        struct.pack("<BQ", 0x06, (1 << 32) - 1) + b"\x00" * 100
    )  # declares 4 GiB, holds 100 bytes
    path = crafted_mcap(tmp_path / "cut.mcap", None, 0, tail=tail)
    res = _read_in_child(path)
    assert res["messages"] == 3 and res["peak_mib"] < 400
    assert res["recovery"]["truncated"]["bytes_lost"] == 109


def test_records_over_the_limit_are_skipped_and_counted(tmp_path):
    import zstandard

    records = _message(1, 5, b"x" * 4000)
    chunk = zstandard.ZstdCompressor().compress(records)
    path = crafted_mcap(tmp_path / "big.mcap", chunk, len(records))
    r = McapFileReader(path, max_chunk_bytes=1000)
    assert sum(1 for _ in r.messages({"/chatter"})) == 3
    assert "over the limit of 1000" in r.recovery["corrupt_records"][0]["error"]
    r = McapFileReader(path)  # the default limit reads it
    assert sum(1 for _ in r.messages({"/chatter"})) == 4 and r.recovery is None
    bad = bytearray(path.read_bytes())  # a CRC that does not match is damage too
    i = bad.index(chunk) - 8 - 4 - 4 - 4
    bad[i : i + 4] = struct.pack("<I", zlib.crc32(records) ^ 1)
    (tmp_path / "crc.mcap").write_bytes(bytes(bad))
    r = McapFileReader(tmp_path / "crc.mcap")
    assert (
        sum(1 for _ in r.messages({"/chatter"})) == 3
        and "CRC" in r.recovery["corrupt_records"][0]["error"]
    )


@pytest.mark.parametrize(
    "fmt,compression", [("ros1", "bz2"), ("ros1", "lz4"), ("ros2-db3", "message")]
)
def test_compressed_bags_are_bounded_too(tmp_path, fmt, compression):
    from zjhvo.synth import RigOptions, synthesize

    path = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    synthesize(path, fmt, RigOptions(duration_s=1.0, width=96, height=60, compression=compression))
    reader = open_recording(path, max_chunk_bytes=2000)
    with pytest.raises(SourceError, match="damaged or hostile"):
        for _ in reader.messages(set(reader.topics())):
            pass
    reader = open_recording(path)
    assert sum(1 for _ in reader.messages(set(reader.topics()))) > 10  # the default limit reads it
    from zjhvo.read.bounded import _active

    assert _active.depth == 0  # rosbags' own decompressors are back


# ---------------------------------------------------------------- names and links
@pytest.fixture(scope="module")
def root_template(tmp_path_factory):
    d = tmp_path_factory.mktemp("untrusted")
    truth = synthesize(
        recording_path(d, "ros1"), "ros1", RigOptions(**{**SMALL, "duration_s": 1.0})
    )
    convert([truth.path], d / "out", OPT)
    return d / "out"


@pytest.fixture
def root(tmp_path, root_template):
    return copy_of(root_template, tmp_path)


def test_names_in_the_manifest_cannot_leave_the_root(root, tmp_path):
    from zjhvo import Root, build_pairs

    (tmp_path / "sibling").mkdir()
    doc = json.loads((root / "zjhvo.json").read_text())
    doc["sequences"].append("../sibling")
    (root / "zjhvo.json").write_text(json.dumps(doc))
    with pytest.raises(LayoutError, match="not a valid sequence name"):
        Root(root)
    with pytest.raises(LayoutError, match="not a valid sequence name"):
        build_pairs(root, progress=False)
    assert list((tmp_path / "sibling").iterdir()) == []
    assert any("not a valid sequence name" in str(f) for f in validate(root))


def test_artifacts_that_are_links_are_replaced_and_reported(root, tmp_path):
    from zjhvo import build_pairs

    victim = tmp_path / "victim.png"
    victim.write_bytes(b"precious")
    seq = next(p for p in root.iterdir() if p.is_dir())
    (seq / "pairs_stats.png").symlink_to(victim)
    assert any("symbolic link" in str(f) for f in validate(root))
    build_pairs(root, progress=False)
    assert victim.read_bytes() == b"precious" and not (seq / "pairs_stats.png").is_symlink()
    assert validate(root) == []


def test_reserved_names_are_never_sequence_names(tmp_path, make_recording):
    truth = make_recording("mcap-ros2", duration_s=1.0, stem="x")
    odd = truth.path.with_name("zjhvo.json.mcap")
    truth.path.rename(odd)
    for _ in range(2):  # also with --overwrite
        res = convert([odd], tmp_path / "out", ConvertOptions(progress=False, overwrite=True))
        assert res[0].status == "converted" and res[0].name != "zjhvo.json", res
    assert json.loads((tmp_path / "out" / "zjhvo.json").read_text())["format"] == "zjhvo"
    assert validate(tmp_path / "out") == []


def test_an_hdf5_external_link_is_refused(root, tmp_path):
    from zjhvo import Root

    seq = next(p for p in root.iterdir() if p.is_dir())
    with h5py.File(tmp_path / "outside.h5", "w") as f:
        f.create_dataset("jpeg", data=[1, 2, 3])
    with h5py.File(seq / "images.h5", "a") as f:
        del f["cam_left"]
        f["cam_left"] = h5py.ExternalLink(str(tmp_path / "outside.h5"), "/")
    with pytest.raises(LayoutError, match="link"):
        Root(root)[seq.name].jpeg("cam_left", 0)
    assert any("link" in str(f) for f in validate(root))


def test_a_release_image_linking_out_of_the_tree_is_refused(tmp_path, make_release):
    make_release()
    outside = tmp_path / "outside.jpg"
    imgs = sorted((tmp_path / "ZJH-VO" / "Floor_00" / "traj_1" / "cam_left").iterdir())
    outside.write_bytes(imgs[3].read_bytes())
    imgs[3].unlink()
    imgs[3].symlink_to(outside)
    res = convert([tmp_path / "ZJH-VO"], tmp_path / "out", OPT)
    assert res[0].status == "failed" and "outside" in res[0].error and "link" in res[0].error


def test_drafts_of_another_host_are_left_alone(root):
    from zjhvo.layout import host_id
    from zjhvo.layout.draft import remove_stale as _remove_stale

    other = root / ".tmp-seq-otherhost-999999-abcdef"  # no such pid here: it runs elsewhere
    other.mkdir()
    _remove_stale(other)  # the host decides first: another host's processes are not visible
    assert other.exists()
    mine = root / f".tmp-seq-{host_id()}-999999-abcdef"
    mine.mkdir()
    _remove_stale(mine)
    assert not mine.exists()


def test_a_changed_source_with_the_same_size_and_mtime_is_converted_again(tmp_path, make_recording):
    import os

    truth = make_recording("ros1", duration_s=1.0)
    convert([truth.path], tmp_path / "out", OPT)
    st = truth.path.stat()
    data = bytearray(truth.path.read_bytes())
    data[-10] ^= 0xFF  # same size
    truth.path.write_bytes(bytes(data))
    os.utime(truth.path, ns=(st.st_atime_ns, st.st_mtime_ns))  # same mtime
    res = convert([truth.path], tmp_path / "out", OPT)
    assert res[0].status != "skipped"


def test_stored_images_decode_only_as_jpeg(root):
    import cv2
    import numpy as np

    from zjhvo import Root

    seq = next(p for p in root.iterdir() if p.is_dir())
    ok, webp = cv2.imencode(".webp", np.zeros((60, 96, 3), np.uint8))
    assert ok
    from conftest import overwrite_image

    overwrite_image(seq, "cam_left", 0, webp.tobytes())
    s = Root(root)[seq.name]
    with pytest.raises(LayoutError, match="not a JPEG"):
        s.image("cam_left", 0)
    assert any("not a JPEG" in str(f) for f in validate(root, decode=True))


@pytest.mark.parametrize(
    "text,key",
    [
        ("cameras: 5\n", "cameras"),
        ("cam_front_left: {K: [1, 2]}\n", "K"),
        ("cam_front_left: {K: [[a, b, c], [1, 2, 3], [0, 0, 1]]}\n", "K"),
        ("cam_front_left: [1, 2, 3]\n", "cam_front_left"),
        ("- just\n- a list\n", "mapping"),
        (
            "cam_front_left: {K: [[1, 0, 1], [0, 1, 1], [0, 0, 1]], T_ego_cam: [[1, 0, 0, 0], [0, 1, 0, 0], "
            "[0, 0, 1, 0], [0, 0, 0, 1]], width: big, height: 2}\n",
            "width",
        ),
    ],
)
def test_malformed_calibration_is_a_calibration_error_naming_file_and_key(tmp_path, text, key):
    from zjhvo.calibration import read_release_calibration
    from zjhvo.errors import CalibrationError

    p = tmp_path / "calibration.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError) as e:
        read_release_calibration(p, ("cam_front_left", "cam_front_right", "cam_left", "cam_right"))
    assert "calibration.yaml" in str(e.value) and key in str(e.value)


def test_one_bad_recording_never_stops_the_others(tmp_path, make_recording, monkeypatch):
    import zjhvo.conversion.convert as cv

    good = make_recording("ros1", duration_s=1.0, stem="good")
    bad = make_recording("ros1", duration_s=1.0, stem="bad")
    real = cv._stream

    def flaky(source, job, *a, **kw):
        if "bad" in job.name:
            raise ValueError("a parser deep inside choked")  # not a ZjhvoError: unexpected
        return real(source, job, *a, **kw)

    monkeypatch.setattr(cv, "_stream", flaky)
    res = convert([bad.path, good.path], tmp_path / "out", OPT)
    assert [r.status for r in res] == ["failed", "converted"]
    assert (
        "bad_ros1.bag" in res[0].error and "ValueError" in res[0].error and "choked" in res[0].error
    )
    assert validate(tmp_path / "out") == []


# ---------------------------------------------------------------- YAML aliases
LAUGHS = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{chr(98 + k)}: &{chr(98 + k)} [{','.join(['*' + chr(97 + k)] * 9)}]\n" for k in range(8)
)  # 9^9 = 387 million leaves from 700 bytes

_READERS = """
import sys, json
from pathlib import Path
from zjhvo.errors import ZjhvoError
from zjhvo.calibration import RigCalibration, read_release_calibration
from zjhvo.profiles import load_profile
from zjhvo.pairs.splits import load_split
from zjhvo.validation import validate
seq, bomb = Path(sys.argv[1]), Path(sys.argv[2])
out = {}
for name, call in [
    ("calibration", lambda: RigCalibration.load(seq / "calibration.yaml")),
    ("release", lambda: read_release_calibration(bomb, ("cam_left",))),
    ("profile", lambda: load_profile(bomb)),
    ("split", lambda: load_split(bomb)),
]:
    try:
        call()
        out[name] = "accepted"
    except ZjhvoError as err:
        out[name] = str(err)
out["validate"] = [str(f) for f in validate(seq.parent)]
# VmHWM: this image's own peak (ru_maxrss carries the pytest worker's across fork + exec)
hwm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:"))
out["maxrss_mib"] = hwm / 1024
print(json.dumps(out))
"""


def test_yaml_aliases_are_refused_by_every_reader_before_they_expand(root, tmp_path):
    import json

    seq = root / json.loads((root / "zjhvo.json").read_text())["sequences"][0]
    (seq / "calibration.yaml").write_text(LAUGHS + (seq / "calibration.yaml").read_text())
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(LAUGHS)
    run = subprocess.run(
        [sys.executable, "-c", _READERS, str(seq), str(bomb)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    for name in ("calibration", "release", "profile", "split"):
        assert "alias *a" in out[name] and "line 2" in out[name], (name, out[name])
    assert "calibration.yaml" in out["calibration"] and "bomb.yaml" in out["profile"]
    assert any("calibration.yaml" in f and "alias" in f for f in out["validate"])
    assert out["maxrss_mib"] < 1024


def test_yaml_documents_read_as_before_without_aliases(root):
    """The fast loader builds the same values as PyYAML's safe_load (floats, ints, nulls,
    booleans, nested lists) for a calibration and for every shipped profile."""
    import yaml

    from zjhvo.resources import data_dir
    from zjhvo.yamlio import safe_load

    texts = [p.read_text() for p in sorted(data_dir("converters").glob("*.yaml"))]
    texts += [p.read_text() for p in root.glob("*/calibration.yaml")]
    texts.append("a: [1, 1.5e-3, .inf, null, true, '007', 2026-12-18]\nb: {c: [[0.1, -2]]}\n")
    for text in texts:
        assert safe_load(text) == yaml.safe_load(text)


def test_yaml_python_tags_are_refused_and_nothing_runs(tmp_path):
    """A profile or split carrying ``!!python/object/apply`` is an error; the call never runs."""
    from zjhvo.errors import ZjhvoError
    from zjhvo.pairs.splits import load_split
    from zjhvo.profiles import load_profile

    marker = tmp_path / "ran"
    bad = tmp_path / "evil.yaml"
    bad.write_text(f'train: !!python/object/apply:os.system ["touch {marker}"]\n')
    for load in (load_profile, load_split):
        with pytest.raises(ZjhvoError, match="evil.yaml"):
            load(bad)
    assert not marker.exists()


def test_hashing_refuses_a_fifo_instead_of_waiting_on_it(tmp_path):
    """The last guard under every reader's own check: sha256_file never blocks on a FIFO."""
    os.mkfifo(tmp_path / "pipe")
    code = (
        "import sys; from pathlib import Path; from zjhvo.layout.checksums import sha256_file\n"
        "try:\n    sha256_file(Path(sys.argv[1]))\nexcept OSError as err:\n    print(err)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "pipe")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert "a FIFO (named pipe), not a regular file" in out.stdout, out
