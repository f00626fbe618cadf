"""The ``zjhvo`` group, its options and what the commands share: exit codes, logging to the
terminal, quiet and progress, the one printer (``echo``: what a file names never reaches the
terminal raw), JSON output, option types."""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
from pathlib import Path
from typing import Any

import click

from .._version import __version__
from ..errors import ZjhvoError
from ..flow.grid import BevGrid
from ..text import escape

EXIT_FINDINGS, EXIT_ERROR, EXIT_INTERNAL, EXIT_INTERRUPTED = 1, 2, 3, 130
#: names with these suffixes are files (``--plots plot.png`` is refused: it takes a folder)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg", ".eps", ".tif", ".tiff")
REPORT_URL = "the zjhvo issue tracker"


def echo(
    message: object = "",
    *,
    err: bool = False,
    nl: bool = True,
    fg: str | None = None,
    lines: bool = False,
) -> None:
    """The CLI's one printer: ``message`` with every control character escaped
    (``zjhvo.text.escape``: a file's ESC[2J, OSC, bidi override, newline or undecodable byte
    shows as ``\\x1b[2J``, ``\\n``, ...), so a message is one line whatever the names it
    holds. ``lines``: a block of lines the program writes (a table, a report, JSON), whose
    newlines stay (each of its lines escapes the names it holds). ``fg``: its colour, as
    ``click.secho``."""
    text = escape(message, keep_newlines=lines)
    if fg is None:
        click.echo(text, err=err, nl=nl)  # the one printer
    else:
        click.secho(text, fg=fg, err=err, nl=nl)  # the one printer


def _escape_click_error(err: click.exceptions.ClickException) -> None:
    """A usage error's message escaped in place (it may quote a path or a value), before click
    prints it."""
    err.message = escape(err.message)
    if isinstance(err, click.exceptions.FileError):
        err.ui_filename = escape(err.ui_filename)


class _ClickHandler(logging.Handler):
    """Library log records to stderr as ``warning: ...`` (through ``echo``, so tests capture it):
    the message one line, escaped; a traceback (``-vv``) below it."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = escape(record.getMessage())
            if record.exc_info:
                msg += "\n" + escape(
                    logging.Formatter().formatException(record.exc_info), keep_newlines=True
                )
        except Exception:  # pragma: no cover - logging must never raise
            msg = escape(record.msg)
        color = {"WARNING": "yellow", "ERROR": "red", "CRITICAL": "red"}.get(record.levelname)
        echo(f"{record.levelname.lower()}: {msg}", fg=color, err=True, lines=True)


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


def is_quiet(ctx: click.Context) -> bool:
    """``-q`` before or after the command name."""
    return bool(ctx.find_root().params.get("quiet")) or bool(ctx.meta.get("zjhvo.quiet"))


class _Group(click.Group):
    """One handler for every command: see the module text for the exit codes."""

    command_class = _Command

    def make_context(
        self,
        info_name: str | None,
        args: list[str],
        parent: click.Context | None = None,
        **extra: Any,
    ) -> click.Context:
        try:
            return super().make_context(info_name, args, parent, **extra)
        except click.exceptions.ClickException as err:
            _escape_click_error(err)
            raise

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.exceptions.ClickException as err:
            _escape_click_error(err)
            raise
        except (click.exceptions.Exit, click.exceptions.Abort):
            raise
        except ZjhvoError as err:
            if _debug(ctx):
                raise
            echo(f"error: {err}", fg="red", err=True)
            ctx.exit(EXIT_ERROR)
        except KeyboardInterrupt:
            echo("interrupted", fg="red", err=True)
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
            echo(
                f"internal error: {type(err).__name__}: {err}. This is a bug in zjhvo {__version__}: "
                f"please report it to {REPORT_URL} with the output of the same command run with --debug",
                fg="red",
                err=True,
            )
            ctx.exit(EXIT_INTERNAL)


def show_progress(ctx: click.Context, flag_off: bool = False) -> bool:
    return not flag_off and not is_quiet(ctx)


def echo_json(obj: Any) -> None:
    """``obj`` as JSON (``json.dumps`` escapes every control character, ``ensure_ascii`` on)."""
    from ..evaluation.run import strict_json

    echo(json.dumps(strict_json(obj), indent=2, allow_nan=False), lines=True)


def check_table_file(path: Path, option: str) -> None:
    """A table file the CLI writes: Markdown (``.md``) or LaTeX (``.tex``), nothing else."""
    if path.suffix not in (".md", ".tex"):
        raise click.BadParameter(f"{path}: give a .md or .tex file", param_hint=option)


class PairsCount(click.ParamType):
    """``all`` or a whole number >= 1."""

    name = "N|all"

    @staticmethod
    def shown(n: int | None) -> int | str:
        """How a number of pairs is written on the command line (``None``: ``all``)."""
        return "all" if n is None else n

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


def parse_size(text: str) -> int:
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


def default_of(owner: Any, name: str) -> Any:
    """The default of field ``name`` of the dataclass ``owner`` (from ``dataclasses.fields``: no
    instance is made; a ``default_factory`` is called), or of parameter ``name`` of the function
    ``owner`` (``inspect.signature``). An option whose value goes to the library takes its default
    from here, so it is stated once, where the library states it (``tests/test_cli_defaults.py``).
    ``owner`` must live in a module that imports nothing heavy: these run when the CLI starts."""
    what = getattr(owner, "__qualname__", repr(owner))
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                break
        raise TypeError(f"{what}.{name} has no default")
    default = inspect.signature(owner).parameters[name].default
    if default is inspect.Parameter.empty:
        raise TypeError(f"{what}({name}=...) has no default")
    return default


#: the BEV grid's defaults, as ``zjhvo.flow.BevGrid`` states them (``zjhvo.flow.grid`` imports
#: nothing heavy)
GRID_SIZE = default_of(BevGrid, "size")
GRID_RESOLUTION_M = default_of(BevGrid, "resolution_m")
GRID_CONVENTION = default_of(BevGrid, "convention")


def bev_grid_options(f: Any) -> Any:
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


def fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"  # pragma: no cover


EPILOG = """\b
Exit codes: 0 done, 1 findings or failed sequences, 2 bad input or usage, 3 a bug, 130 interrupted.
Shell completion (bash): eval "$(_ZJHVO_COMPLETE=bash_source zjhvo)"  (zsh: zsh_source, fish: fish_source)
"""


class RootParam(click.ParamType):
    """A dataset root: a folder (a ``Path``) or a URL (``s3://bucket/zjhvo``, kept a ``str``:
    ``click.Path`` would fold its ``//``)."""

    name = "root"

    def convert(self, value: Any, param: Any, ctx: Any) -> Path | str:
        from ..storage import is_url

        if isinstance(value, Path) or not is_url(value):
            return Path(value)
        return str(value)


ROOT = RootParam()


def storage_options_of(pairs: tuple[str, ...]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as fsspec's storage options; a dotted key goes into that section
    (``client_kwargs.region_name=eu-west-1``: ``{"client_kwargs": {"region_name": ...}}``);
    ``true``/``false`` are booleans."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise click.BadParameter(
                f"{pair!r} is not KEY=VALUE (e.g. endpoint=http://127.0.0.1:9000)",
                param_hint="--storage-option",
            )
        typed: Any = {"true": True, "false": False}.get(value.lower(), value)
        *sections, last = key.split(".")
        place = out
        for sec in sections:
            place = place.setdefault(sec, {})
            if not isinstance(place, dict):
                raise click.BadParameter(
                    f"{key!r} sets inside a value", param_hint="--storage-option"
                )
        place[last] = typed
    return out


@click.group(
    cls=_Group,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110},
    epilog=EPILOG,
)
@click.version_option(__version__, prog_name="zjhvo")
@click.option("-v", "--verbose", count=True, help="More messages (-vv: debug).")
@click.option("-q", "--quiet", is_flag=True, help="Errors only; no progress bars.")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.option(
    "--storage-option",
    "storage_option",
    multiple=True,
    metavar="KEY=VALUE",
    help="For a root given as a URL (s3://, gs://, https://): an fsspec storage option, e.g. "
    "endpoint_url=http://127.0.0.1:9000 or client_kwargs.region_name=eu-west-1 (repeatable; "
    'else AWS_* and the store\'s other settings; pip install "zjhvo[s3]").',
)
@click.option(
    "--cache-bytes",
    type=click.IntRange(min=0),
    default=None,
    help="Local image cache of a URL root, in bytes (default 2 GiB; 0: none).",
)
def main(
    verbose: int,
    quiet: bool,
    debug: bool,
    storage_option: tuple[str, ...] = (),
    cache_bytes: int | None = None,
) -> None:
    """zjhvo: the ZJH-VO dataset toolkit (convert, pairs, BEV flow, datasets, evaluation).

    \b
    A first run:
      zjhvo demo                                  # the whole chain on a synthetic recording
      zjhvo convert run1.bag run2.mcap -o data/   # recordings -> a dataset root
      zjhvo build-pairs data/ && zjhvo validate data/
    """
    configure_logging(verbose, quiet)
    from ..storage import defaults

    defaults.configure(storage_options_of(storage_option), cache_bytes)


def ray_option(does: str, default: str | None = None) -> Any:
    """``--ray [ADDRESS]`` (``--ray`` alone: ``auto``), its value checked by ``ray_address``;
    ``does``: what the command does on the cluster, the start of its help; ``default``: the
    library's (``None``: on this machine)."""
    return click.option(
        "--ray",
        "ray",
        is_flag=False,
        flag_value="auto",
        default=default,
        metavar="[ADDRESS]",
        callback=lambda ctx, param, value: ray_address(value),
        help=f"{does}: --ray HEAD:6379, or --ray alone for the cluster this node belongs to "
        '(pip install "zjhvo[ray]").',
    )


def ray_address(value: str | None) -> str | None:
    """``--ray``'s value, refused when it is a path: ``--ray a.bag b.bag`` took the first
    argument for the address (the value is optional, so click cannot tell)."""
    if value is not None and Path(value).exists():
        raise click.BadParameter(
            f"--ray took {value!r} as the cluster's address, but it is a file or folder: put "
            "--ray after the paths, or give the address (--ray HEAD:6379, --ray auto)",
            param_hint="--ray",
        )
    return value
