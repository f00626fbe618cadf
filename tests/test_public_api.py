"""The public names of ``zjhvo`` stay what they are, called repeatedly and in any import order."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import zjhvo

SCRIPT = """
import importlib, sys
from pathlib import Path
for m in {first!r}:
    importlib.import_module(m)
import zjhvo
root = Path(sys.argv[1])
for _ in range(2):
    res = zjhvo.convert([sys.argv[2]], root / "out", zjhvo.ConvertOptions(progress=False))
    assert res[0].status in ("converted", "skipped"), res
    assert zjhvo.validate(root / "out") == []
    assert zjhvo.info(root / "out")["sequences"][0]["frames"] > 0
    assert callable(zjhvo.build_pairs) and callable(zjhvo.render_flow) and callable(zjhvo.export_tum)
    zjhvo.build_pairs(root / "out", progress=False, plots=False)
    assert "pairs" in zjhvo.info(root / "out")["sequences"][0]
for m in ["zjhvo.conversion", "zjhvo.conversion.convert", "zjhvo.validation", "zjhvo.overview",
          "zjhvo.export", "zjhvo.flow.export", "zjhvo.pairs.build", "zjhvo.datasets"]:
    importlib.import_module(m)
for name in zjhvo.__all__:
    v = getattr(zjhvo, name)
    assert not isinstance(v, type(sys)), (name, v)
print("ok")
"""


@pytest.mark.parametrize(
    "first",
    [
        [],
        ["zjhvo.conversion.convert", "zjhvo.validation", "zjhvo.overview"],
        ["zjhvo.conversion.sync", "zjhvo.pairs", "zjhvo.flow"],
    ],
)
def test_public_functions_survive_repeated_calls_in_any_import_order(
    first, tmp_path: Path, small_bag: Path
):
    script = textwrap.dedent(SCRIPT.format(first=first))
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path), str(small_bag)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_no_public_name_is_a_submodule_name():
    import pkgutil

    subs = {m.name for m in pkgutil.iter_modules(zjhvo.__path__)}
    assert not subs & set(zjhvo.__all__), subs & set(zjhvo.__all__)
