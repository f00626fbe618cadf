"""``zjhvo eval``: every metric for (ground truth, prediction) pairs, strict JSON, plots.

The report (``../shared/DESIGN.md``, Exports) is ``{"sequences": {NAME: METRICS}, "mean":
METRICS, "pooled": METRICS, "failed": {NAME: why}, ...}``: a sequence is named after its ground
truth (the sequence's name, or the ground-truth file's); ``mean`` averages the sequences that
passed (the paper's Average columns), ``pooled`` takes every segment, pose and start of those
sequences together (the KITTI devkit's overall figure). Per sequence, beside the metrics: how the
prediction was paired with the ground truth (by stamp or by index), which frame it was found in
and how it was mapped, how much of the ground truth it covers, and the segment counts. Beside
them: the zjhvo version, every input with its sha256, every option, the preset used, and which
reference each metric follows.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import ProfileError, ZjhvoError
from ..geometry import se3_inverse
from .frames import (
    AS_READ,
    Placement,
    conj,
    files_frame,
    place_on_sequence,
    resolve_frame,
    to_rep103,
    turn_agreement,
)
from .ground_truth import GroundTruth, read_ground_truth, sha256_of
from .matching import Match, match, unmatched_warning
from .metrics import (
    DR_CEILINGS_M,
    SegmentErrors,
    dead_reckoning_lateral,
    finite_mean,
    kitti_segment_errors,
    rpe,
    scale_drift,
    scale_first_distance,
)
from .options import ALIGNS, MIN_SEGMENTS, PRESET_CHOICES, RPE_UNITS, EvalOptions
from .presets import PRESETS
from .trajectory import NUMBERED_NOTE, Trajectory, align, position_errors, read_trajectory

__all__ = [
    "ALIGNS",
    "CONVENTIONS",
    "PRESET_CHOICES",
    "RPE_UNITS",
    "EvalOptions",
    "PairResult",
    "evaluate",
    "evaluate_one",
    "evaluate_pair",
    "strict_json",
    "unique_names",
]

CONVENTIONS = {
    "kitti_protocol": "rte/rre (mean and rmse): the KITTI odometry devkit's evaluate_odometry on the matrices as "
    "read (general 4x4 inverse; segments every `step` frames; with arithmetic 'devkit' its float32 steps)",
    "evo": "ate_*, rpe_*: as evo (Umeyama alignment on positions; RPE pairs on the estimate's path as evo's "
    "default, or on the reference's with rpe_pairs 'reference'; rotations projected onto SO(3) when read, "
    "angles as |log R|)",
    "score_frame": "against a converted sequence, rte/rre/ate/rpe in its ego frame, or with score_frame "
    "'gt' in its dataset's ground-truth body (sequence.json source.frames.T_ego_gt: KITTI camera 0, "
    "NCLT's body, Oxford's INS); ate_se2 and the lateral error in the ego frame (z up)",
    "coverage": "against a converted sequence: poses matched / ground-truth poses at the prediction's stride over the whole sequence; two trajectory files: the estimate's poses that match a ground-truth pose, with gt_span_coverage the share of the ground truth's span at the estimate's rate (a warning)",
    "mean": "the average over the sequences that passed of each sequence's figure (the paper's Average columns)",
    "pooled": "every segment / pose / start of every sequence that passed together (the KITTI devkit's overall figure)",
    "ate_se2_4dof": "ate_se2_m: rotation about z and shift in x, y (z not moved), error in the plane; ate_4dof_m: "
    "rotation about z and shift in x, y, z, error in 3-D; both in REP-103 axes (z up, the gravity axis)",
    "ate_scaled_se3": "ate_scaled_se3_m (the paper's ATE**): the estimate scaled so its path over the first "
    "scale_first_ate_m of ground-truth path matches, then SE(3); RMSE",
    "bevodom2": "with metrics 'bevodom2', per sequence and in mean: BEV-ODOM2's released evaluate_trajectory "
    "(means; relative poses chained from the identity, the first frame left out); each figure's definition "
    "is in its block; pooled has none (the released code pools nothing)",
}


@dataclass
class PairResult:
    """One sequence's evaluation. ``ref``, ``est`` and ``est_aligned`` are in REP-103 axes (z
    up, for plots); ``failed``: why the sequence failed (``None``: it passed)."""

    name: str
    metrics: dict[str, Any]
    ref: Trajectory
    est: Trajectory
    est_aligned: Trajectory
    curves: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)  # per-segment / per-pose errors, for pooling
    failed: str | None = None


def _rms(e: np.ndarray) -> float:
    """Root mean square (NaN for no values)."""
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def _stats(e: np.ndarray, prefix: str, unit: str) -> dict[str, float]:
    if e.size == 0:
        nan = float("nan")
        return {
            f"{prefix}_rmse_{unit}": nan,
            f"{prefix}_mean_{unit}": nan,
            f"{prefix}_median_{unit}": nan,
        }
    return {
        f"{prefix}_rmse_{unit}": _rms(e),
        f"{prefix}_mean_{unit}": float(np.mean(e)),
        f"{prefix}_median_{unit}": float(np.median(e)),
    }


def segment_speeds(seg: SegmentErrors, ref: Trajectory) -> np.ndarray:
    """Per segment the speed (m/s): its length over the time between its frames, or, for frames
    without stamps, over 0.1 s a frame as the devkit assumes (``len / (0.1 * num_frames)``)."""
    if seg.t_err.size == 0:
        return np.zeros(0)
    if ref.stamped:
        dt = (ref.t_ns[seg.end] - ref.t_ns[seg.start]) / 1e9
    else:
        dt = 0.1 * (seg.end - seg.start + 1)
    return np.asarray(seg.seg_len / np.maximum(dt, 1e-9))


def _score(
    ref_s: Trajectory,
    est_s: Trajectory,
    ref_f: Trajectory,
    est_f: Trajectory,
    opt: EvalOptions,
    lengths: tuple[float, ...],
    ceiling_m: float | None,
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], Trajectory]:
    """The metrics of associated trajectories: ``*_s`` in the scoring frame, ``*_f`` the same in
    REP-103 axes (SE(2), the lateral error, plots). Returns ``(metrics, curves, raw, aligned)``."""
    scale = 1.0
    if opt.scale_first_m:
        scale = scale_first_distance(ref_s, est_s, opt.scale_first_m)
        est_s = est_s.transformed(np.eye(4), scale)
        est_f = est_f.transformed(np.eye(4), scale)
    seg = kitti_segment_errors(ref_s, est_s, lengths, opt.step, opt.kitti_arithmetic)
    m: dict[str, Any] = dict(seg.summary())
    m["lengths_used_m"] = seg.used_lengths_m
    m["lengths_skipped_m"] = seg.skipped_lengths_m
    # positions only: no aligned trajectory is built for a figure
    rp, ep = ref_s.positions, est_s.positions
    e3, _ = position_errors(rp, ep, "se3")
    e7, s7 = position_errors(rp, ep, "sim3")
    # SE(2): in the plane (x, y of the REP-103 axes); 4-DoF: in 3-D, rotation about z only
    e2, _ = position_errors(ref_f.positions, est_f.positions, "se2")
    e4, _ = position_errors(ref_f.positions, est_f.positions, "4dof")
    e0, _ = position_errors(rp, ep, "none")
    c = scale_first_distance(ref_s, est_s, opt.scale_first_ate_m)
    e3s, _ = position_errors(rp, c * ep, "se3")
    m["ate_se3_m"], m["ate_sim3_m"], m["ate_se2_m"] = _rms(e3), _rms(e7), _rms(e2)
    m["ate_4dof_m"], m["ate_scaled_se3_m"] = _rms(e4), _rms(e3s)
    m["ate_scaled_first_scale"] = c
    e_asked = {"se3": e3, "sim3": e7, "se2": e2, "4dof": e4, "none": e0}[opt.align]
    m["ate_m"] = _rms(e_asked)
    m["ate_align"] = opt.align
    m["sim3_scale"] = s7
    m["scale_first_applied"] = scale
    r = rpe(ref_s, est_s, opt.rpe_delta, opt.rpe_unit, opt.rpe_pairs)
    m.update(_stats(r["trans_m"], "rpe_trans", "m"))
    m.update(_stats(r["rot_deg"], "rpe_rot", "deg"))
    m["rpe_pairs"] = int(r["trans_m"].size)
    m["rpe_pairing"] = (
        f"consecutive pairs every {opt.rpe_delta:g} {opt.rpe_unit} of the {opt.rpe_pairs}'s path"
        + (" (evo's default)" if opt.rpe_pairs == "estimate" else " (evo's --pairs_from_reference)")
    )
    horizons = tuple(sorted({opt.dr_horizon_s, *opt.dr_horizons_s}))
    dr = dead_reckoning_lateral(ref_f, est_f, horizons, opt.dr_starts)
    m["dr_lateral_median_m"] = dr.median_m.get(opt.dr_horizon_s, float("nan"))
    m["dr_availability"] = dr.availability.get(opt.dr_horizon_s, {})
    m["dr_by_horizon"] = {
        f"{h:g}": {
            "median_m": dr.median_m[h],
            "availability": dr.availability[h],
            "starts": int(dr.lateral_m[h].size),
        }
        for h in dr.horizons_s
    }
    m["dr_starts"] = int(dr.lateral_m[opt.dr_horizon_s].size)  # behind dr_lateral_median_m
    m["dr_ceiling_m"] = ceiling_m
    m["dr_within_ceiling"] = (
        {f"{h:g}": dr.availability[h][f"{ceiling_m:g}"] for h in opt.dr_horizons_s}
        if ceiling_m is not None
        else {}
    )
    drift = scale_drift(ref_s, est_s, opt.drift_window_m)
    lr = drift["log2_ratio"]
    m["scale_drift_log2_mean"] = float(np.mean(lr)) if lr.size else float("nan")
    m["scale_drift_log2_abs_max"] = float(np.max(np.abs(lr))) if lr.size else float("nan")
    m["path_length_m"] = float(ref_s.path_lengths()[-1])
    plot_al = align(ref_f, est_f, opt.align)[0]
    curves = {
        "segments": seg,
        "speeds_mps": segment_speeds(seg, ref_s),
        "drift": drift,
        "dr": dr,
        "ate_along": np.linalg.norm(ref_f.positions - plot_al.positions, axis=1),
    }
    raw = {
        "segments": seg,
        "ate_se3": e3,
        "ate_sim3": e7,
        "ate_se2": e2,
        "ate_4dof": e4,
        "ate_scaled_se3": e3s,
        "ate": e_asked,
        "rpe_trans": r["trans_m"],
        "rpe_rot": r["rot_deg"],
        "dr": dr.lateral_m,
        "drift": lr,
    }
    return m, curves, raw, plot_al


def _warnings(m: dict[str, Any], lengths: tuple[float, ...], turns: float) -> list[str]:
    out = []
    n = m["segments"]
    if n == 0:
        out.append(
            f"no RTE/RRE segment: the path ({m['path_length_m']:.0f} m) is shorter than the "
            f"shortest segment length ({min(lengths):g} m)"
        )
    elif n < MIN_SEGMENTS:
        out.append(
            f"RTE/RRE rest on {n} segment{'s' * (n != 1)} only (fewer than {MIN_SEGMENTS}): "
            "too few to be reliable"
        )
    if turns < -0.3:
        out.append(
            f"the prediction turns the other way to the ground truth (yaw correlation {turns:.2f}): "
            "a mirrored or upside-down frame? see --frame"
        )
    return out


def _score_frames(
    gt: GroundTruth, ref: Trajectory, est: Trajectory, opt: EvalOptions
) -> tuple[Trajectory, Trajectory, str]:
    """The trajectories in the frame they are scored in, and its name."""
    if gt.is_sequence and gt.T_ego_gt is not None and opt.score_frame == "gt":
        E_inv = se3_inverse(gt.T_ego_gt)
        return conj(ref, E_inv), conj(est, E_inv), gt.dataset_gt
    if gt.is_sequence:
        return ref, est, "the ego frame"
    return ref, est, "the files' own frame"


def evaluate_one(
    gt: GroundTruth,
    pred: Trajectory,
    opt: EvalOptions | None = None,
    name: str = "",
    lengths: tuple[float, ...] | None = None,
    ceiling_m: float | None = None,
    pred_path: str = "",
    start_from_gt: bool = True,
    same_frame: bool = False,
) -> PairResult:
    """All metrics of one prediction against its ground truth: paired (by stamp, or by index
    for a file without stamps), placed onto the ground truth's frame (see ``frames``), scored.

    ``lengths`` and ``ceiling_m`` (the dead-reckoning tier) travel together, as ``evaluate``
    resolves them for all its sequences; without ``lengths``, both come from ``opt``'s preset
    for this ground truth. ``start_from_gt``: a chained relative prediction starts at the
    ground-truth pose of its first stamp. ``same_frame``: the prediction is known to be in the
    ground truth's frame (``opt.frame`` then names that frame for SE(2) and the lateral error)."""
    opt = opt or EvalOptions()
    max_dt_ns = round(opt.max_dt_ms * 1e6)
    mt: Match = match(gt, pred, max_dt_ns, pred_path)
    ref, est = mt.ref, mt.est
    if lengths is None:
        path_m = float(gt.trajectory.path_lengths()[-1])
        lengths = opt.lengths_for(path_m)[0]
        ceiling_m = PRESETS[opt.resolved_preset(path_m)].lateral_ceiling_m
    placement: Placement
    if gt.is_sequence and not same_frame:
        est, placement = place_on_sequence(est, ref, gt.T_ego_gt, opt.frame, gt.dataset_gt)
        frame = "ego"
    elif same_frame:
        frame = resolve_frame(ref, opt.frame)
        placement = Placement(frame, "given in the ground truth's frame", "none")
    else:
        frame, placement = files_frame(ref, est, opt.frame)
    if start_from_gt and est.kind == "relative":
        est = est.transformed(ref.T[0] @ se3_inverse(est.T[0]))
    ref_f, est_f = to_rep103(ref, frame), to_rep103(est, frame)
    ref_s, est_s, scored_in = _score_frames(gt, ref, est, opt)
    m, curves, raw, al = _score(ref_s, est_s, ref_f, est_f, opt, lengths, ceiling_m)
    if opt.metrics == "bevodom2":
        m["bevodom2"] = _bevodom2_block(ref_s, est_s, opt, lengths, scored_in, m)
    if frame == AS_READ:
        _without_ego_axes(m, raw, opt)
    m["gt"] = gt.name
    m["gt_sha256"] = gt.sha256
    m["poses_matched"] = mt.matched
    m["gt_poses"] = mt.gt_poses
    m["expected_poses"] = mt.expected
    m["stride"] = round(mt.stride, 3)
    m["coverage"] = mt.coverage
    m["pairing"] = {"by": mt.pairing, "how": mt.pairing_note}
    m["frame"] = frame
    m["placement"] = placement.as_dict()
    m["scored_in"] = scored_in
    turns = turn_agreement(ref_f, est_f) if frame != AS_READ else 0.0
    m["warnings"] = _warnings(m, lengths, turns)
    m["pred_poses"] = mt.pred_poses
    m["gt_span_coverage"] = mt.gt_span_coverage
    for w in (placement.warning, unmatched_warning(mt, max_dt_ns)):
        if w:
            m["warnings"].append(w)
    failed = _coverage_failure(mt, opt, m["warnings"])
    m["status"] = "failed" if failed else "ok"
    m["failure"] = failed
    return PairResult(name or gt.name, m, ref_f, est_f, al, curves, raw, failed)


def _bevodom2_block(
    ref_s: Trajectory,
    est_s: Trajectory,
    opt: EvalOptions,
    lengths: tuple[float, ...],
    scored_in: str,
    m: dict[str, Any],
) -> dict[str, Any]:
    """BEV-ODOM2's released figures of the matched poses in the scoring frame (the prediction
    scaled first where ``scale_first_m`` asks), with their definitions."""
    from .bevodom2 import bevodom2_of, definitions

    scale = m["scale_first_applied"]
    est = est_s if scale == 1.0 else est_s.transformed(np.eye(4), scale)
    out = bevodom2_of(
        ref_s.T, est.T, lengths, opt.step, opt.bevodom2_arithmetic, opt.scale_first_ate_m
    )
    out["arithmetic"] = opt.bevodom2_arithmetic
    out["lengths_m"] = list(lengths)
    out["step"] = opt.step
    out["definitions"] = definitions(lengths, opt.step, opt.bevodom2_arithmetic, scored_in)
    return out


def _coverage_failure(mt: Match, opt: EvalOptions, warnings: list[str]) -> str | None:
    """Why the prediction fails its coverage (``None``: it does not); a warning for two files'
    estimate that covers less of the ground truth's span, which fails only with
    ``opt.gt_span_fails``."""
    floor = f"below the minimum coverage of {100 * opt.min_coverage:g} %"
    if mt.gt_span_coverage is None:
        if mt.coverage >= opt.min_coverage:
            return None
        return (
            f"the prediction covers {mt.matched} of {mt.expected} ground-truth poses "
            f"({100 * mt.coverage:.1f} %"
            + (f", at stride {mt.stride:g}" if mt.stride > 1.001 else "")
            + f"), {floor}"
        )
    if mt.coverage < opt.min_coverage:
        return (
            f"{mt.matched} of the estimate's {mt.expected} poses match a ground-truth pose "
            f"({100 * mt.coverage:.1f} %), {floor}: a gap in the ground truth, or another clock?"
        )
    if mt.gt_span_coverage < opt.min_coverage:
        said = (
            f"the estimate covers {100 * mt.gt_span_coverage:.1f} % of the ground truth's span "
            f"at its own rate ({mt.matched} of {mt.gt_span_expected} poses, stride "
            f"{mt.stride:.3g}), {floor}"
        )
        if opt.gt_span_fails:
            return said
        warnings.append(
            f"{said}: the ground truth may run before and after the recording (pass "
            "--min-coverage to make this fail)"
        )
    return None


def _without_ego_axes(m: dict[str, Any], raw: dict[str, Any], opt: EvalOptions) -> None:
    """Leave out what needs the ego axes (SE(2) ATE, the dead-reckoning lateral error) of two
    files scored as read."""
    nan = float("nan")
    m["ate_se2_m"] = m["ate_4dof_m"] = nan
    if opt.align in ("se2", "4dof"):
        m["ate_m"] = nan
    m["dr_lateral_median_m"] = nan
    m["dr_availability"] = dict.fromkeys(m.get("dr_availability", {}), None)
    for h in m.get("dr_by_horizon", {}).values():
        h.update(median_m=nan, availability=dict.fromkeys(h["availability"], None), starts=0)
    m["dr_starts"] = 0
    m["dr_within_ceiling"] = {}
    raw["ate_se2"] = raw["ate_4dof"] = np.zeros(0)
    if opt.align in ("se2", "4dof"):
        raw["ate"] = np.zeros(0)
    raw["dr"] = {}


def evaluate_pair(
    gt: Trajectory,
    pred: Trajectory,
    opt: EvalOptions | None = None,
    name: str = "",
    lengths: tuple[float, ...] | None = None,
    ceiling_m: float | None = None,
) -> PairResult:
    """``evaluate_one`` for two trajectories known to be in the same frame."""
    g = GroundTruth(gt, name or gt.name, gt.name)
    return evaluate_one(g, pred, opt, name, lengths, ceiling_m, same_frame=True)


_MEAN_KEYS = (
    "rte_pct",
    "rre_deg_per_100m",
    "rte_rmse_pct",
    "rre_rmse_deg_per_100m",
    "ate_se3_m",
    "ate_sim3_m",
    "ate_se2_m",
    "ate_4dof_m",
    "ate_scaled_se3_m",
    "ate_m",
    "rpe_trans_rmse_m",
    "rpe_rot_rmse_deg",
    "rpe_trans_mean_m",
    "rpe_rot_mean_deg",
    "dr_lateral_median_m",
    "scale_drift_log2_mean",
)


def _mean_of(results: list[PairResult]) -> dict[str, Any]:
    mean: dict[str, Any] = {
        key: finite_mean([r.metrics[key] for r in results]) for key in _MEAN_KEYS
    }
    nan = float("nan")
    mean["dr_availability"] = {
        c: finite_mean([r.metrics["dr_availability"].get(c, nan) for r in results])
        for c in (f"{c:g}" for c in DR_CEILINGS_M)
    }
    mean["dr_within_ceiling"] = {
        h: finite_mean([r.metrics["dr_within_ceiling"].get(h, nan) for r in results])
        for h in (results[0].metrics["dr_within_ceiling"] if results else ())
    }
    mean["sequences"] = len(results)
    mean["names"] = [r.name for r in results]
    # a sequence without a figure (no RTE segment, no stamps for the lateral error) is left out
    # of that figure's mean: say which
    mean["left_out"] = {
        key: lacking
        for key in _MEAN_KEYS
        if (lacking := [r.name for r in results if not math.isfinite(r.metrics[key])])
    }
    mean["segments"] = int(sum(r.metrics["segments"] for r in results))
    if results and all("bevodom2" in r.metrics for r in results):
        from .bevodom2 import FIGURE_KEYS

        b: dict[str, Any] = {
            k: finite_mean([r.metrics["bevodom2"][k] for r in results]) for k in FIGURE_KEYS
        }
        b["left_out"] = {
            k: lacking
            for k in FIGURE_KEYS
            if (lacking := [r.name for r in results if not math.isfinite(r.metrics["bevodom2"][k])])
        }
        b["segments"] = int(sum(r.metrics["bevodom2"]["segments"] for r in results))
        mean["bevodom2"] = b
    return mean


def _pooled_of(results: list[PairResult], horizon_s: float) -> dict[str, Any]:
    seg = SegmentErrors.concat([r.raw["segments"] for r in results])
    out: dict[str, Any] = dict(seg.summary())

    def cat(key: str) -> np.ndarray:
        return np.concatenate([r.raw[key] for r in results]) if results else np.zeros(0)

    for key in ("ate_se3", "ate_sim3", "ate_se2", "ate_4dof", "ate_scaled_se3", "ate"):
        e = cat(key)
        out[f"{key}_m"] = _rms(e)
    out.update(_stats(cat("rpe_trans"), "rpe_trans", "m"))
    out.update(_stats(cat("rpe_rot"), "rpe_rot", "deg"))
    lat = (
        np.concatenate([r.raw["dr"].get(horizon_s, np.zeros(0)) for r in results])
        if results
        else np.zeros(0)
    )
    out["dr_lateral_median_m"] = float(np.median(lat)) if lat.size else float("nan")
    out["dr_availability"] = {
        f"{c:g}": (float(np.mean(lat < c)) if lat.size else float("nan")) for c in DR_CEILINGS_M
    }
    ceiling = results[0].metrics["dr_ceiling_m"] if results else None
    out["dr_within_ceiling"] = {}
    for h in results[0].metrics["dr_within_ceiling"] if results else ():
        lat_h = np.concatenate([r.raw["dr"].get(float(h), np.zeros(0)) for r in results])
        out["dr_within_ceiling"][h] = (
            float(np.mean(lat_h < ceiling)) if lat_h.size else float("nan")
        )
    d = cat("drift")
    out["scale_drift_log2_mean"] = float(np.mean(d)) if d.size else float("nan")
    out["poses_matched"] = int(sum(r.metrics["poses_matched"] for r in results))
    out["path_length_m"] = float(sum(r.metrics["path_length_m"] for r in results))
    return out


def unique_names(paths: list[str]) -> list[str]:
    """The shortest distinct trailing parts of ``paths`` (``a/pred.tum``, ``b/pred.tum`` ->
    ``a/pred``, ``b/pred``); extensions are dropped where that keeps them distinct."""
    if len(set(paths)) < len(paths):
        dup = sorted({p for p in paths if paths.count(p) > 1})
        raise ZjhvoError(
            f"the same prediction is given twice: {dup}", hint="give each prediction once"
        )
    parts = [Path(p).parts or (p,) for p in paths]
    deepest = max((len(x) for x in parts), default=1)
    for drop_ext in (True, False):
        for k in range(1, deepest + 1):
            names = []
            for x in parts:
                tail = list(x[-k:])
                if drop_ext:
                    tail[-1] = Path(tail[-1]).stem
                names.append("/".join(tail))
            if len(set(names)) == len(names):
                return names
    return list(paths)


def _same_gt(gt_specs: list[str], pred_paths: list[str]) -> None:
    """One prediction per ground truth: a report is one method's (``zjhvo table`` joins them)."""
    seen: dict[str, str] = {}
    for g, p in zip(gt_specs, pred_paths, strict=True):
        key = g if "::" in g and not Path(g).exists() else str(Path(g).resolve())
        if key in seen:
            raise ZjhvoError(
                f"the ground truth {g} is given twice (with {seen[key]} and {p}): a report holds "
                "one prediction per sequence, and its mean would average two methods",
                hint="evaluate each method in a run of its own (-o ours.json, -o other.json) and "
                "put them in one table with zjhvo table ours.json other.json",
            )
        seen[key] = p


def sequence_names(gt_specs: list[str]) -> list[str]:
    """Row names: each ground truth's sequence (``ROOT::SEQ`` -> ``SEQ``; a file: the shortest
    distinct part of its path, ``gt/09.txt`` -> ``09``)."""
    files = [g for g in gt_specs if not ("::" in g and not Path(g).exists())]
    file_names = dict(zip(files, unique_names(files), strict=True))
    names = [g.split("::", 1)[1] if g not in file_names else file_names[g] for g in gt_specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ZjhvoError(
            f"two ground truths are both named {dup[0]!r} (sequences of different roots?): rows "
            "would merge",
            hint="give each its own name (names=...), or evaluate them in runs of their own",
        )
    return names


def _describe_input(
    spec: str,
    tr: Trajectory,
    times: dict[str, Any] | None,
    now: Trajectory | None = None,
    digest: str | None = None,
) -> dict[str, Any]:
    """What was read from ``spec`` into ``tr``. ``now``: the same poses after pairing (their
    warnings, and whether they have stamps, are what holds; default ``tr``); ``digest``: its
    sha256 when already known (else hashed here); ``times``: the times file it was read with."""
    now = tr if now is None else now
    notes = [*now.warnings, *([] if now.stamped else [NUMBERED_NOTE])]
    d: dict[str, Any] = {"spec": spec, "poses": len(tr), "warnings": notes}
    path = Path(spec)
    if path.is_file():
        d["sha256"] = digest or sha256_of(path)
    elif "::" in spec:
        root, name = spec.split("::", 1)
        d["sha256"] = digest or sha256_of(Path(root) / name / "frames.parquet")
        d["sha256_of"] = "frames.parquet"
    if times is not None:
        d["times"] = times
    return d


def _inputs(
    r: PairResult, g: str, p: str, gt: GroundTruth, pred: Trajectory, tf: str | Path | None
) -> dict[str, Any]:
    """One pair's inputs, each file hashed once (the ground truth's digest is known already)."""
    times = None if tf is None else {"path": str(tf), "sha256": sha256_of(Path(tf))}
    return {
        "name": r.name,
        "gt": _describe_input(g, gt.trajectory, times, digest=gt.sha256),
        "pred": _describe_input(p, pred, times, now=r.est),
    }


def strict_json(obj: Any) -> Any:
    """``obj`` with NaN and infinities as ``None`` and numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _check_names(names: list[str], n: int) -> None:
    if len(names) != n:
        raise ZjhvoError(f"{len(names)} names for {n} pairs", hint="give one name per pair")
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise ZjhvoError(
            f"names {dup} are given to more than one pair: rows would merge",
            hint="give every pair its own name",
        )


def spec_pairs(
    specs: list[str] | tuple[str, ...], root: str | Path | None = None
) -> list[tuple[str, str]]:
    """``GT PRED [GT PRED ...]`` (as ``zjhvo eval`` takes them) as ``(gt, pred)`` pairs; with
    ``root``, a ground truth that is no file names a sequence of it (``ROOT::NAME``). An odd
    count is a ``ProfileError``."""
    if len(specs) % 2:
        raise ProfileError(
            "give GT PRED pairs (an even number of arguments)",
            hint="each prediction follows its ground truth: GT1 PRED1 GT2 PRED2 ...",
        )
    pairs = []
    for g, p in zip(specs[::2], specs[1::2], strict=True):
        if root is not None and not Path(g).exists():
            g = f"{root}::{g}"
        pairs.append((g, p))
    return pairs


def evaluate(
    pairs: list[tuple[str | Path, str | Path]] | list[tuple[str, str]],
    opt: EvalOptions | None = None,
    names: list[str] | None = None,
    output: str | Path | None = None,
    plots: str | Path | None = None,
    start_from_gt: bool = True,
    times: list[str | Path | None] | None = None,
) -> dict[str, Any]:
    """Evaluate ``(gt, pred)`` specs; returns the report (see the module text).

    ``names``: one unique name per pair (default: each ground truth's sequence name, see
    ``sequence_names``); a ground truth given twice is an error (one method per report). ``times``: per pair, a KITTI ``times.txt`` for 12-column files of that
    pair. A sequence whose prediction covers less than ``opt.min_coverage`` of it is reported
    (``failed``) and left out of ``mean`` and ``pooled``."""
    opt = opt or EvalOptions()
    pairs = [(str(g), str(p)) for g, p in pairs]
    if not pairs:
        raise ZjhvoError("nothing to evaluate", hint="give GT PRED pairs")
    _same_gt([g for g, _ in pairs], [p for _, p in pairs])
    if names is not None:
        _check_names(names, len(pairs))
    else:
        names = sequence_names([g for g, _ in pairs])
    if times is not None and len(times) not in (1, len(pairs)):
        raise ZjhvoError(
            f"{len(times)} times files for {len(pairs)} pairs",
            hint="give one for all, or one per pair",
        )
    loaded = []
    for k, (g, p) in enumerate(pairs):
        tf = None if times is None else times[0 if len(times) == 1 else k]
        loaded.append((read_ground_truth(g, times=tf), read_trajectory(p, times=tf), tf))
    shortest = min(float(gt.trajectory.path_lengths()[-1]) for gt, _, _ in loaded)
    lengths, preset_used, why = opt.lengths_for(shortest)
    ceiling = PRESETS[opt.resolved_preset(shortest)].lateral_ceiling_m
    results = []
    for (gt, pred, _), name, (_, p) in zip(loaded, names, pairs, strict=True):
        try:
            results.append(evaluate_one(gt, pred, opt, name, lengths, ceiling, p, start_from_gt))
        except ZjhvoError as err:
            raise err.with_context(problem=f"{name}: {err.problem}") from err
    passed = [r for r in results if r.failed is None]
    report: dict[str, Any] = {
        "zjhvo": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "sequences": {r.name: r.metrics for r in results},
        "mean": _mean_of(passed),
        "pooled": _pooled_of(passed, opt.dr_horizon_s),
        "failed": {r.name: r.failed for r in results if r.failed is not None},
        "options": {
            **asdict(opt),
            "preset_used": preset_used,
            "preset_reason": why,
            "lateral_ceiling_m": ceiling,
            "lengths_m": list(lengths),
        },
        "inputs": [
            _inputs(r, g, p, gt, pr, tf)
            for r, (g, p), (gt, pr, tf) in zip(results, pairs, loaded, strict=True)
        ],
        "conventions": CONVENTIONS,
    }
    report = strict_json(report)
    if plots:
        from .plots import plot_results

        report["plots"] = plot_results(results, Path(plots))
    if output:
        from ..layout import atomic_write_text, ensure_parent, remove_partial_files

        out = Path(output)
        ensure_parent(out)
        remove_partial_files(out.parent, [out.name])
        atomic_write_text(out, json.dumps(report, indent=2, allow_nan=False) + "\n")
    return report


def markdown_table(report: dict[str, Any]) -> str:
    """The report's summary table (Markdown); see ``summary``."""
    from .summary import markdown_table as table

    return table(report)
