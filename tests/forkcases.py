"""Crafted inputs, each measured on its own: one child process imports zjhvo once and forks a
grandchild per case, so each case's peak memory (``wait4``'s ``ru_maxrss``) and time are its own;
a case still running after ``limit_s`` is killed and reported as a hang.

A check is a module-level function of a test module, named ``"module:function"``; it takes the
case's argument (anything JSON holds) and returns a JSON-able dict. The module is imported once,
in the child, before the first fork: what it imports at its top is loaded once for all cases.
An escape (any exception) comes back as ``{"crash": ...}``, a hang or a kill as
``{"crash": "killed ..."}``; every outcome gets ``seconds`` and ``maxrss_bytes``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

GIB = 1 << 30
TESTS = Path(__file__).resolve().parent

HARNESS = r"""
import importlib, json, os, signal, sys, time

sys.path.insert(0, sys.argv[4])
module, _, name = sys.argv[3].partition(":")
check = getattr(importlib.import_module(module), name)
import pyarrow as pa; pa.array([0])  # noqa: E702 (its first array imports pandas: load it once)

results = {}
for case, arg in json.loads(sys.argv[1]).items():
    r, w = os.pipe()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        signal.alarm(int(sys.argv[2]))
        try:
            res = check(arg)
        except BaseException as err:  # an escape is what the test reports
            res = {"crash": f"{type(err).__name__}: {err}"}
        os.write(w, json.dumps(res).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, status, usage = os.wait4(pid, 0)
    res = json.loads(data) if data else {"crash": f"killed (status {status}): a hang"}
    res["seconds"] = time.monotonic() - t0
    res["maxrss_bytes"] = usage.ru_maxrss * 1024
    results[case] = res
print(json.dumps(results))
"""


def run_cases(cases: dict[str, object], check: str, limit_s: int = 20) -> dict[str, dict]:
    """Each case's outcome (see the module text) of ``check`` (``"module:function"``)."""
    run = subprocess.run(
        [sys.executable, "-c", HARNESS, json.dumps(cases), str(limit_s), check, str(TESTS)],
        capture_output=True,
        text=True,
        timeout=limit_s * len(cases) + 60,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout)
