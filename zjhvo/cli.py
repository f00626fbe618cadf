"""The ``zjhvo`` command line: thin wrappers that parse arguments and call library functions.

Exit codes: 0 done; 1 done, with findings or failed sequences (``validate``, ``convert``);
2 a usage error or a ``ZjhvoError`` (bad input, printed as ``error: ...``); 3 an internal error
(a bug: one line asking for a report; ``--debug`` shows the traceback); 130 interrupted.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click

from ._version import __version__
from .errors import ZjhvoError

EXIT_FINDINGS, EXIT_ERROR, EXIT_INTERNAL, EXIT_INTERRUPTED = 1, 2, 3, 130
#: names with these suffixes are files (``--plots plot.png`` is refused: it takes a folder)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg", ".eps", ".tif", ".tiff")
REPORT_URL = "the zjhvo issue tracker"


class _ClickHandler(logging.Handler):
    """Library log records to stderr as ``warning: ...`` (through click, so tests capture it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
        except Exception:  # pragma: no cover - logging must never raise
            msg = record.getMessage()
        color = {"WARNING": "yellow", "ERROR": "red", "CRITICAL": "red"}.get(record.levelname)
        click.secho(f"{record.levelname.lower()}: {msg}", fg=color, err=True)


def configure_logging(verbose: int = 0, quiet: bool = False) -> None:
    """The CLI's logging: warnings by default, ``-v`` info, ``-vv`` debug, ``-q`` errors only."""
    logger = logging.getLogger("zjhvo")
    for h in list(logger.handlers):
        if isinstance(h, _ClickHandler):
            logger.removeHandler(h)
    logger.addHandler(_ClickHandler())
    logger.setLevel(
        logging.ERROR
        if quiet
        else logging.DEBUG
        if verbose > 1
        else logging.INFO
        if verbose == 1
        else logging.WARNING
    )


def _debug(ctx: click.Context) -> bool:
    import os

    root = ctx.find_root()
    return bool(root.params.get("debug")) or os.environ.get("ZJHVO_DEBUG", "") not in ("", "0")


def _set_verbosity(ctx: click.Context, param: click.Parameter, value: Any) -> None:
    """``-v`` / ``-q`` given after the command name: the same as before it (both add up)."""
    if param.name is None or ctx.resilient_parsing:
        return
    ctx.meta[f"zjhvo.{param.name}"] = value
    root = ctx.find_root().params
    verbose = int(root.get("verbose") or 0) + int(ctx.meta.get("zjhvo.verbose") or 0)
    quiet = bool(root.get("quiet")) or bool(ctx.meta.get("zjhvo.quiet"))
    configure_logging(verbose, quiet)


class _Command(click.Command):
    """A command that also takes ``-v`` / ``-q`` after its name (``zjhvo convert -q ...``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.params += [
            click.Option(
                ["-v", "--verbose"],
                count=True,
                expose_value=False,
                callback=_set_verbosity,
                help="More messages (-vv: debug); also before the command.",
            ),
            click.Option(
                ["-q", "--quiet"],
                is_flag=True,
                expose_value=False,
                callback=_set_verbosity,
                help="Errors only: no progress bars, no summary; also before the command.",
            ),
        ]


def _quiet(ctx: click.Context) -> bool:
    """``-q`` before or after the command name."""
    return bool(ctx.find_root().params.get("quiet")) or bool(ctx.meta.get("zjhvo.quiet"))


class _Group(click.Group):
    """One handler for every command: see the module text for the exit codes."""

    command_class = _Command

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except ZjhvoError as err:
            if _debug(ctx):
                raise
            click.secho(f"error: {err}", fg="red", err=True)
            ctx.exit(EXIT_ERROR)
        except KeyboardInterrupt:
            click.secho("interrupted", fg="red", err=True)
            ctx.exit(EXIT_INTERRUPTED)
        except BrokenPipeError:  # the reader of our output went away (| head): stop quietly
            import os
            import sys

            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            ctx.exit(0)
        except Exception as err:
            if _debug(ctx):
                raise
            click.secho(
                f"internal error: {type(err).__name__}: {err}. This is a bug in zjhvo {__version__}: "
                f"please report it to {REPORT_URL} with the output of the same command run with --debug",
                fg="red",
                err=True,
            )
            ctx.exit(EXIT_INTERNAL)


def _progress(ctx: click.Context, flag_off: bool = False) -> bool:
    return not flag_off and not _quiet(ctx)


def _echo_json(obj: Any) -> None:
    from .evaluation.run import strict_json

    click.echo(json.dumps(strict_json(obj), indent=2, allow_nan=False))


def _check_table_file(path: Path, option: str) -> None:
    """A table file the CLI writes: Markdown (``.md``) or LaTeX (``.tex``), nothing else."""
    if path.suffix not in (".md", ".tex"):
        raise click.BadParameter(f"{path}: give a .md or .tex file", param_hint=option)


class _PairsCount(click.ParamType):
    """``all`` or a whole number >= 1."""

    name = "N|all"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> int | None:
        if value is None or (isinstance(value, str) and value.strip().lower() == "all"):
            return None
        try:
            n = int(str(value).strip())
        except ValueError:
            self.fail(
                f"{value!r} is not a number of pairs; give a whole number >= 1 or 'all'", param, ctx
            )
        if n < 1:
            self.fail(f"{n} pairs: give a whole number >= 1 or 'all'", param, ctx)
        return n


def _parse_size(text: str) -> int:
    units = {
        "": 1,
        "b": 1,
        "k": 1e3,
        "kb": 1e3,
        "m": 1e6,
        "mb": 1e6,
        "g": 1e9,
        "gb": 1e9,
        "t": 1e12,
        "tb": 1e12,
    }
    s = text.strip().lower()
    num = s.rstrip("kmgtb")
    try:
        return int(float(num) * units[s[len(num) :]])
    except (ValueError, KeyError):
        raise click.BadParameter(f"{text!r} is not a size like 2GB or 500MB") from None


#: the BEV grid's defaults, as ``zjhvo.flow.BevGrid`` states them (a test keeps them equal;
#: the CLI does not import the flow package before a command runs)
GRID_SIZE, GRID_RESOLUTION_M, GRID_CONVENTION = 128, 0.8, "paper"


def _bev_grid_options(f: Any) -> Any:
    """``--size``, ``--resolution-m`` and ``--convention`` of a BEV grid (render-flow, view)."""
    for option in reversed(
        [
            click.option(
                "--size",
                default=GRID_SIZE,
                show_default=True,
                type=click.IntRange(min=2),
                help="BEV grid cells per side.",
            ),
            click.option(
                "--resolution-m",
                default=GRID_RESOLUTION_M,
                show_default=True,
                type=click.FloatRange(min=0, min_open=True),
                help="Metres per BEV grid cell.",
            ),
            click.option(
                "--convention",
                default=GRID_CONVENTION,
                show_default=True,
                type=click.Choice(["paper", "top-view"]),
                help="Grid axes: paper (DESIGN's formula, the ground seen from below) or top-view.",
            ),
        ]
    ):
        f = option(f)
    return f


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"  # pragma: no cover


EPILOG = """\b
Exit codes: 0 done, 1 findings or failed sequences, 2 bad input or usage, 3 a bug, 130 interrupted.
Shell completion (bash): eval "$(_ZJHVO_COMPLETE=bash_source zjhvo)"  (zsh: zsh_source, fish: fish_source)
"""


@click.group(
    cls=_Group,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110},
    epilog=EPILOG,
)
@click.version_option(__version__, prog_name="zjhvo")
@click.option("-v", "--verbose", count=True, help="More messages (-vv: debug).")
@click.option("-q", "--quiet", is_flag=True, help="Errors only; no progress bars.")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
def main(verbose: int, quiet: bool, debug: bool) -> None:
    """zjhvo: the ZJH-VO dataset toolkit (convert, pairs, BEV flow, datasets, evaluation).

    \b
    A first run:
      zjhvo demo                                  # the whole chain on a synthetic recording
      zjhvo convert run1.bag run2.mcap -o data/   # recordings -> a dataset root
      zjhvo build-pairs data/ && zjhvo validate data/
    """
    configure_logging(verbose, quiet)


@main.command()
@click.argument("sources", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True))
@click.option(
    "-o",
    "--output",
    "root",
    required=True,
    type=click.Path(path_type=Path, file_okay=False),
    help="Dataset root to write (created if missing).",
)
@click.option(
    "--profile",
    default=None,
    metavar="NAME|FILE",
    help="Profile name (zjhvo-robot, zjhvo-release) or YAML path. Default: by source.",
)
@click.option(
    "--calibration",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=None,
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
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="Recordings converted in parallel processes.",
)
@click.option("--overwrite", is_flag=True, help="Replace sequences that exist already.")
@click.option(
    "--max-chunk-mb",
    default=256,
    show_default=True,
    type=click.IntRange(min=1),
    help="Memory ceiling of one record or decompressed chunk; larger ones count as damage.",
)
@click.option(
    "--start",
    "start_s",
    type=click.FloatRange(min=0),
    default=None,
    metavar="SECONDS",
    help="Keep frames from SECONDS after the recording's start (its first message's log time).",
)
@click.option(
    "--end",
    "end_s",
    type=click.FloatRange(min=0),
    default=None,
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
    root: Path,
    profile: str | None,
    calibration: Path | None,
    topics: tuple[str, ...],
    jobs: int,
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
    from .conversion.convert import ConvertOptions
    from .conversion.convert import convert as run
    from .overview import format_table

    opt = ConvertOptions(
        profile=profile,
        calibration=str(calibration) if calibration else None,
        overrides=tuple(overrides),
        overwrite=overwrite,
        jobs=jobs,
        progress=_progress(ctx, no_progress or as_json),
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
        _echo_json({"root": str(root), "sequences": [r.to_dict() for r in results]})
    elif not _quiet(ctx):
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
        click.echo(format_table(rows, list(rows[0]) if rows else ["sequence"]))
        for r in results:
            for w in r.warnings:
                click.secho(f"warning: {r.name}: {w}", fg="yellow", err=True)
    for r in failed:
        click.secho(f"error: {r.error}", fg="red", err=True)
    if failed:
        ctx.exit(EXIT_FINDINGS)


def _convert_dry_run(sources: tuple[Path, ...], root: Path, opt: Any, as_json: bool) -> None:
    """``convert --dry-run``: the plan, printed; nothing written."""
    from .conversion.convert import dry_run
    from .overview import format_table

    planned = dry_run(sources, root, opt)
    if as_json:
        _echo_json(
            {"root": str(root), "dry_run": True, "sequences": [p.to_dict() for p in planned]}
        )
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
    click.echo(format_table(rows, list(rows[0]) if rows else ["sequence"]))
    for p in planned:
        click.echo(f"{p.name}:")
        for cam, where in p.cameras.items():
            info = p.camera_info.get(cam)
            click.echo(f"  {cam}: {where}" + (f" (camera info {info})" if info else ""))
        click.echo(f"  localisation: {p.localisation}")
        if p.tf_static:
            click.echo(f"  tf_static: {p.tf_static}")
        if p.excluded_topics:
            click.echo(f"  excluded: {', '.join(p.excluded_topics)}")
        if p.start_s is not None or p.end_s is not None:
            a = "start" if p.start_s is None else f"{p.start_s:g} s"
            b = "end" if p.end_s is None else f"{p.end_s:g} s"
            click.echo(f"  window: {a} .. {b} after the recording's start")
    n = len(planned)
    click.echo(
        f"dry run: {n} sequence{'s' * (n != 1)} would be written to {root}; nothing was written"
    )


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
    default=256,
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
    from .inspection import format_text
    from .inspection import inspect as run
    from .inspection import write_profile as write

    reports = run(sources, max_chunk_mb)
    if as_json:
        _echo_json({"sources": [r.to_dict() for r in reports]})
    else:
        click.echo("\n\n".join(format_text(r) for r in reports))
    if write_profile is not None:
        write(reports[0], write_profile)
        kinds = {r.profile.kind for r in reports}
        if len(reports) > 1:
            click.secho(
                f"note: the profile proposed for {reports[0].path} was written; it is used for all "
                f"{len(reports)} sources only where they share its topics"
                + ("" if len(kinds) == 1 else " (and kind)"),
                fg="yellow",
                err=True,
            )
        click.echo(f"profile written to {write_profile}", err=as_json)


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def info(root: Path, as_json: bool) -> None:
    """Show the sequences of a converted ROOT.

    \b
    Examples:
      zjhvo info data/
      zjhvo info data/ --json | jq '.sequences[].frames'
    """
    from .overview import format_table
    from .overview import info as run

    res = run(root)
    if as_json:
        _echo_json(res)
        return
    click.echo(f"{res['root']}  (schema {res['schema_version']}, written by {res['writer']})")
    seqs = res["sequences"]
    rows = [
        {
            **s,
            "images": _images_text(s["codecs"]),
            "pairs": "-" if s["pairs"] is None else s["pairs"],
        }
        for s in seqs
    ]
    cols = [
        "name",
        "source_kind",
        "frames",
        "frames_with_pose",
        "dropped_frames",
        "duration_s",
        "path_length_m",
        "images",
        "size_mb",
        "pairs",
        "warnings",
    ]
    click.echo(format_table(rows, cols))
    n = len(seqs)
    click.echo(
        f"{n} sequence{'s' * (n != 1)}, {sum(s['frames'] for s in seqs)} frames, "
        f"{sum(s['path_length_m'] for s in seqs):.1f} m"
    )


def _images_text(codecs: dict[str, str]) -> str:
    """How a sequence's images are stored: ``jpeg (source)`` when every camera's are stored
    alike, else ``cam: how`` for each camera."""
    kinds = set(codecs.values())
    if len(kinds) == 1:
        return kinds.pop()
    return ", ".join(f"{c}: {how}" for c, how in codecs.items()) or "-"


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option(
    "--decode", is_flag=True, help="Also decode every JPEG (all cores, with a progress bar)."
)
@click.option(
    "--jobs",
    "-j",
    default=None,
    type=click.IntRange(min=1),
    help="Processes for --decode (default: all cores).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the findings as JSON.")
@click.pass_context
def validate(ctx: click.Context, root: Path, decode: bool, jobs: int | None, as_json: bool) -> None:
    """Check schema, checksums, stamps and calibration of ROOT; exit 1 on any finding.

    \b
    Examples:
      zjhvo validate data/
      zjhvo validate data/ --decode --jobs 8
    """
    from .validation import validate as run

    findings = run(root, decode=decode, jobs=jobs, progress=_progress(ctx, as_json))
    if as_json:
        _echo_json(
            {"root": str(root), "ok": not findings, "findings": [f.to_dict() for f in findings]}
        )
    else:
        for f in findings:
            click.secho(f"FAIL {f}", fg="red")
        if findings:
            click.echo(f"{len(findings)} finding{'s' * (len(findings) != 1)}")
        else:
            click.secho("ok: no findings", fg="green")
    if findings:
        ctx.exit(EXIT_FINDINGS)


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--dry-run", is_flag=True, help="Say what would be migrated; write nothing.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.pass_context
def migrate(ctx: click.Context, root: Path, dry_run: bool, as_json: bool) -> None:
    """Bring ROOT to the current schema version, in place (one sequence at a time, atomically;
    a run killed midway is finished by running it again).

    \b
    Examples:
      zjhvo migrate data/ --dry-run
      zjhvo migrate data/
    """
    from .layout.schema import SCHEMA_VERSION
    from .migration import migrate as run
    from .overview import format_table

    res = run(root, dry_run=dry_run, progress=_progress(ctx, as_json))
    if as_json:
        _echo_json({"root": str(root), "dry_run": dry_run, "sequences": [r.to_dict() for r in res]})
        return
    if _quiet(ctx) and not dry_run:
        return
    if res:
        rows = [r.to_dict() for r in res]
        for r in rows:
            r["image_mb"] = round(r.pop("image_bytes") / 1e6, 1)
        cols = ["sequence", "status", "from_version", "images", "image_mb", "pairs", "seconds"]
        click.echo(format_table(rows, cols))
    todo = sum(r.status == "would-migrate" for r in res)
    done = sum(r.status == "migrated" for r in res)
    if dry_run:
        click.echo(f"{todo} of {len(res)} sequences would be migrated to version {SCHEMA_VERSION}")
    elif done:
        click.echo(f"migrated {done} sequences; the root is at schema version {SCHEMA_VERSION}")
    else:
        click.echo(f"nothing to do: the root is at schema version {SCHEMA_VERSION}")


@main.command("build-pairs")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequences", nargs=-1)
@click.option(
    "--stride",
    default=8,
    show_default=True,
    type=click.IntRange(min=1),
    help="Use frames with frame % stride == 0.",
)
@click.option(
    "--window-s",
    default=60.0,
    show_default=True,
    type=click.FloatRange(min=0),
    help="Largest |t_j - t_i| (inclusive).",
)
@click.option(
    "--max-dist-m",
    default=4.0,
    show_default=True,
    type=click.FloatRange(min=0),
    help="Largest ||p_i - p_j|| (inclusive).",
)
@click.option(
    "--high-deg",
    nargs=2,
    type=click.FloatRange(0, 180),
    default=(15.0, 45.0),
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

    from .overview import format_table
    from .pairs.build import PairOptions, build_pairs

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
        progress=_progress(ctx, as_json),
    )
    if as_json:
        _echo_json(
            {"root": str(root), "options": opt.to_dict(), "sequences": [asdict(r) for r in res]}
        )
        return
    if _quiet(ctx):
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
    click.echo(format_table(rows, list(rows[0]) if rows else ["sequence"]))
    click.echo(
        f"total: {sum(r.anchors for r in res)} anchors, {sum(r.pairs_high for r in res)} high, "
        f"{sum(r.pairs_standard for r in res)} standard pairs"
    )


@main.command("render-flow")
@click.argument("root", type=click.Path(path_type=Path))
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
    default="all",
    show_default=True,
    type=_PairsCount(),
    help="How many pairs (a seeded random choice), or 'all'.",
)
@click.option(
    "--region",
    default="full",
    show_default=True,
    type=click.Choice(["full", "front", "rear"]),
    help="Named BEV region.",
)
@_bev_grid_options
@click.option(
    "--camera", default=None, help="Also mask cells not seen by this camera in both frames."
)
@click.option(
    "--png",
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Write this many preview PNGs (with the photometric PASS/FAIL) next to the output.",
)
@click.option(
    "--seed", default=0, show_default=True, type=int, help="Seed of the random choice of --pairs."
)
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
    yes: bool,
    max_size: str,
    as_json: bool,
) -> None:
    """Export BEV flow ground truth (and masks) of pairs to HDF5, with PNG previews.

    \b
    Examples:
      zjhvo render-flow data/ --pairs 200 --png 3 -o out/flow.h5
      zjhvo render-flow data/ --region front --size 64 --resolution-m 0.1 --camera cam_front_left
    The expected size is printed first; --pairs all on a whole dataset is tens of GB.
    """
    from .flow.export import FlowExportOptions, estimate_flow_export, render_flow
    from .flow.grid import BevGrid

    limit = _parse_size(max_size)
    opt = FlowExportOptions(
        BevGrid(size, resolution_m, convention=convention), region, n_pairs, camera, seed
    )
    est = estimate_flow_export(root, opt, list(sequences) or None)
    msg = f"{est['pairs']} pairs, {_fmt_bytes(est['bytes'])} of flow and masks before compression -> {output}"
    quiet = as_json or _quiet(ctx)
    if not quiet:
        click.echo(f"will write {msg}")
    if est["bytes"] > limit and not yes:
        raise click.UsageError(
            f"the output would be {_fmt_bytes(est['bytes'])} (over --max-size {max_size}): "
            "pass --yes to write it, or fewer --pairs"
        )
    res = render_flow(
        root, output, opt, list(sequences) or None, png=png, progress=_progress(ctx, as_json)
    )
    if as_json:
        _echo_json(res)
        return
    if quiet:
        return
    click.echo(f"wrote {res['pairs']} pairs to {res['output']} ({_fmt_bytes(res['bytes'])})")
    for c in res["checks"]:
        colour = {"pass": None, "coarse": "cyan"}.get(c.get("status", ""), "yellow")
        click.secho(f"preview: {c['preview']}: {c['verdict']}", fg=colour)


@main.command("eval")
@click.argument("specs", nargs=-1, required=True)
@click.option(
    "--root",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Converted root: a GT given as a sequence name is read from it.",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="JSON report to write (its folder is created).",
)
@click.option(
    "--plots",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Folder for the PNG plots (two per sequence; created with its parents).",
)
@click.option(
    "--preset",
    type=click.Choice(["auto", "kitti", "oxford", "nclt", "zjhvo", "short"]),
    default="auto",
    show_default=True,
    help="Segment lengths and dead-reckoning ceiling of a dataset (kitti, oxford, nclt: "
    "100..800 m; zjhvo, short: 10..80 m); auto picks kitti or short by path length.",
)
@click.option(
    "--table",
    "tables",
    multiple=True,
    type=click.Path(path_type=Path, dir_okay=False),
    help="Write the paper's table (RTE, RRE, ATE per sequence and Average): .md or .tex.",
)
@click.option(
    "--method",
    default="method",
    show_default=True,
    help="The row name of this prediction in --table.",
)
@click.option(
    "--times",
    "times",
    multiple=True,
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    help="KITTI times.txt for 12-column (KITTI) files: once for all pairs, or once per pair.",
)
@click.option(
    "--rpe-delta",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="RPE step (see --rpe-unit).",
)
@click.option(
    "--rpe-unit",
    type=click.Choice(["m", "frames"]),
    default="m",
    show_default=True,
    help="RPE step in metres of path or in frames (as evo's --delta_unit).",
)
@click.option(
    "--frame",
    type=click.Choice(["auto", "ego", "camera", "gt", "rep103"]),
    default="auto",
    show_default=True,
    help="Frame of the prediction files: auto tells it from the motion; ego (x forward, z up); "
    "camera (y down, z forward: KITTI's poses/NN.txt); gt (the dataset's ground-truth body of a "
    "converted sequence). With a ground-truth file, the frame of both files. rep103 = ego.",
)
@click.option(
    "--score-frame",
    type=click.Choice(["ego", "gt"]),
    default="ego",
    show_default=True,
    help="Against a converted sequence: score RTE, RRE, ATE and RPE in its ego frame, or in the "
    "body its dataset publishes its ground truth in (gt: KITTI's camera 0, so the figures are "
    "the devkit's on poses/NN.txt; NCLT's body; Oxford's INS).",
)
@click.option(
    "--min-coverage",
    type=click.FloatRange(0, 1),
    default=0.95,
    show_default=True,
    help="A sequence whose prediction covers less of its ground truth (at the prediction's "
    "stride) fails: exit 1, left out of the mean.",
)
@click.option(
    "--kitti-arithmetic",
    type=click.Choice(["devkit", "float64"]),
    default="devkit",
    show_default=True,
    help="RTE/RRE with the devkit's float32 steps (as published) or in float64.",
)
@click.option(
    "--scale-first-m",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Monocular: scale the prediction on the first N m of GT.",
)
@click.option(
    "--max-dt-ms",
    type=click.FloatRange(min=0),
    default=10.0,
    show_default=True,
    help="Stamp association tolerance.",
)
@click.option(
    "--align",
    "align_",
    type=click.Choice(["se3", "sim3", "se2", "none"]),
    default="se3",
    show_default=True,
    help="Alignment of the reported ATE (ate_m, the table's ATE) and of the plots; ate_se3_m, "
    "ate_sim3_m and ate_se2_m are always in the report.",
)
@click.option(
    "--rpe-pairs",
    type=click.Choice(["estimate", "reference"]),
    default="estimate",
    show_default=True,
    help="Take the RPE pairs on the estimate's path (evo's default) or on the reference's "
    "(evo's --pairs_from_reference).",
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the whole report as JSON (instead of the table)."
)
@click.pass_context
def eval_cmd(
    ctx: click.Context,
    specs: tuple[str, ...],
    root: Path | None,
    output: Path | None,
    plots: Path | None,
    preset: str,
    tables: tuple[Path, ...],
    method: str,
    times: tuple[Path, ...],
    rpe_delta: float,
    rpe_unit: str,
    frame: str,
    score_frame: str,
    min_coverage: float,
    kitti_arithmetic: str,
    scale_first_m: float | None,
    max_dt_ms: float,
    align_: str,
    rpe_pairs: str,
    as_json: bool,
) -> None:
    """Evaluate predictions: GT PRED [GT PRED ...] (TUM, KITTI, relative 3-DoF, or a sequence name).

    \b
    Examples:
      zjhvo eval gt.tum pred.tum
      zjhvo eval poses/09.txt res/09.txt poses/10.txt res/10.txt --preset kitti -o report.json
      zjhvo eval Floor_00_traj_3 pred.txt --root data/ --plots plots/
      zjhvo eval gt.txt pred.txt --times times.txt --rpe-delta 10 --rpe-unit frames --json
      zjhvo eval kitti_09 p/09.txt kitti_10 p/10.txt --root kitti/ --preset kitti \\
          --table table.md --table table.tex --method ours
    Rows are the ground truths' sequences. A KITTI file (camera or ego frame, told from its motion)
    against a converted sequence is mapped through the sequence's T_ego_gt; without --times it is
    paired by index when it has one pose per frame. Exit 1 when a sequence fails its coverage.
    """
    from .errors import ProfileError
    from .evaluation.run import EvalOptions, evaluate, markdown_table, spec_pairs
    from .evaluation.summary import failures, notes, warnings
    from .evaluation.tables import write_paper_table

    for t in tables:
        _check_table_file(t, "--table")
    if plots is not None and plots.suffix.lower() in IMAGE_SUFFIXES:
        raise click.BadParameter(
            f"{plots} names a file, but eval writes two plots per sequence into a folder: "
            f"give a folder, e.g. --plots {plots.with_suffix('')}/",
            param_hint="--plots",
        )

    try:
        pairs = spec_pairs(specs, root)
    except ProfileError as err:
        raise click.BadParameter(err.problem, param_hint="SPECS") from err
    if times and len(times) not in (1, len(pairs)):
        raise click.BadParameter(
            f"{len(times)} files for {len(pairs)} pairs: give one for all, or one per pair",
            param_hint="--times",
        )
    opt = EvalOptions(
        preset=preset,
        scale_first_m=scale_first_m,
        max_dt_ms=max_dt_ms,
        align=align_,
        rpe_delta=rpe_delta,
        rpe_unit=rpe_unit,
        rpe_pairs=rpe_pairs,
        frame=frame,
        score_frame=score_frame,
        min_coverage=min_coverage,
        kitti_arithmetic=kitti_arithmetic,
    )
    rep = evaluate(
        pairs,
        opt,
        output=output,
        plots=plots,
        times=[str(t) for t in times] if times else None,
    )
    for t in tables:
        write_paper_table([(method, rep)], t)
    if as_json:
        click.echo(json.dumps(rep, indent=2, allow_nan=False))
    else:
        click.echo(markdown_table(rep))
        for line in notes(rep):
            click.echo(f"note: {line}")
    for w in warnings(rep):
        click.secho(f"warning: {w}", fg="yellow", err=True)
    for f in failures(rep):
        click.secho(f"failed: {f} (see --min-coverage)", fg="red", err=True)
    if not as_json:
        if output:
            click.echo(f"report: {output}")
        for t in tables:
            click.echo(f"table: {t}")
        for p in rep.get("plots", []):
            click.echo(f"plot: {p}")
    if rep["failed"]:
        ctx.exit(EXIT_FINDINGS)


@main.command("table")
@click.argument("reports", nargs=-1, required=True, type=click.Path(path_type=Path, dir_okay=False))
@click.option("--name", "names", multiple=True, help="Row name per report (default: file stem).")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="A .md or .tex file (default: Markdown on stdout).",
)
def table_cmd(reports: tuple[Path, ...], names: tuple[str, ...], output: Path | None) -> None:
    """The paper's table from several eval reports (JSON, from zjhvo eval -o), one row each.

    \b
    Examples:
      zjhvo table bevodom2.json ours.json --name BEV-ODOM2 --name ours -o kitti.tex
    """
    from .evaluation.tables import paper_table, read_report, write_paper_table

    if names and len(names) != len(reports):
        raise click.BadParameter(
            f"{len(names)} names for {len(reports)} reports", param_hint="--name"
        )
    if output is not None:
        _check_table_file(output, "--output")
    rows = [(names[k] if names else r.stem, read_report(r)) for k, r in enumerate(reports)]
    if output is None:
        click.echo(paper_table(rows, "markdown"), nl=False)
    else:
        write_paper_table(rows, output)
        click.echo(f"table: {output}")


@main.command("view")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequence", required=False)
@click.option(
    "--save",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write a Rerun recording (.rrd) instead of opening a viewer (headless machines).",
)
@click.option("--serve", is_flag=True, help="Serve the web viewer (until Ctrl-C).")
@click.option(
    "--every",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="Show every N-th frame (4: frames 0, 4, 8, ...).",
)
@click.option(
    "--start", default=0, show_default=True, type=click.IntRange(min=0), help="First frame shown."
)
@click.option("--stop", default=None, type=click.IntRange(min=1), help="First frame not shown.")
@click.option("--no-pairs", is_flag=True, help="Do not draw the partner lines.")
@click.option(
    "--flow",
    "flow_pair",
    nargs=2,
    type=int,
    default=None,
    metavar="I J",
    help="Frames whose BEV flow is shown (default: the first anchor and a partner).",
)
@_bev_grid_options
@click.option(
    "--region",
    default="full",
    show_default=True,
    type=click.Choice(["full", "front", "rear"]),
    help="Named BEV region of the flow shown.",
)
@click.option(
    "--pred",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=None,
    help="A predicted trajectory (any format zjhvo eval reads), aligned as eval aligns it.",
)
@click.option(
    "--times",
    type=click.Path(path_type=Path, exists=True, dir_okay=False),
    default=None,
    help="KITTI times.txt for a 12-column --pred file.",
)
@click.option(
    "--align",
    default="se3",
    show_default=True,
    type=click.Choice(["se3", "sim3", "se2", "none"]),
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
    from .flow.grid import BevGrid
    from .view import ViewOptions, view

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

        _echo_json(asdict(s))
    else:
        imgs = ", ".join(f"{c} {k}" for c, k in s.images.items())
        click.echo(
            f"{s.sequence}: {s.frames} frames ({imgs} images) -> {s.target} in {s.seconds:.1f} s"
        )
        if s.anchors:
            click.echo(f"pairs: lines at {s.anchors} anchors")
        if s.flow:
            click.echo(
                f"flow: frames {s.flow['i']} -> {s.flow['j']} ({s.flow['valid_cells']} valid cells)"
            )
        if s.prediction_poses:
            click.echo(f"prediction: {s.prediction_poses} poses, aligned ({align})")
        for n in s.notes:
            click.echo(f"note: {n}")
    if serve:
        click.echo("serving; Ctrl-C to stop", err=True)
        import time

        while True:
            time.sleep(3600)


@main.command("export-tum")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequence")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="File to write, its folder created (default: stdout).",
)
def export_tum(root: Path, sequence: str, output: Path | None) -> None:
    """Write a sequence's frame poses as a TUM file (timestamp x y z qx qy qz qw).

    \b
    Examples:
      zjhvo export-tum data/ Floor_00_traj_1 -o gt/Floor_00_traj_1.tum
      zjhvo export-tum data/ my_bag | head
    """
    from .export import export_tum as run

    text = run(root, sequence, output)
    if output is None:
        click.echo(text, nl=False)


@main.command()
@click.argument(
    "directory",
    required=False,
    type=click.Path(path_type=Path, file_okay=False),
    default=Path("zjhvo-demo"),
)
@click.option(
    "--seconds",
    default=30.0,
    show_default=True,
    type=click.FloatRange(5.0, 3600.0),
    help="Length of the synthetic recording (5 s to 1 h).",
)
@click.option(
    "--format",
    "fmt",
    default="mcap-ros2",
    show_default=True,
    type=click.Choice(["ros1", "ros2-db3", "ros2-mcap", "mcap-ros2", "mcap-ros1"]),
    help="Format of the synthetic recording: a ROS1 .bag, a ROS2 bag folder (.db3 or .mcap) "
    "or a single .mcap file of ROS2 or ROS1 messages.",
)
@click.option(
    "--view",
    "with_view",
    is_flag=True,
    help='Also write demo.rrd for the Rerun viewer (needs pip install "zjhvo[view]").',
)
@click.pass_context
def demo(ctx: click.Context, directory: Path, seconds: float, fmt: str, with_view: bool) -> None:
    """Synthesise a small recording and run the whole chain on it, ending with a picture.

    \b
    Examples:
      zjhvo demo                    # into ./zjhvo-demo, ~30 s on 2 cores
      zjhvo demo /tmp/d --seconds 10 --format ros1
      zjhvo demo --view && rerun zjhvo-demo/demo.rrd
    """
    from .demo import run_demo

    echo = (lambda text: None) if _quiet(ctx) else click.echo  # -q: errors only
    run_demo(directory, seconds=seconds, fmt=fmt, echo=echo, view=with_view)


if __name__ == "__main__":  # pragma: no cover
    main()
