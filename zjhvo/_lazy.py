"""Attributes of a package that load on first use (PEP 562), so importing the package is cheap."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_getattr(
    package: str, modules: Mapping[str, str], namespace: dict[str, Any]
) -> Callable[[str], Any]:
    """A module ``__getattr__``: attribute ``name`` is ``modules[name]``'s (a module name,
    relative to ``package`` when it starts with a dot) ``name``, imported on first use and kept in
    ``namespace`` (the package's ``globals()``), so later look-ups skip ``__getattr__``."""

    def __getattr__(name: str) -> Any:
        if name in modules:
            value = getattr(importlib.import_module(modules[name], package), name)
            namespace[name] = value
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
