"""How fast each command answers: ``--help``, a typo (usage, path, sequence, camera, option
errors), and ``info`` / ``validate`` of a small root, each in a fresh interpreter, with what it
imported (``python -X importtime``).

Goals (issue 21): help <= 0.5 s, every error <= 1 s before torch, rerun, matplotlib, OpenCV or
h5py load, info and validate of a small root <= 1.5 s. Seconds depend on the machine, so each
is also given as a ratio to a bare interpreter that imports click (the floor of any click CLI),
measured in the same run.

    python benchmarks/bench_startup.py [--rounds 5] [--workdir /tmp/zjhvo-bench-startup]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("torch", "rerun", "matplotlib", "cv2", "h5py", "kornia")
CLI = "import sys; from zjhvo.cli import main; sys.argv[0] = 'zjhvo'; main()"


def _run(args: list[str], code: str = CLI) -> tuple[float, str]:
    t = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code, *args],
        capture_output=True,
        text=True,
    )
    return time.perf_counter() - t, r.stderr


def _heavy(importtime: str) -> list[str]:
    found = set()
    for line in importtime.splitlines():
        if line.startswith("import time:"):
            name = line.rsplit("|", 1)[-1].strip()
            if name.split(".")[0] in HEAVY:
                found.add(name.split(".")[0])
    return sorted(found)


def _root(wd: Path) -> Path:
    root = wd / "data"
    if (root / "zjhvo.json").exists():
        return root
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.pairs import build_pairs
    from zjhvo.synth import RigOptions, synthesize

    wd.mkdir(parents=True, exist_ok=True)
    synthesize(wd / "rec.mcap", "mcap-ros2", RigOptions(duration_s=8.0, width=96, height=60))
    convert([wd / "rec.mcap"], root, ConvertOptions(progress=False))
    build_pairs(root, progress=False, plots=False)
    return root


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-startup")
    a = ap.parse_args()
    wd = Path(a.workdir)
    r = str(_root(wd))
    cases = [
        ("zjhvo --help", ["--help"], 0.5),
        ("zjhvo eval --help", ["eval", "--help"], 0.5),
        ("convert: no such source", ["convert", str(wd / "none.bag"), "-o", str(wd / "o")], 1.0),
        ("info: not a root", ["info", str(wd / "none")], 1.0),
        ("view: no such sequence", ["view", r, "nosuch", "--save", str(wd / "x.rrd")], 1.0),
        ("render-flow: no such camera", ["render-flow", r, "--camera", "x", "-o", "f.h5"], 1.0),
        ("eval: no such prediction", ["eval", "rec", str(wd / "none.txt"), "--root", r], 1.0),
        ("info ROOT", ["info", r], 1.5),
        ("validate ROOT", ["validate", r], 1.5),
    ]
    floor = statistics.median(_run([], "import click")[0] for _ in range(a.rounds))
    print(f"floor (python -c 'import click'): {floor:.3f} s")
    print(f"{'case':32s} {'median s':>9s} {'x floor':>8s} {'goal s':>7s}  ok   heavy imports")
    for name, args, goal in cases:
        times, heavy = [], []
        for _ in range(a.rounds):
            secs, imports = _run(args)
            times.append(secs)
            heavy = _heavy(imports)
        med = statistics.median(times)
        ok = "yes" if med <= goal else "NO"
        print(
            f"{name:32s} {med:9.3f} {med / floor:8.1f} {goal:7.1f}  {ok:4s} {', '.join(heavy) or '-'}"
        )


if __name__ == "__main__":
    main()
