"""Crafted ``images.h5`` stores (schema 2 and schema 1), each a small valid root with one camera's
store made hostile through HDF5 itself: a filter pipeline (a gzip chunk that inflates to 2 GiB,
a filter that needs a plugin, a damaged deflate stream, a fletcher32 mismatch, shuffle,
scale-offset), chunk shapes zjhvo never writes (4-byte chunks, one 2 GiB chunk) and camera
attributes of the wrong type. ``zjhvo info`` must end with exit 2, ``zjhvo validate`` (with and
without ``--decode``) with a finding (exit 1) naming ``images.h5`` and the dataset or attribute,
``Root(root)[seq].encoded(cam, k)`` with a ``ZjhvoError``, and ``zjhvo migrate`` of a schema-1
root with an error before anything is written: each within seconds, under 1 GiB, never "ok",
never exit 3, never a look for an HDF5 plugin.

Each case runs in its own forked process (``forkcases``): its peak memory and time are its own,
and a case still running after ``LIMIT_S`` is killed and reported as a hang.

A plugin search is caught by a FIFO: while the cases run, ``HDF5_PLUGIN_PATH`` names a folder
holding only a FIFO called ``libcanary.so``. HDF5 looks for a filter it does not know by opening
every ``lib*.so`` of that folder (``dlopen``); opening a FIFO with no writer blocks, so a case
that makes HDF5 search hangs and is killed (reported as a crash). Checked by hand with
``strace -e trace=openat``: before the fix, reading a dataset with filter 32015 opens
``<plugin path>/libcanary.so`` and blocks there.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import zlib
from collections.abc import Callable
from pathlib import Path

import forkcases
import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import converted_recording

import zjhvo.migration  # noqa: F401 - loaded once, before the cases fork
import zjhvo.validation  # noqa: F401
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.layout.root import Root
from zjhvo.migration import migrate

SEQ = "rec"  # the schema-2 root's sequence (30 frames, four 96x64 cameras)
V1 = Path(__file__).parent / "data" / "v1_root"
V1_SEQ = "rec_a"  # the schema-1 root's damaged sequence (16 frames)
CAM = "cam_left"
LIMIT_S = 20
GIB = forkcases.GIB
BOMB_BYTES = 1 << 31  # what one crafted gzip chunk inflates to (2 MB on disk)


# ------------------------------------------------------------------- checks (in a forked child)
def _cli(*args: str) -> dict:
    res = CliRunner().invoke(main, list(args))
    out = {"exit": res.exit_code, "output": res.output[-3000:]}
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        out["escaped"] = f"{type(res.exception).__name__}: {res.exception}"
    return out


def _digest(root: Path) -> dict[str, str]:
    """Every file under ``root`` (drafts included, not the lock) and its sha256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".zjhvo.lock"
    }


def check(arg: list[str]) -> dict:
    """One entry point on one crafted root: ``[root, entry, sequence]``."""
    root, entry, seq = arg
    if entry == "validate":
        return _cli("validate", root)
    if entry == "decode":
        return _cli("validate", "--decode", "--jobs", "1", root)
    if entry == "info":
        return _cli("info", root)
    if entry == "api":  # what a loader does: every camera's last image
        try:
            s = Root(root)[seq]
            for c in s.cameras:
                s.encoded(c, len(s) - 1)
            return {"api": "ok"}
        except ZjhvoError as err:
            return {"api": f"{type(err).__name__}: {err}"}
    assert entry == "migrate"
    before = _digest(Path(root))
    try:
        migrate(root)
        api = "ok"
    except ZjhvoError as err:
        api = f"{type(err).__name__}: {err}"
    out = _cli("migrate", root)
    return {**out, "api": api, "unchanged": _digest(Path(root)) == before}


# ----------------------------------------------------------------------------- crafted stores
def deflate_bomb(prefix: bytes, total: int) -> bytes:
    """A zlib stream (HDF5's deflate filter) of ``prefix`` then zeros, ``total`` bytes in all,
    in about ``total / 1000`` bytes: one compressed MiB of zeros after a full flush repeats
    byte for byte, and the Adler-32 of the zeros is computed, not summed."""
    co = zlib.compressobj(9)
    out = [co.compress(prefix) + co.flush(zlib.Z_FULL_FLUSH)]
    piece = 1 << 20
    n, tail = divmod(total - len(prefix), piece)
    out.append((co.compress(bytes(piece)) + co.flush(zlib.Z_FULL_FLUSH)) * n)
    if tail:
        out.append(co.compress(bytes(tail)) + co.flush(zlib.Z_FULL_FLUSH))
    a0 = zlib.adler32(prefix)
    a, b = a0 & 0xFFFF, a0 >> 16
    b = (b + (total - len(prefix)) * a) % 65521  # zeros add a to b once each
    out.append(b"\x03\x00" + ((b << 16) | a).to_bytes(4, "big"))  # the last, empty block
    return b"".join(out)


def _swap(h: h5py.File, name: str, make: Callable[[h5py.Group, str, np.ndarray], None]) -> None:
    """Dataset ``name`` rewritten by ``make(group, leaf, values)``, its attributes kept."""
    old = h[name]
    values, attrs = old[()], dict(old.attrs)
    group, leaf = h[name.rsplit("/", 1)[0]], name.rsplit("/", 1)[1]
    del h[name]
    make(group, leaf, values)
    group[leaf].attrs.update(attrs)


def gzip_bomb(name: str) -> Callable[[h5py.File], None]:
    """``name`` stored as one gzip chunk of ``BOMB_BYTES``: its own stored values first (a vlen
    dataset's element records, which point into the file's global heap), then zeros."""

    def edit(h: h5py.File) -> None:
        old = h[name]
        vlen = old.dtype == object
        raw = old.id.read_direct_chunk((0,))[1] if vlen else old[()].tobytes()
        item = 16 if vlen else old.dtype.itemsize  # a vlen element record: 16 bytes
        shape, dtype, attrs = old.shape, old.dtype, dict(old.attrs)
        group, leaf = h[name.rsplit("/", 1)[0]], name.rsplit("/", 1)[1]
        del h[name]  # (the heap objects stay in the file)
        new = group.create_dataset(leaf, shape=shape, maxshape=(None,), dtype=dtype,
                                   chunks=(BOMB_BYTES // item,), compression="gzip")  # fmt: skip
        new.id.write_direct_chunk((0,), deflate_bomb(raw, BOMB_BYTES), filter_mask=0)
        new.attrs.update(attrs)

    return edit


def rechunk(name: str, chunk: int) -> Callable[[h5py.File], None]:
    def edit(h: h5py.File) -> None:
        _swap(
            h,
            name,
            lambda g, leaf, v: g.create_dataset(leaf, data=v, maxshape=(None,), chunks=(chunk,)),
        )

    return edit


def plugin_filter(name: str, filter_id: int) -> Callable[[h5py.File], None]:
    """``name`` behind filter ``filter_id`` (a registered id, not built into HDF5: reading it
    needs a plugin), its values written as the chunk unchanged."""

    def edit(h: h5py.File) -> None:
        def make(g: h5py.Group, leaf: str, v: np.ndarray) -> None:
            dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            dcpl.set_chunk((max(1, v.shape[0]),))
            dcpl.set_filter(filter_id, h5py.h5z.FLAG_OPTIONAL, (3,))
            space = h5py.h5s.create_simple(v.shape, (h5py.h5s.UNLIMITED,))
            tid = h5py.h5t.py_create(v.dtype, logical=True)
            ds = h5py.h5d.create(g.id, leaf.encode(), tid, space, dcpl=dcpl)
            ds.write_direct_chunk((0,), v.tobytes(), filter_mask=0)

        _swap(h, name, make)

    return edit


def one_filtered_chunk(name: str, patch: Callable[[bytes], bytes], **kw) -> Callable:
    """``name`` as one chunk through the filters ``kw`` (h5py's), its stored bytes patched."""

    def edit(h: h5py.File) -> None:
        def make(g: h5py.Group, leaf: str, v: np.ndarray) -> None:
            ds = g.create_dataset(leaf, data=v, maxshape=(None,), chunks=(v.shape[0],), **kw)
            mask, stored = ds.id.read_direct_chunk((0,))
            ds.id.write_direct_chunk((0,), patch(stored), filter_mask=mask)

        _swap(h, name, make)

    return edit


def _flip_middle(b: bytes) -> bytes:
    k = len(b) // 2
    return b[:k] + bytes(x ^ 0x5A for x in b[k : k + 64]) + b[k + 64 :]


def _wrong_checksum(b: bytes) -> bytes:
    return b[:-4] + bytes(x ^ 0xFF for x in b[-4:])


def short_huge_chunk(name: str) -> Callable[[h5py.File], None]:
    """``name`` declared in one unfiltered 2 GiB chunk, of which only its own bytes are stored."""

    def edit(h: h5py.File) -> None:
        def make(g: h5py.Group, leaf: str, v: np.ndarray) -> None:
            ds = g.create_dataset(leaf, shape=v.shape, maxshape=(None,), dtype=v.dtype,
                                  chunks=(BOMB_BYTES // v.dtype.itemsize,))  # fmt: skip
            ds.id.write_direct_chunk((0,), v.tobytes(), filter_mask=0)

        _swap(h, name, make)

    return edit


def attr(
    key: str, value: object, cam: str = CAM, zjhvo: bool = True
) -> Callable[[h5py.File], None]:
    def edit(h: h5py.File) -> None:
        if zjhvo:  # info prints the quality of images zjhvo encoded
            h[cam].attrs["encoded_by"] = "zjhvo"
        h[cam].attrs[key] = value

    return edit


def every_camera(make: Callable[[str], Callable[[h5py.File], None]]) -> Callable[[h5py.File], None]:
    def edit(h: h5py.File) -> None:
        for c in json.loads(h.attrs["cameras"]):
            make(c)(h)

    return edit


# name: (edit of the store, the text every message carries); "v1-" cases damage the schema-1
# root's rec_a and run validate, validate --decode and migrate
FILTERS = "is stored through HDF5 filters"
CASES: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "bytes-gzip-bomb": (gzip_bomb(f"{CAM}/bytes"), f"/{CAM}/bytes {FILTERS} (deflate)"),
    "offsets-gzip-bomb": (gzip_bomb(f"{CAM}/offsets"), f"/{CAM}/offsets {FILTERS} (deflate)"),
    "t_ns-gzip-bomb": (gzip_bomb(f"{CAM}/t_ns"), f"/{CAM}/t_ns {FILTERS} (deflate)"),
    "bytes-4-byte-chunks": (
        every_camera(lambda c: rechunk(f"{c}/bytes", 4)),
        "/cam_front_left/bytes is chunked by 4 elements",
    ),
    "bytes-one-short-2-GiB-chunk": (
        short_huge_chunk(f"{CAM}/bytes"),
        f"/{CAM}/bytes is chunked by {BOMB_BYTES} elements",
    ),
    "bytes-plugin-filter-zstd": (
        plugin_filter(f"{CAM}/bytes", 32015),
        f"/{CAM}/bytes {FILTERS} (filter 32015)",
    ),
    "offsets-plugin-filter-blosc": (
        plugin_filter(f"{CAM}/offsets", 32001),
        f"/{CAM}/offsets {FILTERS} (filter 32001)",
    ),
    "bytes-damaged-deflate": (
        one_filtered_chunk(f"{CAM}/bytes", _flip_middle, compression="gzip"),
        f"/{CAM}/bytes {FILTERS} (deflate)",
    ),
    "bytes-fletcher32-mismatch": (
        one_filtered_chunk(f"{CAM}/bytes", _wrong_checksum, fletcher32=True),
        f"/{CAM}/bytes {FILTERS} (fletcher32)",
    ),
    "t_ns-shuffle-and-fletcher32-mismatch": (
        one_filtered_chunk(f"{CAM}/t_ns", _wrong_checksum, shuffle=True, fletcher32=True),
        f"/{CAM}/t_ns {FILTERS} (shuffle, fletcher32)",
    ),
    "offsets-scaleoffset": (
        one_filtered_chunk(f"{CAM}/offsets", lambda b: b, scaleoffset=0),
        f"/{CAM}/offsets {FILTERS} (scaleoffset)",
    ),
    "quality-string": (attr("quality", "high"), "camera cam_left: attribute quality is 'high'"),
    "quality-nan": (attr("quality", np.nan), "camera cam_left: attribute quality is nan"),
    "quality-array": (
        attr("quality", [95, 95]),
        "camera cam_left: attribute quality is an array of 2 int64",
    ),
    "quality-bool": (attr("quality", True), "camera cam_left: attribute quality is True"),
    "codec-int": (attr("codec", 7, zjhvo=False), "camera cam_left: attribute codec is 7"),
    "codec-not-utf8": (
        attr("codec", np.bytes_(b"jp\xffg"), zjhvo=False),
        "camera cam_left: attribute codec is not UTF-8",
    ),
    "encoded_by-array": (
        attr("encoded_by", ["zjhvo", "source"], zjhvo=False),
        "camera cam_left: attribute encoded_by is an array of 2",
    ),
    "raw_encoding-64-KB-array": (
        attr("raw_encoding", np.zeros(8000)),
        "camera cam_left: attribute raw_encoding is an array of 8000 float64",
    ),
    "v1-jpeg-gzip-bomb": (gzip_bomb(f"{CAM}/jpeg"), f"/{CAM}/jpeg {FILTERS} (deflate)"),
    "v1-t_ns-gzip-bomb": (gzip_bomb(f"{CAM}/t_ns"), f"/{CAM}/t_ns {FILTERS} (deflate)"),
    "v1-t_ns-plugin-filter-zstd": (
        plugin_filter(f"{CAM}/t_ns", 32015),
        f"/{CAM}/t_ns {FILTERS} (filter 32015)",
    ),
    "v1-t_ns-fletcher32-mismatch": (
        one_filtered_chunk(f"{CAM}/t_ns", _wrong_checksum, fletcher32=True),
        f"/{CAM}/t_ns {FILTERS} (fletcher32)",
    ),
    "v1-t_ns-one-short-2-GiB-chunk": (
        short_huge_chunk(f"{CAM}/t_ns"),
        f"/{CAM}/t_ns is chunked by {BOMB_BYTES // 8} elements",
    ),
    "v1-quality-string": (attr("quality", "high"), "camera cam_left: attribute quality is 'high'"),
}
#: the entry points each case runs: the attributes are not image data (no --decode run)
V2_STORE = ("validate", "decode", "info", "api")
V2_ATTRS = ("validate", "info", "api")
V1_ENTRIES = ("validate", "decode", "migrate")


def _entries(name: str) -> tuple[str, ...]:
    if name.startswith("v1-"):
        return V1_ENTRIES
    return V2_ATTRS if ": attribute " in CASES[name][1] else V2_STORE


def _resum(seq: Path) -> None:
    """checksums.sha256 rewritten for images.h5: the damage's own finding, not a mismatch."""
    lines = []
    for line in (seq / "checksums.sha256").read_text().splitlines():
        digest, _, name = line.partition("  ")
        if name == "images.h5":
            digest = hashlib.sha256((seq / name).read_bytes()).hexdigest()
        lines.append(f"{digest}  {name}")
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    base = tmp_path_factory.mktemp("h5")
    valid = converted_recording(
        base / f"{SEQ}.mcap", base / "valid", duration_s=2.0, width=96, height=64
    )
    runs: dict[str, list[str]] = {}
    for name, (edit, _) in CASES.items():
        v1 = name.startswith("v1-")
        root, seq = base / name, V1_SEQ if v1 else SEQ
        shutil.copytree(V1 if v1 else valid, root)
        with h5py.File(root / seq / "images.h5", "a") as h:
            edit(h)
        assert (root / seq / "images.h5").stat().st_size < 8 << 20  # small on disk
        _resum(root / seq)
        for entry in _entries(name):
            runs[f"{name}:{entry}"] = [str(root), entry, seq]
    plugins = base / "plugins"  # a plugin search opens this FIFO and hangs (see the top)
    plugins.mkdir()
    os.mkfifo(plugins / "libcanary.so")
    old = os.environ.get("HDF5_PLUGIN_PATH")
    os.environ["HDF5_PLUGIN_PATH"] = str(plugins)
    try:
        return forkcases.run_cases(runs, "test_untrusted_h5:check", LIMIT_S)
    finally:
        if old is None:
            del os.environ["HDF5_PLUGIN_PATH"]
        else:
            os.environ["HDF5_PLUGIN_PATH"] = old


@pytest.mark.parametrize("name, entry", [(n, e) for n in CASES for e in _entries(n)], ids=str)
def test_a_crafted_store_is_refused_within_bounds(name, entry, outcomes):
    out = outcomes[f"{name}:{entry}"]
    text = CASES[name][1]
    seq = V1_SEQ if name.startswith("v1-") else SEQ
    assert "crash" not in out and "escaped" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    if entry == "api":
        assert out["api"].startswith("LayoutError: ") and text in out["api"], out
        assert f"{seq}/images.h5" in out["api"], out
        return
    want = {"validate": 1, "decode": 1, "info": 2, "migrate": (1, 2)}[entry]
    assert out["exit"] in (want if isinstance(want, tuple) else (want,)), out
    assert f"{seq}/images.h5" in out["output"] and text in out["output"], out
    if entry == "migrate":
        assert out["api"] != "ok" and text in out["api"], out
        assert out["unchanged"], out  # refused before anything was written
