"""``info``, ``validate``, ``migrate`` and ``export-tum``: what a root holds and its upkeep."""

from __future__ import annotations

from pathlib import Path

import click

from .app import (
    EXIT_FINDINGS,
    ROOT,
    echo,
    echo_json,
    is_quiet,
    main,
    show_progress,
)


@main.command()
@click.argument("root", type=ROOT)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def info(root: Path, as_json: bool) -> None:
    """Show the sequences of a converted ROOT.

    \b
    Examples:
      zjhvo info data/
      zjhvo info data/ --json | jq '.sequences[].frames'
    """
    from ..overview import format_table
    from ..overview import info as run

    res = run(root)
    if as_json:
        echo_json(res)
        return
    echo(f"{res['root']}  (schema {res['schema_version']}, written by {res['writer']})")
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
    echo(format_table(rows, cols), lines=True)
    n = len(seqs)
    echo(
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
@click.argument("root", type=ROOT)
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
    from ..validation import validate as run

    findings = run(root, decode=decode, jobs=jobs, progress=show_progress(ctx, as_json))
    if as_json:
        echo_json(
            {"root": str(root), "ok": not findings, "findings": [f.to_dict() for f in findings]}
        )
    else:
        for f in findings:
            echo(f"FAIL {f}", fg="red")
        if findings:
            echo(f"{len(findings)} finding{'s' * (len(findings) != 1)}")
        else:
            echo("ok: no findings", fg="green")
    if findings:
        ctx.exit(EXIT_FINDINGS)


@main.command()
@click.argument("root", type=ROOT)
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
    from ..layout.schema import SCHEMA_VERSION
    from ..migration import migrate as run
    from ..overview import format_table

    res = run(root, dry_run=dry_run, progress=show_progress(ctx, as_json))
    if as_json:
        echo_json({"root": str(root), "dry_run": dry_run, "sequences": [r.to_dict() for r in res]})
        return
    if is_quiet(ctx) and not dry_run:
        return
    if res:
        rows = [r.to_dict() for r in res]
        for r in rows:
            r["image_mb"] = round(r.pop("image_bytes") / 1e6, 1)
        cols = ["sequence", "status", "from_version", "images", "image_mb", "pairs", "seconds"]
        echo(format_table(rows, cols), lines=True)
    todo = sum(r.status == "would-migrate" for r in res)
    done = sum(r.status == "migrated" for r in res)
    if dry_run:
        echo(f"{todo} of {len(res)} sequences would be migrated to version {SCHEMA_VERSION}")
    elif done:
        echo(f"migrated {done} sequences; the root is at schema version {SCHEMA_VERSION}")
    else:
        echo(f"nothing to do: the root is at schema version {SCHEMA_VERSION}")


@main.command("export-tum")
@click.argument("root", type=ROOT)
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
    from ..export import export_tum as run

    text = run(root, sequence, output)
    if output is None:
        echo(text, nl=False, lines=True)
