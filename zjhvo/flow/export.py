"""``zjhvo render-flow``: flow and masks of chosen pairs to one chunked, compressed HDF5 file,
plus PNG previews that show the photometric proof."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm

from ..dataset import Dataset
from ..errors import OutputError, ZjhvoError
from ..pairs.index import load_pair_index
from ..schema import SCHEMA_VERSION
from .grid import BevGrid
from .render import flow_and_mask


@dataclass(frozen=True, slots=True)
class FlowExportOptions:
    grid: BevGrid = BevGrid()
    region: str = "full"
    pairs: int | None = None  # None = all
    camera: str | None = None  # footprint mask camera (None: grid mask only)
    seed: int = 0
    batch: int = 256


def _chosen_pairs(ds: Dataset, sequences: list[str], n: int | None, seed: int):
    rows = []
    for name in sequences:
        idx = load_pair_index(ds[name])
        for kind in ("high", "standard"):
            o = idx.offsets[kind]
            i = np.repeat(np.arange(idx.n_frames), np.diff(o))
            rows.append((name, i, idx.j[kind], idx.pose3[kind]))
    seq = np.concatenate([np.full(r[1].size, k) for k, r in enumerate(rows)]) if rows else np.zeros(0, int)
    ii = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0, int)
    jj = np.concatenate([r[2] for r in rows]) if rows else np.zeros(0, int)
    names = [r[0] for r in rows]
    order = np.lexsort((jj, ii, np.array([sequences.index(names[s]) for s in seq]) if seq.size else seq))
    seq, ii, jj = seq[order], ii[order], jj[order]
    if n is not None and n < seq.size:
        pick = np.sort(np.random.default_rng(seed).choice(seq.size, n, replace=False))
        seq, ii, jj = seq[pick], ii[pick], jj[pick]
    return [names[s] for s in seq], ii.astype(np.int32), jj.astype(np.int32)


def render_flow(root: str | Path, output: str | Path, options: FlowExportOptions = FlowExportOptions(),
                sequences: list[str] | None = None, png: int = 0, progress: bool = True) -> dict:
    """Write flow for the chosen pairs to ``output`` (HDF5); ``png`` previews next to it."""
    from ..geometry import relative_pose

    ds = Dataset(root)
    names = sequences or ds.names
    out = Path(output)
    if out.exists() and out.is_dir():
        raise OutputError("output is a folder; give a file name like flow.h5", path=out)
    seq_names, ii, jj = _chosen_pairs(ds, names, options.pairs, options.seed)
    P = len(seq_names)
    reg = options.grid.region(options.region)
    tmp = out.with_name(f".{out.name}.partial")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(tmp, "w") as h:
            h.attrs.update({"schema_version": SCHEMA_VERSION, "size": options.grid.size,
                            "resolution_m": options.grid.resolution_m, "origin": list(options.grid.origin),
                            "region": reg.name, "region_u0_v0_w_h": [reg.u0, reg.v0, reg.width, reg.height],
                            "camera_mask": options.camera or ""})
            fl = h.create_dataset("flow", (P, 2, reg.height, reg.width), np.float32,
                                  chunks=(1, 2, reg.height, reg.width), compression="gzip", compression_opts=4, shuffle=True)
            va = h.create_dataset("valid", (P, reg.height, reg.width), bool, chunks=(1, reg.height, reg.width),
                                  compression="gzip")
            h.create_dataset("sequence", data=np.array(seq_names, dtype=h5py.string_dtype()))
            h.create_dataset("i", data=ii)
            h.create_dataset("j", data=jj)
            bar = tqdm(total=P, unit="pair", desc="flow", disable=not progress)
            change = [k for k in range(1, P) if seq_names[k] != seq_names[k - 1]]
            for s0, s1 in zip([0, *change], [*change, P], strict=True):  # one sequence at a time
                seq = ds[seq_names[s0]]
                cam = seq.calibration[options.camera] if options.camera else None
                for a in range(s0, s1, options.batch):
                    b = min(s1, a + options.batch)
                    T = relative_pose(seq.T_map_ego[ii[a:b]], seq.T_map_ego[jj[a:b]])
                    f, v = flow_and_mask(torch.as_tensor(T), options.grid, reg, cam)
                    fl[a:b] = f.numpy()
                    va[a:b] = v.numpy()
                    bar.update(b - a)
            bar.close()
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    previews = []
    for k in range(min(png, P)):
        previews.append(preview_png(ds, seq_names[k], int(ii[k]), int(jj[k]), options,
                                    out.with_name(f"{out.stem}_preview_{k:03d}.png")))
    return {"output": str(out), "pairs": P, "previews": [str(p) for p in previews]}


def preview_png(ds: Dataset, sequence: str, i: int, j: int, options: FlowExportOptions, path: Path,
                camera: str | None = None) -> Path:
    """Both camera images, both BEV warps, the flow (colour wheel) and |BEV_i - warp(BEV_j)|."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..geometry import relative_pose
    from .ipm import photometric_check
    from .viz import flow_to_rgb

    seq = ds[sequence]
    cam = seq.calibration[camera or options.camera or seq.cameras[0]]
    T = relative_pose(seq.T_map_ego[i], seq.T_map_ego[j])
    if not np.all(np.isfinite(T)):
        raise ZjhvoError(f"frame {i} or {j} has no pose", path=seq.dir)
    chk, t = photometric_check(seq.image(cam.name, i), seq.image(cam.name, j), T, cam, options.grid, options.region)
    fig, ax = plt.subplots(2, 3, figsize=(13, 8))
    ax[0, 0].imshow(seq.image(cam.name, i))
    ax[0, 0].set_title(f"{cam.name} frame i={i}")
    ax[0, 1].imshow(seq.image(cam.name, j))
    ax[0, 1].set_title(f"frame j={j}")
    ax[0, 2].imshow(flow_to_rgb(t["flow"].numpy(), t["valid"].numpy()))
    ax[0, 2].set_title(f"BEV flow (tx={T[0, 3]:.2f} ty={T[1, 3]:.2f} m, yaw={np.degrees(np.arctan2(T[1, 0], T[0, 0])):.1f} deg)")
    ax[1, 0].imshow(t["bev_i"].permute(1, 2, 0).numpy().astype(np.uint8))
    ax[1, 0].set_title("BEV of frame i (IPM)")
    ax[1, 1].imshow(t["bev_j"].permute(1, 2, 0).numpy().astype(np.uint8))
    ax[1, 1].set_title("BEV of frame j (IPM)")
    ax[1, 2].imshow(t["diff"].numpy(), cmap="magma", vmin=0, vmax=60)
    r = chk.ratios()
    ax[1, 2].set_title(f"|BEV_i - BEV_j(flow)| = {chk.true:.1f}\nzero x{r['zero']:.1f}, inverted x{r['inverted']:.1f}, "
                       f"swapped x{r['swapped']:.1f}", fontsize=9)
    for a in ax.ravel():
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
