"""Conversion speed and memory: ``zjhvo convert`` vs the bare job on the same recording; and
how long ``zjhvo inspect`` takes on it (it should read only the index and a few chunks).

The bare job iterates the same messages with ``rosbags`` and appends their bytes to one HDF5
file (batched vlen appends, like ours). Both run in their own process, so peak RSS is each one's
own (``os.wait4``). Recordings are synthetic ROS1 bags at 1152x720 (the ZJH-VO image size).

    python benchmarks/bench_convert.py --gb 1.0 [--small-gb 0.25] [--workdir /tmp/zjhvo-bench]
    python benchmarks/bench_convert.py --gb 0.5 --against a03c426 [--repeat 3]

``--against REV`` also converts each recording with the zjhvo of commit ``REV`` (its package,
schema and profiles taken with ``git archive``), alternating with this checkout's ``--repeat``
times, and reports the ratio of the medians (this checkout / REV) and whether the two roots'
tables and images are equal.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

BARE = r"""
import sys, h5py, numpy as np
from pathlib import Path
from rosbags.rosbag1 import Reader
src, dst = sys.argv[1], sys.argv[2]
with Reader(Path(src)) as r, h5py.File(dst, "w") as h:
    ds = h.create_dataset("raw", shape=(0,), maxshape=(None,), dtype=h5py.vlen_dtype(np.uint8), chunks=(64,))
    buf, n = [], 0
    def flush():
        global n
        ds.resize((n + len(buf),))
        arr = np.empty(len(buf), dtype=object)
        for i, b in enumerate(buf):
            arr[i] = np.frombuffer(b, np.uint8)
        ds[n:n + len(buf)] = arr
        n += len(buf)
        buf.clear()
    for conn, t, data in r.messages():
        buf.append(data)
        if len(buf) == 256:
            flush()
    if buf:
        flush()
print("VmHWM", [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
"""

OURS = r"""
import sys
import zjhvo
from zjhvo.conversion.convert import convert, ConvertOptions
res = convert([sys.argv[1]], sys.argv[2], ConvertOptions(progress=False))
assert res[0].status == "converted", res[0].error
print(res[0].frames)
print("PACKAGE", zjhvo.__file__)
print("VmHWM", [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
"""


INSPECT = r"""
import sys, time
from zjhvo.inspection import inspect
t = time.perf_counter()
(r,) = inspect([sys.argv[1]])
print(f"{time.perf_counter() - t:.4f}", len(r.topics), r.profile.localisation.topic)
print("VmHWM", [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
"""


def run_child(code: str, *args: str, path: Path | None = None) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MiB, stdout) of ``python -c code args`` in its own process.

    Peak RSS is the child's own VmHWM after exec (rusage would include the parent's pages
    shared before exec)."""
    env = None if path is None else {**os.environ, "PYTHONPATH": str(path)}
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", code, *args],
        stdout=subprocess.PIPE,
        text=True,
        check=True,
        env=env,
        cwd=path,  # not this checkout's folder, which `python -c` would put first on the path
    )
    wall = time.perf_counter() - t
    lines = p.stdout.strip().splitlines()
    hwm = next(int(x.split()[1]) for x in lines if x.startswith("VmHWM"))
    out = "\n".join(x for x in lines if not x.startswith("VmHWM"))
    return wall, hwm / 1024.0, out


def make(path: Path, gb: float) -> tuple[float, int]:
    from zjhvo.synth import RigOptions, synthesize

    # ~0.54 MB per four-camera frame at quality 95; 15 Hz
    seconds = gb * 1e9 / (4 * 135_000) / 15.0
    if not path.exists():
        synthesize(
            path,
            "ros1",
            RigOptions(
                duration_s=seconds,
                width=1152,
                height=720,
                jpeg_quality=95,
                keep_images=False,
                radius_m=20,
            ),
        )
    return seconds, path.stat().st_size


def checkout_of(rev: str, dest: Path) -> Path:
    """The package, schema and profiles of commit ``rev``, unpacked into ``dest``."""
    repo = Path(__file__).resolve().parent.parent
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    tar = subprocess.run(
        ["git", "-C", str(repo), "archive", rev, "zjhvo", "schema", "converters"],
        stdout=subprocess.PIPE,
        check=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
    return dest


SAME = r"""
import sys, h5py, numpy as np, pyarrow.parquet as pq
from pathlib import Path
a, b = Path(sys.argv[1]), Path(sys.argv[2])
(sa,), (sb,) = [[p for p in r.iterdir() if p.is_dir()] for r in (a, b)]
same = all(pq.read_table(sa / t).equals(pq.read_table(sb / t)) for t in ("frames.parquet", "poses.parquet"))
with h5py.File(sa / "images.h5") as x, h5py.File(sb / "images.h5") as y:
    same = same and all(np.array_equal(x[c]["bytes"][:], y[c]["bytes"][:]) for c in x)
print(same)
print("VmHWM", [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
"""


def against(rev: str, bag: Path, wd: Path, label: str, repeat: int) -> dict:
    """This checkout's convert and commit ``rev``'s on one recording, alternating."""
    old = checkout_of(rev, wd / f"rev_{rev}")
    times: dict[str, list[float]] = {"head": [], rev: []}
    for _ in range(repeat):
        for who, path in (("head", None), (rev, old)):
            out = wd / f"out_{label}_{who}"
            shutil.rmtree(out, ignore_errors=True)
            s, _, printed = run_child(OURS, str(bag), str(out), path=path)
            pkg = next(x.split(None, 1)[1] for x in printed.splitlines() if x.startswith("PACKAGE"))
            if path is not None and not pkg.startswith(str(path)):
                raise SystemExit(f"{rev}'s run imported {pkg}, not the checkout in {path}")
            times[who].append(s)
    _, _, same = run_child(SAME, str(wd / f"out_{label}_head"), str(wd / f"out_{label}_{rev}"))
    head, prev = statistics.median(times["head"]), statistics.median(times[rev])
    print(
        f"[{label}] convert at HEAD {head:.1f} s, at {rev} {prev:.1f} s (medians of {repeat}): "
        f"ratio {head / prev:.3f}; roots equal: {same.strip()}",
        flush=True,
    )
    return {
        "head_s": times["head"],
        "rev_s": times[rev],
        "ratio": head / prev,
        "equal": same.strip() == "True",
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gb", type=float, default=1.0)
    ap.add_argument("--small-gb", type=float, default=0.25)
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-convert")
    ap.add_argument("--keep", action="store_true")
    ap.add_argument("--against", default=None, help="also time the zjhvo of this commit")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    wd = Path(a.workdir)
    wd.mkdir(parents=True, exist_ok=True)
    rows = {}
    for label, gb in (("small", a.small_gb), ("large", a.gb)):
        bag = wd / f"rec_{gb:g}gb.bag"
        t = time.perf_counter()
        seconds, size = make(bag, gb)
        print(
            f"[{label}] recording {bag.name}: {size / 1e9:.2f} GB, {seconds:.0f} s of data "
            f"(made in {time.perf_counter() - t:.0f} s)",
            flush=True,
        )
        for d in (wd / "bare.h5", wd / f"out_{label}"):
            shutil.rmtree(d, ignore_errors=True) if d.is_dir() else d.unlink(missing_ok=True)
        subprocess.run(
            ["cat", str(bag)], stdout=subprocess.DEVNULL, check=True
        )  # same warm cache for both
        bare_s, bare_rss, _ = run_child(BARE, str(bag), str(wd / "bare.h5"))
        ours_s, ours_rss, out = run_child(OURS, str(bag), str(wd / f"out_{label}"))
        _, insp_rss, insp = run_child(INSPECT, str(bag))
        insp_s = float(insp.split()[0])
        rows[label] = {
            "gb": size / 1e9,
            "data_s": seconds,
            "bare_s": bare_s,
            "ours_s": ours_s,
            "ratio": ours_s / bare_s,
            "x_realtime": seconds / ours_s,
            "bare_rss_mib": bare_rss,
            "ours_rss_mib": ours_rss,
            "frames": int(out.strip().splitlines()[0] or 0),
            "inspect_s": insp_s,
            "inspect_rss_mib": insp_rss,
        }
        if a.against:
            rows[label]["against"] = against(a.against, bag, wd, label, a.repeat)
        r = rows[label]
        print(
            f"[{label}] bare rosbags->HDF5: {bare_s:.1f} s, peak RSS {bare_rss:.0f} MiB", flush=True
        )
        print(
            f"[{label}] zjhvo convert:      {ours_s:.1f} s, peak RSS {ours_rss:.0f} MiB, {r['frames']} frames",
            flush=True,
        )
        print(
            f"[{label}] ratio ours/bare = {r['ratio']:.2f}x (goal <= 2.5x); throughput {r['x_realtime']:.1f}x real time; "
            f"{r['gb'] / ours_s * 1000:.0f} MB/s",
            flush=True,
        )
        print(
            f"[{label}] zjhvo inspect:      {insp_s:.3f} s (inside the process, after imports), "
            f"peak RSS {insp_rss:.0f} MiB (goal well under 1 s)",
            flush=True,
        )
    s, lg = rows["small"], rows["large"]
    print(
        f"peak RSS {s['ours_rss_mib']:.0f} MiB at {s['gb']:.2f} GB vs {lg['ours_rss_mib']:.0f} MiB at {lg['gb']:.2f} GB "
        f"(goal < 1024 MiB, independent of size)"
    )
    (wd / "result.json").write_text(json.dumps(rows, indent=2))
    if not a.keep:
        for p in wd.glob("out_*"):
            shutil.rmtree(p, ignore_errors=True)
        (wd / "bare.h5").unlink(missing_ok=True)


if __name__ == "__main__":
    main()
