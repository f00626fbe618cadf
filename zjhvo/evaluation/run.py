"""``zjhvo eval``: every metric for (ground truth, prediction) pairs, tables, strict JSON, plots.

The report (``../shared/DESIGN.md``, Exports) is ``{"sequences": {NAME: METRICS}, "mean":
METRICS, "pooled": METRICS, ...}``: ``mean`` averages the sequences (the paper's Average
columns), ``pooled`` takes every segment, pose and start of every sequence together (the KITTI
devkit's overall figure). Beside them: the zjhvo version, every input with its sha256, every
option, the preset and frame convention used, and which reference each metric follows.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import ProfileError, ZjhvoError
from .frames import FRAMES, resolve_frame, to_rep103
from .metrics import (
    ARITHMETICS,
    DR_CEILINGS_M,
    KITTI_LENGTHS_M,
    SegmentErrors,
    dead_reckoning_lateral,
    kitti_segment_errors,
    rpe,
    scale_drift,
    scale_first_distance,
)
from .presets import PRESETS
from .trajectory import Trajectory, align, associate, read_trajectory

PRESET_CHOICES = ("auto", *PRESETS)
ALIGNS = ("se3", "sim3", "se2", "none")
RPE_UNITS = ("m", "frames")

CONVENTIONS = {
    "kitti_protocol": "rte/rre (mean and rmse): the KITTI odometry devkit's evaluate_odometry on the matrices as "
    "read (general 4x4 inverse; segments every `step` frames; with arithmetic 'devkit' its float32 steps)",
    "evo": "ate_*, rpe_*: as evo (Umeyama alignment on positions; RPE pairs from the reference; rotations "
    "projected onto SO(3) when read, angles as |log R|)",
    "mean": "the average over sequences of each sequence's figure (the paper's Average columns)",
    "pooled": "every segment / pose / start of every sequence together (the KITTI devkit's overall figure)",
}


@dataclass(frozen=True, slots=True)
class EvalOptions:
    """Options of ``evaluate`` (checked on construction).

    ``preset``: a dataset of the paper (``kitti``, ``oxford``, ``nclt``: 100..800 m; ``zjhvo``:
    10..80 m; each with its dead-reckoning ceiling, see ``presets``), ``short`` (10..80 m, no
    ceiling) or ``auto`` (``kitti`` when every ground truth is longer than 100 m, else
    ``short``); ``lengths_m`` overrides the segment lengths. ``frame``: the axes of the files
    (``auto`` detects KITTI's camera frame).
    ``kitti_arithmetic``: ``devkit`` (float32 steps, as the C++ devkit) or ``float64``.
    """

    preset: str = "auto"
    lengths_m: tuple[float, ...] | None = None
    step: int = 10
    align: str = "se3"  # for the plots: se3 | sim3 | se2 | none
    scale_first_m: float | None = None  # monocular: scale the prediction on the first N m first
    max_dt_ms: float = 10.0
    dr_horizon_s: float = 10.0
    dr_horizons_s: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
    dr_starts: int = 500
    drift_window_m: float = 10.0
    rpe_delta: float = 1.0
    rpe_unit: str = "m"  # m | frames
    frame: str = "auto"  # auto | rep103 | camera
    kitti_arithmetic: str = "devkit"  # devkit | float64

    def __post_init__(self) -> None:
        def bad(what: str, hint: str) -> None:
            raise ProfileError(f"eval option {what}", hint=hint)

        if self.preset not in PRESET_CHOICES:
            bad(f"preset {self.preset!r} is unknown", f"use one of {PRESET_CHOICES}")
        if self.lengths_m is not None and (
            not self.lengths_m or any(not (x > 0) for x in self.lengths_m)
        ):
            bad(
                f"lengths_m {self.lengths_m} must be positive numbers",
                "e.g. lengths_m=(10, 20, 40)",
            )
        if self.step < 1:
            bad(
                f"step {self.step} must be >= 1", "the devkit uses 10 (one start a second at 10 Hz)"
            )
        if self.align not in ALIGNS:
            bad(f"align {self.align!r} is unknown", f"use one of {ALIGNS}")
        if self.scale_first_m is not None and not self.scale_first_m > 0:
            bad(f"scale_first_m {self.scale_first_m} must be > 0", "e.g. 10 (metres)")
        if not self.max_dt_ms >= 0:
            bad(f"max_dt_ms {self.max_dt_ms} must be >= 0", "e.g. 10")
        if self.rpe_unit not in RPE_UNITS:
            bad(f"rpe_unit {self.rpe_unit!r} is unknown", f"use one of {RPE_UNITS}")
        if not self.rpe_delta > 0 or (
            self.rpe_unit == "frames" and self.rpe_delta != int(self.rpe_delta)
        ):
            bad(
                f"rpe_delta {self.rpe_delta} must be > 0 (whole frames for unit 'frames')",
                "e.g. 1 (m) or 10 (frames)",
            )
        if self.frame not in FRAMES:
            bad(f"frame {self.frame!r} is unknown", f"use one of {FRAMES}")
        if self.kitti_arithmetic not in ARITHMETICS:
            bad(
                f"kitti_arithmetic {self.kitti_arithmetic!r} is unknown",
                f"use one of {ARITHMETICS}",
            )
        if self.dr_starts < 1 or any(not h > 0 for h in (self.dr_horizon_s, *self.dr_horizons_s)):
            bad("dead-reckoning horizons must be > 0 s and dr_starts >= 1", "e.g. dr_horizon_s=10")
        if not self.drift_window_m > 0:
            bad(f"drift_window_m {self.drift_window_m} must be > 0", "e.g. 10")

    @property
    def lengths(self) -> tuple[float, ...]:
        """The segment lengths of a fixed preset (``auto`` resolves per evaluation: ``lengths_for``)."""
        return self.lengths_for(float("inf"))[0]

    def lengths_for(self, shortest_path_m: float) -> tuple[tuple[float, ...], str, str]:
        """``(lengths, preset used, why)`` for ground truths whose shortest path is given."""
        if self.lengths_m:
            return tuple(float(x) for x in self.lengths_m), "custom", "lengths_m given"
        if self.preset != "auto":
            return PRESETS[self.preset].lengths_m, self.preset, "asked for"
        name = self.resolved_preset(shortest_path_m)
        if name == "kitti":
            return (
                PRESETS[name].lengths_m,
                name,
                f"auto: shortest ground truth {shortest_path_m:.0f} m > 100 m",
            )
        return (
            PRESETS[name].lengths_m,
            name,
            f"auto: shortest ground truth {shortest_path_m:.0f} m <= 100 m (indoor)",
        )

    def resolved_preset(self, shortest_path_m: float) -> str:
        """The preset ``auto`` stands for, given the shortest ground truth."""
        if self.preset != "auto":
            return self.preset
        return "kitti" if shortest_path_m > KITTI_LENGTHS_M[0] else "short"


@dataclass
class PairResult:
    name: str
    metrics: dict[str, Any]
    ref: Trajectory
    est: Trajectory
    est_aligned: Trajectory
    curves: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)  # per-segment / per-pose errors, for pooling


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


def evaluate_pair(
    gt: Trajectory,
    pred: Trajectory,
    opt: EvalOptions | None = None,
    name: str = "",
    lengths: tuple[float, ...] | None = None,
    ceiling_m: float | None = None,
) -> PairResult:
    """All metrics of one prediction against its ground truth (associated by stamp).

    ``lengths`` and ``ceiling_m`` (the dead-reckoning tier) travel together, as ``evaluate``
    resolves them for all its sequences; without ``lengths``, both come from ``opt``'s preset
    for this ground truth."""
    opt = opt or EvalOptions()
    ref, est = associate(gt, pred, round(opt.max_dt_ms * 1e6))
    if lengths is None:
        path_m = float(ref.path_lengths()[-1])
        lengths = opt.lengths_for(path_m)[0]
        ceiling_m = PRESETS[opt.resolved_preset(path_m)].lateral_ceiling_m
    frame = resolve_frame(ref, opt.frame)
    scale = 1.0
    if opt.scale_first_m:
        scale = scale_first_distance(ref, est, opt.scale_first_m)
        est = est.transformed(np.eye(4), scale)
    seg = kitti_segment_errors(ref, est, lengths, opt.step, opt.kitti_arithmetic)
    m: dict[str, Any] = dict(seg.summary())
    m["lengths_used_m"] = seg.used_lengths_m
    m["lengths_skipped_m"] = seg.skipped_lengths_m
    al3, _, _ = align(ref, est, "se3")
    al7, _, s7 = align(ref, est, "sim3")
    ref_f, est_f = to_rep103(ref, frame), to_rep103(est, frame)  # z up, x forward: for SE(2) and DR
    al2, _, _ = align(ref_f, est_f, "se2")
    e3 = np.linalg.norm(ref.positions - al3.positions, axis=1)
    e7 = np.linalg.norm(ref.positions - al7.positions, axis=1)
    e2 = np.linalg.norm(ref_f.positions - al2.positions, axis=1)
    m["ate_se3_m"], m["ate_sim3_m"], m["ate_se2_m"] = _rms(e3), _rms(e7), _rms(e2)
    m["sim3_scale"] = s7
    m["scale_first_applied"] = scale
    r = rpe(ref, est, opt.rpe_delta, opt.rpe_unit)
    m.update(_stats(r["trans_m"], "rpe_trans", "m"))
    m.update(_stats(r["rot_deg"], "rpe_rot", "deg"))
    m["rpe_pairs"] = int(r["trans_m"].size)
    horizons = tuple(sorted({opt.dr_horizon_s, *opt.dr_horizons_s}))
    dr = dead_reckoning_lateral(ref_f, est_f, horizons, opt.dr_starts)
    m["dr_lateral_median_m"] = dr.median_m.get(opt.dr_horizon_s, float("nan"))
    m["dr_availability"] = dr.availability.get(opt.dr_horizon_s, {})
    m["dr_by_horizon"] = {
        f"{h:g}": {"median_m": dr.median_m[h], "availability": dr.availability[h]}
        for h in dr.horizons_s
    }
    m["dr_starts"] = dr.starts
    m["dr_ceiling_m"] = ceiling_m
    m["dr_within_ceiling"] = (
        {f"{h:g}": dr.availability[h][f"{ceiling_m:g}"] for h in opt.dr_horizons_s}
        if ceiling_m is not None
        else {}
    )
    drift = scale_drift(ref, est, opt.drift_window_m)
    lr = drift["log2_ratio"]
    m["scale_drift_log2_mean"] = float(np.mean(lr)) if lr.size else float("nan")
    m["scale_drift_log2_abs_max"] = float(np.max(np.abs(lr))) if lr.size else float("nan")
    m["poses_matched"] = len(ref)
    m["path_length_m"] = float(ref.path_lengths()[-1])
    m["frame"] = frame
    al = {"se3": al3, "sim3": al7, "se2": al2}.get(opt.align) or est
    along = {"se3": e3, "sim3": e7, "se2": e2}.get(opt.align)
    if along is None:
        along = np.linalg.norm(ref.positions - est.positions, axis=1)
    curves = {"segments": seg, "drift": drift, "dr": dr, "ate_along": along}
    raw = {
        "segments": seg,
        "ate_se3": e3,
        "ate_sim3": e7,
        "ate_se2": e2,
        "rpe_trans": r["trans_m"],
        "rpe_rot": r["rot_deg"],
        "dr": dr.lateral_m,
        "drift": lr,
    }
    return PairResult(name, m, ref if opt.align != "se2" else ref_f, est, al, curves, raw)


_MEAN_KEYS = (
    "rte_pct",
    "rre_deg_per_100m",
    "rte_rmse_pct",
    "rre_rmse_deg_per_100m",
    "ate_se3_m",
    "ate_sim3_m",
    "ate_se2_m",
    "rpe_trans_rmse_m",
    "rpe_rot_rmse_deg",
    "rpe_trans_mean_m",
    "rpe_rot_mean_deg",
    "dr_lateral_median_m",
    "scale_drift_log2_mean",
)


def _finite_mean(vals: list[float]) -> float:
    """The mean of the finite values (NaN for none): a sequence without a figure is left out."""
    ok = [v for v in vals if math.isfinite(v)]
    return float(np.mean(ok)) if ok else float("nan")


def _mean_of(results: list[PairResult]) -> dict[str, Any]:
    mean: dict[str, Any] = {
        key: _finite_mean([r.metrics[key] for r in results]) for key in _MEAN_KEYS
    }
    nan = float("nan")
    mean["dr_availability"] = {
        c: _finite_mean([r.metrics["dr_availability"].get(c, nan) for r in results])
        for c in (f"{c:g}" for c in DR_CEILINGS_M)
    }
    mean["dr_within_ceiling"] = {
        h: _finite_mean([r.metrics["dr_within_ceiling"].get(h, nan) for r in results])
        for h in (results[0].metrics["dr_within_ceiling"] if results else ())
    }
    mean["sequences"] = len(results)
    return mean


def _pooled_of(results: list[PairResult], horizon_s: float) -> dict[str, Any]:
    seg = SegmentErrors.concat([r.raw["segments"] for r in results])
    out: dict[str, Any] = dict(seg.summary())

    def cat(key: str) -> np.ndarray:
        return np.concatenate([r.raw[key] for r in results]) if results else np.zeros(0)

    for key in ("ate_se3", "ate_sim3", "ate_se2"):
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


def _sha256(path: Path) -> str | None:
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _describe_input(spec: str | Path, tr: Trajectory, times: str | Path | None) -> dict[str, Any]:
    s = str(spec)
    d: dict[str, Any] = {"spec": s, "poses": len(tr), "warnings": list(tr.warnings)}
    path = Path(s)
    if path.is_file():
        d["sha256"] = _sha256(path)
    elif "::" in s:
        root, name = s.split("::", 1)
        d["sha256"] = _sha256(Path(root) / name / "frames.parquet")
        d["sha256_of"] = "frames.parquet"
    if times is not None:
        d["times"] = {"path": str(times), "sha256": _sha256(Path(times))}
    return d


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

    ``names``: one unique name per pair (default: the shortest distinct trailing parts of the
    prediction paths). ``times``: per pair, a KITTI ``times.txt`` for 12-column files of that pair.
    """
    opt = opt or EvalOptions()
    pairs = [(str(g), str(p)) for g, p in pairs]
    if not pairs:
        raise ZjhvoError("nothing to evaluate", hint="give GT PRED pairs")
    if names is not None:
        if len(names) != len(pairs):
            raise ZjhvoError(
                f"{len(names)} names for {len(pairs)} pairs", hint="give one name per pair"
            )
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ZjhvoError(
                f"names {dup} are given to more than one pair: rows would merge",
                hint="give every pair its own name",
            )
    else:
        names = unique_names([p for _, p in pairs])
    if times is not None and len(times) not in (1, len(pairs)):
        raise ZjhvoError(
            f"{len(times)} times files for {len(pairs)} pairs",
            hint="give one for all, or one per pair",
        )
    loaded = []
    for k, (g, p) in enumerate(pairs):
        tf = None if times is None else times[0 if len(times) == 1 else k]
        gt = read_trajectory(g, times=tf)
        pred = read_trajectory(p, times=tf, start=gt.T[0] if start_from_gt else None)
        loaded.append((gt, pred, tf))
    shortest = min(float(gt.path_lengths()[-1]) for gt, _, _ in loaded)
    lengths, preset_used, why = opt.lengths_for(shortest)
    ceiling = PRESETS[opt.resolved_preset(shortest)].lateral_ceiling_m
    results = []
    for (gt, pred, _), name in zip(loaded, names, strict=True):
        try:
            results.append(evaluate_pair(gt, pred, opt, name, lengths, ceiling))
        except ZjhvoError as err:
            raise type(err)(
                f"{name}: {err.problem}", path=err.path, where=err.where, hint=err.hint
            ) from err
    report: dict[str, Any] = {
        "zjhvo": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "sequences": {r.name: r.metrics for r in results},
        "mean": _mean_of(results),
        "pooled": _pooled_of(results, opt.dr_horizon_s),
        "options": {
            **asdict(opt),
            "preset_used": preset_used,
            "preset_reason": why,
            "lateral_ceiling_m": ceiling,
            "lengths_m": list(lengths),
        },
        "inputs": [
            {"name": r.name, "gt": _describe_input(g, gt, tf), "pred": _describe_input(p, pr, tf)}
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


def _fmt(v: Any) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3f}"


def markdown_table(report: dict[str, Any]) -> str:
    cols = [
        ("rte_pct", "RTE %"),
        ("rre_deg_per_100m", "RRE deg/100m"),
        ("rte_rmse_pct", "RTE rmse %"),
        ("rre_rmse_deg_per_100m", "RRE rmse deg/100m"),
        ("ate_se3_m", "ATE SE3 m"),
        ("ate_sim3_m", "ATE Sim3 m"),
        ("rpe_trans_rmse_m", "RPE m"),
        ("rpe_rot_rmse_deg", "RPE deg"),
        ("dr_lateral_median_m", "DR lat. med. m"),
    ]
    head = "| sequence | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * (len(cols) + 1)
    rows = [head, sep]
    for name, m in [
        *report["sequences"].items(),
        ("**mean**", report["mean"]),
        ("**pooled**", report["pooled"]),
    ]:
        rows.append(f"| {name} | " + " | ".join(_fmt(m.get(k)) for k, _ in cols) + " |")
    return "\n".join(rows)
