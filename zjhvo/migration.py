"""``zjhvo migrate ROOT``: bring a root of schema version 1 to version 2, in place.

One sequence at a time, under the root lock: the sequence is written anew as a draft
(``.tmp-<name>-...``: images re-laid as ``bytes`` + ``offsets``, ``pairs.parquet`` with a
dictionary ``kind`` and float32 derived columns, the documents with version 2, the other files
copied), verified against the old copy (every image byte, every stamp and attribute, every table
column, the documents apart from their version), then swapped in by ``SequenceDraft.publish``
(the old copy is moved aside and removed only after). The manifest says version 2 once every
sequence does. A run killed at any moment leaves drafts and moved-aside copies that the next run
(or a convert) clears or restores before it starts, so running it again finishes the job.
A sequence that does not validate (files that do not match its ``checksums.sha256``, shapes
or sizes that do not fit its ``sequence.json``, links, FIFOs, an ``images.h5`` with HDF5 filters,
chunks zjhvo never writes or camera attributes of the wrong type) is not migrated: that would bake
the damage in under fresh checksums, or read what a crafted file declares. The error names the
file.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from .calibration import RigCalibration
from .errors import LayoutError, OutputError
from .inputs import kind_of
from .layout.checksums import sha256_file
from .layout.documents import SequenceInfo
from .layout.draft import SequenceDraft, heal_root
from .layout.files import is_partial_file
from .layout.manifest import read_manifest, root_lock, write_manifest
from .layout.names import (
    CALIBRATION,
    CHECKSUMS,
    IMAGES,
    OLD_PREFIX,
    PAIRS,
    SEQUENCE_JSON,
    TMP_PREFIX,
)
from .layout.pairs_table import (
    FLOAT32,
    PairsWriter,
    count_pairs,
    iter_pair_batches,
    kind_is_high,
    read_pairs_meta,
)
from .layout.schema import READABLE, SCHEMA_VERSION
from .yamlio import safe_load

log = logging.getLogger(__name__)

_REWRITTEN = (IMAGES, SEQUENCE_JSON, CALIBRATION, PAIRS, CHECKSUMS)
_PAIR_EXACT = ("i", "j", "tx", "ty", "dyaw")


@dataclass(frozen=True, slots=True)
class SequenceMigration:
    """What ``migrate`` did (or, with ``dry_run``, would do) to one sequence."""

    sequence: str
    status: str  # migrated | current | would-migrate
    from_version: int
    #: images and their bytes (for would-migrate: the size of images.h5, read without opening it)
    images: int = 0
    image_bytes: int = 0
    pairs: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def migrate(
    root: str | Path, dry_run: bool = False, progress: bool = False
) -> list[SequenceMigration]:
    """Migrate every sequence of ``root`` to schema version 2 (see the module's docstring).

    A root already at version 2 is left untouched (nothing written). ``dry_run``: report what
    would be migrated and write nothing.
    """
    from .storage import is_url

    if is_url(root):
        raise OutputError(
            "migrate rewrites images.h5 in place and needs a folder: a root on object storage "
            "cannot be migrated there",
            path=str(root),
            hint="copy the root to a folder, zjhvo migrate it, then upload the folder",
        )
    root = Path(root).expanduser()
    manifest = read_manifest(root, versions=READABLE)
    names = list(manifest.sequences)
    leftovers = [*root.glob(f"{TMP_PREFIX}*"), *root.glob(f"{OLD_PREFIX}*")]
    if dry_run or (manifest.schema_version == SCHEMA_VERSION and not leftovers):
        plan = [_plan(root, n) for n in names if (root / n / SEQUENCE_JSON).is_file()]
        if dry_run or all(p.status == "current" for p in plan):
            return plan
    out = []
    with root_lock(root):
        heal_root(root)  # a killed run's drafts and moved-aside copies
        from tqdm import tqdm

        for name in tqdm(names, desc="migrate", unit="seq", disable=not progress):
            seq = root / name
            doc = seq / SEQUENCE_JSON
            if doc.exists() and not doc.is_file():
                raise LayoutError(
                    f"is {kind_of(doc.stat().st_mode)}, not a regular file: not migrated",
                    path=doc,
                    hint="restore the sequence's own sequence.json, then migrate again",
                )
            if not doc.is_file():
                raise LayoutError(
                    "listed in zjhvo.json but missing (or without sequence.json)",
                    path=seq,
                    hint="restore it, or remove it from zjhvo.json, then migrate again",
                )
            p = _plan(root, name)
            out.append(_migrate_sequence(root, name) if p.status != "current" else p)
        if manifest.schema_version != SCHEMA_VERSION or any(m.status == "migrated" for m in out):
            write_manifest(root, names)  # a version-2 root only healed: its manifest as it was
    return out


def _plan(root: Path, name: str) -> SequenceMigration:
    seq = root / name
    info = SequenceInfo.load(seq / SEQUENCE_JSON, versions=READABLE)
    v = info.schema_version
    if v == SCHEMA_VERSION:
        return SequenceMigration(name, "current", v)
    pairs = count_pairs(seq / PAIRS) if (seq / PAIRS).is_file() else 0
    return SequenceMigration(
        name, "would-migrate", v, images=info.counts.frames * len(info.cameras),
        image_bytes=(seq / IMAGES).stat().st_size, pairs=pairs,
    )  # fmt: skip


def _migrate_sequence(root: Path, name: str) -> SequenceMigration:
    t0 = time.perf_counter()
    src = root / name
    _check_intact(src)
    info = SequenceInfo.load(src / SEQUENCE_JSON, versions=(1,))
    draft = SequenceDraft(root, name)
    try:
        for p in sorted(src.iterdir()):
            if p.is_symlink():
                raise LayoutError(
                    "is a symbolic link: roots hold real files", path=p, hint="replace it"
                )
            if p.name in _REWRITTEN or (p.is_file() and is_partial_file(p)):
                continue  # rewritten below, or a temporary of a killed writer; the rest is kept
            if p.is_dir():
                shutil.copytree(p, draft.dir / p.name, symlinks=True)
            else:
                shutil.copy2(p, draft.dir / p.name)
        n_img, n_bytes = _images_v1_to_v2(src / IMAGES, draft.dir / IMAGES, info.cameras)
        n_pairs = 0
        if (src / PAIRS).is_file():
            n_pairs = _pairs_v1_to_v2(src / PAIRS, draft.dir / PAIRS)
        RigCalibration.load(src / CALIBRATION, versions=(1,)).save(draft.dir / CALIBRATION)
        draft.write_info(info.with_version(SCHEMA_VERSION))
        verify_migrated(src, draft.dir)
        draft.publish(overwrite=True)
    except BaseException:
        draft.discard()
        raise
    log.info("%s: migrated to schema version %d", name, SCHEMA_VERSION)
    return SequenceMigration(
        name, "migrated", 1, n_img, n_bytes, n_pairs, round(time.perf_counter() - t0, 3)
    )


def _check_intact(seq: Path) -> None:
    """A ``LayoutError`` naming the file of the first ``validate`` finding of the version-1
    sequence ``seq``: a damaged or crafted sequence is never rewritten (its shapes, sizes and
    checksums are checked before any array is read)."""
    from .validation import validate_sequence  # the checks of `zjhvo validate`, nothing else

    found = validate_sequence(seq, root_version=1)
    if found:
        first = found[0]
        more = f" (and {len(found) - 1} more findings)" if len(found) > 1 else ""
        raise LayoutError(
            f"{first.problem}{more}: not migrated",
            path=seq / first.file if first.file else seq,
            hint=f"zjhvo validate {seq.parent} lists what is wrong; restore the files or "
            "re-convert the sequence, then migrate again",
        )


def _images_v1_to_v2(src: Path, dst: Path, cameras: tuple[str, ...]) -> tuple[int, int]:
    """Copy every image of a version-1 store into a new version-2 store, frame by frame."""
    total = 0
    import h5py  # h5py on first use: `zjhvo migrate` of a wrong path answers at once

    from .layout.images import (
        ImageWriter,
        camera_attrs,
        file_version,
        read_all,
        stored_dataset,
        v1_images,
    )

    with h5py.File(src, "r") as f:
        if file_version(f) != 1:
            raise LayoutError(f"images.h5 has schema version {file_version(f)}, not 1", path=src)
        # every dataset's storage and every camera's attributes checked before the first read
        # (``_check_intact`` did so already: a store that changed since is refused here)
        ds = {c: v1_images(f, c, src) for c in cameras}
        attrs = {c: camera_attrs(f[c], src) for c in cameras}
        stamps = {c: read_all(stored_dataset(f, f"{c}/t_ns", src), src) for c in cameras}
        n = ds[cameras[0]].shape[0]
        w = ImageWriter(dst, cameras)
        try:
            for c in cameras:
                a = dict(attrs[c])
                w.describe(
                    c, a.pop("codec", "jpeg"), a.pop("encoded_by", "source"), **a
                )  # fmt: skip
            step = 256
            for a0 in range(0, n, step):
                b0 = min(n, a0 + step)
                block = {c: read_all(ds[c], src, slice(a0, b0)) for c in cameras}
                for k in range(b0 - a0):
                    im = {c: block[c][k].tobytes() for c in cameras}
                    total += sum(len(x) for x in im.values())
                    w.append(im, {c: int(stamps[c][a0 + k]) for c in cameras})
            w.close()
        except BaseException:
            w.abandon()
            raise
    return n * len(cameras), total


def _pairs_v1_to_v2(src: Path, dst: Path) -> int:
    meta = read_pairs_meta(src)
    meta["schema_version"] = SCHEMA_VERSION
    w = PairsWriter(dst)
    try:
        for batch in iter_pair_batches(src):
            c = {n: batch.column(n).to_numpy(zero_copy_only=False) for n in batch.schema.names}
            c["high"] = np.asarray(c.pop("kind")) == "high"
            w.write(c)
        w.finish(meta)
    except BaseException:
        w.abort()
        raise
    return w.rows


def verify_migrated(old: Path, new: Path) -> None:
    """Raise ``LayoutError`` unless the version-2 sequence ``new`` holds what the version-1
    sequence ``old`` holds: every image byte, stamp and camera attribute; every table column
    (pairs: the derived floats as their float32 values); the documents apart from the version;
    the other files byte for byte."""
    _same_images(old, new)
    _same_pairs(old, new)
    for doc, load in ((SEQUENCE_JSON, json.loads), (CALIBRATION, safe_load)):
        x, y = load((old / doc).read_text()), load((new / doc).read_text())
        if {**x, "schema_version": 0} != {**y, "schema_version": 0}:
            raise _differ(new, doc)
    for p in old.iterdir():
        if p.is_file() and p.name not in _REWRITTEN and not is_partial_file(p):
            q = new / p.name
            if not q.is_file() or sha256_file(p) != sha256_file(q):
                raise _differ(new, p.name)


def _differ(new: Path, what: str) -> LayoutError:
    return LayoutError(
        f"the migrated copy differs from the original: {what}",
        path=new,
        hint="nothing was replaced; please report this with the sequence",
    )


def _same_images(old: Path, new: Path) -> None:
    """Every camera's images, stamps and attributes of ``old``'s store in ``new``'s."""
    import h5py

    from .layout.images import ImageReader, camera_attrs, read_all, stored_dataset, v1_images

    src = old / IMAGES
    cameras = SequenceInfo.load(old / SEQUENCE_JSON, versions=(1,)).cameras
    with h5py.File(src, "r") as f:
        r = ImageReader(new / IMAGES)
        try:
            for c in cameras:
                ds = v1_images(f, c, src)
                if r.count(c) != ds.shape[0]:
                    raise _differ(new, f"camera {c} has {r.count(c)} images, not {ds.shape[0]}")
                if not np.array_equal(
                    r.t_ns(c), read_all(stored_dataset(f, f"{c}/t_ns", src), src)
                ):
                    raise _differ(new, f"camera {c} stamps")
                want = {"codec": "jpeg", "encoded_by": "source", **camera_attrs(f[c], src)}
                if r.attrs(c) != want:
                    raise _differ(new, f"camera {c} attributes {r.attrs(c)} != {want}")
                for a0 in range(0, ds.shape[0], 256):
                    block = read_all(ds, src, slice(a0, a0 + 256))
                    for k, img in enumerate(block):
                        if r.read(c, a0 + k).tobytes() != img.tobytes():
                            raise _differ(new, f"camera {c} image {a0 + k}")
        finally:
            r.close()


def _same_pairs(old: Path, new: Path) -> None:
    """``pairs.parquet`` in both copies or neither; its columns and metadata the same."""
    if (old / PAIRS).is_file() != (new / PAIRS).is_file():
        raise _differ(new, "pairs.parquet present in one copy only")
    if not (old / PAIRS).is_file():
        return
    a, b = pq.ParquetFile(old / PAIRS), pq.ParquetFile(new / PAIRS)
    if a.metadata.num_rows != b.metadata.num_rows:
        raise _differ(new, "pairs.parquet row count")
    for n in a.schema_arrow.names:
        x = a.read(columns=[n]).column(0)
        y = b.read(columns=[n]).column(0)
        if n == "kind":
            same = np.array_equal(kind_is_high(x), kind_is_high(y))
        elif n in FLOAT32:
            same = np.array_equal(x.to_numpy().astype(np.float32), y.to_numpy())
        else:
            same = n in _PAIR_EXACT and np.array_equal(x.to_numpy(), y.to_numpy())
        if not same:
            raise _differ(new, f"pairs.parquet column {n}")
    ma, mb = read_pairs_meta(old / PAIRS), read_pairs_meta(new / PAIRS)
    if {**ma, "schema_version": 0} != {**mb, "schema_version": 0}:
        raise _differ(new, "pairs.parquet metadata")
