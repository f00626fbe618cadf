"""Evaluation plots, per sequence two figures (PNG):

- ``eval_<name>.png``: the trajectories seen from above (the plane of the path: the two axes
  across its up axis, metres on both), the position error along the path, the scale drift over
  the whole path, and the median lateral error against the dead-reckoning horizon;
- ``eval_<name>_kitti.png``: the KITTI devkit's own plots: translation (%) and rotation
  (deg/100 m) error against segment length and against speed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..text import escape
from .options import ALIGN_LABELS

_AXES = "xyz"


def plane_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two coordinate axes of the plot, ``(horizontal, vertical)``: the path seen along its
    up axis, the coordinate axis nearest the normal of its plane (z for a straight path, whose
    plane is not defined, unless it runs along z). Camera axes (y up or down) give (x, z)."""
    c = positions - positions.mean(0) if len(positions) else np.zeros((0, 3))
    ptp = np.ptp(c, axis=0) if len(c) else np.zeros(3)
    sv = np.linalg.svd(c, compute_uv=False) if len(c) >= 3 else np.zeros(3)
    if len(c) < 3 or sv[1] < 0.05 * max(sv[0], 1e-12):
        up = 2 if ptp[2] <= max(ptp[0], ptp[1]) else int(np.argmin(ptp))
    else:
        up = int(np.argmax(np.abs(np.linalg.svd(c, full_matrices=False)[2][-1])))
    if up == 1:
        return 0, 2
    a, b = (k for k in range(3) if k != up)
    return a, b


def _limits(ax: Any, x: np.ndarray, y: np.ndarray) -> None:
    """Equal axes that show the whole path with a margin (a straight path is not a strip)."""
    cx, cy = (np.nanmin(x) + np.nanmax(x)) / 2, (np.nanmin(y) + np.nanmax(y)) / 2
    half = max(np.nanmax(x) - np.nanmin(x), np.nanmax(y) - np.nanmin(y), 1e-3) * 0.55
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")


def _floor(ax: Any, values: np.ndarray, at_least: float, symmetric: bool = False) -> None:
    """Errors at float noise (1e-8 m) are not drawn as if they were real: the axis spans at least
    ``at_least`` (from 0, or around 0 when ``symmetric``)."""
    top = float(np.nanmax(values)) if np.size(values) and np.isfinite(values).any() else 0.0
    if top < at_least:
        ax.set_ylim(-at_least if symmetric else 0.0, at_least)


def _binned(x: np.ndarray, y: np.ndarray, bins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means of ``y`` per bin of ``x`` with at least three values (as the devkit's ``num > 2.5``)."""
    centres, means = [], []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        sel = (x >= lo) & (x <= hi)
        if sel.sum() >= 3:
            centres.append((lo + hi) / 2)
            means.append(float(np.mean(y[sel])))
    return np.array(centres), np.array(means)


def _overview(r: Any, plt: Any) -> Any:
    fig, ax = plt.subplots(2, 2, figsize=(12, 9))
    i, j = plane_axes(r.ref.positions)
    ref, est = r.ref.positions, r.est_aligned.positions
    a = ax[0, 0]
    a.plot(ref[:, i], ref[:, j], "k-", lw=1.5, label="ground truth")
    align = r.metrics.get("ate_align", "se3")
    label = "estimate" if align == "none" else f"estimate ({ALIGN_LABELS[align]}-aligned)"
    a.plot(est[:, i], est[:, j], "-", color="tab:red", lw=1, label=label)
    a.plot(ref[:1, i], ref[:1, j], "ko", ms=5, label="start")
    _limits(a, np.concatenate([ref[:, i], est[:, i]]), np.concatenate([ref[:, j], est[:, j]]))
    a.set_xlabel(f"{_AXES[i]} (m)")
    a.set_ylabel(f"{_AXES[j]} (m)")
    a.legend(loc="best")
    # a name is a file's: shown as text, never as mathtext (a "$" in it would be parsed)
    a.set_title(f"{escape(r.name)}: trajectories (seen along the path's up axis)", parse_math=False)
    d = r.ref.path_lengths()
    path_m = float(d[-1]) if d.size else 0.0
    a = ax[0, 1]
    a.plot(d, r.curves["ate_along"], color="tab:purple")
    a.set_xlim(0, max(path_m, 1e-3))
    _floor(a, r.curves["ate_along"], 0.01)
    a.set_xlabel("distance along the ground truth (m)")
    a.set_ylabel("position error (m)")
    a.set_title(
        "position error, unaligned"
        if align == "none"
        else f"position error after {ALIGN_LABELS[align]} alignment"
    )
    dr = r.curves["drift"]
    a = ax[1, 0]
    a.plot(dr["at_m"], dr["log2_ratio"], color="tab:green")
    a.axhline(0, color="0.5", lw=0.8)
    a.set_xlim(0, max(path_m, 1e-3))
    _floor(a, np.abs(dr["log2_ratio"]), 0.01, symmetric=True)
    a.set_xlabel("start of the window along the ground truth (m)")
    a.set_ylabel("log2(estimated / true distance)")
    a.set_title(
        "scale drift over 10 m windows" if dr["at_m"].size else "scale drift: path too short"
    )
    h = r.curves["dr"]
    hs = [x for x in h.horizons_s if np.isfinite(h.median_m[x])]
    a = ax[1, 1]
    a.plot(hs, [h.median_m[x] for x in hs], "o-")
    _floor(a, np.array([h.median_m[x] for x in hs]), 0.01)
    a.set_xlabel("dead-reckoning horizon (s)")
    a.set_ylabel("median lateral error (m)")
    a.set_title(
        "lateral error of dead reckoning" if hs else "lateral error: no stamps or too short"
    )
    fig.tight_layout()
    return fig


def _devkit(r: Any, plt: Any) -> Any:
    seg = r.curves["segments"]
    speeds = r.curves["speeds_mps"]
    t = seg.t_err.astype(np.float64) * 100
    rot = np.degrees(seg.r_err.astype(np.float64)) * 100
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    lens = np.array(sorted(set(seg.seg_len.tolist())))
    if not lens.size:
        for a in ax.ravel():
            a.text(
                0.5,
                0.5,
                "no segment: the path is shorter than the shortest length",
                ha="center",
                va="center",
                transform=a.transAxes,
            )
    for row, (vals, what) in enumerate(
        ((t, "translation error (%)"), (rot, "rotation error (deg/100 m)"))
    ):
        per_len = [float(np.mean(vals[seg.seg_len == L])) for L in lens]
        a = ax[row, 0]
        a.plot(lens, per_len, "bo-")
        _floor(a, np.array(per_len), 0.01)
        a.set_xlabel("segment length (m)")
        a.set_ylabel(what)
        a.set_title(f"{what.split(' (')[0]} vs. length ({seg.t_err.size} segments)")
        a = ax[row, 1]
        if speeds.size:
            lo, hi = float(speeds.min()), float(speeds.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1e-6, 9)
            c, mv = _binned(speeds, vals, bins)
            a.plot(c, mv, "bo-")
            _floor(a, mv, 0.01)
        a.set_xlabel("speed (m/s)")
        a.set_ylabel(what)
        a.set_title(f"{what.split(' (')[0]} vs. speed")
    fig.suptitle(f"{escape(r.name)}: the KITTI devkit's plots", parse_math=False)
    fig.tight_layout()
    return fig


def plot_results(results: list, out_dir: Path) -> list[str]:
    """Both figures of every result into ``out_dir`` (created); the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..layout import ensure_parent, sanitise_name, save_figure

    ensure_parent(out_dir / "x")
    files = []
    for r in results:
        stem = f"eval_{sanitise_name(r.name or 'seq')}"
        for suffix, make in (("", _overview), ("_kitti", _devkit)):
            p = out_dir / f"{stem}{suffix}.png"
            save_figure(make(r, plt), p, dpi=80)
            files.append(str(p))
    return files
