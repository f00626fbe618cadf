"""``pairs_stats.png``: yaw and distance histograms per kind, and the path coloured by how many
high-rotation partners each frame has."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..layout import save_figure
from ..layout.root import Sequence

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MIN_SPAN_M = 4.0  # the map panel shows at least this many metres on each axis
MAX_TICKS = 6


def map_limits(
    x: np.ndarray, y: np.ndarray, min_span_m: float = MIN_SPAN_M
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((x0, x1), (y0, y1))`` metres: a square box (equal axes) around the finite points of the
    path ``x``, ``y`` (N,), 8 % padding, at least ``min_span_m`` wide, so a straight path is a
    line across a square map, not a squashed strip."""
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        return (-min_span_m / 2, min_span_m / 2), (-min_span_m / 2, min_span_m / 2)
    xs, ys = x[ok], y[ok]
    span = max(float(np.ptp(xs)), float(np.ptp(ys))) * 1.08
    half = max(span, min_span_m) / 2
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    return (float(cx - half), float(cx + half)), (float(cy - half), float(cy + half))


def pair_stats_figure(
    frames: Mapping[str, np.ndarray], name: str, stats: Any, stride: int = 8
) -> Figure:
    """The figure of ``pairs_stats.png`` (not saved): ``frames`` the columns of
    ``frames.parquet``; ``stats`` the builder's histograms (``hist``, ``yaw_edges`` deg,
    ``dist_edges`` m) and per-frame partner counts ``n_high`` (N,)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6), width_ratios=[1, 1, 1.15])
    for k, c in (("standard", "tab:blue"), ("high", "tab:orange")):
        yh, dh = stats.hist[k]
        lab = f"{k} ({int(yh.sum())})"
        ax[0].stairs(yh, stats.yaw_edges, fill=True, color=c, alpha=0.7, label=lab)
        ax[1].stairs(dh, stats.dist_edges, fill=True, color=c, alpha=0.7, label=lab)
    ax[0].set_title("rotation between the frames of a pair", fontsize=10)
    ax[0].set_xlabel("|yaw| (deg)")
    ax[1].set_title("distance between the frames of a pair", fontsize=10)
    ax[1].set_xlabel("distance (m)")
    for a in ax[:2]:
        a.set_ylabel("pairs")
        a.legend(fontsize=8)
        a.yaxis.set_major_locator(MaxNLocator(MAX_TICKS, integer=True))
    f = frames
    ax[2].plot(f["x"], f["y"], "-", color="0.8", lw=1, zorder=1)
    sel = np.flatnonzero(f["has_pose"] & (f["frame"] % stride == 0))
    sel = sel[:: max(1, sel.size // 5000)]  # at most ~5000 dots: the same picture, drawn fast
    n_high = np.asarray(stats.n_high)
    top = int(n_high[sel].max()) if sel.size else 0
    sc = ax[2].scatter(
        f["x"][sel],
        f["y"][sel],
        c=n_high[sel],
        s=12,
        cmap="viridis",
        norm=Normalize(0, max(top, 1)),
        zorder=2,
    )
    cb = fig.colorbar(sc, ax=ax[2], label="high-rotation partners (pairs)")
    cb.locator = MaxNLocator(MAX_TICKS, integer=True)
    cb.update_ticks()
    (x0, x1), (y0, y1) = map_limits(np.asarray(f["x"], float), np.asarray(f["y"], float))
    ax[2].set_xlim(x0, x1)
    ax[2].set_ylim(y0, y1)
    ax[2].set_aspect("equal", adjustable="box")
    for axis in (ax[2].xaxis, ax[2].yaxis):
        axis.set_major_locator(MaxNLocator(MAX_TICKS))
    none = "\n(no frame has a high-rotation partner)" if top == 0 else ""
    ax[2].set_title(f"{name}: anchor frames (every {stride}th){none}", fontsize=10)
    ax[2].set_xlabel("x (m)")
    ax[2].set_ylabel("y (m)")
    fig.tight_layout()
    return fig


def plot_pair_stats(seq: Sequence, stats: Any, out: Path, stride: int = 8) -> None:
    """``pair_stats_figure`` of ``seq`` saved to ``out``."""
    save_figure(pair_stats_figure(seq.frames, seq.name, stats, stride), out, dpi=80)
