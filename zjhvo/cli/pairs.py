"""``build-pairs`` and ``render-flow``: pairs of a root and their BEV flow."""

from __future__ import annotations

from pathlib import Path

import click

from ..flow.options import FlowExportOptions
from ..pairs.options import PairOptions
from .app import (
    ROOT,
    PairsCount,
    bev_grid_options,
    default_of,
    echo,
    echo_json,
    fmt_bytes,
    is_quiet,
    main,
    parse_size,
    ray_option,
    show_progress,
)


@main.command("build-pairs")
@click.argument("root", type=ROOT)
@click.argument("sequences", nargs=-1)
@click.option(
    "--stride",
    default=default_of(PairOptions, "stride"),
    show_default=True,
    type=click.IntRange(min=1),
    help="Use frames with frame % stride == 0.",
)
@click.option(
    "--window-s",
    default=default_of(PairOptions, "window_s"),
    show_default=True,
    type=click.FloatRange(min=0),
    help="Largest |t_j - t_i| (inclusive).",
)
@click.option(
    "--max-dist-m",
    default=default_of(PairOptions, "max_dist_m"),
    show_default=True,
    type=click.FloatRange(min=0),
    help="Largest ||p_i - p_j|| (inclusive).",
)
@click.option(
    "--high-deg",
    nargs=2,
    type=click.FloatRange(0, 180),
    default=default_of(PairOptions, "high_deg"),
    show_default=True,
    help="|yaw| range of high-rotation pairs; above it pairs are dropped.",
)
@click.option(
    "--overwrite", is_flag=True, help="Rebuild pairs built with other parameters or stale frames."
)
@click.option("--no-plots", is_flag=True, help="Skip pairs_stats.png.")
@click.option("--json", "as_json", is_flag=True, help="Print the summaries as JSON.")
@click.pass_context
def build_pairs_cmd(
    ctx: click.Context,
    root: Path,
    sequences: tuple[str, ...],
    stride: int,
    window_s: float,
    max_dist_m: float,
    high_deg: tuple[float, float],
    overwrite: bool,
    no_plots: bool,
    as_json: bool,
) -> None:
    """Build pairs.parquet (high/standard-rotation partners) for the sequences of ROOT.

    \b
    Examples:
      zjhvo build-pairs data/                      # the paper's rules: stride 8, 60 s, 4 m, 15-45 deg
      zjhvo build-pairs data/ Floor_00_traj_1 --stride 1 --overwrite
    Re-running with the same options repairs what a killed run left unfinished.
    """
    from dataclasses import asdict

    from ..overview import format_table
    from ..pairs.build import build_pairs

    lo, hi = high_deg
    if lo > hi:
        raise click.BadParameter(
            f"the range {lo:g} {hi:g} is reversed; give LOW HIGH", param_hint="--high-deg"
        )
    opt = PairOptions(stride, window_s, max_dist_m, (lo, hi))
    res = build_pairs(
        root,
        list(sequences) or None,
        opt,
        overwrite=overwrite,
        plots=not no_plots,
        progress=show_progress(ctx, as_json),
    )
    if as_json:
        echo_json(
            {"root": str(root), "options": opt.to_dict(), "sequences": [asdict(r) for r in res]}
        )
        return
    if is_quiet(ctx):
        return
    rows = [
        {
            "sequence": r.sequence,
            "status": r.status,
            "selected": r.selected,
            "anchors": r.anchors,
            "high pairs": r.pairs_high,
            "standard pairs": r.pairs_standard,
            "anchors w/o high": r.anchors_without_high,
            "time s": f"{r.seconds:.2f}",
        }
        for r in res
    ]
    echo(format_table(rows, list(rows[0]) if rows else ["sequence"]), lines=True)
    echo(
        f"total: {sum(r.anchors for r in res)} anchors, {sum(r.pairs_high for r in res)} high, "
        f"{sum(r.pairs_standard for r in res)} standard pairs"
    )


@main.command("render-flow")
@click.argument("root", type=ROOT)
@click.argument("sequences", nargs=-1)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=Path("flow.h5"),
    show_default=True,
    help="HDF5 file to write (its folder is created).",
)
@click.option(
    "--pairs",
    "n_pairs",
    default=PairsCount.shown(default_of(FlowExportOptions, "pairs")),
    show_default=True,
    type=PairsCount(),
    help="How many pairs (a seeded random choice), or 'all'.",
)
@click.option(
    "--region",
    default=default_of(FlowExportOptions, "region"),
    show_default=True,
    type=click.Choice(["full", "front", "rear"]),
    help="Named BEV region.",
)
@bev_grid_options
@click.option(
    "--camera",
    default=default_of(FlowExportOptions, "camera"),
    help="Also mask cells not seen by this camera in both frames.",
)
@click.option(
    "--png",
    # render_flow()'s own default (zjhvo.flow.export loads pyarrow: not read here; the test
    # keeps the two equal)
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Write this many preview PNGs (with the photometric PASS/FAIL) next to the output.",
)
@click.option(
    "--seed",
    default=default_of(FlowExportOptions, "seed"),
    show_default=True,
    type=int,
    help="Seed of the random choice of --pairs.",
)
# render_flow()'s own default, None (see --png)
@ray_option("Render on a Ray cluster, a part file per task beside the output (read as one)")
@click.option(
    "--yes", "-y", is_flag=True, help="Write even when the output is larger than --max-size."
)
@click.option(
    "--max-size",
    default="2GB",
    show_default=True,
    help="Ask for --yes above this (uncompressed) size.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.pass_context
def render_flow_cmd(
    ctx: click.Context,
    root: Path,
    sequences: tuple[str, ...],
    output: Path,
    n_pairs: int | None,
    region: str,
    size: int,
    resolution_m: float,
    convention: str,
    camera: str | None,
    png: int,
    seed: int,
    ray: str | None,
    yes: bool,
    max_size: str,
    as_json: bool,
) -> None:
    """Export BEV flow ground truth (and masks) of pairs to HDF5, with PNG previews.

    \b
    Examples:
      zjhvo render-flow data/ --pairs 200 --png 3 -o out/flow.h5
      zjhvo render-flow data/ --region front --size 64 --resolution-m 0.1 --camera cam_front_left
      zjhvo render-flow /shared/root --pairs all -o /shared/flow.h5 --ray head-node:6379
    The expected size is printed first; --pairs all on a whole dataset is tens of GB.
    """
    from ..flow.export import estimate_flow_export, render_flow
    from ..flow.grid import BevGrid

    limit = parse_size(max_size)
    opt = FlowExportOptions(
        BevGrid(size, resolution_m, convention=convention), region, n_pairs, camera, seed
    )
    est = estimate_flow_export(root, opt, list(sequences) or None)
    msg = f"{est['pairs']} pairs, {fmt_bytes(est['bytes'])} of flow and masks before compression -> {output}"
    quiet = as_json or is_quiet(ctx)
    if not quiet:
        echo(f"will write {msg}")
    if est["bytes"] > limit and not yes:
        raise click.UsageError(
            f"the output would be {fmt_bytes(est['bytes'])} (over --max-size {max_size}): "
            "pass --yes to write it, or fewer --pairs"
        )
    res = render_flow(
        root,
        output,
        opt,
        list(sequences) or None,
        png=png,
        progress=show_progress(ctx, as_json),
        ray=ray,
    )
    if as_json:
        echo_json(res)
        return
    if quiet:
        return
    echo(f"wrote {res['pairs']} pairs to {res['output']} ({fmt_bytes(res['bytes'])})")
    for c in res["checks"]:
        colour = {"pass": None, "coarse": "cyan"}.get(c.get("status", ""), "yellow")
        echo(f"preview: {c['preview']}: {c['verdict']}", fg=colour)
