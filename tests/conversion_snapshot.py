"""What conversion writes, as one comparable document: a root converted from one source of each
kind (recordings of every container, with faults, a cut file, a window, raw pixels, tf
localisation; the release, KITTI, NCLT and Oxford trees), its pairs, and an evaluation of a
drifted copy of its ground truth.

``snapshot(root, base, report)`` reads what was written with plain pyarrow, h5py and json (not
through zjhvo) and keeps every document whole and every table and image store as a digest of
its contents. Only what differs between two machines or two runs is left out: the folder the
test wrote into (``$BASE``), modification times, the writer's version, the times of writing
(the manifest's and the report's), and digests of whole files (``checksums.sha256``, the
report's inputs), whose bytes a pyarrow or HDF5 version may vary where the contents are the
same. A refactoring of the conversion path must leave it unchanged
(``tests/data/conversion_snapshot.json``; ``ZJHVO_UPDATE_SNAPSHOT=1`` rewrites it, for a change
that means to change the output).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from conftest import recording_path
from published_formats import write_kitti, write_nclt, write_oxford

from zjhvo.synth import Faults, RigOptions, synthesize, synthesize_release
from zjhvo.synth.other_rig import OtherCamera, OtherRig, synthesize_other_rig

SMALL = {"duration_s": 3.0, "width": 96, "height": 64}


def _text(path: Path, base: Path) -> str:
    """The file's text with the folder the test wrote into as ``$BASE``."""
    return path.read_text().replace(str(base), "$BASE")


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


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    return h.hexdigest()


def table_digest(path: Path) -> dict[str, Any]:
    """The table's schema (with its metadata) and a digest of its values, as Arrow IPC."""
    t = pq.read_table(path)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, t.schema) as w:
        w.write_table(t.combine_chunks())
    return {
        "rows": t.num_rows,
        "schema": t.schema.to_string(show_schema_metadata=False),
        "metadata": {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()},
        "sha256": _digest(sink.getvalue().to_pybytes()),
    }


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", "backslashreplace")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def h5_digest(path: Path) -> dict[str, Any]:
    """Every group's and dataset's attributes, and each dataset's dtype, shape and value digest."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as h:
        out["/"] = {k: _attr(h.attrs[k]) for k in sorted(h.attrs)}

        def visit(name: str, obj: Any) -> None:
            entry: dict[str, Any] = {"attrs": {k: _attr(obj.attrs[k]) for k in sorted(obj.attrs)}}
            if isinstance(obj, h5py.Dataset):
                data = obj[()]
                entry.update(
                    dtype=str(obj.dtype),
                    shape=list(obj.shape),
                    sha256=_digest(np.ascontiguousarray(data).tobytes()),
                )
            out[name] = entry

        h.visititems(visit)
    return out


def sequence_doc(path: Path, base: Path) -> dict[str, Any]:
    doc = json.loads(_text(path, base))
    doc.pop("writer", None)
    for f in doc["source"].get("files", []):
        f.pop("mtime_ns", None)
    return doc


# paths of the run, and digests of files whose bytes a library version may vary (their contents
# are compared table by table)
_UNSTABLE_INPUT = ("sha256",)


def _without_paths(v: Any) -> Any:
    """``v`` without its ``path`` entries (absolute, or relative to where the test ran)."""
    if isinstance(v, dict):
        return {k: _without_paths(x) for k, x in v.items() if k not in _UNSTABLE_INPUT}
    return v


def snapshot(root: Path, base: Path, report: dict[str, Any] | None = None) -> dict[str, Any]:
    """The root's comparable contents (see the module text); ``base``: the folder the sources
    and the root are in (shown as ``$BASE``)."""
    snap: dict[str, Any] = {"manifest": json.loads((root / "zjhvo.json").read_text())}
    for key in ("writer", "updated", "created"):
        snap["manifest"].pop(key, None)
    for seq in sorted(p for p in root.iterdir() if p.is_dir()):
        entry: dict[str, Any] = {}
        for f in sorted(seq.iterdir()):
            if f.name == "sequence.json":  # as written: its keys in their order
                entry[f.name] = json.dumps(sequence_doc(f, base), indent=1).splitlines()
            elif f.suffix == ".parquet":
                entry[f.name] = table_digest(f)
            elif f.suffix == ".h5":
                entry[f.name] = h5_digest(f)
            elif f.name == "checksums.sha256":  # file digests: of bytes a library version may vary
                entry[f.name] = sorted(line.split()[-1] for line in f.read_text().splitlines())
            elif f.suffix in (".yaml", ".json", ".txt"):
                entry[f.name] = _text(f, base).splitlines()
            elif f.is_file():
                entry[f.name] = _digest(f.read_bytes())
            else:
                entry[f.name] = sorted(p.name for p in f.rglob("*"))
        snap[seq.name] = entry
    if report is not None:
        r = dict(report)
        r.pop("created", None)
        r.pop("zjhvo", None)
        r["inputs"] = [
            {k: _without_paths(v) for k, v in inp.items()} for inp in r.get("inputs", [])
        ]
        snap["eval"] = json.dumps(r, indent=1).replace(str(base), "$BASE").splitlines()
    return snap
