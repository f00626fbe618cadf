"""The on-disk layout, owned here and nowhere else (schema version 2; version 1 read to migrate).

- ``names``: the files of a root and a sequence, safe sequence names, the writer's id;
- ``files``: atomic writes that never follow a link, the umask's file modes, partial-file cleanup;
- ``schema``: the machine-readable schema (``schema/``), version checks and the migrations;
- ``manifest``: ``zjhvo.json`` under the root lock; ``checksums``: ``checksums.sha256``;
- ``documents``: ``SequenceInfo``, the typed ``sequence.json`` (with its ``SourceInfo``,
  ``Topics`` and ``Recovery``), and ``Manifest``;
- ``calibration``: ``RigCalibration`` and ``CameraCalibration``, ``calibration.yaml`` (other
  programs' calibration files are read by ``zjhvo.calibration``, above this package);
- ``tables``: the Parquet tables; ``pairs_table``: ``pairs.parquet`` and its metadata;
- ``images``: ``images.h5``, writer and reader (public HDF5 calls only);
- ``draft``: a sequence written under a temporary name and published by one rename;
- ``remote``: a root on object storage read through ``zjhvo.storage`` (small files mirrored
  into the cache, images by ranged GETs); ``publish``: its manifest rewritten conditionally;
- ``root``: ``Root`` and ``Sequence``, the readers. (``zjhvo.migration``, above this package,
  brings version 1 to 2; ``zjhvo.inputs``, below it, reads files that may be hostile.)
- ``outdated``: sequences an older zjhvo converted with a reading since found wrong (the part
  it affects refused, with the command that re-converts).
"""

from __future__ import annotations

from .._lazy import lazy_getattr
from .checksums import (
    checksums_match,
    read_checksums,
    sha256_file,
    update_checksums,
    write_checksums,
)
from .files import (
    atomic_output,
    atomic_write_bytes,
    atomic_write_text,
    check_writable_root,
    create_temporary,
    ensure_parent,
    remove_partial_files,
    save_figure,
)
from .manifest import (
    LOCK,
    read_manifest,
    refresh_manifest,
    root_lock,
    sequence_dirs,
    write_manifest,
)
from .names import (
    CALIBRATION,
    CHECKSUMS,
    FRAMES,
    IMAGES,
    MANIFEST,
    OLD_PREFIX,
    PAIRS,
    PAIRS_STATS,
    POSES,
    SEQUENCE_JSON,
    TMP_PREFIX,
    check_sequence_name,
    host_id,
    sanitise_name,
    writer_id,
)
from .schema import SCHEMA_VERSION

__all__ = [
    "CALIBRATION",
    "CHECKSUMS",
    "FRAMES",
    "IMAGES",
    "LOCK",
    "MANIFEST",
    "Manifest",
    "OLD_PREFIX",
    "PAIRS",
    "PAIRS_STATS",
    "POSES",
    "SCHEMA_VERSION",
    "SEQUENCE_JSON",
    "TMP_PREFIX",
    "Root",
    "Sequence",
    "SequenceInfo",
    "atomic_output",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_sequence_name",
    "check_writable_root",
    "checksums_match",
    "create_temporary",
    "ensure_parent",
    "host_id",
    "read_checksums",
    "read_manifest",
    "refresh_manifest",
    "remove_partial_files",
    "root_lock",
    "sanitise_name",
    "save_figure",
    "sequence_dirs",
    "sha256_file",
    "update_checksums",
    "write_checksums",
    "write_manifest",
    "writer_id",
]

_LAZY = {
    "Root": ".root",
    "Sequence": ".root",
    "SequenceInfo": ".documents",
    "Manifest": ".documents",
}


#: The readers load on first use (they import OpenCV and the calibration model).
__getattr__ = lazy_getattr(__name__, _LAZY, globals())
