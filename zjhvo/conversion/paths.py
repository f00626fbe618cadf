"""The sources a function takes, as paths: one path is one source, never its characters."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import TypeAlias

from ..errors import SourceError

#: one source or several: what ``convert``, ``plan``, ``dry_run`` and ``inspect`` take
Sources: TypeAlias = str | os.PathLike[str] | Iterable[str | os.PathLike[str]]


def source_paths(paths: Sources) -> list[Path]:
    """The sources given to ``convert``, ``plan`` or ``inspect`` as paths: one path (a ``str``
    or ``Path``) is one source, never the characters of its name; any other iterable is a list
    of sources."""
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    if isinstance(paths, (bytes, bytearray)):
        raise SourceError(
            "a source given as bytes", hint="give the path as a str or Path, or a list of them"
        )
    out = []
    for p in paths:
        if not isinstance(p, (str, os.PathLike)):
            raise SourceError(
                f"a source is {type(p).__name__} {p!r}, not a path",
                hint="give a path (str or Path) or a list of paths",
            )
        out.append(Path(p))
    return out
