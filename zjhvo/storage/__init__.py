"""Where a root's objects live: a folder of this machine or a URL (``s3://``, ``gs://``,
``https://``, ...), behind one interface (``base.Storage``) that ``layout`` reads through.

- ``base``: ``Storage`` (head, whole and ranged reads, streams, atomic and conditional writes,
  listing) and ``LocalStorage``;
- ``objects``: ``ObjectStorage`` (obstore), its errors as ``StorageError``;
- ``rangefile``: a block-cached file object for h5py's metadata reads;
- ``cache``: the local cache of remote roots, keyed by the root's manifest, with a byte budget.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .base import LocalStorage, ObjectMeta, Storage
from .objects import is_url


def open_storage(root: str | Path, storage_options: Mapping[str, Any] | None = None) -> Storage:
    """The storage of ``root``: ``ObjectStorage`` for a URL, ``LocalStorage`` for a folder."""
    if is_url(root):
        from .objects import ObjectStorage

        return ObjectStorage(str(root), storage_options)
    return LocalStorage(root)


__all__ = ["LocalStorage", "ObjectMeta", "Storage", "is_url", "open_storage"]
