"""The on-disk layout (schema version 1): paths, the root manifest, names, checksums."""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ._version import __version__
from .errors import LayoutError, OutputError
from .schema import SCHEMA_VERSION, check_document, check_version

MANIFEST = "zjhvo.json"
SEQUENCE_JSON = "sequence.json"
CALIBRATION = "calibration.yaml"
FRAMES = "frames.parquet"
POSES = "poses.parquet"
IMAGES = "images.h5"
PAIRS = "pairs.parquet"
CHECKSUMS = "checksums.sha256"
TMP_PREFIX = ".tmp-"
OLD_PREFIX = ".old-"


def sanitise_name(name: str) -> str:
    """A safe folder name: letters, digits, ``_ . -``; no leading dot; never empty."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._-")
    if not s:
        raise LayoutError(f"cannot derive a sequence name from {name!r}")
    return s[:120]


def writer_id() -> str:
    return f"zjhvo {__version__}"


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable_root(root: Path) -> None:
    """Create ``root`` if needed; raise ``OutputError`` if it cannot hold a dataset."""
    if root.exists() and not root.is_dir():
        raise OutputError("output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create the output folder: {err.strerror}", path=root,
                          hint="choose a folder you can write (-o DIR)") from err
    if not root.is_dir():
        raise OutputError("output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)")
    manifest = root / MANIFEST
    if not manifest.exists() and any(p for p in root.iterdir() if not p.name.startswith(".")):
        # a non-empty folder that is not a zjhvo root: refuse rather than mix
        raise OutputError("output folder is not empty and is not a zjhvo dataset", path=root,
                          hint="give an empty folder or an existing zjhvo root")
    try:
        fd, tmp = tempfile.mkstemp(dir=root, prefix=".probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise OutputError(f"output folder is not writable: {err.strerror}", path=root,
                          hint="fix its permissions or choose another folder (-o DIR)") from err


def read_manifest(root: Path) -> dict[str, Any]:
    path = root / MANIFEST
    if not path.is_file():
        raise LayoutError("not a zjhvo dataset (no zjhvo.json)", path=root,
                          hint="convert recordings into it first: zjhvo convert SRC -o ROOT")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise LayoutError(f"zjhvo.json is not valid JSON: {err}", path=path) from err
    if not isinstance(doc, dict) or doc.get("format") != "zjhvo":
        raise LayoutError("zjhvo.json does not say format 'zjhvo'", path=path)
    check_version(doc.get("schema_version"), path)
    findings = check_document("zjhvo", doc)
    if findings:
        raise LayoutError("; ".join(findings), path=path)
    return doc


def write_manifest(root: Path, sequences: list[str]) -> None:
    doc = {
        "format": "zjhvo",
        "schema_version": SCHEMA_VERSION,
        "sequences": sorted(set(sequences)),
        "writer": writer_id(),
        "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    atomic_write_text(root / MANIFEST, json.dumps(doc, indent=2) + "\n")


def sequence_dirs(root: Path) -> list[Path]:
    """Complete sequence folders (those with a sequence.json), sorted by name."""
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / SEQUENCE_JSON).is_file())


def sha256_file(path: Path, bufsize: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()


def write_checksums(seq_dir: Path) -> None:
    lines = []
    for p in sorted(seq_dir.iterdir()):
        if p.is_file() and p.name != CHECKSUMS and not p.name.startswith("."):
            lines.append(f"{sha256_file(p)}  {p.name}")
    atomic_write_text(seq_dir / CHECKSUMS, "\n".join(lines) + "\n")


def read_checksums(seq_dir: Path) -> dict[str, str]:
    path = seq_dir / CHECKSUMS
    if not path.is_file():
        raise LayoutError("no checksums.sha256", path=seq_dir)
    out = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        digest, _, name = line.partition("  ")
        if len(digest) != 64 or not name:
            raise LayoutError(f"malformed line {n}", path=path)
        out[name] = digest
    return out
