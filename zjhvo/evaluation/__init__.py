"""Odometry evaluation: trajectories I/O, association, alignment, the paper's metrics, plots."""

from .ground_truth import GroundTruth, read_ground_truth
from .metrics import (
    KITTI_LENGTHS_M,
    SHORT_LENGTHS_M,
    ate,
    dead_reckoning_lateral,
    kitti_segment_errors,
    rpe_by_distance,
    scale_drift,
)
from .run import EvalOptions, evaluate, evaluate_one, evaluate_pair
from .trajectory import Trajectory, align, associate, read_trajectory

__all__ = [
    "KITTI_LENGTHS_M",
    "SHORT_LENGTHS_M",
    "EvalOptions",
    "GroundTruth",
    "Trajectory",
    "align",
    "associate",
    "ate",
    "dead_reckoning_lateral",
    "evaluate",
    "evaluate_one",
    "evaluate_pair",
    "kitti_segment_errors",
    "read_ground_truth",
    "read_trajectory",
    "rpe_by_distance",
    "scale_drift",
]
