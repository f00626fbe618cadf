"""zjhvo: the ZJH-VO dataset toolkit.

``from zjhvo import Root, PairDataset, FrameDataset`` and the functions behind each command:
``convert``, ``inspect``, ``build_pairs``, ``render_flow``, ``validate``, ``info``, ``export_tum``.
"""

from __future__ import annotations

from typing import Any

from ._lazy import lazy_getattr
from ._version import __version__
from .errors import ZjhvoError

_LAZY = {
    "Root": "zjhvo.layout.root",
    "Sequence": "zjhvo.layout.root",
    "PairDataset": "zjhvo.datasets",
    "FrameDataset": "zjhvo.datasets",
    "collate": "zjhvo.datasets",
    "convert": "zjhvo.conversion.convert",
    "ConvertOptions": "zjhvo.conversion.options",
    "build_pairs": "zjhvo.pairs.build",
    "PairOptions": "zjhvo.pairs.options",
    "PairIndex": "zjhvo.pairs.index",
    "PairSampler": "zjhvo.pairs.sampler",
    "BevGrid": "zjhvo.flow.grid",
    "render_flow": "zjhvo.flow.export",
    "validate": "zjhvo.validation",
    "info": "zjhvo.overview",
    "inspect": "zjhvo.inspection",
    "export_tum": "zjhvo.export",
    "migrate": "zjhvo.migration",
    "SequenceInfo": "zjhvo.layout.documents",
}
_load = lazy_getattr(__name__, _LAZY, globals())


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
        return _load("Root")
    return _load(name)


__all__ = ["ZjhvoError", "__version__", *_LAZY]
