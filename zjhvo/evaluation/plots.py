"""Evaluation plots: trajectory overlay, error along the path, scale drift, lateral error vs horizon."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_results(results: list, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..layout import sanitise_name, save_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for r in results:
        fig, ax = plt.subplots(2, 2, figsize=(12, 9))
        ax[0, 0].plot(*r.ref.positions[:, :2].T, "k-", lw=1.5, label="ground truth")
        ax[0, 0].plot(
            *r.est_aligned.positions[:, :2].T,
            "-",
            color="tab:red",
            lw=1,
            label="estimate (aligned)",
        )
        ax[0, 0].set_aspect("equal")
        ax[0, 0].legend()
        ax[0, 0].set_title(f"{r.name}: trajectories")
        d = r.ref.path_lengths()
        ax[0, 1].plot(d, r.curves["ate_along"], color="tab:purple")
        ax[0, 1].set_xlabel("distance along ground truth (m)")
        ax[0, 1].set_ylabel("position error after alignment (m)")
        dr = r.curves["drift"]
        ax[1, 0].plot(dr["at_m"], dr["log2_ratio"], color="tab:green")
        ax[1, 0].axhline(0, color="0.5", lw=0.8)
        ax[1, 0].set_xlabel("distance (m)")
        ax[1, 0].set_ylabel("log2(estimated / true distance)")
        ax[1, 0].set_title("scale drift")
        h = r.curves["dr"]
        hs = [x for x in h.horizons_s if np.isfinite(h.median_m[x])]
        ax[1, 1].plot(hs, [h.median_m[x] for x in hs], "o-")
        ax[1, 1].set_xlabel("dead-reckoning horizon (s)")
        ax[1, 1].set_ylabel("median lateral error (m)")
        fig.tight_layout()
        p = out_dir / f"eval_{sanitise_name(r.name or 'seq')}.png"
        save_figure(fig, p, dpi=80)
        files.append(str(p))
    return files
