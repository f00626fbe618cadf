"""Conversion into a root on object storage (``convert SRC... -o s3://bucket/zjhvo``).

Object stores have no rename, so a sequence cannot be published the way a folder publishes its
draft. Instead:

1. each source is converted into a local staging root (``<cache>/staging/<url digest>``) as
   into any folder, and each sequence is uploaded as soon as it is done, while the next one
   converts (one upload thread);
2. a sequence's objects are all written before its name enters the root's ``zjhvo.json``: a
   reader never sees a half sequence, and a killed run leaves the root as it was, plus objects
   no manifest names (which ``validate`` does not count and the next run overwrites);
3. the manifest is rewritten with a conditional PUT (``If-Match`` the version read,
   ``If-None-Match: *`` for a first one), re-read and merged when another writer came first,
   so two writers into one root never lose a sequence. A store without conditional writes is
   refused before any work.

The same command again converts only the sources whose sequence the manifest does not list yet
(``overwrite``: all of them), so it completes a killed run. The staging copy of a sequence is
removed once it is published.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .. import layout
from ..errors import LayoutError, NotARootError, OutputError, StorageError
from ..inputs import MAX_DOCUMENT_BYTES
from ..layout.documents import Manifest
from ..storage.base import Storage
from ..storage.cache import cache_home, digest
from .options import ConvertOptions

log = logging.getLogger(__name__)
#: Tries at the manifest before giving up (each lost race re-reads and merges).
MANIFEST_TRIES = 20


def remote_manifest(storage: Storage) -> tuple[dict[str, Any] | None, str | None]:
    """The root's ``zjhvo.json`` as a document, and the version tag it was read at (``None,
    None``: none yet)."""
    for _ in range(MANIFEST_TRIES):
        meta = storage.head(layout.MANIFEST)
        if meta is None:
            return None, None
        try:
            (raw,) = storage.read_ranges(layout.MANIFEST, [(0, meta.size)], meta.etag)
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
    if doc.get("schema_version") != layout.SCHEMA_VERSION:
        raise LayoutError(
            f"zjhvo.json has schema version {doc.get('schema_version')!r}, this zjhvo writes "
            f"{layout.SCHEMA_VERSION}",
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
            layout.SCHEMA_VERSION,
            tuple(sorted(set(listed) | set(names))),
            layout.writer_id(),
            datetime.now(timezone.utc).isoformat(timespec="seconds"),
            extra,
        )
        data = (json.dumps(new.to_dict(), indent=2) + "\n").encode()
        if storage.put_if(layout.MANIFEST, data, etag):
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
    if not any(p.name == layout.SEQUENCE_JSON for p in files):
        raise OutputError("staged sequence has no sequence.json", path=staged)
    for p in sorted(files, key=lambda p: p.name == layout.SEQUENCE_JSON):  # sequence.json last
        storage.put(f"{name}/{p.name}", p)
    commit(storage, [name])


def convert_to_url(
    sources: Any,
    url: str,
    options: ConvertOptions,
    on_done: Callable[[Any], None] | None = None,
    storage_options: dict[str, Any] | None = None,
) -> list[Any]:
    """``convert`` into the root at ``url`` (see the module docstring)."""
    from ..storage import defaults, open_storage
    from .convert import convert, plan

    storage = open_storage(url, defaults.options() if storage_options is None else storage_options)
    if not getattr(storage, "is_s3", False):
        raise OutputError(
            "writing a root needs a store with conditional writes (S3 and S3-protocol servers)",
            path=url,
            hint="convert into a folder and copy it there, or write to an s3:// URL",
        )
    doc, _ = remote_manifest(storage)  # not a root, or one of another version: before any work
    jobs = plan(sources, options)
    if doc is None:  # objects of these sequences only: a first run killed before its manifest
        ours = {j.name for j in jobs}
        foreign = [n for n in storage.names("") if n.split("/", 1)[0] not in ours]
        if foreign:
            raise OutputError(
                f"the URL holds objects ({foreign[0]}, ...) and no zjhvo.json: it is not a "
                "zjhvo dataset",
                path=url,
                hint="give an empty prefix or an existing zjhvo root",
            )
    listed = set((doc or {}).get("sequences", []))
    todo = [j.path for j in jobs if options.overwrite or j.name not in listed]
    staging = cache_home() / "staging" / digest(url)[:20]
    if not todo:
        log.info("every sequence is in %s already: nothing to do", url)
        return []
    pool = ThreadPoolExecutor(1, thread_name_prefix="zjhvo-upload")
    uploads: list[Future[None]] = []

    def done(s: Any) -> None:
        if s.status == "converted":
            uploads.append(pool.submit(_publish, storage, staging / s.name))
        if on_done:
            on_done(s)

    try:
        results = convert(todo, staging, replace(options, overwrite=True), on_done=done)
        for f in uploads:
            f.result()  # an upload's error is this run's
    finally:
        pool.shutdown(wait=True)
    return results


def _publish(storage: Storage, staged: Path) -> None:
    upload_sequence(storage, staged)
    shutil.rmtree(staged, ignore_errors=True)
    log.info("published %s to %s", staged.name, storage.url)
