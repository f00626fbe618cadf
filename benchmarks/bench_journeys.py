"""The times the README states for what a user runs, measured as a user runs them: fresh
processes, wall clock, in one run, so the ratios hold even when the machine is slow.

- ``zjhvo view --save`` against ``zjhvo convert`` of the same recording (the demo's: 30 s, four
  cameras at 576x360), the two commands interleaved ``--rounds`` times; the ratio of the medians
  (goal <= 1.0x);
- ``zjhvo demo`` in a new folder (the README's first command, after the install);
- ``examples/train_minimal.py`` and ``examples/evaluate_model.py`` on the demo's root.

    python benchmarks/bench_journeys.py [--rounds 5] [--workdir /tmp/zjhvo-bench-journeys]
        [--skip-examples]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def timed(cmd: list[str], cwd: Path) -> float:
    """Wall seconds of ``cmd`` in a fresh process (its output dropped; a failure stops the run)."""
    t = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t


def zjhvo(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from zjhvo.cli import main; main()", *args]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-journeys")
    ap.add_argument("--skip-examples", action="store_true")
    a = ap.parse_args()
    wd = Path(a.workdir)
    shutil.rmtree(wd, ignore_errors=True)
    wd.mkdir(parents=True)
    print(f"machine: {os.cpu_count()} cores, python {sys.version.split()[0]}")

    demo = timed(zjhvo("demo", str(wd / "demo")), wd)
    print(f"zjhvo demo (a new folder): {demo:.1f} s")

    rec = wd / "demo" / "recording.mcap"
    conv, view = [], []
    for k in range(a.rounds):
        out = wd / f"root{k}"
        conv.append(timed(zjhvo("-q", "convert", str(rec), "-o", str(out)), wd))
        view.append(timed(zjhvo("view", str(out), "recording", "--save", str(wd / "v.rrd")), wd))
        shutil.rmtree(out)
    c, v = statistics.median(conv), statistics.median(view)
    print(
        f"view --save vs convert of the demo recording (medians of {a.rounds}, interleaved): "
        f"{v:.2f} s vs {c:.2f} s = {v / c:.2f}x (goal <= 1.0x); "
        f"view {', '.join(f'{x:.2f}' for x in view)}; convert {', '.join(f'{x:.2f}' for x in conv)}"
    )

    if a.skip_examples:
        return
    data = wd / "demo" / "data"
    train = timed(
        [sys.executable, str(HERE / "examples/train_minimal.py"), "--root", str(data)], wd
    )
    print(f"examples/train_minimal.py on the demo root: {train:.1f} s")
    ev = timed(
        [
            sys.executable,
            str(HERE / "examples/evaluate_model.py"),
            "--root",
            str(data),
            "--out",
            str(wd / "preds"),
        ],
        wd,
    )
    print(f"examples/evaluate_model.py on the demo root: {ev:.1f} s")


if __name__ == "__main__":
    main()
