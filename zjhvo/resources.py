"""Locate the data folders that ship with zjhvo (``schema/`` and ``converters/``).

In a wheel they are installed as ``zjhvo/_data/<name>``; in a checkout (or an editable install)
they are the top-level folders of the repository.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from .errors import ZjhvoError

_PKG = Path(__file__).resolve().parent


@cache
def data_dir(name: str) -> Path:
    """Folder of shipped data ``name`` (``"schema"`` or ``"converters"``)."""
    for cand in (_PKG / "_data" / name, _PKG.parent / name):
        if cand.is_dir():
            return cand
    raise ZjhvoError(
        f"the shipped folder {name!r} was not found next to the package",
        path=_PKG,
        hint="reinstall zjhvo (pip install .) so that schema/ and converters/ are included",
    )
