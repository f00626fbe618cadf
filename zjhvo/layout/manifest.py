"""The root manifest ``zjhvo.json``: read, written under the root lock, listed from disk."""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import LayoutError, NotARootError, OutputError, ZjhvoError
from ..inputs import DocumentError, load_json
from .documents import Manifest
from .files import atomic_write_text
from .names import MANIFEST, SEQUENCE_JSON, check_sequence_name, writer_id
from .schema import SCHEMA_VERSION, check_document, check_version


def read_manifest(root: Path, versions: tuple[int, ...] | None = None) -> Manifest:
    """``zjhvo.json`` checked against its schema; ``versions``: schema versions accepted besides
    this zjhvo's (an older one is otherwise refused with the migration to run)."""
    path = root / MANIFEST
    if not path.exists():  # one that is no regular file: refused by load_json below
        raise not_a_root(root)
    try:
        doc = load_json(path, follow=False)  # a file of the root: never through a link
    except OSError as err:
        raise LayoutError(f"cannot read zjhvo.json: {err.strerror}", path=path) from err
    except DocumentError as err:
        raise LayoutError(f"zjhvo.json {err}", path=path) from err
    if not isinstance(doc, dict) or doc.get("format") != "zjhvo":
        raise NotARootError(
            "not a zjhvo dataset: its zjhvo.json does not say format 'zjhvo'",
            path=path,
            hint="give the folder that zjhvo convert wrote (zjhvo convert SRC -o ROOT)",
        )
    if versions is None or doc.get("schema_version") not in versions:
        check_version(doc.get("schema_version"), path)
    findings = check_document("zjhvo", doc)
    if findings:
        raise LayoutError("; ".join(findings), path=path)
    for name in doc["sequences"]:
        check_sequence_name(root, name, path)
    return Manifest.from_dict(doc)


def not_a_root(root: Path) -> NotARootError:
    """The error for a path without a zjhvo.json, with the likely fix: a typo, a recording given
    where a root is wanted, the folder above a root (as ``zjhvo demo`` leaves it), or a folder
    still to convert into."""
    root = Path(root)
    if not root.exists() and not root.is_symlink():
        return NotARootError(
            "no such folder",
            path=root,
            hint="check the path: a dataset root is the folder zjhvo convert -o wrote",
        )
    if not root.is_dir():
        return NotARootError(
            "is a file, not a dataset root",
            path=root,
            hint="for a recording: zjhvo inspect it, or zjhvo convert it -o ROOT",
        )
    try:
        below = sorted(p for p in root.iterdir() if (p / MANIFEST).is_file())[:3]
    except OSError:
        below = []
    if below:
        return NotARootError(
            "not a zjhvo dataset (no zjhvo.json)",
            path=root,
            hint=f"the dataset is in {below[0]}"
            + (f" (also {', '.join(str(b) for b in below[1:])})" if len(below) > 1 else ""),
        )
    return NotARootError(
        "not a zjhvo dataset (no zjhvo.json)",
        path=root,
        hint="convert recordings into it first: zjhvo convert SRC -o ROOT",
    )


LOCK = ".zjhvo.lock"

_held = threading.local()  # per thread: the roots whose lock it holds, with a depth each


@contextlib.contextmanager
def root_lock(root: Path) -> Iterator[None]:
    """An exclusive lock on the root (``fcntl.flock`` on ``<root>/.zjhvo.lock``), held by every
    step that changes what the root lists: publishing a sequence, healing what a killed writer
    left, writing the manifest. Writers in other processes, and on other machines where the
    file system supports locks (NFSv4, Lustre, CephFS), wait for it. A thread that holds the
    lock may take it again (``migrate`` publishes under its own hold)."""
    import fcntl

    key = str(Path(root).resolve())
    depth: dict[str, int] = _held.__dict__.setdefault("depth", {})
    if depth.get(key):
        depth[key] += 1
        try:
            yield
        finally:
            depth[key] -= 1
        return
    try:
        fd = os.open(root / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as err:
        raise OutputError(
            f"cannot open the root's lock file: {err.strerror}",
            path=root / LOCK,
            hint="it must be a plain file the writer can open (not a link); remove it if unsure",
        ) from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as err:
            raise OutputError(
                f"cannot lock the root: {err.strerror}",
                path=root / LOCK,
                hint="its file system does not support file locks (NFS without a lock "
                "service?): writers could lose each other's sequences there; convert into a "
                "local folder and copy the sequences over, or mount it with locking",
            ) from err
        depth[key] = 1
        try:
            yield
        finally:
            depth.pop(key, None)
    finally:
        os.close(fd)  # releases the lock


def refresh_manifest(root: Path) -> None:
    """Rewrite the manifest from the complete sequences on disk, under the root lock (the listing
    and the write are one step, so a sequence another process published meanwhile stays)."""
    with root_lock(root):
        write_manifest(root, [p.name for p in sequence_dirs(root)])


def write_manifest(root: Path, sequences: list[str]) -> None:
    """``zjhvo.json`` listing ``sequences``, written atomically. Keys this version does not know
    (``Manifest.extra``) of the manifest it replaces, when that one is of this schema version and
    reads, are kept: a newer zjhvo's or a user's keys survive a convert."""
    extra: Mapping[str, Any] = {}
    if (root / MANIFEST).is_file():
        try:
            old = read_manifest(root)
        except ZjhvoError:  # a partial or older manifest: nothing of it to keep
            pass
        else:
            extra = old.extra if old.schema_version == SCHEMA_VERSION else {}
    doc = Manifest(
        SCHEMA_VERSION,
        tuple(sorted(set(sequences))),
        writer_id(),
        datetime.now(timezone.utc).isoformat(timespec="seconds"),
        extra,
    )
    atomic_write_text(root / MANIFEST, json.dumps(doc.to_dict(), indent=2) + "\n")


def sequence_dirs(root: Path) -> list[Path]:
    """Complete sequence folders (those with a sequence.json), sorted by name."""
    return sorted(
        p
        for p in root.iterdir()
        if p.is_dir() and not p.name.startswith(".") and (p / SEQUENCE_JSON).is_file()
    )
