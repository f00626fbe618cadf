"""``eval`` and ``table``: predictions scored, the paper's table."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..evaluation.options import ALIGNS, EvalOptions
from .app import (
    EXIT_FINDINGS,
    IMAGE_SUFFIXES,
    ROOT,
    check_table_file,
    default_of,
    echo,
    main,
)


@main.command("eval")
@click.argument("specs", nargs=-1, required=True)
@click.option(
    "--root",
    type=ROOT,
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
    default=default_of(EvalOptions, "preset"),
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
    default=default_of(EvalOptions, "rpe_delta"),
    show_default=True,
    help="RPE step (see --rpe-unit).",
)
@click.option(
    "--rpe-unit",
    type=click.Choice(["m", "frames"]),
    default=default_of(EvalOptions, "rpe_unit"),
    show_default=True,
    help="RPE step in metres of path or in frames (as evo's --delta_unit).",
)
@click.option(
    "--frame",
    type=click.Choice(["auto", "ego", "camera", "gt", "rep103"]),
    default=default_of(EvalOptions, "frame"),
    show_default=True,
    help="Frame of the prediction files: auto tells it from the motion; ego (x forward, z up); "
    "camera (y down, z forward: KITTI's poses/NN.txt); gt (the dataset's ground-truth body of a "
    "converted sequence). With a ground-truth file, the frame of both files. rep103 = ego.",
)
@click.option(
    "--score-frame",
    type=click.Choice(["ego", "gt"]),
    default=default_of(EvalOptions, "score_frame"),
    show_default=True,
    help="Against a converted sequence: score RTE, RRE, ATE and RPE in its ego frame, or in the "
    "body its dataset publishes its ground truth in (gt: KITTI's camera 0, so the figures are "
    "the devkit's on poses/NN.txt; NCLT's body; Oxford's INS).",
)
@click.option(
    "--min-coverage",
    type=click.FloatRange(0, 1),
    default=default_of(EvalOptions, "min_coverage"),
    show_default=True,
    help="A sequence whose prediction covers less of its ground truth (at the prediction's "
    "stride) fails: exit 1, left out of the mean. Two trajectory files: the estimate's poses "
    "that match decide; its share of the ground truth's span warns, and fails when this is "
    "given.",
)
@click.option(
    "--kitti-arithmetic",
    type=click.Choice(["devkit", "float64"]),
    default=default_of(EvalOptions, "kitti_arithmetic"),
    show_default=True,
    help="RTE/RRE with the devkit's float32 steps (as published) or in float64.",
)
@click.option(
    "--scale-first-m",
    type=click.FloatRange(min=0, min_open=True),
    default=default_of(EvalOptions, "scale_first_m"),
    help="Monocular: scale the prediction on the first N m of GT.",
)
@click.option(
    "--max-dt-ms",
    type=click.FloatRange(min=0),
    default=default_of(EvalOptions, "max_dt_ms"),
    show_default=True,
    help="Stamp association tolerance.",
)
@click.option(
    "--align",
    "align_",
    type=click.Choice(list(ALIGNS)),
    default=default_of(EvalOptions, "align"),
    show_default=True,
    help="Alignment of the reported ATE (ate_m, the table's ATE) and of the plots: se3, sim3, "
    "4dof (rotation about the gravity axis and a 3-D shift), se2 (in the plane) or none; "
    "ate_se3_m, ate_sim3_m, ate_4dof_m, ate_se2_m are always in the report.",
)
@click.option(
    "--metrics",
    "metric_set",
    type=click.Choice(["default", "bevodom2"]),
    default=default_of(EvalOptions, "metrics"),
    show_default=True,
    help="bevodom2: also BEV-ODOM2's released figures (rte, rre, t_err_avg, R_err_avg, ate_se3, "
    "ate_sim3: means, on relative poses chained from the identity), per sequence and in mean.",
)
@click.option(
    "--bevodom2-arithmetic",
    type=click.Choice(["float64", "released"]),
    default=default_of(EvalOptions, "bevodom2_arithmetic"),
    show_default=True,
    help="t_err_avg and R_err_avg in float64, or with the released code's float32 inverse of "
    "each predicted relative pose.",
)
@click.option(
    "--rpe-pairs",
    type=click.Choice(["estimate", "reference"]),
    default=default_of(EvalOptions, "rpe_pairs"),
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
    metric_set: str,
    bevodom2_arithmetic: str,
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
      zjhvo eval kitti_09 p/09.txt --root kitti/ --preset kitti --metrics bevodom2 -o r.json
      zjhvo eval kitti_09 p/09.txt kitti_10 p/10.txt --root kitti/ --preset kitti \\
          --table table.md --table table.tex --method ours
    Rows are the ground truths' sequences. A KITTI file (camera or ego frame, told from its motion)
    against a converted sequence is mapped through the sequence's T_ego_gt; without --times it is
    paired by index when it has one pose per frame. Exit 1 when a sequence fails its coverage.
    """
    from ..errors import ProfileError
    from ..evaluation.run import evaluate, markdown_table, spec_pairs
    from ..evaluation.summary import failures, notes, warnings
    from ..evaluation.tables import write_paper_table

    for t in tables:
        check_table_file(t, "--table")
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
        gt_span_fails=ctx.get_parameter_source("min_coverage")
        is click.core.ParameterSource.COMMANDLINE,
        kitti_arithmetic=kitti_arithmetic,
        metrics=metric_set,
        bevodom2_arithmetic=bevodom2_arithmetic,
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
        echo(json.dumps(rep, indent=2, allow_nan=False), lines=True)
    else:
        echo(markdown_table(rep), lines=True)
        for line in notes(rep):
            echo(f"note: {line}")
    for w in warnings(rep):
        echo(f"warning: {w}", fg="yellow", err=True)
    for f in failures(rep):
        echo(f"failed: {f} (see --min-coverage)", fg="red", err=True)
    if not as_json:
        if output:
            echo(f"report: {output}")
        for t in tables:
            echo(f"table: {t}")
        for p in rep.get("plots", []):
            echo(f"plot: {p}")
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
@click.option(
    "--layout",
    type=click.Choice(["wide", "paper"]),
    default="wide",
    show_default=True,
    help="wide: one row per method, a column group per sequence; paper: BEV-ODOM2's layout, a "
    "block of rows per method (RTE*, RRE*, ATE*, ATE**, ATE†), the sequences and the Average as "
    "columns, best bold and second underlined.",
)
@click.option(
    "--ate",
    type=click.Choice(["mean", "rmse"]),
    default=None,
    help="--layout paper: ATE as the mean position error (the released code's; needs reports "
    "of eval --metrics bevodom2) or the RMSE (the paper's text). Default: mean for bevodom2 "
    "reports, else rmse. The caption states it.",
)
@click.option(
    "--metric-scale",
    "metric_scale",
    multiple=True,
    help="--layout paper: a row name (repeatable) whose method has metric scale (stereo, LiDAR): "
    "its ATE** and ATE† show -.",
)
def table_cmd(
    reports: tuple[Path, ...],
    names: tuple[str, ...],
    output: Path | None,
    layout: str,
    ate: str | None,
    metric_scale: tuple[str, ...],
) -> None:
    """The paper's table from several eval reports (JSON, from zjhvo eval -o), one row each.

    \b
    Examples:
      zjhvo table bevodom2.json ours.json --name BEV-ODOM2 --name ours -o kitti.tex
      zjhvo table a.json b.json c.json d.json --layout paper --ate mean -o zjhvo.tex
    """
    from ..evaluation.tables import paper_table, read_report, write_paper_table

    if names and len(names) != len(reports):
        raise click.BadParameter(
            f"{len(names)} names for {len(reports)} reports", param_hint="--name"
        )
    if layout == "wide" and (ate is not None or metric_scale):
        raise click.BadParameter(
            "--ate and --metric-scale shape the paper layout: add --layout paper",
            param_hint="--ate" if ate is not None else "--metric-scale",
        )
    if output is not None:
        check_table_file(output, "--output")
    rows = [(names[k] if names else r.stem, read_report(r)) for k, r in enumerate(reports)]
    if output is None:
        text = paper_table(rows, "markdown", layout=layout, ate=ate, metric_scale=metric_scale)
        echo(text, nl=False, lines=True)
    else:
        write_paper_table(rows, output, layout, ate, metric_scale)
        echo(f"table: {output}")
