"""BEV flow ground truth: the grid, the closed-form flow of a relative pose, masks, IPM, export.

The flow functions load on first use (``zjhvo.flow.grid`` alone needs neither numpy nor torch),
and ``zjhvo.flow.render`` imports torch only for its torch functions: the viewer, which draws
the numpy flow, never imports torch.
"""

from .._lazy import lazy_getattr
from .grid import REGIONS, BevGrid, Region

_RENDER = ("camera_footprint", "flow_mask", "flow_numpy", "flow_torch", "ground_points")
__getattr__ = lazy_getattr(__name__, dict.fromkeys(_RENDER, ".render"), globals())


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
