"""schema/ and converters/ must work from an installed wheel, not only from a checkout; the wheel
marks the package as typed (``py.typed``)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_wheel_ships_schema_and_profiles(tmp_path):
    pytest.importorskip("hatchling", reason="hatchling is installed by .ci/run")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(REPO),
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "whl"),
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    whl = next((tmp_path / "whl").glob("zjhvo-*.whl"))
    site = tmp_path / "site"
    with zipfile.ZipFile(whl) as z:
        names = z.namelist()
        z.extractall(site)
    assert "zjhvo/_data/schema/frames.json" in names
    assert "zjhvo/_data/converters/zjhvo-robot.yaml" in names
    assert "zjhvo/py.typed" in names  # PEP 561: type checkers use zjhvo's own hints
    code = (
        "import zjhvo.resources as r, zjhvo.profiles as p, zjhvo.layout.schema as s;"
        "print(r.data_dir('schema'));print(p.load_profile('zjhvo-release').name);print(s.load('frames')['name'])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0].startswith(str(site)) and lines[1:] == ["zjhvo-release", "frames.parquet"]


def test_floors_are_past_known_vulnerable_parsers():
    import re
    from pathlib import Path

    tomllib = pytest.importorskip("tomllib")

    deps = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"][
        "dependencies"
    ]

    def floor(name: str) -> tuple[int, ...]:
        spec = next(d for d in deps if d.startswith(name + ">="))
        return tuple(int(x) for x in re.findall(r"\d+", spec.split(">=")[1]))

    assert floor("pyarrow") >= (14, 0, 1)  # CVE-2023-47248
    assert floor("opencv-python-headless") >= (4, 8, 1, 78)  # libwebp CVE-2023-4863
