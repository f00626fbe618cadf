"""``demo``: the whole chain on a synthetic recording."""

from __future__ import annotations

from pathlib import Path

import click

from .app import (
    echo,
    is_quiet,
    main,
)


# DIRECTORY, --seconds and --format restate run_demo()'s defaults (zjhvo.demo loads numpy, so
# its signature is not read when the CLI starts; tests/test_cli_defaults.py keeps them equal)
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
    from ..demo import run_demo

    def say(text: str) -> None:  # the demo's own lines and tables; -q: errors only
        if not is_quiet(ctx):
            echo(text, lines=True)

    run_demo(directory, seconds=seconds, fmt=fmt, echo=say, view=with_view)
