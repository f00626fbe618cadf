"""A synthetic four-camera rig: planar robot path, textured ground plane, real bag writers."""

from .record import FORMATS, Faults, RigOptions, SyntheticTruth, synthesize, synthesize_release
from .rig import GroundTexture, Trajectory, default_rig_calibration, make_trajectory, render_view

__all__ = [
    "FORMATS",
    "Faults",
    "GroundTexture",
    "RigOptions",
    "SyntheticTruth",
    "Trajectory",
    "default_rig_calibration",
    "make_trajectory",
    "render_view",
    "synthesize",
    "synthesize_release",
]
