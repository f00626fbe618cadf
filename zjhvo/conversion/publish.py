"""Conversion into a root on object storage (``convert SRC... -o s3://bucket/zjhvo``).

Object stores have no rename, so a sequence cannot be published the way a folder publishes its
draft. Instead:

1. each source is converted into a local staging root (``<cache>/staging/<url digest>``) as
   into any folder, and each sequence is uploaded as soon as it is done, while the next one
   converts (one upload thread);
2. a sequence's objects are all written before its name enters the root's ``zjhvo.json``
   (``layout.publish``): a reader never sees a half sequence, and a killed run leaves the root
   as it was, plus objects no manifest names (which ``validate`` does not count and the next
   run overwrites);
3. the manifest is rewritten with a conditional PUT, re-read and merged when another writer
   came first, so two writers into one root never lose a sequence (``layout.publish.commit``).
   A store without conditional writes is refused before any work.

The same command again converts only the sources whose sequence the manifest does not list yet
(``overwrite``: all of them), so it completes a killed run. The staging copy of a sequence is
removed once it is published.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..errors import OutputError
from ..layout.publish import remote_manifest, upload_sequence
from ..storage.base import Storage
from ..storage.cache import cache_home, digest
from .options import ConvertOptions

log = logging.getLogger(__name__)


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
