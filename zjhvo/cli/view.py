"""``view``: a sequence in the Rerun viewer."""

from __future__ import annotations

from pathlib import Path

import click

from ..evaluation.options import ALIGNS
from ..view.options import ViewOptions
from .app import (
    ROOT,
    bev_grid_options,
    default_of,
    echo,
    echo_json,
    main,
)


@main.command("view")
@click.argument("root", type=ROOT)
@click.argument("sequence", required=False)
@click.option(
    "--save",
    type=click.Path(path_type=Path, dir_okay=False),
    default=default_of(ViewOptions, "save"),
    help="Write a Rerun recording (.rrd) instead of opening a viewer (headless machines).",
)
@click.option("--serve", is_flag=True, help="Serve the web viewer (until Ctrl-C).")
@click.option(
    "--every",
    default=default_of(ViewOptions, "every"),
    show_default=True,
    type=click.IntRange(min=1),
    help="Show every N-th frame (4: frames 0, 4, 8, ...).",
)
@click.option(
    "--start",
    default=default_of(ViewOptions, "start"),
    show_default=True,
    type=click.IntRange(min=0),
    help="First frame shown.",
)
@click.option(
    "--stop",
    default=default_of(ViewOptions, "stop"),
    type=click.IntRange(min=1),
    help="First frame not shown.",
)
@click.option("--no-pairs", is_flag=True, help="Do not draw the partner lines.")
@click.option(
    "--flow",
    "flow_pair",
    nargs=2,
    type=int,
    default=default_of(ViewOptions, "flow"),
    metavar="I J",
    help="Frames whose BEV flow is shown (default: the first anchor and a partner).",
)
@bev_grid_options
@click.option(
    "--region",
    default=default_of(ViewOptions, "region"),
    show_default=True,
    type=click.Choice(["full", "front", "rear"]),
    help="Named BEV region of the flow shown.",
)
@click.option(
    "--pred",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=default_of(ViewOptions, "pred"),
    help="A predicted trajectory (any format zjhvo eval reads), aligned as eval aligns it.",
)
@click.option(
    "--times",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=default_of(ViewOptions, "times"),
    help="KITTI times.txt for a 12-column --pred file.",
)
@click.option(
    "--align",
    default=default_of(ViewOptions, "align"),
    show_default=True,
    type=click.Choice(list(ALIGNS)),
    help="Alignment of --pred to the ground truth, as zjhvo eval --align.",
)
@click.option("--camera", "cameras", multiple=True, help="Only these cameras (repeatable).")
@click.option("--json", "as_json", is_flag=True, help="Print what was sent as JSON.")
def view_cmd(
    root: Path,
    sequence: str | None,
    save: Path | None,
    serve: bool,
    every: int,
    start: int,
    stop: int | None,
    no_pairs: bool,
    flow_pair: tuple[int, int] | None,
    size: int,
    resolution_m: float,
    convention: str,
    region: str,
    pred: Path | None,
    times: Path | None,
    align: str,
    cameras: tuple[str, ...],
    as_json: bool,
) -> None:
    """Look at a sequence in the Rerun viewer: images, cameras, path, pairs, flow, predictions.

    Needs the optional extra: pip install "zjhvo[view]".

    \b
    Examples:
      zjhvo view data/ Floor_00_traj_1                  # the native viewer
      zjhvo view data/ --save run.rrd && rerun run.rrd  # headless: a file to open elsewhere
      zjhvo view data/ seq --serve --every 4            # the web viewer
      zjhvo view data/ seq --pred pred.txt --flow 100 140 --convention top-view
    """
    from ..flow.grid import BevGrid
    from ..view import view

    opt = ViewOptions(
        save=save,
        serve=serve,
        every=every,
        start=start,
        stop=stop,
        pairs=not no_pairs,
        flow=tuple(flow_pair) if flow_pair else None,  # type: ignore[arg-type]
        grid=BevGrid(size, resolution_m, convention=convention),
        region=region,
        pred=pred,
        times=times,
        align=align,
        cameras=cameras or None,
    )
    s = view(root, sequence, opt)
    if as_json:
        from dataclasses import asdict

        echo_json(asdict(s))
    else:
        imgs = ", ".join(f"{c} {k}" for c, k in s.images.items())
        echo(f"{s.sequence}: {s.frames} frames ({imgs} images) -> {s.target} in {s.seconds:.1f} s")
        if s.anchors:
            echo(f"pairs: lines at {s.anchors} anchors")
        if s.flow:
            echo(
                f"flow: frames {s.flow['i']} -> {s.flow['j']} ({s.flow['valid_cells']} valid cells)"
            )
        if s.prediction_poses:
            echo(f"prediction: {s.prediction_poses} poses, aligned ({align})")
        for n in s.notes:
            echo(f"note: {n}")
    if serve:
        echo("serving; Ctrl-C to stop", err=True)
        import time

        while True:
            time.sleep(3600)
