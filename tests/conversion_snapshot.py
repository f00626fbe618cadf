"""What conversion writes, as one comparable document: a root converted from one source of each
kind (recordings of every container, with faults, a cut file, a window, raw pixels, tf
localisation; the release, KITTI, NCLT and Oxford trees), its pairs, and an evaluation of a
drifted copy of its ground truth.

``snapshot(root, base, report, files)`` reads what was written with plain pyarrow, h5py, json
and yaml (not through zjhvo) and keeps every document whole (its keys in their order) and every
table column by column. ``differences(got, want)`` compares two snapshots as "the same results":

- integers, strings, booleans, nulls, keys and their order, schemas, and every byte that is not
  a computed float (the image stores, integer tables and columns: kept as digests) are exact;
- floats (table columns, document values, numbers written in text such as ``calibration.yaml``)
  are equal within the tolerance of their kind, ``TOLERANCES``: another CPU or another numpy,
  OpenBLAS or pyarrow changes a computed float's last bits, never a pose by a micrometre.

Only what differs between two machines or two runs of the same results is left out: the folder
the test wrote into (``$BASE``), modification times, the writer's version, the times of writing
(the manifest's and the report's), and digests of whole files whose bytes hold computed floats
(``checksums.sha256``, the report's ``gt_sha256`` and inputs): each of these is checked against
the file it names when the snapshot is taken, and the snapshot keeps the verdict.

``tests/data/conversion_snapshot.json``; ``ZJHVO_UPDATE_SNAPSHOT=1`` rewrites it, for a change
that means to change the output.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from conftest import recording_path
from published_formats import write_kitti, write_nclt, write_oxford

from zjhvo.synth import Faults, RigOptions, synthesize, synthesize_release
from zjhvo.synth.other_rig import OtherCamera, OtherRig, synthesize_other_rig

SMALL = {"duration_s": 3.0, "width": 96, "height": 64}


def write_sources(base: Path) -> dict[str, list[Path]]:
    """The sources, grouped by the options they are converted with (the group's key)."""
    base.mkdir(parents=True, exist_ok=True)
    out: dict[str, list[Path]] = {"default": [], "window": [], "other-rig": []}
    faults = Faults(
        corrupt_jpeg=(3,),
        drop_frames=(5, 6),
        duplicate_frames=(8,),
        loc_gap_s=(1.0, 0.7),
        nan_pose=(4,),
        loc_repeat=(10,),
    )
    out["default"].append(
        synthesize(recording_path(base, "ros1"), "ros1", RigOptions(**SMALL), faults).path
    )
    tf = Faults(loc_type="tf", no_camera_info=False)
    out["default"].append(
        synthesize(recording_path(base, "ros2-db3"), "ros2-db3", RigOptions(**SMALL), tf).path
    )
    cut = synthesize(
        recording_path(base, "mcap-ros2", "cut"), "mcap-ros2", RigOptions(**SMALL)
    ).path
    data = cut.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.7)])
    out["default"].append(cut)
    out["window"].append(
        synthesize(
            recording_path(base, "mcap-ros1", "win"),
            "mcap-ros1",
            RigOptions(**SMALL),
            Faults(loc_type="Odometry"),
        ).path
    )
    rig = OtherRig(
        cameras=(
            OtherCamera("front", "/sensors/front/img/compressed", "/sensors/front/calib"),
            OtherCamera("rear", "/rear_cam/image", "/rear_cam/camera_info", "rgb8", 80, 48),
        ),
        localisation="tfmessage",
        duration_s=2.0,
    )
    out["other-rig"].append(synthesize_other_rig(base / "other.bag", "ros1", rig).path)
    synthesize_release(base / "ZJH-VO", {"Floor_01/traj_2": RigOptions(**SMALL)})
    out["default"].append(base / "ZJH-VO")
    write_kitti(base / "kitti", "05", n=20)
    out["default"].append(base / "kitti" / "dataset" / "sequences" / "05")
    write_nclt(base / "nclt", n=20)
    out["default"].append(base / "nclt")
    write_oxford(base / "oxford", n=20)
    out["default"].append(base / "oxford" / "2019-01-11-12-26-55")
    return out


# ---------------------------------------------------------------------------------------------
# taking a snapshot


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    return h.hexdigest()


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _is_float(t: pa.DataType) -> bool:
    if pa.types.is_floating(t):
        return True
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        return _is_float(t.value_type)
    return False


def _exact(column: pa.ChunkedArray) -> str:
    """A digest of a column whose values are not computed floats, as Arrow IPC."""
    t = pa.table({"c": column.combine_chunks()})
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, t.schema) as w:
        w.write_table(t)
    return _digest(sink.getvalue().to_pybytes())


def table_entry(path: Path) -> dict[str, Any]:
    """The table's schema (with its metadata), and each column: float columns as their values
    (compared within a tolerance), every other column as a digest of its values (exact)."""
    t = pq.read_table(path)
    cols: dict[str, Any] = {}
    for field, col in zip(t.schema, t.columns, strict=True):
        if _is_float(field.type):
            cols[field.name] = {"type": str(field.type), "values": col.to_pylist()}
        else:
            cols[field.name] = {"type": str(field.type), "sha256": _exact(col)}
    return {
        "rows": t.num_rows,
        "schema": t.schema.to_string(show_schema_metadata=False),
        "metadata": {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()},
        "columns": cols,
    }


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "backslashreplace")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _fingerprint(data: bytes) -> dict[str, Any]:
    """An image as comparable pixels: its decoded shape and the mean of each channel over a
    2 x 2 grid of cells (a byte changed in its coded data moves them by many grey levels;
    another OpenCV's encoder or decoder, by a fraction of one)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        return {"decodes": False, "bytes": len(data)}
    img = img.reshape(img.shape[0], img.shape[1], -1).astype(np.float64)
    rows = np.array_split(np.arange(img.shape[0]), 2)
    cols = np.array_split(np.arange(img.shape[1]), 2)
    cells = [
        [round(float(v), 3) for v in img[r][:, c].mean(axis=(0, 1))] for r in rows for c in cols
    ]
    return {"shape": list(img.shape), "cells": cells}


def _images(g: h5py.Group) -> dict[str, Any]:
    """A camera's images (``bytes`` cut at ``offsets``), each as ``_fingerprint``; whether the
    offsets start at 0, never decrease and end at the bytes' end. The bytes themselves are
    OpenCV's encoder's (the synthesised sources', or zjhvo's where it re-encodes), which differ
    between OpenCV versions as a computed float does between CPUs; that the stored bytes are
    the source's own is tested where the source's bytes are known (test_published, test_convert)."""
    data, off = g["bytes"][()], g["offsets"][()]
    whole = bool(off.size and off[0] == 0 and np.all(np.diff(off) >= 0) and off[-1] == data.size)
    images = [_fingerprint(data[a:b].tobytes()) for a, b in zip(off[:-1], off[1:], strict=True)]
    return {"offsets_whole": whole, "images": images if whole else []}


def h5_entry(path: Path) -> dict[str, Any]:
    """Every group's and dataset's attributes, and each dataset's dtype, shape and values: a
    digest for integers (stamps: exact), the values of a float dataset, and a camera's images as
    ``_images`` (its ``bytes`` and ``offsets`` by their dtype and rank)."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as h:
        out["/"] = {k: _attr(h.attrs[k]) for k in sorted(h.attrs)}

        def visit(name: str, obj: Any) -> None:
            entry: dict[str, Any] = {"attrs": {k: _attr(obj.attrs[k]) for k in sorted(obj.attrs)}}
            if isinstance(obj, h5py.Group) and "bytes" in obj and "offsets" in obj:
                entry.update(_images(obj))
            elif isinstance(obj, h5py.Dataset) and name.rsplit("/", 1)[-1] in ("bytes", "offsets"):
                entry.update(dtype=str(obj.dtype), rank=len(obj.shape))
            elif isinstance(obj, h5py.Dataset):
                data = obj[()]
                entry.update(dtype=str(obj.dtype), shape=list(obj.shape))
                if obj.dtype.kind == "f":
                    entry["values"] = np.asarray(data).tolist()
                else:
                    entry["sha256"] = _digest(np.ascontiguousarray(data).tobytes())
            out[name] = entry

        h.visititems(visit)
    return out


def _rebased(v: Any, base: Path) -> Any:
    """``v`` with the folder the test wrote into as ``$BASE`` in every string."""
    if isinstance(v, str):
        return v.replace(str(base), "$BASE")
    if isinstance(v, dict):
        return {k: _rebased(x, base) for k, x in v.items()}
    if isinstance(v, list):
        return [_rebased(x, base) for x in v]
    return v


def _source_digest(source: dict[str, Any]) -> str:
    """The digest of a source as ``sequence.json`` records it, computed here: the sha256 of the
    file, or of a tree's ``<sha256>  <relpath>`` lines, one a file, sorted by path."""
    top = Path(source["path"])
    if top.is_file():
        return _file_sha256(top)
    names = sorted(f["path"] for f in source["files"])
    lines = "\n".join(f"{_file_sha256(top / n)}  {n}" for n in names)
    return hashlib.sha256(lines.encode()).hexdigest()


def _recovery_sizes(doc: dict[str, Any], top: Path) -> None:
    """A cut recording's sizes (of bytes an encoder wrote) as whether they add up: the file's
    size, the bytes lost after the cut chunk's start, and the warning that names them."""
    rec = doc.get("recovery") or {}
    size, cut = rec.get("file_size"), rec.get("truncated") or {}
    if size is None or not top.is_file():
        return
    rec["file_size"] = "its size" if size == top.stat().st_size else size
    lost = cut.get("bytes_lost")
    if lost is not None and lost == size - cut.get("at_byte", -1):
        cut["bytes_lost"] = "its size less at_byte"
        doc["warnings"] = [w.replace(f"lost {lost} bytes", "lost N bytes") for w in doc["warnings"]]


def sequence_doc(path: Path, base: Path) -> dict[str, Any]:
    """``sequence.json`` without the writer's version and the sources' modification times; the
    source's digest (of files that hold computed floats) as whether it is its files' digest."""
    doc = json.loads(path.read_text())
    doc.pop("writer", None)
    source = doc["source"]
    for f in source.get("files", []):
        f.pop("mtime_ns", None)
    if "sha256" in source:
        ok = source["sha256"] == _source_digest(source)
        source["sha256"] = "the digest of its files" if ok else source["sha256"]
    # the sizes of files an encoder wrote (the synthesised sources), as whether they are so
    top = Path(source["path"])
    sizes = []  # each listed file's size now (stat once)
    for f in source.get("files", []):
        p = top if top.is_file() else top / f["path"]
        sizes.append(p.stat().st_size if p.is_file() else None)
        if "size" in f:
            f["size"] = "its size" if sizes[-1] == f["size"] else f["size"]
    _recovery_sizes(doc, top)
    if "size" in source:
        total = sum(n or 0 for n in sizes)
        source["size"] = "its files' size" if total == source["size"] else source["size"]
    return _rebased(doc, base)


def _checksums(seq: Path) -> dict[str, Any]:
    """The files ``checksums.sha256`` names, and whether each digest is that file's now (the
    digests themselves are of bytes that hold computed floats)."""
    names, agree = [], []
    for line in seq.joinpath("checksums.sha256").read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        name = name.lstrip("*")
        names.append(name)
        agree.append((seq / name).is_file() and _file_sha256(seq / name) == digest)
    return {"files": names, "agree": agree}


def _report(report: dict[str, Any], root: Path, base: Path) -> dict[str, Any]:
    """The report without its times and versions; each ``gt_sha256`` replaced by whether it is
    the digest of the file it names, the inputs without their digests."""
    r = dict(report)
    r.pop("created", None)
    r.pop("zjhvo", None)
    r["inputs"] = [
        {
            k: ({kk: vv for kk, vv in v.items() if kk != "sha256"} if isinstance(v, dict) else v)
            for k, v in inp.items()
        }
        for inp in r.get("inputs", [])
    ]
    seqs = {}
    for name, m in r.get("sequences", {}).items():
        m = dict(m)
        if "gt_sha256" in m:
            frames = root / name / "frames.parquet"
            ok = frames.is_file() and _file_sha256(frames) == m["gt_sha256"]
            m["gt_sha256"] = "the digest of frames.parquet" if ok else m["gt_sha256"]
        seqs[name] = m
    r["sequences"] = seqs
    return _rebased(json.loads(json.dumps(r)), base)


def snapshot(
    root: Path,
    base: Path,
    report: dict[str, Any] | None = None,
    files: dict[str, Path] | None = None,
) -> dict[str, Any]:
    """The root's comparable contents (see the module text); ``base``: the folder the sources
    and the root are in (shown as ``$BASE``); ``files``: other text files to keep, by key."""
    manifest = json.loads((root / "zjhvo.json").read_text())
    for key in ("writer", "updated", "created"):
        manifest.pop(key, None)
    snap: dict[str, Any] = {"manifest": _rebased(manifest, base)}
    for seq in sorted(p for p in root.iterdir() if p.is_dir()):
        entry: dict[str, Any] = {}
        for f in sorted(seq.iterdir()):
            if f.name == "sequence.json":
                entry[f.name] = sequence_doc(f, base)
            elif f.suffix == ".parquet":
                entry[f.name] = table_entry(f)
            elif f.suffix == ".h5":
                entry[f.name] = h5_entry(f)
            elif f.name == "checksums.sha256":
                entry[f.name] = _checksums(seq)
            elif f.suffix in (".yaml", ".json", ".txt"):
                entry[f.name] = f.read_text().replace(str(base), "$BASE").splitlines()
            elif f.is_file():
                entry[f.name] = _digest(f.read_bytes())
            else:
                entry[f.name] = sorted(p.name for p in f.rglob("*"))
        snap[seq.name] = entry
    if report is not None:
        snap["eval"] = _report(report, root, base)
    for key, path in (files or {}).items():
        snap[key] = path.read_text().replace(str(base), "$BASE").splitlines()
    return snap


# ---------------------------------------------------------------------------------------------
# comparing two snapshots


@dataclass(frozen=True)
class Tol:
    """``|got - want| <= atol + rtol * |want|``."""

    rtol: float
    atol: float
    why: str


# The first rule whose pattern is found in a value's path (``key/key/...``, as ``differences``
# names it) gives its tolerance. One ulp of a float64 is 2.2e-16 of it; a float32 column stores
# a float64 result rounded, and a last-bit change upstream may round it one float32 ulp away.
TOLERANCES: tuple[tuple[str, Tol], ...] = (
    ("/cells/", Tol(0.0, 1.0, "an image cell's mean grey level: another OpenCV's codec")),
    ("eval/", Tol(1e-9, 1e-12, "metrics: sums and SVDs over every pose")),
    ("pred.tum", Tol(0.0, 1.01e-6, "written by the test with 6 decimals")),
    (" (float)/", Tol(2.4e-7, 1e-9, "float32: one float32 ulp")),
    (
        "/x (double)/",
        Tol(1e-13, 1e-9, "positions in metres (maps up to 5.7e6 m: an ulp is 1e-9 m)"),
    ),
    ("/y (double)/", Tol(1e-13, 1e-9, "positions in metres")),
    ("/z (double)/", Tol(1e-13, 1e-9, "positions in metres")),
    ("/tx (double)/", Tol(1e-13, 1e-9, "relative positions in metres")),
    ("/ty (double)/", Tol(1e-13, 1e-9, "relative positions in metres")),
    ("", Tol(1e-13, 1e-12, "angles, quaternions, intrinsics, extrinsics, seconds")),
)


def tolerance(path: str) -> Tol:
    for pattern, tol in TOLERANCES:
        if pattern in path:
            return tol
    raise AssertionError("the last rule matches every path")


# a number standing alone in a text (not a part of a word, a name or a digest)
_NUMBER = re.compile(
    r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+(?=[eE]))(?:[eE][-+]?\d+)?(?![\w.])|"
    r"(?<![\w.])[-+]?(?:nan|inf|\.nan|\.inf)(?![\w.])",
    re.IGNORECASE,
)


def _floats_in(text: str) -> tuple[list[str], list[float]]:
    """The text's parts around its floats, and the floats."""
    parts, numbers, at = [], [], 0
    for m in _NUMBER.finditer(text):
        parts.append(text[at : m.start()])
        numbers.append(float(m.group().replace(".nan", "nan").replace(".inf", "inf")))
        at = m.end()
    parts.append(text[at:])
    return parts, numbers


def _close(got: float, want: float, tol: Tol) -> bool:
    if math.isnan(want) or math.isnan(got):
        return math.isnan(want) and math.isnan(got)
    if math.isinf(want) or math.isinf(got):
        return got == want
    return abs(got - want) <= tol.atol + tol.rtol * abs(want)


def _walk(got: Any, want: Any, path: str) -> Iterator[str]:
    if isinstance(want, dict) and isinstance(got, dict):
        if list(got) != list(want):
            missing = [k for k in want if k not in got]
            extra = [k for k in got if k not in want]
            yield (
                f"{path}: keys differ (missing {missing}, new {extra})"
                if missing or extra
                else f"{path}: keys in another order: {list(got)} (was {list(want)})"
            )
        for k in want:
            if k in got:
                yield from _walk(got[k], want[k], f"{path}/{k}")
        return
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            yield f"{path}: {len(got)} items (was {len(want)})"
            return
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            yield from _walk(g, w, f"{path}/{i}")
        return
    if isinstance(want, float) or isinstance(got, float):
        # a float stays a float (an int where a float was is a change of type)
        if type(got) is not type(want) or not _close(got, want, tolerance(path)):
            yield f"{path}: {got!r} (was {want!r}; {tolerance(path)})"
        return
    if isinstance(want, str) and isinstance(got, str) and got != want:
        gp, gn = _floats_in(got)
        wp, wn = _floats_in(want)
        tol = tolerance(path)
        if gp != wp or not all(_close(g, w, tol) for g, w in zip(gn, wn, strict=True)):
            yield f"{path}: {got!r} (was {want!r}; {tol})"
        return
    if type(got) is not type(want) or got != want:
        yield f"{path}: {got!r} (was {want!r})"


def differences(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    """Where ``got`` is not the same results as ``want`` (see the module text), one line each.
    A table column's path holds its type, ``frames.parquet/columns/x (double)/values/3``."""
    return list(_walk(_typed(got), _typed(want), ""))


def _typed(snap: Any) -> Any:
    """The snapshot with each table column's type in its key, for ``TOLERANCES``."""
    if isinstance(snap, dict):
        out = {}
        for k, v in snap.items():
            if k == "columns" and isinstance(v, dict):
                out[k] = {
                    f"{name} ({c.get('type')})" if isinstance(c, dict) else name: c
                    for name, c in v.items()
                }
            else:
                out[k] = _typed(v)
        return out
    if isinstance(snap, list):
        return [_typed(v) for v in snap]
    return snap
