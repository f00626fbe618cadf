"""``zjhvo validate``: prove a converted root is intact, and list every finding."""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
import pyarrow.parquet as pq
import yaml

from . import layout
from .calibration import RigCalibration
from .dataset import local_dataset
from .errors import ZjhvoError
from .read.codecs import has_codec
from .schema import check_document, check_table


@dataclass(frozen=True, slots=True)
class Finding:
    sequence: str
    file: str
    problem: str

    def __str__(self) -> str:
        where = "/".join(x for x in (self.sequence, self.file) if x)
        return f"{where}: {self.problem}"

    def to_dict(self) -> dict[str, str]:
        return {"sequence": self.sequence, "file": self.file, "problem": self.problem}


def validate(
    root: str | Path,
    decode: bool = False,
    jobs: int | None = None,
    sequences: list[str] | None = None,
    progress: bool = False,
) -> list[Finding]:
    """All findings for ``root`` (empty when intact). ``decode`` fully decodes every JPEG
    (``progress``: with a progress bar over the images)."""
    root = Path(root)
    out: list[Finding] = []
    if not (root / layout.MANIFEST).is_file():
        layout.read_manifest(root)  # not a dataset at all: the LayoutError that says so
    try:
        manifest = layout.read_manifest(root)
    except ZjhvoError as err:
        return [Finding("", layout.MANIFEST, str(err))]
    listed = list(manifest["sequences"])
    on_disk = [p.name for p in layout.sequence_dirs(root)]
    for name in listed:
        if name not in on_disk:
            out.append(
                Finding(name, "", "listed in zjhvo.json but missing (or without sequence.json)")
            )
    for name in on_disk:
        if name not in listed:
            out.append(Finding(name, "", "on disk but not listed in zjhvo.json"))
    for p in root.iterdir():
        if p.is_symlink():
            out.append(
                Finding(
                    p.name, "", f"is a symbolic link (to {os.readlink(p)}): roots hold real folders"
                )
            )
        if p.name.startswith(layout.TMP_PREFIX):
            out.append(
                Finding(p.name, "", "unfinished conversion draft (a crashed or running convert)")
            )
    names = [n for n in listed if n in on_disk and (sequences is None or n in sequences)]
    for name in names:
        out += validate_sequence(root / name, decode=decode, jobs=jobs, progress=progress)
    return out


def validate_sequence(
    seq: Path, decode: bool = False, jobs: int | None = None, progress: bool = False
) -> list[Finding]:
    name = seq.name
    f: list[Finding] = []

    def add(file: str, problem: str) -> None:
        f.append(Finding(name, file, problem))

    for p in sorted(seq.rglob("*")):  # links inside a root: data from, or writes to, elsewhere
        if p.is_symlink():
            add(
                str(p.relative_to(seq)),
                f"is a symbolic link (to {os.readlink(p)}): roots hold real files",
            )
    # checksums first: a damaged file explains everything after it
    try:
        sums = layout.read_checksums(seq)
        for fname, digest in sums.items():
            p = seq / fname
            if not p.is_file():
                add(fname, "listed in checksums.sha256 but missing")
            elif layout.sha256_file(p) != digest:
                add(fname, "sha256 does not match checksums.sha256 (file changed or damaged)")
        for p in seq.iterdir():
            if (
                p.is_file()
                and p.name not in sums
                and p.name != layout.CHECKSUMS
                and not p.name.startswith(".")
            ):
                add(p.name, "not covered by checksums.sha256")
    except ZjhvoError as err:
        add(layout.CHECKSUMS, str(err))
    try:
        meta = json.loads((seq / layout.SEQUENCE_JSON).read_text())
        for problem in check_document("sequence", meta):
            add(layout.SEQUENCE_JSON, problem)
        if meta.get("schema_version") != 1:
            add(layout.SEQUENCE_JSON, f"schema_version {meta.get('schema_version')} is not 1")
        cams = list(meta.get("cameras", []))
    except (OSError, json.JSONDecodeError) as err:
        add(layout.SEQUENCE_JSON, f"unreadable: {err}")
        return f
    rig = None
    try:
        rig = RigCalibration.load(seq / layout.CALIBRATION)
        if list(rig.names) != cams:
            add(layout.CALIBRATION, f"cameras {list(rig.names)} differ from sequence.json {cams}")
    except (ZjhvoError, yaml.YAMLError) as err:
        add(layout.CALIBRATION, str(err))
    n = None
    try:
        t = pq.read_table(seq / layout.FRAMES)
        for problem in check_table("frames", t.schema):
            add(layout.FRAMES, problem)
        n = t.num_rows
        fr = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
        if not np.array_equal(fr["frame"], np.arange(n)):
            add(layout.FRAMES, "column 'frame' is not 0..N-1")
        if n > 1 and not np.all(np.diff(fr["t_ns"]) > 0):
            add(layout.FRAMES, "t_ns is not strictly increasing")
        hp = fr["has_pose"].astype(bool)
        q = np.stack([fr[k] for k in ("qx", "qy", "qz", "qw")], 1)[hp]
        xyz = np.stack([fr[k] for k in ("x", "y", "z")], 1)[hp]
        if not np.all(np.isfinite(q)) or not np.all(np.isfinite(xyz)):
            add(layout.FRAMES, "rows with has_pose hold NaN")
        elif q.size and np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) > 1e-6:
            add(layout.FRAMES, "rows with has_pose hold non-unit quaternions")
        if meta.get("counts", {}).get("frames") != n:
            add(
                layout.FRAMES,
                f"{n} rows but sequence.json counts {meta.get('counts', {}).get('frames')} frames",
            )
    except Exception as err:
        add(layout.FRAMES, f"unreadable: {err}")
    try:
        t = pq.read_table(seq / layout.POSES)
        for problem in check_table("poses", t.schema):
            add(layout.POSES, problem)
        pt = t.column("t_ns").to_numpy()
        if pt.size > 1 and not np.all(np.diff(pt) > 0):
            add(layout.POSES, "t_ns is not strictly increasing")
    except Exception as err:
        add(layout.POSES, f"unreadable: {err}")
    try:
        with h5py.File(seq / layout.IMAGES, "r") as h:
            for c in cams:
                try:
                    for part in ("jpeg", "t_ns"):
                        local_dataset(h, f"{c}/{part}", seq / layout.IMAGES)
                except ZjhvoError as err:
                    add(layout.IMAGES, f"camera {c}: {err.problem}")
                    continue
                if n is not None and (h[c]["jpeg"].shape[0] != n or h[c]["t_ns"].shape[0] != n):
                    add(layout.IMAGES, f"camera {c}: {h[c]['jpeg'].shape[0]} images for {n} frames")
                ct = h[c]["t_ns"][:]
                if ct.size > 1 and not np.all(np.diff(ct) > 0):
                    add(layout.IMAGES, f"camera {c}: t_ns is not strictly increasing")
    except OSError as err:
        add(layout.IMAGES, f"unreadable: {err}")
    if (seq / layout.PAIRS).is_file():
        try:
            for problem in check_table("pairs", pq.read_schema(seq / layout.PAIRS)):
                add(layout.PAIRS, problem)
        except Exception as err:
            add(layout.PAIRS, f"unreadable: {err}")
    if decode and rig is not None and n:
        f += _decode_all(seq, rig, n, jobs, progress)
    return f


def _decode_range(args: tuple[str, str, int, int, int, int]) -> list[tuple[str, int, str]]:
    path, cam, a, b, w, h = args
    bad = []
    with h5py.File(path, "r") as f:
        ds = f[cam]["jpeg"]
        raw = f[cam].attrs.get("codec", "jpeg")
        codec = raw.decode() if isinstance(raw, bytes) else str(raw)
        for k in range(a, b):
            buf = ds[k]
            if not has_codec(buf, codec):
                bad.append((cam, k, f"is not a {codec.upper()} (the codec named for {cam})"))
                continue
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
            if img is None:
                bad.append((cam, k, "does not decode"))
            elif img.shape[1] != w or img.shape[0] != h:
                bad.append(
                    (cam, k, f"decodes to {img.shape[1]}x{img.shape[0]}, calibration says {w}x{h}")
                )
    return bad


def _decode_all(
    seq: Path, rig: RigCalibration, n: int, jobs: int | None, progress: bool = False
) -> list[Finding]:
    jobs = jobs or os.cpu_count() or 1
    step = max(1, min(256, n // jobs + 1))
    tasks = [
        (str(seq / layout.IMAGES), c.name, a, min(n, a + step), c.width, c.height)
        for c in rig.cameras
        for a in range(0, n, step)
    ]
    out = []
    from tqdm import tqdm

    with (
        ProcessPoolExecutor(max_workers=jobs) as ex,
        tqdm(
            total=n * len(rig.cameras), unit="img", desc=f"decode {seq.name}", disable=not progress
        ) as bar,
    ):
        for task, bad in zip(tasks, ex.map(_decode_range, tasks), strict=True):
            bar.update(task[3] - task[2])
            out += [
                Finding(seq.name, layout.IMAGES, f"camera {c} frame {k}: {why}")
                for c, k, why in bad
            ]
    return out
