"""BEV flow ground truth: the grid, the closed-form flow of a relative pose, masks, IPM, export.

The flow functions load on first use (``zjhvo.flow.grid`` alone needs neither numpy nor torch),
and ``zjhvo.flow.render`` imports torch only for its torch functions: the viewer, which draws
the numpy flow, never imports torch.
"""

from typing import Any

from .grid import REGIONS, BevGrid, Region

_RENDER = ("camera_footprint", "flow_mask", "flow_numpy", "flow_torch", "ground_points")


def __getattr__(name: str) -> Any:
    if name in _RENDER:
        from . import render

        return getattr(render, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "REGIONS",
    "BevGrid",
    "Region",
    "camera_footprint",
    "flow_mask",
    "flow_numpy",
    "flow_torch",
    "ground_points",
]
