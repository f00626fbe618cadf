"""A process killed (``os._exit``, as by kill -9: no cleanup runs) at every file replace or rename
of a command, then the same command run again: the root validates, outputs are whole. Also file
modes under umask 022 and links planted under temporary names."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.pairs import build_pairs
from zjhvo.validation import validate

# Runs in a child process: for k = 1, 2, ... fork a grandchild that runs the command and dies
# (os._exit(137)) just before or just after its k-th os.replace/os.rename; then the same command
# again, whole, on what the killed one left (in a grandchild too: this process never runs a
# command itself, so no OpenMP pool of torch's is alive when it forks, which deadlocks a forked
# child's first parallel op); stop once a grandchild finishes unharmed.
TRIALS = r"""
import json, os, shutil, sys
from pathlib import Path

from zjhvo.cli import main
from zjhvo.validation import validate

# what the commands import, imported once here (importing starts no thread pool; running an op
# would): each forked child then starts at once
import cv2, h5py, torch  # noqa: E401,F401
import matplotlib; matplotlib.use("Agg"); import matplotlib.pyplot  # noqa: E401,E702,F401
import zjhvo.conversion.convert, zjhvo.evaluation.run, zjhvo.flow.export  # noqa: E401,F401
import zjhvo.migration, zjhvo.pairs.build, zjhvo.sources  # noqa: E401,F401
import zjhvo.read.mcap_reader, zjhvo.read.rosbags_reader, zjhvo.read.ros1_scan  # noqa: E401,F401
import pyarrow as pa; pa.array([0])  # noqa: E401,E702 (pyarrow imports pandas on its first array)

spec = json.loads(sys.argv[1])
work, base = Path(spec["work"]), Path(spec["base"])
results = []


def run(args):
    try:
        rc = main(args, standalone_mode=False)
        return rc if isinstance(rc, int) else 0
    except SystemExit as e:
        return e.code or 0


def forked(args):
    pid = os.fork()
    if pid == 0:
        os._exit(run(args))
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def fresh():
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(base, work, symlinks=True)


for when in ("before", "after"):
    k = 0
    while True:
        k += 1
        fresh()
        pid = os.fork()
        if pid == 0:
            calls = [0]

            def wrap(real):
                def f(*a, **kw):
                    calls[0] += 1
                    if calls[0] == k and when == "before":
                        os._exit(137)
                    out = real(*a, **kw)
                    if calls[0] == k and when == "after":
                        os._exit(137)
                    return out
                return f

            os.replace, os.rename = wrap(os.replace), wrap(os.rename)
            os._exit(run(spec["args"]))
        _, status = os.waitpid(pid, 0)
        rc = os.waitstatus_to_exitcode(status)
        rerun = forked(spec["args"])
        findings = [str(f) for f in validate(work / spec["root"])] if (work / spec["root"]).exists() else ["no root"]
        extra = spec.get("output")
        whole = True
        if extra:
            p = work / extra
            whole = p.is_file() and p.stat().st_size > 0
        results.append({"k": k, "when": when, "rc": rc, "rerun": rerun, "findings": findings, "whole": whole,
                        "left": sorted(str(p.relative_to(work)) for p in work.rglob(".*") if ".tmp" in p.name)})
        if rc != 137 or k > 60:
            break
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from zjhvo.synth import RigOptions, synthesize

    d = tmp_path_factory.mktemp("crash")
    synthesize(d / "rec.mcap", "mcap-ros2", RigOptions(duration_s=6.0, width=48, height=30, seed=4))
    return d


def _trials(
    tmp_path: Path, base: Path, args: list[str], root: str, output: str | None = None
) -> list[dict]:
    spec = {
        "work": str(tmp_path / "work"),
        "base": str(base),
        "args": args,
        "root": root,
        "output": output,
    }
    out = subprocess.run(
        [sys.executable, "-c", TRIALS, json.dumps(spec)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _check(results: list[dict], min_kills: int) -> None:
    killed = [r for r in results if r["rc"] == 137]
    assert len(killed) >= min_kills, results
    for r in results:
        assert r["rerun"] == 0, r
        assert r["findings"] == [], r
        assert r["whole"], r
        assert r["left"] == [], r


def _base(tmp_path: Path, rig: Path, with_root: bool, pairs: bool) -> Path:
    base = tmp_path / "base"
    base.mkdir()
    shutil.copy(rig / "rec.mcap", base / "rec.mcap")
    if with_root:
        convert([base / "rec.mcap"], base / "out", ConvertOptions(progress=False))
        if pairs:
            build_pairs(base / "out", progress=False)
    return base


@pytest.mark.parametrize("case", ["fresh", "overwrite"])
def test_convert_killed_at_every_step_heals(tmp_path, rig, case):
    base = _base(tmp_path, rig, with_root=case == "overwrite", pairs=False)
    work = tmp_path / "work"
    args = ["-q", "convert", str(work / "rec.mcap"), "-o", str(work / "out")]
    if case == "overwrite":
        args.append("--overwrite")
    _check(_trials(tmp_path, base, args, "out"), min_kills=4)


@pytest.mark.parametrize("case", ["new", "other-options"])
def test_build_pairs_killed_at_every_step_heals(tmp_path, rig, case):
    base = _base(tmp_path, rig, with_root=True, pairs=case == "other-options")
    work = tmp_path / "work"
    args = ["-q", "build-pairs", str(work / "out")]
    if case == "other-options":
        args += ["--stride", "4", "--overwrite"]
    _check(_trials(tmp_path, base, args, "out"), min_kills=3)


def test_render_flow_and_eval_outputs_are_whole_after_a_kill(tmp_path, rig):
    base = _base(tmp_path, rig, with_root=True, pairs=True)
    work = tmp_path / "work"
    args = [
        "-q",
        "render-flow",
        str(work / "out"),
        "--pairs",
        "5",
        "--size",
        "16",
        "-o",
        str(work / "f" / "flow.h5"),
    ]
    _check(_trials(tmp_path, base, args, "out", "f/flow.h5"), min_kills=1)
    with h5py.File(work / "f" / "flow.h5") as h:
        assert h["flow"].shape[0] == 5


def test_files_follow_the_umask(tmp_path, rig):
    old = os.umask(0o022)
    try:
        root = tmp_path / "out"
        convert([rig / "rec.mcap"], root, ConvertOptions(progress=False))
        build_pairs(root, progress=False)
        from zjhvo import export_tum, render_flow
        from zjhvo.flow.export import FlowExportOptions
        from zjhvo.flow.grid import BevGrid

        render_flow(
            root,
            tmp_path / "x" / "flow.h5",
            FlowExportOptions(BevGrid(16, 0.2), pairs=3),
            progress=False,
        )
        export_tum(root, "rec", tmp_path / "x" / "gt.tum")
        files = [p for p in root.rglob("*") if p.is_file()] + list((tmp_path / "x").iterdir())
        assert len(files) > 8
        for p in files:
            mode = stat.S_IMODE(p.stat().st_mode)
            assert mode == 0o644, (p, oct(mode))
        assert stat.S_IMODE((root / "rec").stat().st_mode) == 0o755
    finally:
        os.umask(old)
    assert validate(root) == []


def test_a_link_planted_under_a_temporary_name_is_never_written_through(tmp_path, rig):
    from zjhvo.evaluation.writer import RelativePredictionWriter

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "pred.txt"
    os.symlink(victim, tmp_path / ".pred.txt.partial")  # the old predictable name
    with RelativePredictionWriter(out) as w:
        w.add([[1, 2]], [[0.1, 0.0, 0.0]])
    assert victim.read_text() == "precious\n" and "zjhvo-relative" in out.read_text()
    # a link at the destination itself is replaced, not followed
    (tmp_path / "dest.json").symlink_to(victim)
    from zjhvo.layout import atomic_write_text

    atomic_write_text(tmp_path / "dest.json", "{}\n")
    assert victim.read_text() == "precious\n" and not (tmp_path / "dest.json").is_symlink()


def test_eval_report_is_whole_after_a_kill(tmp_path, rig):
    base = _base(tmp_path, rig, with_root=True, pairs=False)
    from zjhvo import export_tum

    export_tum(base / "out", "rec", base / "gt.tum")
    work = tmp_path / "work"
    args = [
        "-q",
        "eval",
        str(work / "gt.tum"),
        str(work / "gt.tum"),
        "--preset",
        "short",
        "-o",
        str(work / "r" / "report.json"),
    ]
    res = _trials(tmp_path, base, args, "out", "r/report.json")
    _check(res, min_kills=1)


def test_a_link_at_the_temporary_name_itself_is_refused(tmp_path, monkeypatch):
    """Even when someone guesses the random temporary name, the file is created exclusively."""
    import zjhvo.layout.files as layout

    tokens = iter(["dead", "beef"])
    monkeypatch.setattr(layout.secrets, "token_hex", lambda n: next(tokens))
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    (tmp_path / ".out.json.dead.tmp").symlink_to(victim)
    layout.atomic_write_text(tmp_path / "out.json", "{}\n")
    assert victim.read_text() == "precious\n" and (tmp_path / "out.json").read_text() == "{}\n"
    assert (tmp_path / ".out.json.dead.tmp").is_symlink()  # the stranger's link is left alone


def test_migrate_killed_at_every_step_heals(tmp_path):
    """kill -9 before and after each rename of `zjhvo migrate` (the draft's files, the swap of
    each sequence, the manifest), then `zjhvo migrate` again: a valid version-2 root."""
    base = tmp_path / "base"
    shutil.copytree(Path(__file__).parent / "data" / "v1_root", base / "root")
    work = tmp_path / "work"
    res = _trials(tmp_path, base, ["-q", "migrate", str(work / "root")], "root")
    _check(res, min_kills=6)
    for r in res:  # every re-run ended at version 2
        assert r["findings"] == []
    assert json.loads((work / "root" / "zjhvo.json").read_text())["schema_version"] == 2
