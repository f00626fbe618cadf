"""A root's manifest on object storage: read, and rewritten with a conditional PUT.

Object stores have no rename and no lock, so the manifest is the commit: a sequence's objects
are all written before its name enters ``zjhvo.json`` (``upload_sequence``), and ``commit``
rewrites ``zjhvo.json`` with ``If-Match`` the version it read (``If-None-Match: *`` for a
first one), re-reading and merging when another writer came first, so two writers never lose a
sequence (``zjhvo.conversion.publish`` and ``zjhvo.pairs.remote`` write through it).
"""

from __future__ import annotations

import json
import logging
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import LayoutError, NotARootError, OutputError, StorageError
from ..inputs import MAX_DOCUMENT_BYTES
from ..storage.base import Storage
from .documents import Manifest
from .names import MANIFEST, SEQUENCE_JSON, writer_id
from .schema import SCHEMA_VERSION

log = logging.getLogger(__name__)
#: Tries at the manifest before giving up (each lost race re-reads and merges).
MANIFEST_TRIES = 20


def remote_manifest(storage: Storage) -> tuple[dict[str, Any] | None, str | None]:
    """The root's ``zjhvo.json`` as a document, and the version tag it was read at (``None,
    None``: none yet)."""
    for _ in range(MANIFEST_TRIES):
        meta = storage.head(MANIFEST)
        if meta is None:
            return None, None
        try:
            (raw,) = storage.read_ranges(MANIFEST, [(0, meta.size)], meta.etag)
        except StorageError as err:
            if "changed" in err.problem:  # rewritten between the HEAD and the GET: again
                continue
            raise
        if meta.size > MAX_DOCUMENT_BYTES:
            raise LayoutError("zjhvo.json is too large", path=storage.url)
        return _manifest_doc(storage, raw), meta.etag
    raise StorageError("zjhvo.json kept changing while it was read", path=storage.url)


def _manifest_doc(storage: Storage, raw: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(raw)
    except ValueError as err:
        raise LayoutError(f"zjhvo.json is not JSON: {err}", path=storage.url) from err
    if not isinstance(doc, dict) or doc.get("format") != "zjhvo":
        raise NotARootError("its zjhvo.json does not say format 'zjhvo'", path=storage.url)
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise LayoutError(
            f"zjhvo.json has schema version {doc.get('schema_version')!r}, this zjhvo writes "
            f"{SCHEMA_VERSION}",
            path=storage.url,
            hint="migrate a copy of the root in a folder, then upload it",
        )
    return doc


def commit(storage: Storage, names: list[str]) -> None:
    """Add ``names`` to the root's manifest, conditionally (see the module docstring)."""
    for _ in range(MANIFEST_TRIES):
        doc, etag = remote_manifest(storage)
        listed = list((doc or {}).get("sequences", []))
        extra = {
            k: v
            for k, v in (doc or {}).items()
            if k not in ("format", "schema_version", "sequences", "writer", "updated")
        }
        new = Manifest(
            SCHEMA_VERSION,
            tuple(sorted(set(listed) | set(names))),
            writer_id(),
            datetime.now(timezone.utc).isoformat(timespec="seconds"),
            extra,
        )
        data = (json.dumps(new.to_dict(), indent=2) + "\n").encode()
        if storage.put_if(MANIFEST, data, etag):
            return
        log.info("zjhvo.json changed while it was written (another writer): merging again")
    raise StorageError(
        f"zjhvo.json kept changing over {MANIFEST_TRIES} tries (other writers)",
        path=storage.url,
        hint="run the same command again",
    )


def upload_sequence(storage: Storage, staged: Path) -> None:
    """Every file of the staged sequence folder, then its name in the manifest."""
    name = staged.name
    files = sorted(p for p in staged.iterdir() if p.is_file() and not p.name.startswith("."))
    if not any(p.name == SEQUENCE_JSON for p in files):
        raise OutputError("staged sequence has no sequence.json", path=staged)
    for p in sorted(files, key=lambda p: p.name == SEQUENCE_JSON):  # sequence.json last
        storage.put(f"{name}/{p.name}", p)
    commit(storage, [name])
