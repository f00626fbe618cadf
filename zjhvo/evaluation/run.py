"""``zjhvo eval``: every metric for (ground truth, prediction) pairs, tables, JSON, plots."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ZjhvoError
from .metrics import (
    KITTI_LENGTHS_M,
    SHORT_LENGTHS_M,
    ate,
    dead_reckoning_lateral,
    kitti_segment_errors,
    scale_drift,
    scale_first_distance,
)
from .trajectory import Trajectory, align, associate, read_trajectory

PRESETS = {"kitti": KITTI_LENGTHS_M, "short": SHORT_LENGTHS_M}


@dataclass(frozen=True, slots=True)
class EvalOptions:
    preset: str = "kitti"  # segment lengths: kitti (100..800 m) or short (10..80 m)
    lengths_m: tuple[float, ...] | None = None
    step: int = 10
    align: str = "se3"  # for the ATE-style plots: se3 | sim3 | se2 | none
    scale_first_m: float | None = None  # monocular: scale the prediction on the first N m first
    max_dt_ms: float = 10.0
    dr_horizon_s: float = 10.0
    dr_horizons_s: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    dr_starts: int = 500
    drift_window_m: float = 10.0

    @property
    def lengths(self) -> tuple[float, ...]:
        if self.lengths_m:
            return tuple(self.lengths_m)
        if self.preset not in PRESETS:
            raise ZjhvoError(f"unknown preset {self.preset!r}", hint=f"presets: {sorted(PRESETS)}")
        return PRESETS[self.preset]


@dataclass
class PairResult:
    name: str
    metrics: dict[str, Any]
    ref: Trajectory
    est: Trajectory
    est_aligned: Trajectory
    curves: dict[str, Any] = field(default_factory=dict)


def evaluate_pair(gt: Trajectory, pred: Trajectory, opt: EvalOptions = EvalOptions(), name: str = "") -> PairResult:
    """All metrics of one prediction against its ground truth (associated by stamp)."""
    ref, est = associate(gt, pred, round(opt.max_dt_ms * 1e6))
    scale = 1.0
    if opt.scale_first_m:
        scale = scale_first_distance(ref, est, opt.scale_first_m)
        est = est.transformed(np.eye(4), scale)
    seg = kitti_segment_errors(ref, est, opt.lengths, opt.step)
    m: dict[str, Any] = dict(seg.summary())
    m["lengths_used_m"] = seg.used_lengths_m
    m["lengths_skipped_m"] = seg.skipped_lengths_m
    al3, _, _ = align(ref, est, "se3")
    al7, _, s7 = align(ref, est, "sim3")
    m["ate_se3_m"] = ate(ref, al3)["rmse"]
    m["ate_sim3_m"] = ate(ref, al7)["rmse"]
    m["sim3_scale"] = s7
    m["ate_se2_m"] = ate(ref, align(ref, est, "se2")[0])["rmse"]
    m["scale_first_applied"] = scale
    dr = dead_reckoning_lateral(ref, est, tuple(sorted({opt.dr_horizon_s, *opt.dr_horizons_s})), opt.dr_starts)
    m["dr_lateral_median_m"] = dr.median_m.get(opt.dr_horizon_s, float("nan"))
    m["dr_availability"] = dr.availability.get(opt.dr_horizon_s, {})
    m["dr_by_horizon"] = {f"{h:g}": {"median_m": dr.median_m[h], "availability": dr.availability[h]} for h in dr.horizons_s}
    m["dr_starts"] = dr.starts
    drift = scale_drift(ref, est, opt.drift_window_m)
    m["scale_drift_log2_mean"] = float(np.mean(drift["log2_ratio"])) if drift["log2_ratio"].size else float("nan")
    m["scale_drift_log2_abs_max"] = float(np.max(np.abs(drift["log2_ratio"]))) if drift["log2_ratio"].size else float("nan")
    m["poses_matched"] = len(ref)
    m["path_length_m"] = float(ref.path_lengths()[-1])
    al = {"se3": al3, "sim3": al7}.get(opt.align) or align(ref, est, opt.align)[0]
    curves = {"segments": seg, "drift": drift, "dr": dr,
              "ate_along": np.linalg.norm(ref.positions - al.positions, axis=1)}
    return PairResult(name, m, ref, est, al, curves)


_MEAN_KEYS = ("rte_pct", "rre_deg_per_100m", "rte_rmse_pct", "rre_rmse_deg_per_100m", "ate_se3_m", "ate_sim3_m",
              "ate_se2_m", "dr_lateral_median_m", "scale_drift_log2_mean")


def evaluate(pairs: list[tuple[str | Path, str | Path]], opt: EvalOptions = EvalOptions(), names: list[str] | None = None,
             output: str | Path | None = None, plots: str | Path | None = None,
             start_from_gt: bool = True) -> dict[str, Any]:
    """Evaluate ``(gt, pred)`` specs; returns ``{"sequences": {NAME: METRICS}, "mean": METRICS}``."""
    results: list[PairResult] = []
    for k, (g, p) in enumerate(pairs):
        gt = read_trajectory(g)
        start = gt.T[0] if start_from_gt else None
        pred = read_trajectory(p, start=start)
        name = names[k] if names else (gt.name or f"seq{k}")
        results.append(evaluate_pair(gt, pred, opt, name))
    seqs = {r.name: r.metrics for r in results}
    mean: dict[str, Any] = {}
    for key in _MEAN_KEYS:
        vals = [r.metrics[key] for r in results if np.isfinite(r.metrics[key])]
        mean[key] = float(np.mean(vals)) if vals else float("nan")
    ceil = list(results[0].metrics["dr_availability"]) if results else []
    mean["dr_availability"] = {c: float(np.mean([r.metrics["dr_availability"].get(c, np.nan) for r in results]))
                               for c in ceil}
    report = {"sequences": seqs, "mean": mean, "options": {"preset": opt.preset, "lengths_m": list(opt.lengths),
                                                          "step": opt.step, "scale_first_m": opt.scale_first_m}}
    if output:
        Path(output).write_text(json.dumps(report, indent=2, default=float) + "\n")
    if plots:
        from .plots import plot_results

        report["plots"] = plot_results(results, Path(plots))
    return report


def markdown_table(report: dict[str, Any]) -> str:
    cols = [("rte_pct", "RTE %"), ("rre_deg_per_100m", "RRE deg/100m"), ("rte_rmse_pct", "RTE rmse %"),
            ("rre_rmse_deg_per_100m", "RRE rmse deg/100m"), ("ate_se3_m", "ATE SE3 m"), ("ate_sim3_m", "ATE Sim3 m"),
            ("dr_lateral_median_m", "DR lat. med. m")]
    head = "| sequence | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * (len(cols) + 1)
    rows = [head, sep]
    for name, m in [*report["sequences"].items(), ("**mean**", report["mean"])]:
        rows.append(f"| {name} | " + " | ".join(f"{m[k]:.3f}" for k, _ in cols) + " |")
    return "\n".join(rows)
