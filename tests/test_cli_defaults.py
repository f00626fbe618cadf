"""Every default of the command line is stated once, where the library states it.

Each option (or argument) of each command whose value goes to the library is in ``MAPPED``
with the option dataclass field, or the function keyword, it goes to; the value a command gets
when the option is not given must equal that field's (or keyword's) default. The others are in
``CLI_ONLY``. A new option must be put in one of the two, so none is forgotten. The defaults
here are read on their own (``dataclasses.fields``, ``inspect.signature``), not through the
CLI's ``default_of``.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import click
import pytest

from zjhvo.cli import main
from zjhvo.conversion.convert import ConvertOptions
from zjhvo.demo import run_demo
from zjhvo.evaluation.options import EvalOptions
from zjhvo.evaluation.run import evaluate, spec_pairs
from zjhvo.evaluation.tables import paper_table
from zjhvo.export import export_tum
from zjhvo.flow.export import FlowExportOptions, render_flow
from zjhvo.flow.grid import BevGrid
from zjhvo.inspection import inspect as inspect_sources
from zjhvo.migration import migrate
from zjhvo.pairs.build import PairOptions, build_pairs
from zjhvo.validation import validate
from zjhvo.view import view
from zjhvo.view.options import ViewOptions


def same(v: Any) -> Any:
    return v


def flipped(v: Any) -> Any:  # a --no-X flag, off: X on
    return not v


def none_if_empty(v: Any) -> Any:  # a repeatable option the command passes on as `v or None`
    return v or None


#: (command, parameter name) -> what the command's value becomes in the library, and the
#: ``(owner, field)`` places whose default it must equal (``owner``: a dataclass or a function;
#: ``field``: a field, a keyword, or ``field.attribute`` of a field's default)
MAPPED: dict[tuple[str, str], tuple[Callable[[Any], Any], list[tuple[Any, str]]]] = {
    ("convert", "profile"): (same, [(ConvertOptions, "profile")]),
    ("convert", "calibration"): (same, [(ConvertOptions, "calibration")]),
    ("convert", "topics"): (same, [(ConvertOptions, "overrides")]),
    ("convert", "jobs"): (same, [(ConvertOptions, "jobs")]),
    ("convert", "ray"): (same, [(ConvertOptions, "ray")]),
    ("convert", "overwrite"): (same, [(ConvertOptions, "overwrite")]),
    ("convert", "max_chunk_mb"): (same, [(ConvertOptions, "max_chunk_mb")]),
    ("convert", "start_s"): (same, [(ConvertOptions, "start_s")]),
    ("convert", "end_s"): (same, [(ConvertOptions, "end_s")]),
    ("convert", "exclude_topics"): (same, [(ConvertOptions, "exclude_topics")]),
    ("convert", "no_progress"): (flipped, [(ConvertOptions, "progress")]),
    ("inspect", "max_chunk_mb"): (
        same,
        [(inspect_sources, "max_chunk_mb"), (ConvertOptions, "max_chunk_mb")],
    ),
    ("validate", "decode"): (same, [(validate, "decode")]),
    ("validate", "jobs"): (same, [(validate, "jobs")]),
    ("migrate", "dry_run"): (same, [(migrate, "dry_run")]),
    ("export-tum", "output"): (same, [(export_tum, "output")]),
    ("build-pairs", "sequences"): (none_if_empty, [(build_pairs, "sequences")]),
    ("build-pairs", "stride"): (same, [(PairOptions, "stride")]),
    ("build-pairs", "window_s"): (same, [(PairOptions, "window_s")]),
    ("build-pairs", "max_dist_m"): (same, [(PairOptions, "max_dist_m")]),
    ("build-pairs", "high_deg"): (same, [(PairOptions, "high_deg")]),
    ("build-pairs", "overwrite"): (same, [(build_pairs, "overwrite")]),
    ("build-pairs", "no_plots"): (flipped, [(build_pairs, "plots")]),
    ("render-flow", "sequences"): (none_if_empty, [(render_flow, "sequences")]),
    ("render-flow", "n_pairs"): (same, [(FlowExportOptions, "pairs")]),
    ("render-flow", "region"): (same, [(FlowExportOptions, "region")]),
    ("render-flow", "size"): (same, [(FlowExportOptions, "grid.size"), (BevGrid, "size")]),
    ("render-flow", "resolution_m"): (
        same,
        [(FlowExportOptions, "grid.resolution_m"), (BevGrid, "resolution_m")],
    ),
    ("render-flow", "convention"): (
        same,
        [(FlowExportOptions, "grid.convention"), (BevGrid, "convention")],
    ),
    ("render-flow", "camera"): (same, [(FlowExportOptions, "camera")]),
    ("render-flow", "png"): (same, [(render_flow, "png")]),
    ("render-flow", "ray"): (same, [(render_flow, "ray")]),
    ("render-flow", "seed"): (same, [(FlowExportOptions, "seed")]),
    ("eval", "root"): (same, [(spec_pairs, "root")]),
    ("eval", "output"): (same, [(evaluate, "output")]),
    ("eval", "plots"): (same, [(evaluate, "plots")]),
    ("eval", "preset"): (same, [(EvalOptions, "preset")]),
    ("eval", "times"): (none_if_empty, [(evaluate, "times")]),
    ("eval", "rpe_delta"): (same, [(EvalOptions, "rpe_delta")]),
    ("eval", "rpe_unit"): (same, [(EvalOptions, "rpe_unit")]),
    ("eval", "frame"): (same, [(EvalOptions, "frame")]),
    ("eval", "score_frame"): (same, [(EvalOptions, "score_frame")]),
    ("eval", "min_coverage"): (same, [(EvalOptions, "min_coverage")]),
    ("eval", "kitti_arithmetic"): (same, [(EvalOptions, "kitti_arithmetic")]),
    ("eval", "scale_first_m"): (same, [(EvalOptions, "scale_first_m")]),
    ("eval", "max_dt_ms"): (same, [(EvalOptions, "max_dt_ms")]),
    ("eval", "align_"): (same, [(EvalOptions, "align")]),
    ("eval", "rpe_pairs"): (same, [(EvalOptions, "rpe_pairs")]),
    ("eval", "metric_set"): (same, [(EvalOptions, "metrics")]),
    ("table", "layout"): (same, [(paper_table, "layout")]),
    ("table", "ate"): (same, [(paper_table, "ate")]),
    ("table", "metric_scale"): (same, [(paper_table, "metric_scale")]),
    ("eval", "bevodom2_arithmetic"): (same, [(EvalOptions, "bevodom2_arithmetic")]),
    ("view", "sequence"): (same, [(view, "sequence")]),
    ("view", "save"): (same, [(ViewOptions, "save")]),
    ("view", "serve"): (same, [(ViewOptions, "serve")]),
    ("view", "every"): (same, [(ViewOptions, "every")]),
    ("view", "start"): (same, [(ViewOptions, "start")]),
    ("view", "stop"): (same, [(ViewOptions, "stop")]),
    ("view", "no_pairs"): (flipped, [(ViewOptions, "pairs")]),
    ("view", "flow_pair"): (same, [(ViewOptions, "flow")]),
    ("view", "size"): (same, [(ViewOptions, "grid.size"), (BevGrid, "size")]),
    ("view", "resolution_m"): (
        same,
        [(ViewOptions, "grid.resolution_m"), (BevGrid, "resolution_m")],
    ),
    ("view", "convention"): (same, [(ViewOptions, "grid.convention"), (BevGrid, "convention")]),
    ("view", "region"): (same, [(ViewOptions, "region")]),
    ("view", "pred"): (same, [(ViewOptions, "pred")]),
    ("view", "times"): (same, [(ViewOptions, "times")]),
    ("view", "align"): (same, [(ViewOptions, "align")]),
    ("view", "cameras"): (none_if_empty, [(ViewOptions, "cameras")]),
    ("demo", "directory"): (str, [(run_demo, "directory")]),
    ("demo", "seconds"): (same, [(run_demo, "seconds")]),
    ("demo", "fmt"): (same, [(run_demo, "fmt")]),
    ("demo", "with_view"): (same, [(run_demo, "view")]),
}

#: options with no library default behind them: what the command prints, where it writes a
#: file of its own, or a choice the CLI makes itself
CLI_ONLY = {
    ("convert", "dry_run"),  # calls dry_run() instead of convert()
    ("inspect", "write_profile"),  # write_profile()'s path: no default
    ("render-flow", "output"),  # render_flow()'s output: no default (flow.h5 is the CLI's)
    ("render-flow", "yes"),
    ("render-flow", "max_size"),
    ("eval", "tables"),
    ("eval", "method"),  # the row name of --table
    ("table", "names"),
    ("table", "output"),  # stdout unless given
    *(
        (c, "as_json")
        for c in ("convert", "inspect", "info", "validate", "migrate", "build-pairs")
        + ("render-flow", "eval", "view")
    ),
}


def library_default(owner: Any, name: str) -> Any:
    """The default of ``name`` (``field`` or ``field.attribute``) of a dataclass or function."""
    head, _, attr = name.partition(".")
    if dataclasses.is_dataclass(owner):
        (f,) = (f for f in dataclasses.fields(owner) if f.name == head)
        assert f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    else:
        value = inspect.signature(owner).parameters[head].default
        assert value is not inspect.Parameter.empty, f"{owner.__qualname__}({head}) has no default"
    return getattr(value, attr) if attr else value


def cli_values(command: str) -> dict[str, Any]:
    """What the command's function gets when nothing is given: each parameter's default, through
    its type (``--pairs all`` -> None, a repeatable option -> ())."""
    return main.commands[command].make_context(command, [], resilient_parsing=True).params


def exposed_params() -> list[tuple[str, click.Command, click.Parameter]]:
    """Every parameter of every command that reaches its function (not -v / -q), but required
    arguments (which have no default)."""
    out = []
    for name, cmd in sorted(main.commands.items()):
        for p in cmd.params:
            if p.expose_value and not p.required:
                out.append((name, cmd, p))
    return out


def test_every_option_is_mapped_or_the_clis_own() -> None:
    seen = {(name, p.name) for name, _, p in exposed_params()}
    unknown = seen - set(MAPPED) - CLI_ONLY
    assert not unknown, f"put these in MAPPED (library default) or CLI_ONLY: {sorted(unknown)}"
    stale = (set(MAPPED) | CLI_ONLY) - seen
    assert not stale, f"no such option any more: {sorted(stale)}"
    assert not set(MAPPED) & CLI_ONLY


@pytest.mark.parametrize(
    "command,param",
    [
        pytest.param(c, p, id=f"{c}-{p.name}")
        for c, _, p in exposed_params()
        if (c, p.name) in MAPPED
    ],
)
def test_cli_default_is_the_librarys(command: str, param: click.Parameter) -> None:
    to_library, places = MAPPED[command, param.name]
    got = to_library(cli_values(command)[param.name])
    for owner, name in places:
        want = library_default(owner, name)
        assert got == want and type(got) is type(want), (
            f"zjhvo {command} {param.opts[0]}: the CLI's default {got!r} is not "
            f"{owner.__qualname__}.{name}'s {want!r}; take it from there (cli.app.default_of)"
        )


def test_flags_are_off_by_default() -> None:
    """A flag (--X or --no-X) is off unless given, so each mapped one means what it says."""
    for command, _, p in exposed_params():
        if isinstance(p, click.Option) and p.is_flag:
            assert cli_values(command)[p.name] is False, (command, p.name)


def test_the_defaults_are_read_without_numpy() -> None:
    """The option dataclasses the CLI reads its defaults from load nothing heavy, not even numpy
    (``tests/test_startup.py`` checks torch, rerun, matplotlib, OpenCV and h5py per command)."""
    code = (
        "import json, sys; import zjhvo.cli; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(json.loads(r.stdout))
    heavy = {"numpy", "pyarrow", "yaml", "tqdm", "torch", "rerun", "matplotlib", "cv2", "h5py"}
    assert not heavy & loaded, sorted(heavy & loaded)
