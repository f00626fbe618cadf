"""``zjhvo render-flow``: flow and masks of chosen pairs to one chunked, compressed HDF5 file,
plus PNG previews that show the photometric proof."""

from __future__ import annotations

import glob
import logging
import re
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import LayoutError, OutputError, PairsError, ZjhvoError
from ..layout import atomic_output, remove_partial_files, save_figure
from ..layout.root import Root
from ..layout.schema import SCHEMA_VERSION
from ..pairs.index import load_pair_index
from .options import FlowExportOptions

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .verdict import FlowVerdict

log = logging.getLogger(__name__)


def estimate_flow_export(
    root: str | Path, options: FlowExportOptions, sequences: list[str] | None = None
) -> dict[str, int]:
    """``{"pairs": P, "bytes": B}``: how many pairs ``render_flow`` would write and the bytes of
    their arrays before compression (flow float32 2 x h x w plus the mask, per pair)."""
    ds = Root(root)
    names = ds.select(sequences)
    _check_camera(ds, names, options.camera)
    from ..layout import PAIRS
    from ..layout.pairs_table import count_pairs

    total = 0
    for n in names:
        path = ds[n].dir / PAIRS
        if not path.is_file():
            raise PairsError(
                "no pairs.parquet", path=ds[n].dir, hint="build it first: zjhvo build-pairs ROOT"
            )
        total += count_pairs(path)
    P = total if options.pairs is None else min(options.pairs, total)
    reg = options.grid.region(options.region)
    return {"pairs": P, "bytes": P * reg.height * reg.width * (2 * 4 + 1)}


def _check_camera(ds: Root, names: list[str], camera: str | None) -> None:
    for n in names if camera else []:
        rig = ds[n].calibration
        if camera not in rig.names:
            raise LayoutError(
                f"no camera {camera!r} in sequence {n}",
                path=ds[n].dir,
                hint=f"cameras: {list(rig.names)} (--camera)",
            )


def _chosen_pairs(ds: Root, sequences: list[str], n: int | None, seed: int):
    rows = []
    for name in sequences:
        idx = load_pair_index(ds[name])
        for kind in ("high", "standard"):
            o = idx.offsets[kind]
            i = np.repeat(np.arange(idx.n_frames), np.diff(o))
            rows.append((name, i, idx.j[kind], idx.pose3[kind]))
    seq = (
        np.concatenate([np.full(r[1].size, k) for k, r in enumerate(rows)])
        if rows
        else np.zeros(0, int)
    )
    ii = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0, int)
    jj = np.concatenate([r[2] for r in rows]) if rows else np.zeros(0, int)
    names = [r[0] for r in rows]
    order = np.lexsort(
        (jj, ii, np.array([sequences.index(names[s]) for s in seq]) if seq.size else seq)
    )
    seq, ii, jj = seq[order], ii[order], jj[order]
    if n is not None and n < seq.size:
        pick = np.sort(np.random.default_rng(seed).choice(seq.size, n, replace=False))
        seq, ii, jj = seq[pick], ii[pick], jj[pick]
    return [names[s] for s in seq], ii.astype(np.int32), jj.astype(np.int32)


def _flow_datasets(h: Any, P: int, reg: Any) -> tuple[Any, Any]:
    """The ``flow`` ``(P, 2, h, w)`` and ``valid`` ``(P, h, w)`` datasets, chunked a pair each."""
    fl = h.create_dataset(
        "flow",
        (P, 2, reg.height, reg.width),
        np.float32,
        chunks=(1, 2, reg.height, reg.width),
        compression="gzip",
        compression_opts=4,
        shuffle=True,
    )
    va = h.create_dataset(
        "valid",
        (P, reg.height, reg.width),
        bool,
        chunks=(1, reg.height, reg.width),
        compression="gzip",
    )
    return fl, va


def _render_into(
    ds: Root,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
    fl: Any,
    va: Any,
    bar: Any = None,
) -> np.ndarray:
    """Flow and masks of the pairs into ``fl`` and ``va`` (row k: pair k), one sequence at a
    time in batches; returns each pair's |yaw| (to choose the previews)."""
    import torch

    from ..geometry import relative_pose
    from .render import flow_and_mask

    P = len(seq_names)
    reg = options.grid.region(options.region)
    yaw_abs = np.zeros(P)
    change = [k for k in range(1, P) if seq_names[k] != seq_names[k - 1]]
    for s0, s1 in zip([0, *change], [*change, P], strict=True):
        seq = ds[seq_names[s0]]
        cam = seq.calibration[options.camera] if options.camera else None
        for a in range(s0, s1, options.batch):
            b = min(s1, a + options.batch)
            T = relative_pose(seq.T_map_ego[ii[a:b]], seq.T_map_ego[jj[a:b]])
            yaw_abs[a:b] = np.abs(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
            f, v = flow_and_mask(torch.as_tensor(T), options.grid, reg, cam)
            fl[a:b] = f.numpy()
            va[a:b] = v.numpy()
            if bar is not None:
                bar.update(b - a)
    return yaw_abs


def render_part(
    root: str,
    part: str,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
) -> np.ndarray:
    """One task of ``render-flow --ray``: the flow of these pairs into the file ``part``
    (datasets ``flow`` and ``valid`` only), written whole or not at all; their |yaw|."""
    import h5py

    reg = options.grid.region(options.region)
    with atomic_output(Path(part), mkdir=True) as tmp, h5py.File(tmp, "w") as h:
        fl, va = _flow_datasets(h, len(seq_names), reg)
        return _render_into(Root(root), seq_names, ii, jj, options, fl, va)


#: pairs per task of ``render-flow --ray``
SHARD_PAIRS = 2048


def _render_on_ray(
    address: str,
    root: Path,
    out: Path,
    seq_names: list[str],
    ii: np.ndarray,
    jj: np.ndarray,
    options: FlowExportOptions,
    shard_pairs: int,
    progress: bool,
) -> tuple[Path, list[tuple[str, int, int]], np.ndarray]:
    """The pairs rendered by Ray tasks, ``shard_pairs`` each, into part files in a new folder
    beside ``out``: ``(folder, [(part name, first pair, end)], |yaw| of each pair)``."""
    import uuid

    from tqdm import tqdm

    from ..cluster import each, session

    P = len(seq_names)
    folder = out.parent / f".{out.name}.parts-{uuid.uuid4().hex[:8]}"
    shards = [(a, min(a + shard_pairs, P)) for a in range(0, P, shard_pairs)]
    parts = [(f"part-{k:05d}.h5", a, b) for k, (a, b) in enumerate(shards)]
    args = [
        (str(root), str(folder / name), seq_names[a:b], ii[a:b], jj[a:b], options)
        for name, a, b in parts
    ]
    yaw_abs = np.zeros(P)
    bar = tqdm(total=P, unit="pair", desc="flow", disable=not progress)
    try:
        with session(address) as ray:
            for k, yaw, node, err in each(ray, render_part, args):
                name, a, b = parts[k]
                if err is not None:
                    raise OutputError(
                        f"the Ray task rendering pairs {a}..{b - 1} failed"
                        f"{f' on node {node}' if node else ''}: {type(err).__name__}: {err}",
                        path=out,
                        hint="run the same command again",
                    ) from err
                yaw_abs[a:b] = yaw
                bar.update(b - a)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        bar.close()
    return folder, parts, yaw_abs


def _virtual(h: Any, folder: str, parts: list[tuple[str, int, int]], P: int, reg: Any) -> None:
    """``flow`` and ``valid`` of the master file as HDF5 virtual datasets over the parts
    (paths relative to the master's folder, so the export moves as one folder)."""
    import h5py

    for name, shape, dtype, fill in (
        ("flow", (2, reg.height, reg.width), np.float32, np.nan),
        ("valid", (reg.height, reg.width), bool, False),
    ):
        lay = h5py.VirtualLayout(shape=(P, *shape), dtype=dtype)
        for part, a, b in parts:
            lay[a:b] = h5py.VirtualSource(f"{folder}/{part}", name, shape=(b - a, *shape))
        h.create_virtual_dataset(name, lay, fillvalue=fill)


def render_flow(
    root: str | Path,
    output: str | Path,
    options: FlowExportOptions = FlowExportOptions(),  # noqa: B008 - frozen (flow.options)
    sequences: list[str] | None = None,
    png: int = 0,
    progress: bool = True,
    ray: str | None = None,
    shard_pairs: int = SHARD_PAIRS,
) -> dict:
    """Write flow for the chosen pairs to ``output`` (HDF5); ``png`` previews next to it.

    ``ray``: render on the Ray cluster at this address, ``shard_pairs`` pairs a task, each task
    writing its own part file into a folder beside ``output``
    (``.<name>.parts-<id>/part-K.h5``); ``output`` then holds the same attributes, ids and
    values, its ``flow`` and ``valid`` as HDF5 virtual datasets over the parts (read as one by
    h5py, or by ``open_flow_export``, which also checks that every part is there)."""
    import h5py
    from tqdm import tqdm

    if ray is not None and (int(shard_pairs) != shard_pairs or shard_pairs < 1):
        raise OutputError(f"shard_pairs must be a whole number >= 1, got {shard_pairs!r}")
    if ray is not None:
        from ..cluster import import_ray

        import_ray()  # before any work
    ds = Root(root)
    names = ds.select(sequences)
    _check_camera(ds, names, options.camera)
    out = Path(output)
    if out.exists() and out.is_dir():
        raise OutputError("output is a folder; give a file name like flow.h5", path=out)
    seq_names, ii, jj = _chosen_pairs(ds, names, options.pairs, options.seed)
    P = len(seq_names)
    reg = options.grid.region(options.region)
    if out.parent.is_dir():  # what a killed run of this command left
        remove_partial_files(
            out.parent, [out.name, *(preview_name(out, k).name for k in range(png))]
        )
    parts: list[tuple[str, int, int]] = []
    if ray is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        folder, parts, yaw_abs = _render_on_ray(
            ray, ds.root, out, seq_names, ii, jj, options, int(shard_pairs), progress
        )
    try:
        with atomic_output(out, mkdir=True) as tmp, h5py.File(tmp, "w") as h:
            h.attrs.update(
                {
                    "schema_version": SCHEMA_VERSION,
                    "size": options.grid.size,
                    "resolution_m": options.grid.resolution_m,
                    "origin": [options.grid.o_x, options.grid.o_y],
                    "region": reg.name,
                    "region_u0_v0_w_h": [reg.u0, reg.v0, reg.width, reg.height],
                    "camera_mask": options.camera or "",
                    "convention": options.grid.convention,
                }
            )
            if ray is None:
                fl, va = _flow_datasets(h, P, reg)
            else:
                _virtual(h, folder.name, parts, P, reg)
            h.create_dataset("sequence", data=np.array(seq_names, dtype=h5py.string_dtype()))
            h.create_dataset("i", data=ii)
            h.create_dataset("j", data=jj)
            if ray is None:
                bar = tqdm(total=P, unit="pair", desc="flow", disable=not progress)
                yaw_abs = _render_into(ds, seq_names, ii, jj, options, fl, va, bar)
                bar.close()
    except BaseException:
        if ray is not None:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    _remove_other_parts(out, folder.name if ray is not None else None)
    remove_stale_previews(out, min(png, P))
    previews, checks = [], []
    for k, q in enumerate(preview_pairs(yaw_abs, min(png, P))):
        p, verdict = preview_png(
            ds, seq_names[q], int(ii[q]), int(jj[q]), options, preview_name(out, k)
        )
        if not verdict.passed:
            log.info("%s: %s", p.name, verdict.message)
        previews.append(str(p))
        checks.append(
            {
                "preview": str(p),
                "sequence": seq_names[q],
                "i": int(ii[q]),
                "j": int(jj[q]),
                "passed": verdict.passed,
                "status": verdict.status,
                "verdict": verdict.message,
                "suggested_resolution_m": verdict.suggested_resolution_m,
                "ratios": verdict.check.ratios(),
                "cells": verdict.check.cells,
            }
        )
    return {
        "output": str(out),
        "pairs": P,
        "bytes": out.stat().st_size + sum(f.stat().st_size for f in _part_files(out)),
        "parts": len(parts),
        "previews": previews,
        "checks": checks,
    }


def _part_files(out: Path) -> list[Path]:
    return sorted(p for d in out.parent.glob(f".{out.name}.parts-*") for p in d.glob("*.h5"))


def _remove_other_parts(out: Path, keep: str | None) -> None:
    """The part folders of earlier runs, once ``out`` no longer refers to them."""
    for d in out.parent.glob(f".{out.name}.parts-*"):
        if d.name != keep and d.is_dir() and not d.is_symlink():
            shutil.rmtree(d, ignore_errors=True)


class FlowExport:
    """A ``render-flow`` export opened for reading, one file or a ``--ray`` master over its
    parts alike: ``flow`` ``(P, 2, h, w)`` and ``valid`` ``(P, h, w)`` (h5py datasets, read
    as one), ``sequence``, ``i``, ``j`` (the pairs' ids) and ``attrs`` (grid, region, ...).
    ``export[k]`` is ``(flow (2, h, w), valid (h, w), sequence, i, j)`` of pair k."""

    def __init__(self, path: str | Path) -> None:
        import h5py

        self.path = Path(path)
        try:
            self._h = h5py.File(self.path, "r")
        except OSError as err:
            raise LayoutError(f"cannot open the flow export: {err}", path=self.path) from err
        try:
            self._check()
        except BaseException:
            self._h.close()
            raise
        self.flow, self.valid = self._h["flow"], self._h["valid"]
        self.sequence = [
            s.decode() if isinstance(s, bytes) else str(s) for s in self._h["sequence"][:]
        ]
        self.i, self.j = self._h["i"][:], self._h["j"][:]
        self.attrs = dict(self._h.attrs)

    def _check(self) -> None:
        h = self._h
        missing = [k for k in ("flow", "valid", "sequence", "i", "j") if k not in h]
        if missing:
            raise LayoutError(f"not a flow export (no {missing})", path=self.path)
        for name in ("flow", "valid"):
            if h[name].is_virtual:
                for src in h[name].virtual_sources():
                    part = self.path.parent / src.file_name
                    if not part.is_file():
                        raise LayoutError(
                            f"part {src.file_name} of the export is missing",
                            path=self.path,
                            hint="run the same render-flow command again",
                        )

    def __len__(self) -> int:
        return len(self.sequence)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray, str, int, int]:
        return self.flow[k], self.valid[k], self.sequence[k], int(self.i[k]), int(self.j[k])

    def close(self) -> None:
        self._h.close()

    def __enter__(self) -> FlowExport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_flow_export(path: str | Path) -> FlowExport:
    """Open a ``render-flow`` export (see ``FlowExport``)."""
    return FlowExport(path)


def preview_figure(
    ds: Root,
    sequence: str,
    i: int,
    j: int,
    options: FlowExportOptions,
    camera: str | None = None,
) -> tuple[Figure, FlowVerdict]:
    """The preview of pair (i, j) of ``sequence``, not yet saved: both camera images, both BEV
    warps (sky and cells behind the camera masked), the flow (colour wheel with its legend, axes
    in metres, the ego marker) and |BEV_i - warp(BEV_j)| on the cells scored (with its colour
    bar), the verdict (PASS, PASS at a finer grid, or FAIL: ``zjhvo.flow.verdict``) in the titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..geometry import relative_pose
    from .verdict import judge_flow
    from .viz import draw_flow, label_bev_axes, region_extent_m, zoom_to

    seq = ds[sequence]
    cam = seq.calibration[camera or options.camera or seq.cameras[0]]
    T = relative_pose(seq.T_map_ego[i], seq.T_map_ego[j])
    if not np.all(np.isfinite(T)):
        raise ZjhvoError(f"frame {i} or {j} has no pose", path=seq.dir)
    img_i, img_j = seq.image(cam.name, i), seq.image(cam.name, j)
    verdict, t = judge_flow(img_i, img_j, T, cam, options.grid, options.region)
    grid, chk = options.grid, verdict.check
    ext = region_extent_m(grid, options.region)
    colour = {"pass": "green", "coarse": "darkorange"}.get(verdict.status, "red")
    label = verdict.status.upper()
    if verdict.status == "coarse":
        label = f"PASS at {verdict.suggested_resolution_m:g} m (too coarse here)"
    fig, ax = plt.subplots(2, 3, figsize=(14, 8.5))
    for a, img, title in (
        (ax[0, 0], img_i, f"{cam.name} frame i={i}"),
        (ax[0, 1], img_j, f"frame j={j}"),
    ):
        a.imshow(img)
        a.set_title(title)
        a.axis("off")
    yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    from .render import flow_mask

    shown = (flow_mask(t["flow"], grid, options.region) & t["seen"]).numpy()
    scored = t["valid"].numpy()
    draw_flow(ax[0, 2], t["flow"].numpy(), shown, grid, options.region)
    ax[0, 2].set_title(
        f"BEV flow (tx={T[0, 3]:.2f} ty={T[1, 3]:.2f} m, yaw={yaw:.1f} deg), {grid.resolution_m:g} m cells\n"
        "colour: direction on the wheel (+u right, +v down); black: not seen",
        fontsize=9,
    )
    for a, key, title in (
        (ax[1, 0], "bev_i", "BEV of frame i (IPM); yellow: cells scored"),
        (ax[1, 1], "bev_j", "BEV of frame j (IPM)"),
    ):
        a.imshow(t[key].permute(1, 2, 0).numpy().astype(np.uint8), extent=ext, origin="upper")
        a.set_title(title, fontsize=9)
        label_bev_axes(a, grid)
        if scored.any():  # the cells the verdict scores
            a.contour(scored, [0.5], colors="yellow", linewidths=0.8, extent=ext, origin="upper")
    im = ax[1, 2].imshow(
        t["diff"].numpy(), cmap="magma", vmin=0, vmax=60, extent=ext, origin="upper"
    )
    label_bev_axes(ax[1, 2], grid)
    zoom_to(ax[1, 2], scored, grid, options.region)
    fig.colorbar(
        im,
        ax=ax[1, 2],
        fraction=0.046,
        pad=0.04,
        label="|BEV_i - BEV_j(flow)| (0-255)",
        extend="max",
    )
    rr = chk.ratios()
    ax[1, 2].set_title(
        f"{label}  residual {chk.true:.1f} on {chk.cells} cells\n"
        f"zero x{rr['zero']:.1f}, inverted x{rr['inverted']:.1f}, swapped x{rr['swapped']:.1f}, "
        f"mirrored x{rr['mirrored']:.1f}",
        fontsize=9,
        color=colour,
    )
    fig.suptitle(_wrap(verdict.message), fontsize=10, color=colour)
    fig.tight_layout()
    return fig, verdict


def _wrap(text: str, width: int = 150) -> str:
    """``text`` broken into lines of at most ``width`` characters (for a figure title)."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def preview_pairs(yaw_abs: np.ndarray, n: int) -> list[int]:
    """Which of the pairs (``yaw_abs`` ``(P,)``, radians) ``n`` previews show: the pair that
    turns most first (where flow of the wrong convention shows), then pairs spread over the
    turning half of them, so previews are not all one anchor's neighbours on a straight."""
    if n <= 0 or yaw_abs.size == 0:
        return []
    order = np.argsort(-yaw_abs, kind="stable")
    top = max((yaw_abs.size - 1) // 2, n - 1, 0)
    picks = np.unique(np.linspace(0, min(top, yaw_abs.size - 1), n).round().astype(int))
    return [int(order[k]) for k in picks]


def preview_png(
    ds: Root,
    sequence: str,
    i: int,
    j: int,
    options: FlowExportOptions,
    path: Path,
    camera: str | None = None,
) -> tuple[Path, FlowVerdict]:
    """``preview_figure`` saved to ``path`` (PNG); returns the path and the verdict."""
    fig, verdict = preview_figure(ds, sequence, i, j, options, camera)
    save_figure(fig, path, dpi=80)
    return path, verdict


def preview_name(out: Path, k: int) -> Path:
    """The ``k``-th preview beside the flow file ``out``: ``<stem>_preview_<kkk>.png``."""
    return out.with_name(f"{out.stem}_preview_{k:03d}.png")


def remove_stale_previews(out: Path, keep: int) -> list[Path]:
    """Remove the previews of an earlier run beside ``out`` numbered ``keep`` and above (those
    below are rewritten): a preview must describe the flow file beside it. Returns them."""
    pattern = re.compile(re.escape(out.stem) + r"_preview_(\d{3,})\.png")
    gone = []
    for p in out.parent.glob(f"{glob.escape(out.stem)}_preview_*.png"):
        m = pattern.fullmatch(p.name)
        if m and int(m.group(1)) >= keep and (p.is_file() or p.is_symlink()):
            p.unlink(missing_ok=True)
            gone.append(p)
    if gone:
        log.info("removed %d preview(s) of an earlier run beside %s", len(gone), out.name)
    return sorted(gone)
