"""``zjhvo demo``: synthetic recording -> convert -> info -> validate -> pairs -> flow -> a batch,
ending with a picture (``demo.png``)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import OutputError
from .layout import save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

_SUFFIX = {
    "ros1": ".bag",
    "mcap-ros2": ".mcap",
    "mcap-ros1": ".mcap",
    "ros2-db3": "",
    "ros2-mcap": "",
}


def run_demo(
    directory: str | Path = "zjhvo-demo",
    seconds: float = 30.0,
    fmt: str = "mcap-ros2",
    echo: Callable[[str], Any] = print,
    width: int = 576,
    height: int = 360,
    view: bool = False,
) -> dict[str, Any]:
    """Run the whole chain on a synthetic recording in ``directory``; returns what it made.
    ``view``: also write ``demo.rrd`` beside ``demo.png`` (the ``view`` extra)."""
    t0 = time.perf_counter()
    d = Path(directory)
    if d.is_dir() and any(d.iterdir()) and not (d / ".zjhvo-demo").exists():
        raise OutputError(
            "folder is not empty and was not made by zjhvo demo",
            path=d,
            hint="give a new or empty folder",
        )
    if view:  # before any work: the extra is missing
        from .view import require_rerun

        require_rerun()
    from .conversion.convert import ConvertOptions, convert
    from .overview import format_table, info
    from .synth import RigOptions, synthesize
    from .validation import validate

    d.mkdir(parents=True, exist_ok=True)
    (d / ".zjhvo-demo").touch()
    rec = d / f"recording{_SUFFIX[fmt]}"
    root = d / "data"
    for p in (rec, root):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    echo(
        f"[1/6] synthesising a {seconds:.0f} s four-camera recording ({fmt}, {width}x{height}) -> {rec}"
    )
    truth = synthesize(
        rec,
        fmt,
        RigOptions(duration_s=seconds, width=width, height=height, keep_images=False, seed=1),
    )
    echo(f"[2/6] converting -> {root}")
    res = convert([rec], root, ConvertOptions(progress=False))
    if res[0].status != "converted":
        raise OutputError(f"demo conversion failed: {res[0].error}", path=rec)
    rows = info(root)["sequences"]
    echo(
        format_table(
            rows, ["name", "frames", "frames_with_pose", "duration_s", "path_length_m", "size_mb"]
        )
    )
    echo("[3/6] validating")
    findings = validate(root)
    echo(
        "      ok: no findings" if not findings else "\n".join(f"      FAIL {f}" for f in findings)
    )
    out: dict[str, Any] = {"recording": rec, "root": root, "findings": findings, "truth": truth}
    extra = _later_steps(root, echo)
    out.update(extra)
    png = d / "demo.png"
    _picture(root, png, extra)
    out["png"] = png
    echo(f"[6/6] picture -> {png}   ({time.perf_counter() - t0:.1f} s in all)")
    if view:
        from .view import ViewOptions
        from .view import view as send

        rrd = d / "demo.rrd"
        if rrd.exists():
            rrd.unlink()
        s = send(root, None, ViewOptions(save=rrd))
        out["rrd"] = rrd
        echo(f"      view -> {rrd} ({s.frames} frames); open it with: rerun {rrd}")
    return out


def _later_steps(root: Path, echo: Callable[[str], Any]) -> dict[str, Any]:
    """Pairs, flow and a training batch (each step is skipped if its module is unavailable)."""
    out: dict[str, Any] = {}
    try:
        from .pairs.build import PairOptions, build_pairs
    except ImportError:
        return out
    echo("[4/6] building pairs (stride 8, +-60 s, 4 m, high 15-45 deg)")
    summ = build_pairs(root, options=PairOptions(), progress=False)  # with pairs_stats.png
    for s in summ:
        echo(
            f"      {s.sequence}: {s.anchors} anchors, {s.pairs_high} high + {s.pairs_standard} standard pairs"
        )
    out["pairs"] = summ
    try:
        from .datasets import PairDataset, collate
        from .flow import BevGrid
    except ImportError:
        return out
    echo("[5/6] one training batch from PairDataset (flow rendered on the fly)")
    import torch

    grid, region = BevGrid(size=64, resolution_m=0.1), "front"
    ds = PairDataset(
        root,
        split=None,
        cameras=("cam_front_left",),
        size=(180, 288),
        grid=grid,
        region=region,
        flow_camera="cam_front_left",
        seed=0,
    )
    loader = torch.utils.data.DataLoader(
        ds, batch_size=4, shuffle=False, collate_fn=collate, num_workers=0
    )
    batch = next(iter(loader))
    for k, v in batch.items():
        if hasattr(v, "shape"):
            echo(f"      {k:10s} {tuple(v.shape)} {str(v.dtype).replace('torch.', '')}")
    out.update(batch=batch, grid=grid, region=region)
    return out


def _picture(root: Path, png: Path, extra: dict[str, Any]) -> None:
    """``demo_figure`` saved to ``png``."""
    save_figure(demo_figure(root, extra), png, dpi=90)


def demo_figure(root: Path, extra: dict[str, Any]) -> Figure:
    """The figure of ``demo.png`` (not saved): the four cameras at frame N/3, the path in the map
    (metres, equal axes), and with a batch in ``extra`` (``batch``, ``grid``, ``region``) the BEV
    flow of its first pair (axes in metres, ego marker, colour-wheel legend) and its image."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .layout.root import Root

    seq = next(iter(Root(root)))
    k = len(seq) // 3
    batch = extra.get("batch")
    ncols = 4 if batch is not None else 3
    fig = plt.figure(figsize=(4.2 * ncols, 6.4))
    for i, cam in enumerate(seq.cameras):
        ax = fig.add_subplot(2, ncols, [1, 2, ncols + 1, ncols + 2][i])
        ax.imshow(seq.image(cam, k))
        ax.set_title(f"{cam}, frame {k}", fontsize=9)
        ax.axis("off")
    _path_panel(fig.add_subplot(1, ncols, 3), seq, k)
    if batch is not None:
        _flow_panel(fig.add_subplot(2, ncols, ncols), batch, extra["grid"], extra["region"])
        ax = fig.add_subplot(2, ncols, 2 * ncols)
        img = batch["images"][0, 0, 0].permute(1, 2, 0).numpy()
        ax.imshow(img if img.dtype == np.uint8 else np.clip(img, 0, 1))
        ax.set_title("batch: frame i, cam_front_left (resized)", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    return fig


def _path_panel(ax: Any, seq: Any, k: int) -> None:
    """The path in the map (metres, equal axes) with frame ``k`` and its heading in red."""
    f = seq.frames
    ax.plot(f["x"], f["y"], "-", lw=1.2, color="tab:blue")
    ax.plot(f["x"][k], f["y"][k], "o", color="tab:red")
    span = max(np.nanmax(f["x"]) - np.nanmin(f["x"]), np.nanmax(f["y"]) - np.nanmin(f["y"]), 1.0)
    ax.annotate(
        "",
        xy=(
            f["x"][k] + 0.08 * span * np.cos(f["yaw"][k]),
            f["y"][k] + 0.08 * span * np.sin(f["yaw"][k]),
        ),
        xytext=(f["x"][k], f["y"][k]),
        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2},
    )
    ax.set_aspect("equal")
    ax.set_title(f"{seq.name}: path in map ({seq.info.path_length_m:.1f} m)", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _flow_panel(ax: Any, batch: dict[str, Any], grid: Any, region: str) -> None:
    """The batch's first BEV flow ``(2, h, w)`` on ``grid``/``region``: colour wheel with its
    legend, axes in metres, the ego marker."""
    from .flow.viz import draw_flow

    draw_flow(
        ax, batch["flow"][0].numpy(), batch["flow_valid"][0].numpy(), grid, region, fontsize=7
    )
    p3 = batch["pose3"][0].numpy()
    ax.set_title(
        f"BEV flow of pair ({int(batch['i'][0])}, {int(batch['j'][0])}), "
        f"{grid.resolution_m:g} m cells\n"
        f"tx={p3[0]:.2f} m ty={p3[1]:.2f} m yaw={np.degrees(p3[2]):.1f} deg; black: invalid",
        fontsize=8,
    )
