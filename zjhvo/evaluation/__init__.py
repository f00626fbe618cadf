"""Odometry evaluation: trajectories I/O, association, alignment, the paper's metrics, plots."""

from .metrics import (
    KITTI_LENGTHS_M,
    SHORT_LENGTHS_M,
    ate,
    dead_reckoning_lateral,
    kitti_segment_errors,
    rpe_by_distance,
    scale_drift,
)
from .run import EvalOptions, evaluate, evaluate_pair
from .trajectory import Trajectory, align, associate, read_trajectory

__all__ = [
    "KITTI_LENGTHS_M",
    "SHORT_LENGTHS_M",
    "EvalOptions",
    "Trajectory",
    "align",
    "associate",
    "ate",
    "dead_reckoning_lateral",
    "evaluate",
    "evaluate_pair",
    "kitti_segment_errors",
    "read_trajectory",
    "rpe_by_distance",
    "scale_drift",
]
