"""Pairing a prediction with its ground truth: by stamp, or by index for files without stamps,
and how much of the ground truth the prediction covers."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ZjhvoError
from .ground_truth import GroundTruth
from .trajectory import Trajectory, check_matches, match_indices


@dataclass(frozen=True, slots=True, eq=False)
class Match:
    """A prediction matched to its ground truth.

    ``ref``, ``est``: the associated poses (pose k of one is pose k of the other), ``est`` in the
    frame it was read in; ``pairing``: ``stamps`` or ``index``, with ``pairing_note`` saying how;
    ``stride``: the prediction's step in ground-truth poses (8 for every 8th frame; the mean step
    without gaps); ``expected``: the ground-truth poses at that stride over the whole sequence;
    ``coverage``: matched / expected (1 for a prediction of every frame at its stride);
    ``pred_poses``: the prediction's poses, ``pred_denser``: whether it is sampled more densely
    than the ground truth (then most of its poses match none, and that is no problem).

    Two trajectory files paired by stamp (no converted sequence: the ground truth, mocap say,
    may run before and after the recording the estimate comes from, and the estimate may be
    key frames at no rate at all): ``coverage`` is the share of the estimate's own poses that
    match a ground-truth pose (a gap in either shows), ``expected`` the estimate's poses,
    ``stride`` the ratio of the two rates, and ``gt_span_coverage`` the share of the ground
    truth's span the estimate covers at its own rate (``gt_span_expected`` poses)."""

    ref: Trajectory
    est: Trajectory
    pairing: str
    pairing_note: str
    gt_poses: int
    stride: float
    expected: int
    coverage: float
    pred_poses: int = 0
    pred_denser: bool = False
    gt_span_coverage: float | None = None
    gt_span_expected: int | None = None

    @property
    def matched(self) -> int:
        return len(self.ref)


def _no_stamps(pred: Trajectory, path: str, gt: GroundTruth, what: str, n_gt: int) -> ZjhvoError:
    return ZjhvoError(
        f"{len(pred)} poses without stamps (a KITTI file) for {what} of {n_gt}: they cannot be "
        "paired by index",
        path=path,
        hint="give --times (the sequence's times.txt) to pair them by stamp, or one pose per frame",
    )


def pair_by_index(gt: GroundTruth, pred: Trajectory, pred_path: str = "") -> tuple[Trajectory, str]:
    """A prediction without stamps given the ground truth's stamps, pose k to frame k."""
    n = len(pred)
    if gt.is_sequence and gt.frame_t_ns is not None:
        if n == gt.frames:
            return pred.with_stamps(gt.frame_t_ns), (
                f"by index: {n} poses, one per frame of {gt.name}"
            )
        if n == len(gt.trajectory):
            return pred.with_stamps(gt.trajectory.t_ns), (
                f"by index: {n} poses, one per frame of {gt.name} with a pose"
            )
        what = f"the sequence {gt.name}"
        if gt.frames != len(gt.trajectory):
            what += f" ({len(gt.trajectory)} with a pose)"
        raise _no_stamps(pred, pred_path, gt, what + ", frames", gt.frames)
    if gt.trajectory.stamped:
        if n == len(gt.trajectory):
            return pred.with_stamps(
                gt.trajectory.t_ns
            ), f"by index: {n} poses, one per pose of {gt.name}"
        raise _no_stamps(
            pred, pred_path, gt, f"the ground truth {gt.name}, poses", len(gt.trajectory)
        )
    if n > len(gt.trajectory):
        raise ZjhvoError(
            f"{n} poses for the {len(gt.trajectory)} frames of the ground truth {gt.spec}",
            path=pred_path,
            hint="give the prediction of the same sequence (the KITTI devkit needs one pose per "
            "frame)",
        )
    return pred, f"by index: frame k of both files (neither has stamps; {n} poses)"


def match(
    gt: GroundTruth,
    pred: Trajectory,
    max_dt_ns: int,
    pred_path: str = "",
    min_matches: int = 10,
) -> Match:
    """``pred`` matched to ``gt`` (see ``Match``); ``ZjhvoError`` when they cannot be paired."""
    ref_all = gt.trajectory
    if not pred.stamped:
        est_all, note = pair_by_index(gt, pred, pred_path)
        pairing = "index"
    elif not ref_all.stamped:
        raise ZjhvoError(
            f"the ground truth {gt.spec} has no stamps (a KITTI file) and the prediction has",
            path=Path(pred_path) if pred_path else None,
            hint="give --times (the sequence's times.txt), or the ground truth as a converted "
            "sequence (--root ROOT)",
        )
    else:
        est_all, pairing = pred, "stamps"
        note = f"by stamp, within {max_dt_ns / 1e6:g} ms"
    a, b = match_indices(ref_all, est_all, max_dt_ns)
    check_matches(ref_all, est_all, a.size, max_dt_ns, min_matches)
    dt_est = np.median(np.diff(est_all.t_ns)) if len(est_all) > 1 else 0
    dt_ref = np.median(np.diff(ref_all.t_ns)) if len(ref_all) > 1 else 0
    denser = bool(dt_est < 0.9 * dt_ref)
    if pairing == "stamps" and not gt.is_sequence:
        return _files_match(ref_all, est_all, a, b, note, denser)
    stride = _step(np.diff(a))
    expected = int(np.floor((len(ref_all) - 1) / stride + 1e-9)) + 1
    coverage = min(1.0, a.size / expected)
    return Match(
        ref_all.subset(a),
        est_all.subset(b),
        pairing,
        note,
        len(ref_all),
        stride,
        expected,
        coverage,
        len(est_all),
        denser,
    )


def _step(steps: np.ndarray) -> float:
    """The prediction's regular step: the mean of its steps up to 1.5 times their median (at
    least the median + 1); longer steps are gaps.

    A prediction of every s-th pose with poses missing has steps of s and of 2s or more: a
    missing pose is a gap, not a slower rate (counting steps of 2s as regular overstates the
    stride, so fewer poses are expected and the coverage hides the gaps). A rate between the
    ground truth's and 2/3 of it has steps of 1 and 2 (median 1): there a step of 2 is regular
    when at least a quarter of the steps are 2 (a rate up to 4/5 of the ground truth's), and a
    gap otherwise (a prediction of every pose with poses missing). Steps in ground-truth poses or
    in nanoseconds; 1 when there are none."""
    if not steps.size:
        return 1.0
    med = float(np.median(steps))
    if med == 1 and np.count_nonzero(steps == 2) < 0.25 * steps.size:
        limit = 1.0  # every pose, single poses missing
    else:
        limit = max(1.5 * med, med + 1)
    return float(np.mean(steps[steps <= limit]))


def _files_match(
    ref: Trajectory, est: Trajectory, a: np.ndarray, b: np.ndarray, note: str, denser: bool
) -> Match:
    """``Match`` of two trajectory files paired by stamp (see ``Match``)."""
    step_est = _step(np.diff(est.t_ns)) if len(est) > 1 else 0.0
    step_ref = _step(np.diff(ref.t_ns)) if len(ref) > 1 else 0.0
    stride = step_est / step_ref if step_ref > 0 and step_est > 0 else 1.0
    span_ns = float(ref.t_ns[-1] - ref.t_ns[0]) if len(ref) else 0.0
    gt_expected = int(np.floor(span_ns / step_est + 1e-9)) + 1 if step_est > 0 else len(ref)
    gt_expected = max(gt_expected, 1)
    return Match(
        ref.subset(a),
        est.subset(b),
        "stamps",
        note,
        len(ref),
        stride,
        len(est),
        min(1.0, a.size / max(len(est), 1)),
        len(est),
        denser,
        min(1.0, a.size / gt_expected),
        gt_expected,
    )


def unmatched_warning(m: Match, max_dt_ns: int) -> str | None:
    """A warning when more than 5 % of the predicted poses match no ground-truth pose although
    the prediction is no denser than the ground truth: a wrong clock or ``--times`` file."""
    lost = m.pred_poses - m.matched
    if m.pred_denser or lost <= 0.05 * m.pred_poses:
        return None
    return (
        f"{lost} of {m.pred_poses} predicted poses match no ground-truth pose within "
        f"{max_dt_ns / 1e6:g} ms: a --times file or clock of another sequence?"
    )
