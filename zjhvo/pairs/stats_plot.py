"""``pairs_stats.png``: yaw and distance histograms per kind, and the path coloured by how many
high-rotation partners each frame has."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..dataset import Sequence


def plot_pair_stats(seq: Sequence, cols: dict[str, np.ndarray], out: Path, stride: int = 8) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    high = cols["kind"] == "high"
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for k, sel, c in (("standard", ~high, "tab:blue"), ("high", high, "tab:orange")):
        ax[0].hist(cols["yaw_deg"][sel], bins=60, range=(0, 45), color=c, alpha=0.7, label=f"{k} ({int(sel.sum())})")
        ax[1].hist(cols["dist_m"][sel], bins=40, color=c, alpha=0.7, label=k)
    ax[0].set_xlabel("|yaw| (deg)")
    ax[0].set_ylabel("pairs")
    ax[0].legend()
    ax[1].set_xlabel("distance (m)")
    ax[1].legend()
    f = seq.frames
    n_high = np.bincount(cols["i"][high], minlength=len(f["frame"]))
    ax[2].plot(f["x"], f["y"], "-", color="0.8", lw=1, zorder=1)
    sel = f["has_pose"] & (f["frame"] % stride == 0)
    sc = ax[2].scatter(f["x"][sel], f["y"][sel], c=n_high[sel], s=12, cmap="viridis", zorder=2)
    fig.colorbar(sc, ax=ax[2], label="high-rotation partners")
    ax[2].set_aspect("equal")
    ax[2].set_title(seq.name)
    ax[2].set_xlabel("x (m)")
    ax[2].set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
