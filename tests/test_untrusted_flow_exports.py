"""Crafted ``render-flow`` exports (a few KB to 1.3 MB each, made from one real export of each
form: one file, and a ``--ray`` master over its part files): ``open_flow_export`` and the
reading of every pair must end within seconds, under 1 GiB, in a ``LayoutError`` naming the
export file and the dataset (never a hang, a traceback, silent NaN/False or data read from
outside the export).

Each case runs in its own forked process (``forkcases``): its peak memory and time are its own,
and a case still running after ``LIMIT_S`` is killed and reported as a hang. Files outside the
export are canaries: FIFOs where opening one would block (a hang, so a case that opens it fails
on its time), and regular files that a traced subprocess (``strace``) must never open.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import forkcases
import h5py
import numpy as np
import pytest
from conftest import converted_recording

import zjhvo.flow.export  # noqa: F401 - loaded once, before the cases fork
from zjhvo.errors import LayoutError, OutputError, ZjhvoError
from zjhvo.flow.export import (
    MAX_EXPORT_PAIRS,
    MAX_EXPORT_SIDE,
    FlowExportOptions,
    check_export_size,
    open_flow_export,
    render_flow,
)
from zjhvo.flow.grid import BevGrid

LIMIT_S = 20
GIB = forkcases.GIB
PAIRS, SHARD = 7, 3  # the template exports: 7 pairs, the parts of 3, 3 and 1 of them
GRID = BevGrid(16, 0.5)


# the check each case runs in its own forked process (forkcases.run_cases)
def check_export(path: str) -> dict:
    """What a user's loader does: open the export and read every pair and its ids."""
    try:
        with open_flow_export(path) as e:
            for k in range(len(e)):
                e[k]  # noqa: B018
            return {"api": "ok", "sequence": e.sequence[:2], "pairs": len(e)}
    except ZjhvoError as err:
        return {"api": f"{type(err).__name__}: {err}", "path": err.path}


# ------------------------------------------------------------------------------ the templates
@contextlib.contextmanager
def _ray_in_process() -> Iterator[None]:
    """``render-flow --ray`` with its tasks run here, one after the other: the real part
    naming, part files and master, without a cluster."""

    def each(ray, fn, args, num_cpus=1):
        for k, a in enumerate(args):
            yield k, fn(*a), None, None

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("zjhvo.cluster.import_ray", lambda: None)
        mp.setattr("zjhvo.cluster.session", contextlib.contextmanager(lambda address: (yield)))
        mp.setattr("zjhvo.cluster.each", each)
        yield


def zeros_stream(blocks: int, block: int = 1 << 24) -> bytes:
    """A zlib stream of ``blocks x block`` zero bytes in about ``blocks x 16`` KB, made in
    milliseconds: one fully flushed deflate block repeated (each starts afresh), the empty last
    block, and the Adler-32 of n zeros, ``(n mod 65521) << 16 | 1``."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    x = c.compress(bytes(block)) + c.flush(zlib.Z_FULL_FLUSH)
    n = blocks * block
    return b"\x78\xda" + x * blocks + b"\x03\x00" + struct.pack(">I", ((n % 65521) << 16) | 1)


BOMB = 80  # blocks of 16 MiB: 1.25 GiB of zeros in a 1.3 MB stream


# ------------------------------------------------------------------------------------ damages
# A damage gets the case's export folder (``flow.h5`` and, for the parts form, its parts folder)
# and ``outside``, a folder beside it holding canaries: ``outside/part-0000K.h5`` (regular copies
# of the real parts), ``outside/parts/`` (a copy of the parts folder), ``outside/secret.txt``
# and ``outside/fifo.h5`` (a FIFO). It returns the paths that must never be opened beyond the
# ``outside`` folder itself (the links it planted).
Damage = Callable[[Path, Path], list[Path]]


def _parts_dir(export: Path) -> Path:
    (d,) = export.glob(".flow.h5.parts-*")
    return d


def _remap(master: Path, source: Callable[[int, str], str], cover: int | None = None) -> None:
    """Rewrite the virtual ``flow`` and ``valid`` of ``master``: source k's file named
    ``source(k, name)``; ``cover``: map only the first that many pairs."""
    with h5py.File(master, "a") as h:
        for name in ("flow", "valid"):
            ds = h[name]
            shape, dtype = ds.shape, ds.dtype
            maps = ds.virtual_sources()
            del h[name]
            lay = h5py.VirtualLayout(shape=shape, dtype=dtype)
            for k, m in enumerate(maps):
                lo, hi = m.vspace.get_select_bounds()
                a, b = lo[0], hi[0] + 1
                if cover is not None:
                    b = min(b, cover)
                if a >= b:
                    continue
                src = h5py.VirtualSource(
                    source(k, m.file_name), m.dset_name, shape=(b - a, *shape[1:])
                )
                lay[a:b] = src
            h.create_virtual_dataset(name, lay, fillvalue=np.nan if name == "flow" else False)


def _source(kind: str) -> Damage:
    """Part 0 of the parts export mapped to a file outside: by absolute path, by ``../``,
    through the parts folder and back out, or to the FIFO canary."""

    def damage(export: Path, outside: Path) -> list[Path]:
        name = {
            "absolute": str(outside / "part-00000.h5"),
            "parent": "../outside/part-00000.h5",
            "through-folder": f"{_parts_dir(export).name}/../../outside/part-00000.h5",
            "fifo": str(outside / "fifo.h5"),
        }[kind]
        _remap(export / "flow.h5", lambda k, f: name if k == 0 else f)
        return []

    return damage


def _printf_source(export: Path, outside: Path) -> list[Path]:
    """``flow`` as an unlimited virtual dataset over ``outside/part-%b.h5`` (HDF5 opens such
    sources as soon as the dataset's shape is asked for)."""
    U = h5py.h5s.UNLIMITED
    with h5py.File(export / "flow.h5", "a") as h:
        del h["flow"]
        tail = (2, GRID.size, GRID.size)
        vspace = h5py.h5s.create_simple((0, *tail), (U, *tail))
        vspace.select_hyperslab((0, 0, 0, 0), (U, 1, 1, 1), (SHARD, 1, 1, 1), (SHARD, *tail))
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        src = h5py.h5s.create_simple((SHARD, *tail))
        dcpl.set_virtual(vspace, str(outside / "part-%b.h5").encode(), b"flow", src)
        space = h5py.h5s.create_simple((0, *tail), (U, *tail))
        h5py.h5d.create(h.id, b"flow", h5py.h5t.IEEE_F32LE, space, dcpl=dcpl)
    for k in range(3):  # the names %b stands for
        os.link(outside / f"part-{k:05d}.h5", outside / f"part-{k}.h5")
    return []


def _part_symlink(export: Path, outside: Path) -> list[Path]:
    p = _parts_dir(export) / "part-00001.h5"
    p.unlink()
    p.symlink_to(outside / "part-00001.h5")
    return [p]


def _parts_folder_symlink(export: Path, outside: Path) -> list[Path]:
    d = _parts_dir(export)
    shutil.rmtree(d)
    d.symlink_to(outside / "parts")
    return [d]


def _part_fifo(export: Path, outside: Path) -> list[Path]:
    p = _parts_dir(export) / "part-00001.h5"
    p.unlink()
    os.mkfifo(p)
    return []


def _part_file(write: Callable[[Path], None]) -> Damage:
    def damage(export: Path, outside: Path) -> list[Path]:
        p = _parts_dir(export) / "part-00001.h5"
        p.unlink()
        write(p)
        return []

    return damage


def _empty_h5(p: Path) -> None:
    h5py.File(p, "w").close()


def _text(p: Path) -> None:
    p.write_text("not an HDF5 file\n" * 10)


def _part_flow(**kw: object) -> Callable[[Path], None]:
    """Part 1 (3 pairs) with ``flow`` made from ``kw`` and the real ``valid``."""

    def write(p: Path) -> None:
        with h5py.File(p, "w") as h:
            h.create_dataset("flow", **kw)
            h.create_dataset("valid", (3, 16, 16), bool, chunks=(1, 16, 16), compression="gzip")
            h["valid"][:] = True

    return write


def _part_chain(outside: Path) -> Callable[[Path], None]:
    """Part 1 whose ``flow`` is itself a virtual dataset over a file outside."""

    def write(p: Path) -> None:
        with h5py.File(p, "w") as h:
            lay = h5py.VirtualLayout(shape=(3, 2, 16, 16), dtype=np.float32)
            lay[:] = h5py.VirtualSource(
                str(outside / "part-00000.h5"), "flow", shape=(3, 2, 16, 16)
            )
            h.create_virtual_dataset("flow", lay)
            h.create_dataset("valid", (3, 16, 16), bool, chunks=(1, 16, 16), compression="gzip")
            h["valid"][:] = True

    return write


def _part_damage(edit: Callable[[h5py.File, Path], None]) -> Damage:
    def damage(export: Path, outside: Path) -> list[Path]:
        with h5py.File(_parts_dir(export) / "part-00001.h5", "a") as h:
            edit(h, outside)
        return []

    return damage


def _master(edit: Callable[[h5py.File, Path], None]) -> Damage:
    def damage(export: Path, outside: Path) -> list[Path]:
        with h5py.File(export / "flow.h5", "a") as h:
            edit(h, outside)
        return []

    return damage


def _replace(h: h5py.File, name: str, **kw: object) -> None:
    del h[name]
    h.create_dataset(name, **kw)


def _flow_like(h: h5py.File, **kw: object) -> None:
    """``flow`` recreated from its values with other storage (``kw``)."""
    data = h["flow"][:]
    _replace(h, "flow", data=data.astype(kw.pop("dtype", np.float32)), **kw)


def _chunk_bomb(name: str, chunks: tuple[int, ...] | None = None, cut: int | None = None):
    """``name`` (``flow`` or ``valid``): pair 0's chunk replaced by a 1.3 MB stream of 1.25 GiB
    of zeros (``cut``: its first ``cut`` bytes); ``chunks``: first re-chunked so."""

    def edit(h: h5py.File, outside: Path) -> None:
        if chunks is not None:
            data = h[name][:]
            opts = {"shuffle": True} if name == "flow" else {}
            _replace(h, name, data=data, chunks=chunks, compression="gzip", **opts)
        z = zeros_stream(BOMB)
        h[name].id.write_direct_chunk((0,) * h[name].ndim, z[:cut] if cut else z)

    return edit


def _ids_bomb(h: h5py.File, outside: Path) -> None:
    """``i`` as one gzip chunk of 1.25 GiB (1.3 MB in the file)."""
    n = (BOMB << 24) // 4
    del h["i"]
    ds = h.create_dataset("i", (n,), np.int32, chunks=(n,), compression="gzip")
    ds.id.write_direct_chunk((0,), zeros_stream(BOMB))


def _external(name: str) -> Callable[[h5py.File, Path], None]:
    """``name`` backed by ``outside/secret.txt`` (raw external storage)."""

    def edit(h: h5py.File, outside: Path) -> None:
        secret = outside / "secret.txt"
        n = len(h[name])
        dtype = "S16" if name == "sequence" else np.int32
        del h[name]
        h.create_dataset(name, (n,), dtype, external=[(str(secret), 0, secret.stat().st_size)])

    return edit


def _ext_link(name: str) -> Callable[[h5py.File, Path], None]:
    def edit(h: h5py.File, outside: Path) -> None:
        del h[name]
        h[name] = h5py.ExternalLink(str(outside / "fifo.h5"), name)

    return edit


def _soft_link(h: h5py.File, outside: Path) -> None:
    del h["valid"]
    h["valid"] = h5py.SoftLink("/flow")


def _plugin_filter(h: h5py.File, outside: Path) -> None:
    """``flow`` through filter 32015 (zstd), which this HDF5 lacks, its chunks written as if
    filtered: to read them HDF5 would look for a plugin to load (in its plugin folder)."""
    data = h["flow"][:]
    del h["flow"]
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_chunk((1, 2, 16, 16))
    dcpl.set_filter(32015, h5py.h5z.FLAG_OPTIONAL, (3,))
    space = h5py.h5s.create_simple(data.shape)
    h5py.h5d.create(h.id, b"flow", h5py.h5t.IEEE_F32LE, space, dcpl=dcpl)
    for k in range(PAIRS):
        h["flow"].id.write_direct_chunk((k, 0, 0, 0), data[k].tobytes(), filter_mask=0)


def _unwritten(h: h5py.File, outside: Path) -> None:
    _replace(
        h,
        "flow",
        shape=(PAIRS, 2, 16, 16),
        dtype=np.float32,
        chunks=(1, 2, 16, 16),
        compression="gzip",
        shuffle=True,
    )


def _attr(name: str, value: object) -> Callable[[h5py.File, Path], None]:
    def edit(h: h5py.File, outside: Path) -> None:
        h.attrs[name] = value

    return edit


def _sequence(values: list[str]) -> Callable[[h5py.File, Path], None]:
    def edit(h: h5py.File, outside: Path) -> None:
        _replace(h, "sequence", data=np.array(values, dtype=h5py.string_dtype()))

    return edit


def _huge_grid(h: h5py.File, outside: Path) -> None:
    """A 65,536-cell grid: one pair's flow would be 32 GiB (its single chunk: a few KB)."""
    n = 1 << 16
    h.attrs["size"] = n
    h.attrs["region_u0_v0_w_h"] = [0, 0, n, n]
    del h["flow"], h["valid"]
    h.create_dataset(
        "flow",
        (PAIRS, 2, n, n),
        np.float32,
        chunks=(1, 2, 256, 256),
        compression="gzip",
        shuffle=True,
    )
    h.create_dataset("valid", (PAIRS, n, n), bool, chunks=(1, 256, 256), compression="gzip")


def _export_fifo(export: Path, outside: Path) -> list[Path]:
    (export / "flow.h5").unlink()
    os.mkfifo(export / "flow.h5")
    return []


def _export_text(export: Path, outside: Path) -> list[Path]:
    (export / "flow.h5").write_text("flow\n")
    return []


def _part_missing(export: Path, outside: Path) -> list[Path]:
    (_parts_dir(export) / "part-00001.h5").unlink()
    return []


def _partial_cover(export: Path, outside: Path) -> list[Path]:
    _remap(export / "flow.h5", lambda k, f: f, cover=PAIRS - 1)
    return []


def _swapped_parts(export: Path, outside: Path) -> list[Path]:
    _remap(export / "flow.h5", lambda k, f: f.replace("00000", "00001") if k == 0 else f)
    return []


# name: (template, damage, text in the message; None: nothing from outside is read, see below)
CASES: dict[str, tuple[str, Damage, str]] = {
    # virtual-dataset sources and parts outside the export
    "source-absolute-path": ("parts", _source("absolute"), "source 0 is '/"),
    "source-parent-path": ("parts", _source("parent"), "source 0 is '../outside/part-00000.h5'"),
    "source-through-parts-folder": ("parts", _source("through-folder"), "/../../outside/"),
    "source-absolute-fifo": ("parts", _source("fifo"), "/outside/fifo.h5', not part-00000.h5"),
    "source-printf-unlimited": ("parts", _printf_source, "/outside/part-%b.h5', not part-00000"),
    "part-symlink": ("parts", _part_symlink, "part-00001.h5 is a symbolic link"),
    "parts-folder-symlink": ("parts", _parts_folder_symlink, "is a symbolic link: parts must lie"),
    "part-fifo": ("parts", _part_fifo, "part-00001.h5 is a FIFO"),
    "part-missing": ("parts", _part_missing, "part-00001.h5 of the export is missing"),
    "parts-cover-6-of-7": ("parts", _partial_cover, "/flow's parts cover 6 of its 7 pairs"),
    "parts-out-of-order": ("parts", _swapped_parts, "part-00001.h5', not part-00000.h5 in the"),
    # what a part holds
    "part-without-datasets": ("parts", _part_file(_empty_h5), "part-00001.h5: has no /flow"),
    "part-is-text": ("parts", _part_file(_text), "part-00001.h5 is no HDF5 file"),
    "part-other-shape": (
        "parts",
        _part_file(
            _part_flow(
                data=np.zeros((3, 2, 8, 8), np.float32),
                chunks=(1, 2, 8, 8),
                compression="gzip",
                shuffle=True,
            )
        ),
        "part-00001.h5: /flow is (3, 2, 8, 8), not (3, 2, 16, 16)",
    ),
    "part-other-dtype": (
        "parts",
        _part_file(
            _part_flow(
                data=np.zeros((3, 2, 16, 16)),
                chunks=(1, 2, 16, 16),
                compression="gzip",
                shuffle=True,
            )
        ),
        "part-00001.h5: /flow is float64, not float32",
    ),
    "part-virtual-chain": (
        "parts",
        lambda e, o: _part_file(_part_chain(o))(e, o),
        "part-00001.h5: /flow is not stored in chunks",
    ),
    "part-external-link-fifo": (
        "parts",
        _part_damage(_ext_link("flow")),
        "part-00001.h5: /flow is an external link",
    ),
    "part-chunk-bomb": (
        "parts",
        _part_damage(_chunk_bomb("flow")),
        "part-00001.h5: /flow: pair 0 is stored in 1305",
    ),
    # the master's own datasets
    "sequence-external-storage": (
        "one",
        _master(_external("sequence")),
        "/sequence keeps its data in an external file",
    ),
    "i-external-storage": ("one", _master(_external("i")), "/i keeps its data in an external file"),
    "flow-external-link-fifo": ("one", _master(_ext_link("flow")), "/flow is an external link"),
    "valid-soft-link": ("one", _master(_soft_link), "/valid is a soft link"),
    "i-one-chunk-of-1.25-GiB": ("one", _master(_ids_bomb), "/i is not stored as render-flow"),
    "flow-chunk-bomb": ("one", _master(_chunk_bomb("flow")), "/flow: pair 0 is stored in 1305"),
    "flow-chunk-bomb-within-size": (
        "one",
        _master(_chunk_bomb("flow", cut=2000)),
        "/flow: pair 0 inflates past the 2048 bytes",
    ),
    "valid-chunk-bomb": (
        "one",
        _master(_chunk_bomb("valid", cut=200)),
        "/valid: pair 0 inflates past the 256 bytes",
    ),
    "flow-one-chunk-for-all-pairs": (
        "one",
        _master(_chunk_bomb("flow", chunks=(PAIRS, 2, 16, 16))),
        "/flow is chunked (7, 2, 16, 16), not one pair a chunk",
    ),
    "flow-fletcher32": (
        "one",
        _master(
            lambda h, o: _flow_like(
                h, chunks=(1, 2, 16, 16), compression="gzip", shuffle=True, fletcher32=True
            )
        ),
        "filtered by shuffle, deflate, fletcher32",
    ),
    "flow-plugin-filter": ("one", _master(_plugin_filter), "filtered by filter 32015"),
    "flow-contiguous": (
        "one",
        _master(lambda h, o: _flow_like(h)),
        "/flow is not stored in chunks",
    ),
    "flow-float64": (
        "one",
        _master(
            lambda h, o: _flow_like(
                h, dtype=np.float64, chunks=(1, 2, 16, 16), compression="gzip", shuffle=True
            )
        ),
        "/flow is float64, not float32",
    ),
    "flow-never-written": (
        "one",
        _master(_unwritten),
        "/flow: 7 of its 7 pairs were never written",
    ),
    "grid-of-65536-cells": ("one", _master(_huge_grid), "more than the 2048 a side"),
    "sequence-12-names-for-7-pairs": (
        "one",
        _master(_sequence(["rec"] * 12)),
        "/sequence is (12,), not one entry for each of the 7",
    ),
    "sequence-control-characters": (
        "one",
        _master(_sequence(["\x1b]0;owned\x07"] * PAIRS)),
        "/sequence holds '\\x1b]0;owned\\x07', not a sequence name",
    ),
    "i-floats": (
        "one",
        _master(lambda h, o: _replace(h, "i", data=np.zeros(PAIRS))),
        "/i is float64, not integers",
    ),
    # attributes
    "attr-size-string": (
        "one",
        _master(_attr("size", "big")),
        "attribute 'size' is object of shape (), not an integer",
    ),
    "attr-resolution-nan": (
        "one",
        _master(_attr("resolution_m", np.nan)),
        "attribute 'resolution_m' is nan, not finite",
    ),
    "attr-origin-string": (
        "one",
        _master(_attr("origin", "centre")),
        "attribute 'origin' is object of shape (), not a number array",
    ),
    "attr-region-box-wrong": (
        "one",
        _master(_attr("region_u0_v0_w_h", [0, 0, 9, 9])),
        "attribute 'region_u0_v0_w_h' is [0, 0, 9, 9], not the full region",
    ),
    "attr-camera-mask-escape": (
        "one",
        _master(_attr("camera_mask", "\x1b[2J")),
        "attribute 'camera_mask' is '\\x1b[2J', not a camera name",
    ),
    "attr-schema-version-99": (
        "one",
        _master(_attr("schema_version", 99)),
        "attribute 'schema_version' is 99",
    ),
    "attr-region-missing": (
        "one",
        _master(lambda h, o: h.attrs.__delitem__("region")),
        "has no attribute 'region'",
    ),
    # the export file itself
    "export-is-a-fifo": ("one", _export_fifo, "a FIFO (named pipe), not a regular file"),
    "export-is-text": ("one", _export_text, "cannot open the flow export"),
}
#: the cases that point into ``outside`` (or plant a link there): traced below with strace
LINKS = [
    "source-absolute-path",
    "source-parent-path",
    "source-through-parts-folder",
    "source-printf-unlimited",
    "part-symlink",
    "parts-folder-symlink",
    "part-virtual-chain",
    "sequence-external-storage",
    "i-external-storage",
    "flow-plugin-filter",  # HDF5's plugin folder is never looked in (PLUGINS below)
]
#: where HDF5 looks for filter plugins (HDF5_PLUGIN_PATH, or its default such as
#: /usr/local/hdf5/lib/plugin)
PLUGINS = re.compile(
    r'"[^"]*/lib/plugin(/[^"]*)?"'
    + (
        "|" + "|".join(f'"{re.escape(p)}' for p in os.environ["HDF5_PLUGIN_PATH"].split(":") if p)
        if os.environ.get("HDF5_PLUGIN_PATH")
        else ""
    )
)


def _outside(base: Path, parts: Path) -> Path:
    out = base / "outside"
    out.mkdir()
    for p in sorted(parts.glob("part-*.h5")):
        shutil.copy(p, out / p.name)
    shutil.copytree(parts, out / "parts")
    (out / "secret.txt").write_bytes(b"ssh-rsa AAAAB3Nz0123456789abcdefSECRET\n" * 4)
    os.mkfifo(out / "fifo.h5")
    return out


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("root")
    return converted_recording(
        base / "rec.mcap", base / "root", pairs=True, duration_s=2.0, width=96, height=64
    )


@pytest.fixture(scope="module")
def templates(root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The real exports render-flow writes: ``one`` (one file), ``parts`` (``--ray``: a master
    over three part files); each its folder's ``flow.h5``."""
    base = tmp_path_factory.mktemp("templates")
    opt = FlowExportOptions(GRID, pairs=PAIRS)
    out = {"one": base / "one" / "flow.h5", "parts": base / "parts" / "flow.h5"}
    render_flow(root, out["one"], opt, progress=False)
    with _ray_in_process():
        res = render_flow(root, out["parts"], opt, progress=False, ray="x", shard_pairs=SHARD)
    assert res["parts"] == 3 and res["pairs"] == PAIRS
    return out


@pytest.fixture(scope="module")
def built(
    templates: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, tuple[Path, Path, list[Path]]]:
    """The crafted exports: ``{case: (export file, outside folder, links planted)}``."""
    base = tmp_path_factory.mktemp("exports")
    out = {}
    for name, (kind, damage, _) in CASES.items():
        case = base / name
        export = Path(shutil.copytree(templates[kind].parent, case / "export", symlinks=True))
        outside = _outside(case, _parts_dir(templates["parts"].parent))
        links = damage(export, outside)
        out[name] = (export / "flow.h5", outside, links)
    return out


@pytest.fixture(scope="module")
def outcomes(built) -> dict[str, dict]:
    return forkcases.run_cases(
        {k: str(built[k][0]) for k in CASES},
        "test_untrusted_flow_exports:check_export",
        LIMIT_S,
    )


@pytest.mark.parametrize("name", list(CASES))
def test_a_crafted_export_is_a_clear_error_within_bounds(name, outcomes, built):
    out = outcomes[name]
    assert "crash" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["api"].startswith("LayoutError: "), out
    assert out["path"] == str(built[name][0]), out  # the error names the export file
    assert CASES[name][2] in out["api"], out
    assert "SECRET" not in out["api"], out


def test_the_templates_read_as_h5py_reads_them(templates):
    """The real exports of both forms, read through ``ExportArray``, equal what h5py reads
    (one file, and the virtual datasets over the parts), whatever the index."""
    keys = [
        0,
        -1,
        slice(None),
        slice(2, 6),
        slice(None, None, 3),
        [6, 0, 3],
        (slice(1, 4), 1),
        (Ellipsis, 3),
        np.array([True, False] * 3 + [True]),
    ]
    for kind in ("one", "parts"):
        path = templates[kind]
        with open_flow_export(path) as e, h5py.File(path) as h:
            assert len(e) == PAIRS and e.flow.shape == h["flow"].shape == (PAIRS, 2, 16, 16)
            assert h["flow"].is_virtual == (kind == "parts")
            every = h["flow"][:], h["valid"][:]
            for key in keys:
                for a, ref in ((e.flow, every[0]), (e.valid, every[1])):
                    got = a[key]
                    assert got.dtype == ref.dtype and np.array_equal(
                        got, ref[key], equal_nan=True
                    ), (kind, key)
            assert np.array_equal(np.asarray(e.valid), every[1]) and every[1].any()
            assert e.sequence == [s.decode() for s in h["sequence"][:]]
            assert np.array_equal(e.i, h["i"][:]) and np.array_equal(e.j, h["j"][:])
            assert e.attrs["region"] == "full" and int(e.attrs["size"]) == 16
            f, v, s, i, j = e[3]
            assert np.array_equal(f, every[0][3]) and (s, i, j) == (e.sequence[3], e.i[3], e.j[3])
            with pytest.raises(IndexError):
                e.flow[PAIRS]


def test_render_flow_refuses_an_export_the_reader_would_refuse(root, templates, tmp_path):
    """A region over ``MAX_EXPORT_SIDE`` cells or more than ``MAX_EXPORT_PAIRS`` pairs: refused
    before any work; ``--ray`` puts more pairs in a part rather than make more than
    ``MAX_EXPORT_PARTS`` parts."""
    big = FlowExportOptions(BevGrid(MAX_EXPORT_SIDE + 2, 0.1), pairs=1)
    with pytest.raises(OutputError, match=f"at most {MAX_EXPORT_SIDE} cells a side"):
        render_flow(root, tmp_path / "f.h5", big, progress=False)
    assert not list(tmp_path.iterdir())
    with pytest.raises(OutputError, match=f"an export holds at most {MAX_EXPORT_PAIRS}"):
        check_export_size(MAX_EXPORT_PAIRS + 1, 16, 16)
    check_export_size(MAX_EXPORT_PAIRS, MAX_EXPORT_SIDE, MAX_EXPORT_SIDE)
    with pytest.MonkeyPatch.context() as mp, _ray_in_process():
        mp.setattr("zjhvo.flow.export.MAX_EXPORT_PARTS", 2)
        res = render_flow(
            root,
            tmp_path / "r" / "flow.h5",
            FlowExportOptions(GRID, pairs=PAIRS),
            progress=False,
            ray="x",
            shard_pairs=1,
        )
        assert res["parts"] == 2
        with open_flow_export(tmp_path / "r" / "flow.h5") as e:
            assert len(e) == PAIRS and e.valid[:].any()
        with pytest.raises(LayoutError, match="/flow maps 3 parts, more than the 2 an export has"):
            open_flow_export(templates["parts"])


def test_a_moved_and_renamed_export_reads_its_own_parts_only(templates, tmp_path, monkeypatch):
    """The parts folder keeps the name render-flow gave it when the master is renamed or the
    folder moved. HDF5 itself would look for the parts in ``HDF5_VDS_PREFIX`` first (and in the
    current folder last): a decoy there is what h5py reads, never what the export reads."""
    src = templates["parts"].parent
    moved = Path(shutil.copytree(src, tmp_path / "elsewhere"))
    (moved / "flow.h5").rename(moved / "train.h5")
    decoy = tmp_path / "decoy"
    shutil.copytree(_parts_dir(src), decoy / _parts_dir(src).name)
    for p in (decoy / _parts_dir(src).name).glob("*.h5"):
        with h5py.File(p, "a") as h:
            h["flow"][:] = 7.0
    with open_flow_export(templates["parts"]) as ref:
        want = ref.flow[:]
    monkeypatch.setenv("HDF5_VDS_PREFIX", str(decoy))
    with h5py.File(moved / "train.h5") as h:
        assert (h["flow"][:] == 7.0).all()  # HDF5's own lookup takes the decoy
    with open_flow_export(moved / "train.h5") as e:
        assert np.array_equal(e.flow[:], want, equal_nan=True) and not (want == 7.0).any()


def _strace() -> list[str] | None:
    """The ``strace`` command that sees every ``open`` of a process, or None where none can."""
    if shutil.which("strace") is None:
        return None
    probe = subprocess.run(["strace", "-f", "-o", "/dev/null", "true"], capture_output=True)
    return ["strace", "-f", "-e", "trace=open,openat,openat2"] if probe.returncode == 0 else None


READ_ALL = """
import json, sys
from zjhvo.flow.export import open_flow_export
out = {}
for path in sys.argv[1:]:
    try:
        with open_flow_export(path) as e:
            for k in range(len(e)):
                e[k]
        out[path] = "ok"
    except Exception as err:  # the test says which
        out[path] = f"{type(err).__name__}: {err}"
print(json.dumps(out))
"""


def test_no_file_outside_the_export_is_ever_opened(built, tmp_path):
    """One traced process opens each export whose datasets point outside it (by path, through a
    link, a chained virtual dataset or external storage) and reads every pair: no ``open`` of a
    canary, nor of a link planted in the export (which would follow it), nor of HDF5's plugin
    folder is ever tried (a failed ``open`` counts too: looking is what must not happen)."""
    import json

    strace = _strace()
    if strace is None:
        pytest.skip("strace cannot trace here (not installed, or ptrace is not allowed)")
    log = tmp_path / "trace.log"
    paths = [str(built[k][0]) for k in LINKS]
    run = subprocess.run(
        [*strace, "-o", str(log), sys.executable, "-c", READ_ALL, *paths],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    lines = log.read_text(errors="replace").splitlines()
    assert any(f'"{paths[0]}"' in x for x in lines), "the trace does not show the export opened"
    forbidden = []
    for k in LINKS:
        _, outside, links = built[k]
        forbidden += [str(outside), *map(str, links)]
    opened = [
        x
        for x in lines
        if re.search(r"\bopen(at2?)?\(", x)
        and (
            any(re.search(rf'"{re.escape(f)}(/[^"]*)?"', x) for f in forbidden) or PLUGINS.search(x)
        )
    ]
    assert opened == [], opened[:5]
    said = json.loads(run.stdout.strip().splitlines()[-1])
    assert all(v.startswith("LayoutError: ") for v in said.values()), said
