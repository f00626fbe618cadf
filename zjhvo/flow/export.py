"""``zjhvo render-flow``: flow and masks of chosen pairs to one chunked, compressed HDF5 file,
plus PNG previews that show the photometric proof."""

from __future__ import annotations

import bisect
import glob
import logging
import os
import re
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import LayoutError, OutputError, PairsError, ZjhvoError
from ..layout import atomic_output, remove_partial_files, save_figure
from ..layout.root import Root
from ..layout.schema import SCHEMA_VERSION
from ..pairs.index import load_pair_index
from .options import FlowExportOptions

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .verdict import FlowVerdict

log = logging.getLogger(__name__)


def estimate_flow_export(
    root: str | Path, options: FlowExportOptions, sequences: list[str] | None = None
) -> dict[str, int]:
    """``{"pairs": P, "bytes": B}``: how many pairs ``render_flow`` would write and the bytes of
    their arrays before compression (flow float32 2 x h x w plus the mask, per pair)."""
    ds = Root(root)
    names = ds.select(sequences)
    _check_camera(ds, names, options.camera)
    from ..layout import PAIRS
    from ..layout.pairs_table import count_pairs

    total = 0
    for n in names:
        path = ds[n].dir / PAIRS
        if not path.is_file():
            raise PairsError(
                "no pairs.parquet", path=ds[n].dir, hint="build it first: zjhvo build-pairs ROOT"
            )
        total += count_pairs(path)
    P = total if options.pairs is None else min(options.pairs, total)
    reg = options.grid.region(options.region)
    check_export_size(P, reg.width, reg.height)
    return {"pairs": P, "bytes": P * reg.height * reg.width * (2 * 4 + 1)}


def _check_camera(ds: Root, names: list[str], camera: str | None) -> None:
    for n in names if camera else []:
        rig = ds[n].calibration
        if camera not in rig.names:
            raise LayoutError(
                f"no camera {camera!r} in sequence {n}",
                path=ds[n].dir,
                hint=f"cameras: {list(rig.names)} (--camera)",
            )


def _chosen_pairs(ds: Root, sequences: list[str], n: int | None, seed: int):
    rows = []
    for name in sequences:
        idx = load_pair_index(ds[name])
        for kind in ("high", "standard"):
            o = idx.offsets[kind]
            i = np.repeat(np.arange(idx.n_frames), np.diff(o))
            rows.append((name, i, idx.j[kind], idx.pose3[kind]))
    seq = (
        np.concatenate([np.full(r[1].size, k) for k, r in enumerate(rows)])
        if rows
        else np.zeros(0, int)
    )
    ii = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0, int)
    jj = np.concatenate([r[2] for r in rows]) if rows else np.zeros(0, int)
    names = [r[0] for r in rows]
    order = np.lexsort(
        (jj, ii, np.array([sequences.index(names[s]) for s in seq]) if seq.size else seq)
    )
    seq, ii, jj = seq[order], ii[order], jj[order]
    if n is not None and n < seq.size:
        pick = np.sort(np.random.default_rng(seed).choice(seq.size, n, replace=False))
        seq, ii, jj = seq[pick], ii[pick], jj[pick]
    return [names[s] for s in seq], ii.astype(np.int32), jj.astype(np.int32)


def _flow_datasets(h: Any, P: int, reg: Any) -> tuple[Any, Any]:
    """The ``flow`` ``(P, 2, h, w)`` and ``valid`` ``(P, h, w)`` datasets, chunked a pair each."""
    fl = h.create_dataset(
        "flow",
        (P, 2, reg.height, reg.width),
        np.float32,
        chunks=(1, 2, reg.height, reg.width),
        compression="gzip",
        compression_opts=4,
        shuffle=True,
    )
    va = h.create_dataset(
        "valid",
        (P, reg.height, reg.width),
        bool,
        chunks=(1, reg.height, reg.width),
        compression="gzip",
    )
    return fl, va


def _render_into(
    ds: Root,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
    fl: Any,
    va: Any,
    bar: Any = None,
) -> np.ndarray:
    """Flow and masks of the pairs into ``fl`` and ``va`` (row k: pair k), one sequence at a
    time in batches; returns each pair's |yaw| (to choose the previews)."""
    import torch

    from ..geometry import relative_pose
    from .render import flow_and_mask

    P = len(seq_names)
    reg = options.grid.region(options.region)
    yaw_abs = np.zeros(P)
    change = [k for k in range(1, P) if seq_names[k] != seq_names[k - 1]]
    for s0, s1 in zip([0, *change], [*change, P], strict=True):
        seq = ds[seq_names[s0]]
        cam = seq.calibration[options.camera] if options.camera else None
        for a in range(s0, s1, options.batch):
            b = min(s1, a + options.batch)
            T = relative_pose(seq.T_map_ego[ii[a:b]], seq.T_map_ego[jj[a:b]])
            yaw_abs[a:b] = np.abs(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
            f, v = flow_and_mask(torch.as_tensor(T), options.grid, reg, cam)
            fl[a:b] = f.numpy()
            va[a:b] = v.numpy()
            if bar is not None:
                bar.update(b - a)
    return yaw_abs


def render_part(
    root: str,
    part: str,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
) -> np.ndarray:
    """One task of ``render-flow --ray``: the flow of these pairs into the file ``part``
    (datasets ``flow`` and ``valid`` only), written whole or not at all; their |yaw|."""
    import h5py

    reg = options.grid.region(options.region)
    with atomic_output(Path(part), mkdir=True) as tmp, h5py.File(tmp, "w") as h:
        fl, va = _flow_datasets(h, len(seq_names), reg)
        return _render_into(Root(root), seq_names, ii, jj, options, fl, va)


#: pairs per task of ``render-flow --ray``
SHARD_PAIRS = 2048


def _render_on_ray(
    address: str,
    root: Path,
    out: Path,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
    shard_pairs: int,
    progress: bool,
) -> tuple[Path, list[tuple[str, int, int]], np.ndarray]:
    """The pairs rendered by Ray tasks, ``shard_pairs`` each, into part files in a new folder
    beside ``out``: ``(folder, [(part name, first pair, end)], |yaw| of each pair)``."""
    import uuid

    from tqdm import tqdm

    from ..cluster import each, session

    P = len(seq_names)
    folder = out.parent / f".{out.name}.parts-{uuid.uuid4().hex[:8]}"
    shards = [(a, min(a + shard_pairs, P)) for a in range(0, P, shard_pairs)]
    parts = [(f"part-{k:05d}.h5", a, b) for k, (a, b) in enumerate(shards)]
    args = [
        (str(root), str(folder / name), seq_names[a:b], ii[a:b], jj[a:b], options)
        for name, a, b in parts
    ]
    yaw_abs = np.zeros(P)
    bar = tqdm(total=P, unit="pair", desc="flow", disable=not progress)
    try:
        with session(address) as ray:
            for k, yaw, node, err in each(ray, render_part, args):
                name, a, b = parts[k]
                if err is not None:
                    raise OutputError(
                        f"the Ray task rendering pairs {a}..{b - 1} failed"
                        f"{f' on node {node}' if node else ''}: {type(err).__name__}: {err}",
                        path=out,
                        hint="run the same command again",
                    ) from err
                yaw_abs[a:b] = yaw
                bar.update(b - a)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        bar.close()
    return folder, parts, yaw_abs


def _virtual(h: Any, folder: str, parts: list[tuple[str, int, int]], P: int, reg: Any) -> None:
    """``flow`` and ``valid`` of the master file as HDF5 virtual datasets over the parts
    (paths relative to the master's folder, so the export moves as one folder)."""
    import h5py

    for name, shape, dtype, fill in (
        ("flow", (2, reg.height, reg.width), np.float32, np.nan),
        ("valid", (reg.height, reg.width), bool, False),
    ):
        lay = h5py.VirtualLayout(shape=(P, *shape), dtype=dtype)
        for part, a, b in parts:
            lay[a:b] = h5py.VirtualSource(f"{folder}/{part}", name, shape=(b - a, *shape))
        h.create_virtual_dataset(name, lay, fillvalue=fill)


def render_flow(
    root: str | Path,
    output: str | Path,
    options: FlowExportOptions = FlowExportOptions(),  # noqa: B008 - frozen (flow.options)
    sequences: list[str] | None = None,
    png: int = 0,
    progress: bool = True,
    ray: str | None = None,
    shard_pairs: int = SHARD_PAIRS,
) -> dict:
    """Write flow for the chosen pairs to ``output`` (HDF5); ``png`` previews next to it.

    ``ray``: render on the Ray cluster at this address, ``shard_pairs`` pairs a task (more where
    there would be over ``MAX_EXPORT_PARTS`` tasks), each task writing its own part file into a
    folder beside ``output``
    (``.<name>.parts-<id>/part-K.h5``); ``output`` then holds the same attributes, ids and
    values, its ``flow`` and ``valid`` as HDF5 virtual datasets over the parts (read as one by
    h5py, or by ``open_flow_export``, which also checks that every part is there)."""
    import h5py
    from tqdm import tqdm

    if ray is not None and (int(shard_pairs) != shard_pairs or shard_pairs < 1):
        raise OutputError(f"shard_pairs must be a whole number >= 1, got {shard_pairs!r}")
    if ray is not None:
        from ..cluster import import_ray

        import_ray()  # before any work
    ds = Root(root)
    names = ds.select(sequences)
    _check_camera(ds, names, options.camera)
    out = Path(output)
    if out.exists() and out.is_dir():
        raise OutputError("output is a folder; give a file name like flow.h5", path=out)
    seq_names, ii, jj = _chosen_pairs(ds, names, options.pairs, options.seed)
    P = len(seq_names)
    reg = options.grid.region(options.region)
    check_export_size(P, reg.width, reg.height)
    # never more parts than an export may have: more pairs a part for a very large export
    shard = max(int(shard_pairs), -(-P // MAX_EXPORT_PARTS)) if ray is not None else 0
    if out.parent.is_dir():  # what a killed run of this command left
        remove_partial_files(
            out.parent, [out.name, *(preview_name(out, k).name for k in range(png))]
        )
    parts: list[tuple[str, int, int]] = []
    if ray is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        folder, parts, yaw_abs = _render_on_ray(
            ray, ds.root, out, seq_names, ii, jj, options, shard, progress
        )
    try:
        with atomic_output(out, mkdir=True) as tmp, h5py.File(tmp, "w") as h:
            h.attrs.update(
                {
                    "schema_version": SCHEMA_VERSION,
                    "size": options.grid.size,
                    "resolution_m": options.grid.resolution_m,
                    "origin": [options.grid.o_x, options.grid.o_y],
                    "region": reg.name,
                    "region_u0_v0_w_h": [reg.u0, reg.v0, reg.width, reg.height],
                    "camera_mask": options.camera or "",
                    "convention": options.grid.convention,
                }
            )
            if ray is None:
                fl, va = _flow_datasets(h, P, reg)
            else:
                _virtual(h, folder.name, parts, P, reg)
            h.create_dataset("sequence", data=np.array(seq_names, dtype=h5py.string_dtype()))
            h.create_dataset("i", data=ii)
            h.create_dataset("j", data=jj)
            if ray is None:
                bar = tqdm(total=P, unit="pair", desc="flow", disable=not progress)
                yaw_abs = _render_into(ds, seq_names, ii, jj, options, fl, va, bar)
                bar.close()
    except BaseException:
        if ray is not None:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    _remove_other_parts(out, folder.name if ray is not None else None)
    remove_stale_previews(out, min(png, P))
    previews, checks = [], []
    for k, q in enumerate(preview_pairs(yaw_abs, min(png, P))):
        p, verdict = preview_png(
            ds, seq_names[q], int(ii[q]), int(jj[q]), options, preview_name(out, k)
        )
        if not verdict.passed:
            log.info("%s: %s", p.name, verdict.message)
        previews.append(str(p))
        checks.append(
            {
                "preview": str(p),
                "sequence": seq_names[q],
                "i": int(ii[q]),
                "j": int(jj[q]),
                "passed": verdict.passed,
                "status": verdict.status,
                "verdict": verdict.message,
                "suggested_resolution_m": verdict.suggested_resolution_m,
                "ratios": verdict.check.ratios(),
                "cells": verdict.check.cells,
            }
        )
    return {
        "output": str(out),
        "pairs": P,
        "bytes": out.stat().st_size + sum((folder / name).stat().st_size for name, _, _ in parts),
        "parts": len(parts),
        "previews": previews,
        "checks": checks,
    }


def _remove_other_parts(out: Path, keep: str | None) -> None:
    """The part folders of earlier runs, once ``out`` no longer refers to them."""
    for d in out.parent.glob(f".{out.name}.parts-*"):
        if d.name != keep and d.is_dir() and not d.is_symlink():
            shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------- reading
#
# An export comes from elsewhere as often as from this machine (a shared folder, a download), so
# it is read only as render-flow writes it, checked before the first byte of flow is read:
#
# - ``sequence``, ``i``, ``j``: 1-D, one entry a pair, stored in the file (hard links, contiguous,
#   unfiltered: no external link, external raw storage, virtual dataset or filter);
# - ``flow`` (float32) and ``valid`` (bool): one chunk a pair, shaped as the attributes say
#   (``region_u0_v0_w_h``), filtered as the writer filters them (shuffle and deflate; deflate),
#   every chunk written; or, for a ``--ray`` export, virtual datasets whose sources are the
#   export's own parts: ``.<name>.parts-<id>/part-KKKKK.h5`` in order, covering the pairs once,
#   each a regular file in a real folder beside the export (``lstat``: no symbolic link), its
#   ``flow`` and ``valid`` stored as above with the shapes the mapping records;
# - the attributes of the types render-flow writes.
#
# The pairs are then read by zjhvo, not through HDF5's filters or its virtual-dataset lookup:
# HDF5's deflate filter inflates a chunk for as long as its stream goes on (a 1 MB stream in a
# 2 KB chunk takes 2 GiB), and it opens a source wherever the mapping says (an absolute path,
# ``../``, a link, the current folder, ``HDF5_VDS_PREFIX``). Each pair is one chunk, read with
# ``read_direct_chunk`` from a file checked as above and inflated to exactly its own size.

#: The most pairs an export may hold: ``i``, ``j`` and the sequence names are read whole when it
#: is opened (4 + 4 bytes a pair for the ids, 8 for the name list: at the limit 270 MiB and
#: 11-18 s, on a loaded 2-core machine).
MAX_EXPORT_PAIRS = 1 << 24
#: The most part files a ``--ray`` export may have: each is checked when the export is opened
#: (1.5-5 ms a part on a loaded 2-core machine: 3-10 s and 65 MiB at the limit). render-flow
#: puts more than ``shard_pairs`` pairs in a part where an export would have more parts (over
#: 4 M pairs at 2,048 a part).
MAX_EXPORT_PARTS = 2048
#: The most cells along either side of an exported region: one pair's flow is 8 bytes a cell
#: (32 MiB at the limit; reading one pair takes 80 MiB and 0.7 s there).
MAX_EXPORT_SIDE = 2048
#: Part files kept open at once while the pairs are read (one file descriptor each; a part
#: opened again is checked again, 1.5-5 ms).
OPEN_PARTS = 64
_NAME_BLOCK = 1 << 16  # sequence names read at a time
_PART = re.compile(r"(\.[^/\\\x00-\x1f\x7f]+\.parts-[0-9a-f]{8})/part-(\d{5})\.h5")
_SEQUENCE = re.compile(r"[A-Za-z0-9_.-]{1,255}")
_FLOW, _VALID = "flow", "valid"
_REDO = "render it again with zjhvo render-flow (an export is read only as render-flow writes it)"


def check_export_size(pairs: int, width: int, height: int) -> None:
    """``OutputError`` for an export that ``open_flow_export`` would refuse for its size (more
    than ``MAX_EXPORT_PAIRS`` pairs, a side over ``MAX_EXPORT_SIDE`` cells): render-flow refuses
    it before any work."""
    if pairs > MAX_EXPORT_PAIRS:
        raise OutputError(
            f"{pairs} pairs: an export holds at most {MAX_EXPORT_PAIRS}",
            hint="choose fewer with --pairs, or export the sequences in groups",
        )
    if max(width, height) > MAX_EXPORT_SIDE:
        raise OutputError(
            f"a {width} x {height} region: an export holds at most {MAX_EXPORT_SIDE} cells a side",
            hint="a smaller --size (or --region front/rear)",
        )


def _deflate_bound(n: int) -> int:
    """The most bytes deflate makes of ``n`` bytes (zlib's ``compressBound``, with room)."""
    return n + (n >> 12) + (n >> 14) + (n >> 25) + 64


class _Refused(Exception):
    """A check that failed; ``FlowExport`` turns it into a ``LayoutError`` naming the export."""

    def __init__(self, problem: str, hint: str = _REDO) -> None:
        super().__init__(problem)
        self.hint = hint


def _hard_dataset(h: Any, name: str, where: str) -> Any:
    """The dataset ``/name`` of ``h``, reached by a hard link and keeping its data in this file
    (no external raw storage); nothing of it is read."""
    import h5py

    link = h.get(name, getlink=True)
    if link is None:
        raise _Refused(f"{where}has no /{name}")
    if not isinstance(link, h5py.HardLink):
        kind = {h5py.SoftLink: "a soft link", h5py.ExternalLink: "an external link"}
        raise _Refused(
            f"{where}/{name} is {kind.get(type(link), 'a user-defined link')} (links are "
            "refused: an export holds its own datasets)"
        )
    node = h[name]
    if not isinstance(node, h5py.Dataset):
        raise _Refused(f"{where}/{name} is not a dataset")
    if node.id.get_create_plist().get_external_count():
        raise _Refused(f"{where}/{name} keeps its data in an external file: refused")
    return node


def _filters(dcpl: Any) -> list[tuple[int, tuple[int, ...]]]:
    out = []
    for k in range(dcpl.get_nfilters()):
        code, _flags, values, _name = dcpl.get_filter(k)
        out.append((int(code), tuple(int(v) for v in values)))
    return out


def _filter_names(got: list[tuple[int, tuple[int, ...]]]) -> str:
    names = {1: "deflate", 2: "shuffle", 3: "fletcher32", 4: "szip", 5: "nbit", 6: "scaleoffset"}
    return ", ".join(names.get(c, f"filter {c}") for c, _ in got) or "none"


def _check_pairs_dataset(
    ds: Any, label: str, tail: tuple[int, ...], dtype: np.dtype, pairs: int | None = None
) -> int:
    """The pairs of ``flow`` or ``valid`` (``label``: ``/flow``, ``part ...: /flow``) stored as
    render-flow stores them: chunked one pair a chunk, ``dtype``, ``(pairs, *tail)``, the
    writer's filters and nothing else, every chunk written (``pairs`` None: as many as it
    declares, at most ``MAX_EXPORT_PAIRS``)."""
    import h5py

    dcpl = ds.id.get_create_plist()
    if dcpl.get_layout() != h5py.h5d.CHUNKED:  # before .shape (see the notes above)
        raise _Refused(f"{label} is not stored in chunks as render-flow stores it")
    got_dtype = ds.dtype
    if got_dtype != dtype or got_dtype.byteorder == ">":
        raise _Refused(f"{label} is {got_dtype}, not {dtype}")
    shape = ds.shape
    want = ("pairs" if pairs is None else pairs, *tail)
    if len(shape) != len(want) or shape[1:] != tail or pairs not in (None, shape[0]):
        raise _Refused(f"{label} is {shape}, not ({', '.join(map(str, want))})")
    if shape[0] > MAX_EXPORT_PAIRS:
        raise _Refused(
            f"{label} declares {shape[0]} pairs, more than the {MAX_EXPORT_PAIRS} an export holds"
        )
    chunks = tuple(dcpl.get_chunk())
    if chunks != (1, *tail):
        raise _Refused(f"{label} is chunked {chunks}, not one pair a chunk {(1, *tail)}")
    codes = [2, 1] if dtype.itemsize > 1 else [1]  # shuffle + deflate (flow), deflate (valid)
    got = _filters(dcpl)
    if [c for c, _ in got] != codes or (len(codes) == 2 and got[0][1][:1] not in ((), (4,))):
        raise _Refused(
            f"{label} is filtered by {_filter_names(got)}, not as render-flow writes it "
            f"({_filter_names([(c, ()) for c in codes])})"
        )
    written = int(ds.id.get_num_chunks())
    if written != shape[0]:
        raise _Refused(f"{label}: {shape[0] - written} of its {shape[0]} pairs were never written")
    return int(shape[0])


def _read_pair(ds: Any, r: int, label: str) -> np.ndarray:
    """Pair ``r`` (one chunk) of a dataset checked by ``_check_pairs_dataset``, inflated to
    exactly its own size by zjhvo (never by HDF5's filter, which does not stop there)."""
    import zlib

    shape, dtype = ds.shape[1:], ds.dtype
    n = int(np.prod(shape)) * dtype.itemsize
    coord = (r,) + (0,) * len(shape)
    info = ds.id.get_chunk_info_by_coord(coord)
    if info.byte_offset is None:
        raise _Refused(f"{label}: pair {r} was never written")
    if info.size > _deflate_bound(n):
        raise _Refused(
            f"{label}: pair {r} is stored in {info.size} bytes, more than deflate makes of its {n}"
        )
    mask, raw = ds.id.read_direct_chunk(coord)
    shuffled = dtype.itemsize > 1
    deflated = not mask & (1 << (1 if shuffled else 0))
    data = raw
    if deflated:
        z = zlib.decompressobj()
        try:
            data = z.decompress(raw, n)
        except zlib.error as err:
            raise _Refused(f"{label}: pair {r} is a damaged deflate stream ({err})") from None
        if len(data) == n and not z.eof:
            raise _Refused(
                f"{label}: pair {r} inflates past the {n} bytes of one pair (a compression bomb)"
            )
    if len(data) != n:
        raise _Refused(f"{label}: pair {r} holds {len(data)} bytes, not the {n} of one pair")
    u8 = np.frombuffer(data, np.uint8)
    if not shuffled:
        if u8.size and u8.max() > 1:
            raise _Refused(f"{label}: pair {r} holds values other than 0 and 1")
        return u8.view(np.bool_).reshape(shape).copy()
    out = np.empty(shape, dtype)
    grouped = u8.reshape(dtype.itemsize, -1).T if not mask & 1 else u8.reshape(-1, dtype.itemsize)
    out.reshape(-1).view(np.uint8).reshape(-1, dtype.itemsize)[:] = grouped
    return out


def _mapped_part(
    dcpl: Any, k: int, name: str, tail: tuple[int, ...], start: int
) -> tuple[str, int, tuple[int, ...]]:
    """Mapping ``k`` of the virtual dataset ``/name``, if it maps the whole of part ``k`` (named
    as render-flow names it, its dataset ``name``) onto pairs ``start`` onward, whole pairs,
    fixed sizes: ``(its file name, the end of its pairs, the virtual dataset's shape)``."""
    import h5py

    from ..layout.names import shown

    file = dcpl.get_virtual_filename(k)
    m = _PART.fullmatch(file)
    if m is None or int(m.group(2)) != k:
        raise _Refused(
            f"/{name}'s source {k} is {shown(file, 200)}, not part-{k:05d}.h5 in the export's "
            "parts folder (.<export>.parts-<id>/ beside it): refused"
        )
    if dcpl.get_virtual_dsetname(k).lstrip("/") != name:
        raise _Refused(
            f"/{name}'s source {k} is {shown(dcpl.get_virtual_dsetname(k), 200)} of {file}, not "
            f"its /{name}"
        )
    vs, ss = dcpl.get_virtual_vspace(k), dcpl.get_virtual_srcspace(k)
    dims, maxdims = tuple(vs.shape), tuple(vs.get_simple_extent_dims(True))
    if maxdims != dims or dims[1:] != tail:
        raise _Refused(
            f"/{name} is {dims} (at most {maxdims}), not (pairs, {', '.join(map(str, tail))})"
        )
    bounds = vs.get_select_bounds()
    b = -1 if bounds is None else int(bounds[1][0]) + 1
    if (
        bounds is None
        or tuple(bounds[0]) != (start,) + (0,) * len(tail)
        or tuple(bounds[1][1:]) != tuple(t - 1 for t in tail)
        or vs.get_select_npoints() != (b - start) * int(np.prod(tail))
        or ss.get_select_type() != h5py.h5s.SEL_ALL  # the whole part (its shape: checked later)
    ):
        raise _Refused(
            f"/{name}'s source {k} ({file}) does not map whole pairs {start} onward of the "
            "export once, as render-flow maps its parts"
        )
    return file, b, dims


class ExportArray:
    """``flow`` ``(P, 2, h, w)`` float32 or ``valid`` ``(P, h, w)`` bool of an export, read pair
    by pair by zjhvo (see the notes above ``MAX_EXPORT_PAIRS``). Indexed like an h5py dataset:
    ``a[k]``, ``a[a:b]``, ``a[:]``, ``a[[k, ...]]`` or a boolean mask over the pairs, then any
    further index as numpy takes it; ``np.asarray(a)`` is every pair. Each index answers a new
    numpy array."""

    def __init__(self, export: FlowExport, name: str, shape: tuple[int, ...], dtype: Any) -> None:
        self._export, self.name = export, name
        self.shape, self.dtype = shape, np.dtype(dtype)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"<ExportArray {self.name} {self.shape} {self.dtype} of {self._export.path}>"

    def _pairs(self, ks: np.ndarray) -> np.ndarray:
        out = np.empty((ks.size, *self.shape[1:]), self.dtype)
        for n, k in enumerate(ks.tolist()):
            out[n] = self._export._pair(self.name, k)
        return out

    def __getitem__(self, key: Any) -> np.ndarray:
        key = key if isinstance(key, tuple) else (key,)
        first, rest = (key[0], key[1:]) if key else (slice(None), ())
        if first is Ellipsis:
            first, rest = slice(None), key
        P = self.shape[0]
        if isinstance(first, (int, np.integer)) and not isinstance(first, bool):
            k = int(first)
            if not -P <= k < P:
                raise IndexError(f"pair {k} is out of range for {P} pairs")
            return self._export._pair(self.name, k % P)[rest]
        if isinstance(first, slice):
            ks = np.arange(P)[first]
        else:
            sel = np.asarray(first)
            if sel.dtype == bool:
                if sel.shape != (P,):
                    raise IndexError(f"a mask over the pairs has {P} entries, not {sel.shape}")
                ks = np.flatnonzero(sel)
            elif sel.ndim == 1 and sel.dtype.kind in "iu":
                if sel.size and (sel.min() < -P or sel.max() >= P):
                    raise IndexError(f"pairs out of range for {P} pairs")
                ks = sel % P if P else sel
            else:
                raise TypeError(f"cannot index the pairs with {first!r}")
        return self._pairs(ks)[(slice(None),) + tuple(rest)]

    def __iter__(self) -> Iterator[np.ndarray]:
        for k in range(self.shape[0]):
            yield self._export._pair(self.name, k)

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        a = self[:]
        return a if dtype is None else a.astype(dtype)


class FlowExport:
    """A ``render-flow`` export opened for reading, one file or a ``--ray`` master over its
    parts alike: ``flow`` ``(P, 2, h, w)`` and ``valid`` ``(P, h, w)`` (``ExportArray``: read
    pair by pair, as one), ``sequence``, ``i``, ``j`` (the pairs' ids) and ``attrs`` (the grid,
    region and mask attributes render-flow writes; others are not read). ``export[k]`` is
    ``(flow (2, h, w), valid (h, w), sequence, i, j)`` of pair k.

    Everything is checked when it opens (see the notes above ``MAX_EXPORT_PAIRS``); an export
    that render-flow could not have written is a ``LayoutError`` naming the file and the
    dataset, and no file outside the export (nor a link, a FIFO) is ever opened."""

    def __init__(self, path: str | Path) -> None:
        import h5py

        from ..inputs import require_regular

        self.path = Path(path)
        self._parts: list[tuple[str, int, int]] = []  # (name in the export, first pair, end)
        self._open: dict[str, tuple[Any, Any, Any]] = {}  # part name: (file, flow, valid)
        try:
            require_regular(self.path)
            self._h = h5py.File(self.path, "r")
        except OSError as err:
            raise LayoutError(f"cannot open the flow export: {err}", path=self.path) from err
        try:
            self._check()
        except _Refused as err:
            self.close()
            raise LayoutError(str(err), path=self.path, hint=err.hint) from None
        except OSError as err:  # HDF5 could not read what the checks asked of it
            self.close()
            raise LayoutError(f"cannot read the flow export: {err}", path=self.path) from err
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------------- checks
    def _check(self) -> None:
        h = self._h
        self.attrs = self._attributes()
        _, _, w, hh = (int(v) for v in self.attrs["region_u0_v0_w_h"])
        self._hw = (hh, w)
        fl, va = _hard_dataset(h, _FLOW, ""), _hard_dataset(h, _VALID, "")
        virtual = [d.is_virtual for d in (fl, va)]
        if virtual[0] != virtual[1]:
            raise _Refused("/flow and /valid are not both virtual (parts) or both stored")
        if virtual[0]:
            P = self._check_parts(fl, va, hh, w)
        else:
            P = _check_pairs_dataset(fl, "/flow", (2, hh, w), np.dtype("<f4"))
            _check_pairs_dataset(va, "/valid", (hh, w), np.dtype(np.bool_), P)
            self._stored = {_FLOW: fl, _VALID: va}
        self.flow = ExportArray(self, _FLOW, (P, 2, hh, w), np.float32)
        self.valid = ExportArray(self, _VALID, (P, hh, w), np.bool_)
        self.i, self.j = self._ids("i", P), self._ids("j", P)
        self.sequence = self._names(P)

    def _contiguous(self, name: str, P: int) -> Any:
        import h5py

        ds = _hard_dataset(self._h, name, "")
        dcpl = ds.id.get_create_plist()
        if dcpl.get_layout() != h5py.h5d.CONTIGUOUS or dcpl.get_nfilters():
            raise _Refused(
                f"/{name} is not stored as render-flow stores it (contiguous, unfiltered)"
            )
        if ds.shape != (P,):
            raise _Refused(f"/{name} is {ds.shape}, not one entry for each of the {P} pairs")
        return ds

    def _ids(self, name: str, P: int) -> np.ndarray:
        ds = self._contiguous(name, P)
        if ds.dtype.kind not in "iu" or ds.dtype.itemsize > 8:
            raise _Refused(f"/{name} is {ds.dtype}, not integers")
        return ds[:]

    def _names(self, P: int) -> list[str]:
        import h5py

        from ..layout.names import shown

        ds = self._contiguous("sequence", P)
        if h5py.check_string_dtype(ds.dtype) is None or ds.dtype.kind != "O":
            raise _Refused(f"/sequence is {ds.dtype}, not variable-length strings")
        seen: dict[bytes, str] = {}
        out: list[str] = []
        for a in range(0, P, _NAME_BLOCK):
            for raw in ds[a : a + _NAME_BLOCK]:
                b = raw if isinstance(raw, bytes) else str(raw).encode()
                name = seen.get(b)
                if name is None:
                    name = b.decode("utf-8", errors="replace")
                    if _SEQUENCE.fullmatch(name) is None:
                        raise _Refused(
                            f"/sequence holds {shown(name)}, not a sequence name (letters, "
                            "digits and _ . -)"
                        )
                    seen[b] = name
                out.append(name)
        return out

    def _attributes(self) -> dict[str, Any]:
        """The attributes render-flow writes, each checked for its type and shape before it is
        read (``convention`` may be absent: early exports are ``paper``); others are not read."""
        import math

        import h5py

        from ..layout.names import is_camera_name, shown
        from .grid import CONVENTIONS, REGIONS

        attrs = self._h.attrs
        spec: dict[str, tuple[str, tuple[int, ...]]] = {
            "schema_version": ("int", ()),
            "size": ("int", ()),
            "resolution_m": ("float", ()),
            "origin": ("float", (2,)),
            "region": ("str", ()),
            "region_u0_v0_w_h": ("int", (4,)),
            "camera_mask": ("str", ()),
            "convention": ("str", ()),
        }
        out: dict[str, Any] = {}
        for name, (kind, shape) in spec.items():
            if name not in attrs:
                if name == "convention":
                    continue
                raise _Refused(f"has no attribute {name!r}")
            aid = attrs.get_id(name)
            dt = aid.dtype
            ok = {
                "int": dt.kind in "iu",
                "float": dt.kind in "fiu",
                "str": h5py.check_string_dtype(dt) is not None or dt.kind == "S",
            }[kind]
            if not ok or aid.shape != shape or (dt.kind == "S" and dt.itemsize > 1024):
                what = {"int": "an integer", "float": "a number", "str": "a string"}[kind]
                raise _Refused(
                    f"attribute {name!r} is {dt} of shape {aid.shape}, not {what}"
                    + (f" array of shape {shape}" if shape else "")
                )
            v = attrs[name]
            if kind == "str":
                v = v.decode("utf-8", errors="replace") if isinstance(v, bytes) else str(v)
            if kind == "float" and not np.all(np.isfinite(np.asarray(v, np.float64))):
                raise _Refused(f"attribute {name!r} is {np.asarray(v).tolist()}, not finite")
            out[name] = v
        version = int(out["schema_version"])
        if not 1 <= version <= SCHEMA_VERSION:
            raise _Refused(
                f"attribute 'schema_version' is {version}; this zjhvo reads exports of versions "
                f"1 to {SCHEMA_VERSION}",
                hint="upgrade zjhvo" if version > SCHEMA_VERSION else _REDO,
            )
        size = int(out["size"])
        if size < 2:
            raise _Refused(f"attribute 'size' is {size}, not a grid of 2 cells or more")
        if not float(out["resolution_m"]) > 0 or not math.isfinite(float(out["resolution_m"])):
            raise _Refused(f"attribute 'resolution_m' is {out['resolution_m']!r}, not > 0")
        region = out["region"]
        if region not in REGIONS:
            raise _Refused(f"attribute 'region' is {shown(region)}, not one of {sorted(REGIONS)}")
        reg = REGIONS[region](size)
        if max(reg.width, reg.height) > MAX_EXPORT_SIDE:
            raise _Refused(
                f"the {region} region of a {size}-cell grid is {reg.width} x {reg.height} cells, "
                f"more than the {MAX_EXPORT_SIDE} a side an export holds"
            )
        box, want = (
            np.asarray(out["region_u0_v0_w_h"]).tolist(),
            [reg.u0, reg.v0, reg.width, reg.height],
        )
        if box != want:
            raise _Refused(
                f"attribute 'region_u0_v0_w_h' is {box}, not the {region} region of a "
                f"{size}-cell grid {want}"
            )
        if out["camera_mask"] and not is_camera_name(out["camera_mask"]):
            raise _Refused(
                f"attribute 'camera_mask' is {shown(out['camera_mask'])}, not a camera name"
            )
        if "convention" in out and out["convention"] not in CONVENTIONS:
            raise _Refused(
                f"attribute 'convention' is {shown(out['convention'])}, not one of "
                f"{list(CONVENTIONS)}"
            )
        return out

    def _check_parts(self, fl: Any, va: Any, hh: int, w: int) -> int:
        """The pairs of a ``--ray`` export: both virtual datasets map, in order and once each,
        the export's own parts (names as render-flow makes them), fixed shapes only; every part
        a regular file in a real folder beside the export, stored as a one-file export's pairs.
        Read from the creation properties alone: nothing opens a source before this passes."""
        layouts = []
        for ds, tail in ((fl, (2, hh, w)), (va, (hh, w))):
            name = ds.name.lstrip("/")
            dcpl = ds.id.get_create_plist()
            n = dcpl.get_virtual_count()
            if n > MAX_EXPORT_PARTS:
                raise _Refused(
                    f"/{name} maps {n} parts, more than the {MAX_EXPORT_PARTS} an export has"
                )
            parts: list[tuple[str, int, int]] = []
            P = None if n else int(ds.shape[0])  # no source: .shape opens nothing
            for k in range(n):
                file, b, dims = _mapped_part(dcpl, k, name, tail, parts[-1][2] if parts else 0)
                if parts and file.split("/")[0] != parts[0][0].split("/")[0]:
                    raise _Refused(f"/{name}'s sources lie in more than one parts folder")
                if P is not None and dims[0] != P:
                    raise _Refused(f"/{name}'s sources disagree on its size")
                P = dims[0]
                parts.append((file, parts[-1][2] if parts else 0, b))
            covered = parts[-1][2] if parts else 0
            if covered != P:
                raise _Refused(f"/{name}'s parts cover {covered} of its {P} pairs")
            layouts.append(parts)
        if layouts[0] != layouts[1]:
            raise _Refused("/flow and /valid map different parts")
        # every mapping is of fixed size now: .shape opens no source
        if fl.shape[1:] != (2, hh, w) or fl.dtype != np.dtype("<f4") or va.dtype != np.bool_:
            raise _Refused("/flow or /valid is not of render-flow's shape and type")
        if fl.shape[0] > MAX_EXPORT_PAIRS:
            raise _Refused(
                f"/flow declares {fl.shape[0]} pairs, more than the {MAX_EXPORT_PAIRS} an "
                "export holds"
            )
        self._parts = layouts[0]
        self._starts = [a for _, a, _ in self._parts]
        for part in self._parts:  # each checked now, opened again when its pairs are read
            self._part(part)
        self._close_parts()
        return int(fl.shape[0])

    def _part(self, part: tuple[str, int, int]) -> tuple[Any, Any, Any]:
        """``(file, flow, valid)`` of a part, opened (and checked) when not open already."""
        import h5py

        from ..inputs import kind_of

        got = self._open.pop(part[0], None)
        if got is None:
            name, a, b = part
            folder, file = name.split("/")
            for p, what in (
                (self.path.parent / folder, "folder"),
                (self.path.parent / name, "file"),
            ):
                try:
                    st = os.lstat(p)
                except FileNotFoundError:
                    raise _Refused(f"part {name} of the export is missing") from None
                if stat.S_ISLNK(st.st_mode):
                    raise _Refused(
                        f"the parts {what} {folder if what == 'folder' else name} is a symbolic "
                        "link: parts must lie in the export's own folder"
                    )
                if what == "folder" and not stat.S_ISDIR(st.st_mode):
                    raise _Refused(f"the parts folder {folder} is {kind_of(st.st_mode)}")
                if what == "file" and not stat.S_ISREG(st.st_mode):
                    raise _Refused(f"part {name} is {kind_of(st.st_mode)}, not a regular file")
            try:
                f = h5py.File(self.path.parent / name, "r")
            except OSError as err:
                raise _Refused(f"part {name} is no HDF5 file ({err})") from None
            try:
                where = f"part {name}: "
                fl, va = _hard_dataset(f, _FLOW, where), _hard_dataset(f, _VALID, where)
                hh, w = self._hw
                _check_pairs_dataset(fl, f"{where}/flow", (2, hh, w), np.dtype("<f4"), b - a)
                _check_pairs_dataset(va, f"{where}/valid", (hh, w), np.dtype(np.bool_), b - a)
            except BaseException:
                f.close()
                raise
            got = (f, fl, va)
            while len(self._open) >= OPEN_PARTS:
                self._open.pop(next(iter(self._open)))[0].close()
        self._open[part[0]] = got
        return got

    def _pair(self, name: str, k: int) -> np.ndarray:
        """Pair ``k`` of ``flow`` or ``valid`` (checked, inflated to its own size)."""
        try:
            if not self._parts:
                return _read_pair(self._stored[name], k, f"/{name}")
            q = bisect.bisect_right(self._starts, k) - 1
            part = self._parts[q]
            f = self._part(part)
            ds = f[1 if name == _FLOW else 2]
            return _read_pair(ds, k - part[1], f"part {part[0]}: /{name}")
        except _Refused as err:
            raise LayoutError(str(err), path=self.path, hint=err.hint) from None
        except OSError as err:
            raise LayoutError(f"cannot read pair {k} of /{name}: {err}", path=self.path) from err

    def _close_parts(self) -> None:
        while self._open:
            self._open.popitem()[1][0].close()

    def __len__(self) -> int:
        return len(self.sequence)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray, str, int, int]:
        return self.flow[k], self.valid[k], self.sequence[k], int(self.i[k]), int(self.j[k])

    def close(self) -> None:
        self._close_parts()
        h = getattr(self, "_h", None)
        if h is not None and h.id.valid:
            h.close()

    def __enter__(self) -> FlowExport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_flow_export(path: str | Path) -> FlowExport:
    """Open a ``render-flow`` export (see ``FlowExport``)."""
    return FlowExport(path)


def preview_figure(
    ds: Root,
    sequence: str,
    i: int,
    j: int,
    options: FlowExportOptions,
    camera: str | None = None,
) -> tuple[Figure, FlowVerdict]:
    """The preview of pair (i, j) of ``sequence``, not yet saved: both camera images, both BEV
    warps (sky and cells behind the camera masked), the flow (colour wheel with its legend, axes
    in metres, the ego marker) and |BEV_i - warp(BEV_j)| on the cells scored (with its colour
    bar), the verdict (PASS, PASS at a finer grid, or FAIL: ``zjhvo.flow.verdict``) in the titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..geometry import relative_pose
    from .verdict import judge_flow
    from .viz import draw_flow, label_bev_axes, region_extent_m, zoom_to

    seq = ds[sequence]
    cam = seq.calibration[camera or options.camera or seq.cameras[0]]
    T = relative_pose(seq.T_map_ego[i], seq.T_map_ego[j])
    if not np.all(np.isfinite(T)):
        raise ZjhvoError(f"frame {i} or {j} has no pose", path=seq.dir)
    img_i, img_j = seq.image(cam.name, i), seq.image(cam.name, j)
    verdict, t = judge_flow(img_i, img_j, T, cam, options.grid, options.region)
    grid, chk = options.grid, verdict.check
    ext = region_extent_m(grid, options.region)
    colour = {"pass": "green", "coarse": "darkorange"}.get(verdict.status, "red")
    label = verdict.status.upper()
    if verdict.status == "coarse":
        label = f"PASS at {verdict.suggested_resolution_m:g} m (too coarse here)"
    fig, ax = plt.subplots(2, 3, figsize=(14, 8.5))
    for a, img, title in (
        (ax[0, 0], img_i, f"{cam.name} frame i={i}"),
        (ax[0, 1], img_j, f"frame j={j}"),
    ):
        a.imshow(img)
        a.set_title(title)
        a.axis("off")
    yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    from .render import flow_mask

    shown = (flow_mask(t["flow"], grid, options.region) & t["seen"]).numpy()
    scored = t["valid"].numpy()
    draw_flow(ax[0, 2], t["flow"].numpy(), shown, grid, options.region)
    ax[0, 2].set_title(
        f"BEV flow (tx={T[0, 3]:.2f} ty={T[1, 3]:.2f} m, yaw={yaw:.1f} deg), {grid.resolution_m:g} m cells\n"
        "colour: direction on the wheel (+u right, +v down); black: not seen",
        fontsize=9,
    )
    for a, key, title in (
        (ax[1, 0], "bev_i", "BEV of frame i (IPM); yellow: cells scored"),
        (ax[1, 1], "bev_j", "BEV of frame j (IPM)"),
    ):
        a.imshow(t[key].permute(1, 2, 0).numpy().astype(np.uint8), extent=ext, origin="upper")
        a.set_title(title, fontsize=9)
        label_bev_axes(a, grid)
        if scored.any():  # the cells the verdict scores
            a.contour(scored, [0.5], colors="yellow", linewidths=0.8, extent=ext, origin="upper")
    im = ax[1, 2].imshow(
        t["diff"].numpy(), cmap="magma", vmin=0, vmax=60, extent=ext, origin="upper"
    )
    label_bev_axes(ax[1, 2], grid)
    zoom_to(ax[1, 2], scored, grid, options.region)
    fig.colorbar(
        im,
        ax=ax[1, 2],
        fraction=0.046,
        pad=0.04,
        label="|BEV_i - BEV_j(flow)| (0-255)",
        extend="max",
    )
    rr = chk.ratios()
    ax[1, 2].set_title(
        f"{label}  residual {chk.true:.1f} on {chk.cells} cells\n"
        f"zero x{rr['zero']:.1f}, inverted x{rr['inverted']:.1f}, swapped x{rr['swapped']:.1f}, "
        f"mirrored x{rr['mirrored']:.1f}",
        fontsize=9,
        color=colour,
    )
    fig.suptitle(_wrap(verdict.message), fontsize=10, color=colour)
    fig.tight_layout()
    return fig, verdict


def _wrap(text: str, width: int = 150) -> str:
    """``text`` broken into lines of at most ``width`` characters (for a figure title)."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def preview_pairs(yaw_abs: np.ndarray, n: int) -> list[int]:
    """Which of the pairs (``yaw_abs`` ``(P,)``, radians) ``n`` previews show: the pair that
    turns most first (where flow of the wrong convention shows), then pairs spread over the
    turning half of them, so previews are not all one anchor's neighbours on a straight."""
    if n <= 0 or yaw_abs.size == 0:
        return []
    order = np.argsort(-yaw_abs, kind="stable")
    top = max((yaw_abs.size - 1) // 2, n - 1, 0)
    picks = np.unique(np.linspace(0, min(top, yaw_abs.size - 1), n).round().astype(int))
    return [int(order[k]) for k in picks]


def preview_png(
    ds: Root,
    sequence: str,
    i: int,
    j: int,
    options: FlowExportOptions,
    path: Path,
    camera: str | None = None,
) -> tuple[Path, FlowVerdict]:
    """``preview_figure`` saved to ``path`` (PNG); returns the path and the verdict."""
    fig, verdict = preview_figure(ds, sequence, i, j, options, camera)
    save_figure(fig, path, dpi=80)
    return path, verdict


def preview_name(out: Path, k: int) -> Path:
    """The ``k``-th preview beside the flow file ``out``: ``<stem>_preview_<kkk>.png``."""
    return out.with_name(f"{out.stem}_preview_{k:03d}.png")


def remove_stale_previews(out: Path, keep: int) -> list[Path]:
    """Remove the previews of an earlier run beside ``out`` numbered ``keep`` and above (those
    below are rewritten): a preview must describe the flow file beside it. Returns them."""
    pattern = re.compile(re.escape(out.stem) + r"_preview_(\d{3,})\.png")
    gone = []
    for p in out.parent.glob(f"{glob.escape(out.stem)}_preview_*.png"):
        m = pattern.fullmatch(p.name)
        if m and int(m.group(1)) >= keep and (p.is_file() or p.is_symlink()):
            p.unlink(missing_ok=True)
            gone.append(p)
    if gone:
        log.info("removed %d preview(s) of an earlier run beside %s", len(gone), out.name)
    return sorted(gone)
