"""``pairs_stats.png``: yaw and distance histograms per kind, and the path coloured by how many
high-rotation partners each frame has."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..layout import save_figure
from ..layout.root import Sequence


def plot_pair_stats(seq: Sequence, stats: Any, out: Path, stride: int = 8) -> None:
    """``stats``: the builder's accumulated histograms and per-frame partner counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for k, c in (("standard", "tab:blue"), ("high", "tab:orange")):
        yh, dh = stats.hist[k]
        ax[0].stairs(
            yh, stats.yaw_edges, fill=True, color=c, alpha=0.7, label=f"{k} ({int(yh.sum())})"
        )
        ax[1].stairs(dh, stats.dist_edges, fill=True, color=c, alpha=0.7, label=k)
    ax[0].set_xlabel("|yaw| (deg)")
    ax[0].set_ylabel("pairs")
    ax[0].legend()
    ax[1].set_xlabel("distance (m)")
    ax[1].legend()
    f = seq.frames
    n_high = stats.n_high
    ax[2].plot(f["x"], f["y"], "-", color="0.8", lw=1, zorder=1)
    sel = np.flatnonzero(f["has_pose"] & (f["frame"] % stride == 0))
    sel = sel[:: max(1, sel.size // 5000)]  # at most ~5000 dots: the same picture, drawn fast
    sc = ax[2].scatter(f["x"][sel], f["y"][sel], c=n_high[sel], s=12, cmap="viridis", zorder=2)
    fig.colorbar(sc, ax=ax[2], label="high-rotation partners")
    ax[2].set_aspect("equal")
    ax[2].set_title(seq.name)
    ax[2].set_xlabel("x (m)")
    ax[2].set_ylabel("y (m)")
    fig.tight_layout()
    save_figure(fig, out, dpi=80)
