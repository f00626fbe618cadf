"""``convert`` and ``inspect``: recordings and trees in, a root out (or a report)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..conversion.options import ConvertOptions
from .app import (
    EXIT_FINDINGS,
    ROOT,
    default_of,
    echo,
    echo_json,
    is_quiet,
    main,
    ray_option,
    show_progress,
)


@main.command()
@click.argument("sources", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True))
@click.option(
    "-o",
    "--output",
    "root",
    required=True,
    type=ROOT,
    help="Dataset root to write (created if missing): a folder, or an s3:// URL "
    "(--storage-option; each sequence is published when its objects are all written).",
)
@click.option(
    "--profile",
    default=default_of(ConvertOptions, "profile"),
    metavar="NAME|FILE",
    help="Profile name (zjhvo-robot, zjhvo-release) or YAML path. Default: by source.",
)
@click.option(
    "--calibration",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=default_of(ConvertOptions, "calibration"),
    help="Calibration YAML to use instead of the recording's.",
)
@click.option(
    "--topic",
    "topics",
    multiple=True,
    metavar="KEY=VALUE",
    help="Profile override, e.g. cam_left.image_topic=/left/compressed or localisation.topic=/pose.",
)
@click.option(
    "--jobs",
    "-j",
    default=default_of(ConvertOptions, "jobs"),
    show_default=True,
    type=click.IntRange(min=1),
    help="Recordings converted in parallel processes.",
)
@ray_option(
    "Convert on a Ray cluster, one task per source, into a ROOT every node sees",
    default_of(ConvertOptions, "ray"),
)
@click.option("--overwrite", is_flag=True, help="Replace sequences that exist already.")
@click.option(
    "--max-chunk-mb",
    default=default_of(ConvertOptions, "max_chunk_mb"),
    show_default=True,
    type=click.IntRange(min=1),
    help="Memory ceiling of one record or decompressed chunk; larger ones count as damage.",
)
@click.option(
    "--start",
    "start_s",
    type=click.FloatRange(min=0),
    default=default_of(ConvertOptions, "start_s"),
    metavar="SECONDS",
    help="Keep frames from SECONDS after the recording's start (its first message's log time).",
)
@click.option(
    "--end",
    "end_s",
    type=click.FloatRange(min=0),
    default=default_of(ConvertOptions, "end_s"),
    metavar="SECONDS",
    help="Keep frames up to SECONDS after the recording's start (inclusive).",
)
@click.option(
    "--exclude-topic",
    "exclude_topics",
    multiple=True,
    metavar="TOPIC",
    help="Never read this topic of a recording (repeatable), as rosbags-convert's option: "
    "e.g. a broken /tf, so the localisation comes from its topic.",
)
@click.option(
    "--dry-run",
    is_flag=True,
    help="Say what would be converted, from which topics, into which sequences; write nothing.",
)
@click.option("--no-progress", is_flag=True, help="No progress bars.")
@click.option("--json", "as_json", is_flag=True, help="Print the summaries as JSON.")
@click.pass_context
def convert(
    ctx: click.Context,
    sources: tuple[Path, ...],
    root: Path | str,
    profile: str | None,
    calibration: Path | None,
    topics: tuple[str, ...],
    jobs: int,
    ray: str | None,
    overwrite: bool,
    max_chunk_mb: int,
    start_s: float | None,
    end_s: float | None,
    exclude_topics: tuple[str, ...],
    dry_run: bool,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Convert recordings (.bag, .db3, .mcap, ROS2 bag folders), trees (the release, image
    folders with a pose file) or the paper's other datasets as published (KITTI odometry, NCLT,
    Oxford Radar RobotCar) into ROOT. For a rig unlike ZJH-VO's, `zjhvo inspect SRC
    --write-profile P.yaml` proposes the profile to pass as --profile P.yaml.

    \b
    Examples:
      zjhvo convert run1.bag run2.mcap -o data/
      zjhvo convert ZJH-VO/ -o data/ --jobs 4
      zjhvo convert kitti/dataset -o kitti/ --topic image_2.codec=jpeg
      zjhvo convert nclt/ -o nclt/ --profile nclt-lb3
      zjhvo convert lab.bag -o data/ --topic cam_left.image_topic=/left/compressed \\
                                     --topic localisation.topic=/amcl_pose
      zjhvo convert lab.bag -o data/ --start 30 --end 90 --exclude-topic /tf --dry-run
      zjhvo convert /shared/nclt/ -o /shared/roots/nclt --ray head-node:6379
    Re-running skips sequences whose source is unchanged; --overwrite replaces them.
    """
    overrides = []
    for t in topics:
        k, sep, v = t.partition("=")
        if not sep or not k.strip():
            raise click.BadParameter(f"{t!r} must look like KEY=VALUE", param_hint="--topic")
        overrides.append((k.strip(), v.strip()))
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise click.BadParameter(
            f"--end {end_s:g} is not after --start {start_s:g}: give --end after --start",
            param_hint="--end",
        )
    from ..conversion.convert import convert as run
    from ..overview import format_table

    opt = ConvertOptions(
        profile=profile,
        calibration=str(calibration) if calibration else None,
        overrides=tuple(overrides),
        overwrite=overwrite,
        jobs=jobs,
        ray=ray,
        progress=show_progress(ctx, no_progress or as_json),
        max_chunk_mb=max_chunk_mb,
        start_s=start_s,
        end_s=end_s,
        exclude_topics=tuple(exclude_topics),
    )
    if dry_run:
        _convert_dry_run(sources, root, opt, as_json)
        return
    results = run(sources, root, opt)
    failed = [r for r in results if r.status == "failed"]
    if as_json:
        echo_json({"root": str(root), "sequences": [r.to_dict() for r in results]})
    elif not is_quiet(ctx):
        rows = [
            {
                "sequence": r.name,
                "status": r.status,
                "frames": r.frames,
                "with pose": r.frames_with_pose,
                "dropped": ", ".join(f"{k}={v}" for k, v in r.dropped.items()) or "-",
                "span s": f"{r.duration_s:.1f}",
                "path m": f"{r.path_length_m:.1f}",
                "time s": f"{r.seconds:.1f}",
            }
            for r in results
        ]
        echo(format_table(rows, list(rows[0]) if rows else ["sequence"]), lines=True)
        for r in results:
            for w in r.warnings:
                echo(f"warning: {r.name}: {w}", fg="yellow", err=True)
    for r in failed:
        echo(f"error: {r.error}", fg="red", err=True)
    if failed:
        ctx.exit(EXIT_FINDINGS)


def _convert_dry_run(sources: tuple[Path, ...], root: Path | str, opt: Any, as_json: bool) -> None:
    """``convert --dry-run``: the plan, printed; nothing written."""
    from ..conversion.convert import dry_run
    from ..overview import format_table

    planned = dry_run(sources, root, opt)
    if as_json:
        echo_json({"root": str(root), "dry_run": True, "sequences": [p.to_dict() for p in planned]})
        return
    rows = [
        {
            "sequence": p.name,
            "source": p.source,
            "kind": p.kind,
            "profile": p.profile,
            "in root": "exists" if p.exists else "new",
        }
        for p in planned
    ]
    echo(format_table(rows, list(rows[0]) if rows else ["sequence"]), lines=True)
    for p in planned:
        echo(f"{p.name}:")
        for cam, where in p.cameras.items():
            info = p.camera_info.get(cam)
            echo(f"  {cam}: {where}" + (f" (camera info {info})" if info else ""))
        echo(f"  localisation: {p.localisation}")
        if p.tf_static:
            echo(f"  tf_static: {p.tf_static}")
        if p.excluded_topics:
            echo(f"  excluded: {', '.join(p.excluded_topics)}")
        if p.start_s is not None or p.end_s is not None:
            a = "start" if p.start_s is None else f"{p.start_s:g} s"
            b = "end" if p.end_s is None else f"{p.end_s:g} s"
            echo(f"  window: {a} .. {b} after the recording's start")
    n = len(planned)
    echo(f"dry run: {n} sequence{'s' * (n != 1)} would be written to {root}; nothing was written")


@main.command("inspect")
@click.argument("sources", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True))
@click.option(
    "--write-profile",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write the proposed profile (of the first source) as YAML, for convert --profile.",
)
@click.option(
    "--max-chunk-mb",
    # the same ceiling as convert's, and inspect()'s default (zjhvo.inspection loads OpenCV, so
    # its signature is not read here; the test keeps the two equal)
    default=default_of(ConvertOptions, "max_chunk_mb"),
    show_default=True,
    type=click.IntRange(min=1),
    help="Memory ceiling of one record or decompressed chunk.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the reports as JSON.")
def inspect_cmd(
    sources: tuple[Path, ...], write_profile: Path | None, max_chunk_mb: int, as_json: bool
) -> None:
    """Show what recordings or trees hold and propose a profile that converts them.

    Topics, types and where their definitions come from, counts, rates, time ranges, image sizes,
    the tf tree and localisation candidates (like rosbag info / mcap info), then a profile.

    \b
    Examples:
      zjhvo inspect lab.bag
      zjhvo inspect lab.bag --write-profile lab.yaml && zjhvo convert lab.bag -o data/ --profile lab.yaml
      zjhvo inspect my_tree/ --json
    """
    from ..inspection import format_text
    from ..inspection import inspect as run
    from ..inspection import write_profile as write

    reports = run(sources, max_chunk_mb)
    if as_json:
        echo_json({"sources": [r.to_dict() for r in reports]})
    else:
        echo("\n\n".join(format_text(r) for r in reports), lines=True)
    if write_profile is not None:
        write(reports[0], write_profile)
        kinds = {r.profile.kind for r in reports}
        if len(reports) > 1:
            echo(
                f"note: the profile proposed for {reports[0].path} was written; it is used for all "
                f"{len(reports)} sources only where they share its topics"
                + ("" if len(kinds) == 1 else " (and kind)"),
                fg="yellow",
                err=True,
            )
        echo(f"profile written to {write_profile}", err=as_json)
