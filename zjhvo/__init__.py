"""zjhvo: the ZJH-VO dataset toolkit.

``from zjhvo import Root, PairDataset, FrameDataset`` and the functions behind each command:
``convert``, ``inspect``, ``build_pairs``, ``render_flow``, ``validate``, ``info``, ``export_tum``.
"""

from __future__ import annotations

from typing import Any

from ._version import __version__
from .errors import ZjhvoError

_LAZY = {
    "Root": ("zjhvo.layout.root", "Root"),
    "Sequence": ("zjhvo.layout.root", "Sequence"),
    "PairDataset": ("zjhvo.datasets", "PairDataset"),
    "FrameDataset": ("zjhvo.datasets", "FrameDataset"),
    "collate": ("zjhvo.datasets", "collate"),
    "convert": ("zjhvo.conversion.convert", "convert"),
    "ConvertOptions": ("zjhvo.conversion.convert", "ConvertOptions"),
    "build_pairs": ("zjhvo.pairs.build", "build_pairs"),
    "PairOptions": ("zjhvo.pairs.build", "PairOptions"),
    "PairIndex": ("zjhvo.pairs.index", "PairIndex"),
    "PairSampler": ("zjhvo.pairs.sampler", "PairSampler"),
    "BevGrid": ("zjhvo.flow.grid", "BevGrid"),
    "render_flow": ("zjhvo.flow.export", "render_flow"),
    "validate": ("zjhvo.validation", "validate"),
    "info": ("zjhvo.overview", "info"),
    "inspect": ("zjhvo.inspection", "inspect"),
    "export_tum": ("zjhvo.export", "export_tum"),
    "migrate": ("zjhvo.layout.migrate", "migrate"),
    "SequenceInfo": ("zjhvo.layout.documents", "SequenceInfo"),
}


def __getattr__(name: str) -> Any:
    """Everything but the version and the errors loads on first use (``Root`` brings numpy,
    pyarrow, h5py and OpenCV; the datasets torch and kornia), so the CLI starts fast.

    No public name is also the name of a submodule (``zjhvo.conversion`` holds ``convert``,
    ``zjhvo.validation`` holds ``validate``, ``zjhvo.overview`` holds ``info``): importing a
    submodule binds it on the package, which would otherwise shadow the function.
    """
    if name == "Dataset":
        import warnings

        warnings.warn(
            "zjhvo.Dataset is now zjhvo.Root (the old name clashed with torch's Dataset); "
            "the alias goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return __getattr__("Root")
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value  # later look-ups skip __getattr__
        return value
    raise AttributeError(f"module 'zjhvo' has no attribute {name!r}")


__all__ = ["ZjhvoError", "__version__", *_LAZY]
