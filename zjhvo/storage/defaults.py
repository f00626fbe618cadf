"""The storage options a process uses where a caller names none (the CLI's
``--storage-option``, or ``zjhvo.storage.configure`` once at the start of a script)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

_OPTIONS: dict[str, Any] = {}
_CACHE: dict[str, int | None] = {"bytes": None}


def configure(
    storage_options: Mapping[str, Any] | None = None, cache_bytes: int | None = None
) -> None:
    """Use ``storage_options`` (obstore's store configuration) and an image cache of
    ``cache_bytes`` for every URL root this process opens without options of its own."""
    _OPTIONS.clear()
    _OPTIONS.update(storage_options or {})
    _CACHE["bytes"] = cache_bytes


def options() -> dict[str, Any]:
    return dict(_OPTIONS)


def cache_bytes() -> int | None:
    return _CACHE["bytes"]
