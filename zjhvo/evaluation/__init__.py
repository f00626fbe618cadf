"""Odometry evaluation: trajectories I/O, association, alignment, the paper's metrics, plots.

The names load on first use, so reading ``EvalOptions`` (the command line, before any command
runs) does not import numpy or the metrics."""

from .._lazy import lazy_getattr

_MODULES = {
    **dict.fromkeys(("GroundTruth", "read_ground_truth"), ".ground_truth"),
    **dict.fromkeys(
        (
            "KITTI_LENGTHS_M",
            "SHORT_LENGTHS_M",
            "ate",
            "dead_reckoning_lateral",
            "kitti_segment_errors",
            "rpe_by_distance",
            "scale_drift",
        ),
        ".metrics",
    ),
    "EvalOptions": ".options",
    **dict.fromkeys(("evaluate", "evaluate_one", "evaluate_pair"), ".run"),
    **dict.fromkeys(("Trajectory", "align", "associate", "read_trajectory"), ".trajectory"),
}
__getattr__ = lazy_getattr(__name__, _MODULES, globals())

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
