"""The on-disk layout (schema version 1): paths, the root manifest, names, checksums."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
import tempfile
from collections.abc import Iterator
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
PAIRS_STATS = "pairs_stats.png"
CHECKSUMS = "checksums.sha256"
TMP_PREFIX = ".tmp-"
OLD_PREFIX = ".old-"


RESERVED = frozenset({MANIFEST.lower()})  # names of the root itself, never a sequence


def sanitise_name(name: str) -> str:
    """A safe folder name: letters, digits, ``_ . -``; no leading dot; never empty; never one of
    the root's own names (``zjhvo.json`` becomes ``zjhvo.json_seq``)."""
    s = _safe(name)
    if not s:
        raise LayoutError(f"cannot derive a sequence name from {name!r}")
    if s.lower() in RESERVED:
        s = f"{s}_seq"
    return s


def check_sequence_name(root: Path, name: object, where: Path) -> str:
    """``name`` as read from a file, if it is a name ``sanitise_name`` could have made and it
    resolves to a folder directly inside ``root`` (not through a link elsewhere)."""
    if not isinstance(name, str) or not name or name != _safe(name) or name.lower() in RESERVED:
        raise LayoutError(
            f"{name!r} is not a valid sequence name",
            path=where,
            hint="sequence names are letters, digits and _ . - (no paths); fix or remove the entry",
        )
    p = root / name
    if p.is_symlink() or (p.exists() and p.resolve().parent != root.resolve()):
        raise LayoutError(
            f"sequence {name!r} is a link out of the root",
            path=p,
            hint="sequences must be real folders inside the root",
        )
    return name


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._-")[:120]


def host_id() -> str:
    """This host's name as it appears in draft names (no ``-``)."""
    import socket

    return re.sub(r"[^A-Za-z0-9_.]+", "_", socket.gethostname()) or "host"


def writer_id() -> str:
    return f"zjhvo {__version__}"


def _create_exclusive(folder: Path, stem: str) -> tuple[int, Path]:
    """A new file ``folder/.<stem>.<random>.tmp`` opened for writing: created exclusively, never
    through a link, with the mode the umask gives (``0o666 & ~umask``, unlike ``mkstemp``'s 0600)."""
    flags = (
        os.O_WRONLY
        | os.O_CREAT
        | os.O_EXCL
        | getattr(os, "O_NOFOLLOW", 0)
        | getattr(os, "O_CLOEXEC", 0)
    )
    for _ in range(100):
        tmp = folder / f".{stem}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise OutputError("cannot create a temporary file", path=folder)  # pragma: no cover


def create_temporary(path: Path) -> tuple[int, Path]:
    """``(fd, temporary path)`` beside ``path``, opened for writing (see ``_create_exclusive``)."""
    try:
        return _create_exclusive(path.parent, path.name)
    except OSError as err:
        raise OutputError(
            f"cannot write here: {err.strerror}", path=path, hint="choose a folder you can write"
        ) from err


def ensure_parent(path: Path) -> None:
    """Create the folder that will hold ``path`` (an ``OutputError`` that says why if it cannot)."""
    parent = Path(path).parent
    if parent.is_dir():
        return
    if parent.exists():
        raise OutputError(
            "is not a folder", path=parent, hint=f"choose another place for {Path(path).name}"
        )
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"cannot create the folder: {err.strerror}",
            path=parent,
            hint="choose a place you can write",
        ) from err


@contextlib.contextmanager
def atomic_output(path: str | Path, mkdir: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; on success it replaces ``path`` in one
    step (so readers never see half a file, and a link planted at ``path`` is replaced, never
    written through). On any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    if mkdir:
        ensure_parent(path)
    fd, tmp = create_temporary(path)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes, mkdir: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (see ``atomic_output``), synced to disk."""
    with atomic_output(path, mkdir) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def save_figure(fig: Any, path: str | Path, dpi: int = 80) -> None:
    """Save a matplotlib figure atomically (see ``atomic_output``) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_output(path, mkdir=True) as tmp:
            fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png", dpi=dpi)
    finally:
        plt.close(fig)


def atomic_write_text(path: str | Path, text: str, mkdir: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically, with the umask's file mode."""
    atomic_write_bytes(path, text.encode(), mkdir)


def check_writable_root(root: Path) -> None:
    """Create ``root`` if needed; raise ``OutputError`` if it cannot hold a dataset."""
    if root.exists() and not root.is_dir():
        raise OutputError(
            "output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)"
        )
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"cannot create the output folder: {err.strerror}",
            path=root,
            hint="choose a folder you can write (-o DIR)",
        ) from err
    if not root.is_dir():
        raise OutputError(
            "output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)"
        )
    manifest = root / MANIFEST
    foreign = [
        p
        for p in root.iterdir()
        if not p.name.startswith(".") and not (p / SEQUENCE_JSON).is_file()
    ]
    if not manifest.exists() and foreign:
        # a non-empty folder that is not a zjhvo root (sequences alone are a root whose first
        # convert was killed before it wrote zjhvo.json): refuse rather than mix
        raise OutputError(
            "output folder is not empty and is not a zjhvo dataset",
            path=root,
            hint="give an empty folder or an existing zjhvo root",
        )
    try:
        fd, tmp = tempfile.mkstemp(dir=root, prefix=".probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise OutputError(
            f"output folder is not writable: {err.strerror}",
            path=root,
            hint="fix its permissions or choose another folder (-o DIR)",
        ) from err


def read_manifest(root: Path) -> dict[str, Any]:
    path = root / MANIFEST
    if not path.is_file():
        raise LayoutError(
            "not a zjhvo dataset (no zjhvo.json)",
            path=root,
            hint="convert recordings into it first: zjhvo convert SRC -o ROOT",
        )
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
    for name in doc["sequences"]:
        check_sequence_name(root, name, path)
    return doc


LOCK = ".zjhvo.lock"


@contextlib.contextmanager
def root_lock(root: Path) -> Iterator[None]:
    """An exclusive lock on the root (``fcntl.flock`` on ``<root>/.zjhvo.lock``): writers of the
    root manifest hold it, so concurrent converts into one root keep every sequence."""
    import fcntl

    try:
        fd = os.open(root / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as err:
        raise OutputError(
            f"cannot open the root's lock file: {err.strerror}",
            path=root / LOCK,
            hint="it must be a plain file the writer can open (not a link); remove it if unsure",
        ) from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def refresh_manifest(root: Path) -> None:
    """Rewrite the manifest from the complete sequences on disk, under the root lock (the listing
    and the write are one step, so a sequence another process published meanwhile stays)."""
    with root_lock(root):
        write_manifest(root, [p.name for p in sequence_dirs(root)])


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
    return sorted(
        p
        for p in root.iterdir()
        if p.is_dir() and not p.name.startswith(".") and (p / SEQUENCE_JSON).is_file()
    )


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


def update_checksums(seq_dir: Path, names: list[str]) -> None:
    """Re-hash only ``names`` in ``checksums.sha256`` (the other entries are kept as they are);
    names whose file is gone are dropped. Without a checksums file, every file is hashed."""
    try:
        sums = read_checksums(seq_dir)
    except LayoutError:
        write_checksums(seq_dir)
        return
    for n in names:
        p = seq_dir / n
        if p.is_file():
            sums[n] = sha256_file(p)
        else:
            sums.pop(n, None)
    atomic_write_text(seq_dir / CHECKSUMS, "".join(f"{d}  {n}\n" for n, d in sorted(sums.items())))


def checksums_match(seq_dir: Path, names: list[str]) -> bool:
    """Whether every one of ``names`` exists and is listed in ``checksums.sha256`` with its digest."""
    try:
        sums = read_checksums(seq_dir)
    except LayoutError:
        return False
    return all((seq_dir / n).is_file() and sums.get(n) == sha256_file(seq_dir / n) for n in names)


def remove_partial_files(folder: Path, names: list[str]) -> None:
    """Temporary files of ``atomic_output`` for ``names`` left by a killed run (``.NAME.*.tmp``)."""
    for n in names:
        for p in folder.glob(f".{n}.*.tmp"):
            if p.is_file() and not p.is_symlink():
                p.unlink(missing_ok=True)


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
