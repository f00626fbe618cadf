"""The ``zjhvo`` command line: thin wrappers that parse arguments and call library functions."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from ._version import __version__
from .errors import ZjhvoError


def _fail(err: ZjhvoError) -> None:
    click.secho(f"error: {err}", fg="red", err=True)
    sys.exit(2)


class _Group(click.Group):
    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ZjhvoError as err:
            _fail(err)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="zjhvo")
def main() -> None:
    """zjhvo: the ZJH-VO dataset toolkit (convert, pairs, BEV flow, datasets, evaluation)."""


@main.command()
@click.argument("sources", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", "root", required=True, type=click.Path(path_type=Path), help="Dataset root to write.")
@click.option("--profile", default=None, help="Profile name (zjhvo-robot, zjhvo-release) or YAML path. Default: by source.")
@click.option("--calibration", type=click.Path(path_type=Path), default=None, help="Calibration YAML to use instead of the recording's.")
@click.option("--topic", "topics", multiple=True, metavar="KEY=VALUE",
              help="Profile override, e.g. cam_left.image_topic=/left/compressed or localisation.topic=/pose.")
@click.option("--jobs", "-j", default=1, show_default=True, help="Recordings converted in parallel processes.")
@click.option("--overwrite", is_flag=True, help="Replace sequences that exist already.")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
def convert(sources: tuple[Path, ...], root: Path, profile: str | None, calibration: Path | None,
            topics: tuple[str, ...], jobs: int, overwrite: bool, no_progress: bool) -> None:
    """Convert recordings (.bag, .db3, .mcap, ROS2 bag folders) or release folders into ROOT."""
    from .conversion.convert import ConvertOptions
    from .conversion.convert import convert as run
    from .overview import format_table

    overrides = []
    for t in topics:
        k, sep, v = t.partition("=")
        if not sep:
            raise click.BadParameter(f"{t!r} must look like KEY=VALUE", param_hint="--topic")
        overrides.append((k.strip(), v.strip()))
    opt = ConvertOptions(profile, str(calibration) if calibration else None, tuple(overrides), overwrite, jobs,
                         not no_progress)
    results = run(sources, root, opt)
    rows = []
    for r in results:
        rows.append({"sequence": r.name, "status": r.status, "frames": r.frames, "with pose": r.frames_with_pose,
                     "dropped": ", ".join(f"{k}={v}" for k, v in r.dropped.items()) or "-",
                     "span s": f"{r.duration_s:.1f}", "path m": f"{r.path_length_m:.1f}",
                     "time s": f"{r.seconds:.1f}"})
    click.echo(format_table(rows, list(rows[0]) if rows else ["sequence"]))
    failed = [r for r in results if r.status == "failed"]
    for r in results:
        for w in r.warnings:
            click.secho(f"warning: {r.name}: {w}", fg="yellow", err=True)
    for r in failed:
        click.secho(f"error: {r.error}", fg="red", err=True)
    if failed:
        sys.exit(1)


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def info(root: Path, as_json: bool) -> None:
    """Show the sequences of a converted ROOT."""
    from .overview import format_table
    from .overview import info as run

    res = run(root)
    if as_json:
        click.echo(json.dumps(res, indent=2))
        return
    click.echo(f"{res['root']}  (schema {res['schema_version']}, written by {res['writer']})")
    cols = ["name", "source_kind", "frames", "frames_with_pose", "dropped_frames", "duration_s", "path_length_m",
            "size_mb", "pairs", "warnings"]
    click.echo(format_table(res["sequences"], cols))
    tot = res["sequences"]
    click.echo(f"{len(tot)} sequences, {sum(s['frames'] for s in tot)} frames, "
               f"{sum(s['path_length_m'] for s in tot):.1f} m")


@main.command()
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--decode", is_flag=True, help="Also decode every JPEG (all cores).")
@click.option("--jobs", "-j", default=None, type=int, help="Processes for --decode (default: all cores).")
def validate(root: Path, decode: bool, jobs: int | None) -> None:
    """Check schema, checksums, stamps and calibration of ROOT; exit 1 on any finding."""
    from .validation import validate as run

    findings = run(root, decode=decode, jobs=jobs)
    for f in findings:
        click.secho(f"FAIL {f}", fg="red")
    if findings:
        click.echo(f"{len(findings)} findings")
        sys.exit(1)
    click.secho("ok: no findings", fg="green")


@main.command("build-pairs")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequences", nargs=-1)
@click.option("--stride", default=8, show_default=True, help="Use frames with frame % stride == 0.")
@click.option("--window-s", default=60.0, show_default=True, help="Largest |t_j - t_i| (inclusive).")
@click.option("--max-dist-m", default=4.0, show_default=True, help="Largest ||p_i - p_j|| (inclusive).")
@click.option("--high-deg", nargs=2, type=float, default=(15.0, 45.0), show_default=True,
              help="|yaw| range of high-rotation pairs; above it pairs are dropped.")
@click.option("--overwrite", is_flag=True, help="Rebuild pairs built with other parameters or stale frames.")
@click.option("--no-plots", is_flag=True, help="Skip pairs_stats.png.")
def build_pairs_cmd(root: Path, sequences: tuple[str, ...], stride: int, window_s: float, max_dist_m: float,
                    high_deg: tuple[float, float], overwrite: bool, no_plots: bool) -> None:
    """Build pairs.parquet (high/standard-rotation partners) for the sequences of ROOT."""
    from .overview import format_table
    from .pairs.build import PairOptions, build_pairs

    opt = PairOptions(stride, window_s, max_dist_m, tuple(high_deg))
    res = build_pairs(root, list(sequences) or None, opt, overwrite=overwrite, plots=not no_plots)
    rows = [{"sequence": r.sequence, "status": r.status, "selected": r.selected, "anchors": r.anchors,
             "high pairs": r.pairs_high, "standard pairs": r.pairs_standard,
             "anchors w/o high": r.anchors_without_high, "time s": f"{r.seconds:.2f}"} for r in res]
    click.echo(format_table(rows, list(rows[0])))
    click.echo(f"total: {sum(r.anchors for r in res)} anchors, {sum(r.pairs_high for r in res)} high, "
               f"{sum(r.pairs_standard for r in res)} standard pairs")


@main.command("render-flow")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequences", nargs=-1)
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("flow.h5"), show_default=True)
@click.option("--pairs", "n_pairs", default="all", show_default=True, help="How many pairs (random, seeded), or 'all'.")
@click.option("--region", default="full", show_default=True, help="Named BEV region: full, front, rear.")
@click.option("--size", default=128, show_default=True, help="Grid cells per side.")
@click.option("--resolution-m", default=0.8, show_default=True, help="Metres per cell.")
@click.option("--camera", default=None, help="Also mask cells not seen by this camera in both frames.")
@click.option("--png", default=0, show_default=True, help="Write this many preview PNGs next to the output.")
@click.option("--seed", default=0, show_default=True)
def render_flow_cmd(root: Path, sequences: tuple[str, ...], output: Path, n_pairs: str, region: str, size: int,
                    resolution_m: float, camera: str | None, png: int, seed: int) -> None:
    """Export BEV flow ground truth (and masks) of pairs to HDF5, with PNG previews."""
    from .flow.export import FlowExportOptions, render_flow
    from .flow.grid import BevGrid

    n = None if n_pairs == "all" else int(n_pairs)
    opt = FlowExportOptions(BevGrid(size, resolution_m), region, n, camera, seed)
    res = render_flow(root, output, opt, list(sequences) or None, png=png)
    click.echo(f"wrote {res['pairs']} pairs to {res['output']}")
    for p in res["previews"]:
        click.echo(f"preview: {p}")


@main.command("eval")
@click.argument("specs", nargs=-1, required=True)
@click.option("--root", type=click.Path(path_type=Path), default=None,
              help="Converted root: a GT given as a sequence name is read from it.")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="JSON report to write.")
@click.option("--plots", type=click.Path(path_type=Path), default=None, help="Folder for PNG plots.")
@click.option("--preset", type=click.Choice(["kitti", "short"]), default="kitti", show_default=True,
              help="Segment lengths: kitti 100..800 m, short 10..80 m (indoor).")
@click.option("--scale-first-m", type=float, default=None, help="Monocular: scale the prediction on the first N m of GT.")
@click.option("--max-dt-ms", type=float, default=10.0, show_default=True, help="Stamp association tolerance.")
@click.option("--align", "align_", type=click.Choice(["se3", "sim3", "se2", "none"]), default="se3", show_default=True,
              help="Alignment used for the plots.")
def eval_cmd(specs: tuple[str, ...], root: Path | None, output: Path | None, plots: Path | None, preset: str,
             scale_first_m: float | None, max_dt_ms: float, align_: str) -> None:
    """Evaluate predictions: GT PRED [GT PRED ...] (TUM, KITTI, relative 3-DoF, or a sequence name)."""
    from .evaluation.run import EvalOptions, evaluate, markdown_table

    if len(specs) % 2:
        raise click.BadParameter("give GT PRED pairs (an even number of arguments)")
    pairs, names = [], []
    for g, p in zip(specs[::2], specs[1::2], strict=True):
        if root is not None and not Path(g).exists():
            names.append(g)
            g = f"{root}::{g}"
        else:
            names.append(Path(p).stem)
        pairs.append((g, p))
    opt = EvalOptions(preset=preset, scale_first_m=scale_first_m, max_dt_ms=max_dt_ms, align=align_)
    rep = evaluate(pairs, opt, names=names, output=output, plots=plots)
    click.echo(markdown_table(rep))
    for n, m in rep["sequences"].items():
        if m["lengths_skipped_m"]:
            click.echo(f"note: {n}: segment lengths {m['lengths_skipped_m']} m exceed the trajectory "
                       f"({m['path_length_m']:.0f} m) and were skipped; --preset short suits indoor runs")
    if output:
        click.echo(f"report: {output}")
    for p in rep.get("plots", []):
        click.echo(f"plot: {p}")


@main.command("export-tum")
@click.argument("root", type=click.Path(path_type=Path))
@click.argument("sequence")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="File to write (default: stdout).")
def export_tum(root: Path, sequence: str, output: Path | None) -> None:
    """Write a sequence's frame poses as a TUM file (timestamp x y z qx qy qz qw)."""
    from .export import export_tum as run

    text = run(root, sequence, output)
    if output is None:
        click.echo(text, nl=False)


@main.command()
@click.argument("directory", required=False, type=click.Path(path_type=Path), default=Path("zjhvo-demo"))
@click.option("--seconds", default=30.0, show_default=True, help="Length of the synthetic recording.")
@click.option("--format", "fmt", default="mcap-ros2", show_default=True,
              type=click.Choice(["ros1", "ros2-db3", "ros2-mcap", "mcap-ros2", "mcap-ros1"]))
def demo(directory: Path, seconds: float, fmt: str) -> None:
    """Synthesise a small recording and run the whole chain on it, ending with a picture."""
    from .demo import run_demo

    run_demo(directory, seconds=seconds, fmt=fmt, echo=click.echo)


if __name__ == "__main__":  # pragma: no cover
    main()
