"""What each command imports before it answers: help, and every usage, path, sequence, camera
and option error, come before torch, rerun, matplotlib, OpenCV or h5py are imported (so they
answer at once); ``zjhvo view`` never imports torch. No timing here: ``benchmarks/
bench_startup.py`` measures the seconds.

Each command runs in a child forked from a fresh interpreter that imported only ``zjhvo.cli``,
and reports the top-level modules it ended with.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import converted_recording

HEAVY = {"torch", "rerun", "matplotlib", "cv2", "h5py", "kornia"}

RUNNER = r"""
import json, os, sys
from zjhvo.cli import main

out = []
for args in json.loads(sys.argv[1]):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        try:
            rc = main(args, standalone_mode=False)
            code = rc if isinstance(rc, int) else 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 0
        except BaseException as e:  # a usage error that click raises without standalone mode
            code = getattr(e, "exit_code", 99)
        mods = sorted({m.split(".")[0] for m in sys.modules})
        os.write(w, json.dumps({"code": code, "modules": mods}).encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 1 << 16):
        data += chunk
    os.waitpid(pid, 0)
    out.append(json.loads(data))
print(json.dumps(out))
"""


def _imports(cases: list[list[str]]) -> list[dict]:
    r = subprocess.run(
        [sys.executable, "-c", RUNNER, json.dumps(cases)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("startup")
    return converted_recording(
        d / "rec.mcap", d / "data", pairs=True, duration_s=4.0, width=48, height=30, seed=3
    )


COMMANDS = (
    "convert",
    "inspect",
    "info",
    "validate",
    "migrate",
    "build-pairs",
    "render-flow",
    "eval",
    "table",
    "view",
    "export-tum",
    "demo",
)


def test_help_and_errors_answer_before_the_heavy_libraries(root: Path, tmp_path: Path) -> None:
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("")
    missing = str(tmp_path / "nothing")
    r, f = str(root), str(tmp_path / "f.h5")
    cases = [["--help"], *([c, "--help"] for c in COMMANDS)]
    errors = [
        ["convert", missing, "-o", str(tmp_path / "o")],
        ["convert", str(root / "rec"), "-o", str(tmp_path / "o"), "--topic", "nokeyvalue"],
        ["inspect", missing],
        ["info", missing],
        ["validate", missing],
        ["migrate", missing],
        ["build-pairs", missing],
        ["build-pairs", r, "--stride", "0"],
        ["render-flow", r, "nosuch", "-o", f],
        ["render-flow", r, "--camera", "nope", "-o", f],
        ["render-flow", r, "--region", "nope", "-o", f],
        ["render-flow", r, "--pairs", "0", "-o", f],
        ["eval", "rec", missing, "--root", r],
        ["eval", "rec", "--root", r],
        ["eval", "rec", missing, "--frame", "bogus"],
        ["table", missing],
        ["view", r, "nosuch", "--save", str(tmp_path / "v.rrd")],
        ["view", r, "--camera", "nope", "--save", str(tmp_path / "v.rrd")],
        ["view", r, "--save", str(tmp_path / "v.png")],
        ["export-tum", r, "nosuch"],
        ["demo", str(full)],
    ]
    got = _imports(cases + errors)
    for args, res in zip(cases + errors, got, strict=True):
        want = 0 if args[-1] == "--help" else 2
        assert res["code"] == want, (args, res["code"])
        assert not HEAVY & set(res["modules"]), (args, sorted(HEAVY & set(res["modules"])))


def test_view_never_imports_torch(root: Path, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = tmp_path / "v.rrd"
    (res,) = _imports([["view", str(root), "--save", str(out), "--flow", "0", "8"]])
    assert res["code"] == 0 and out.stat().st_size > 0
    assert "rerun" in res["modules"]
    assert not {"torch", "kornia", "cv2", "matplotlib"} & set(res["modules"])


def test_info_and_validate_of_a_root_need_no_torch(root: Path) -> None:
    for res in _imports([["info", str(root)], ["validate", str(root)]]):
        assert res["code"] == 0
        assert not {"torch", "rerun", "matplotlib", "kornia"} & set(res["modules"])
