"""BEV flow ground truth: the grid, the closed-form flow of a relative pose, masks, IPM, export."""

from .grid import REGIONS, BevGrid, Region
from .render import camera_footprint, flow_mask, flow_numpy, flow_torch, ground_points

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
