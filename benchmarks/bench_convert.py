"""Conversion speed and memory: ``zjhvo convert`` vs the bare job on the same recording; and
how long ``zjhvo inspect`` takes on it (it should read only the index and a few chunks).

The bare job iterates the same messages with ``rosbags`` and appends their bytes to one HDF5
file (batched vlen appends, like ours). Both run in their own process, so peak RSS is each one's
own (``os.wait4``). Recordings are synthetic ROS1 bags at 1152x720 (the ZJH-VO image size).

    python benchmarks/bench_convert.py --gb 1.0 [--small-gb 0.25] [--workdir /tmp/zjhvo-bench]
"""

from __future__ import annotations

import argparse
import json
import shutil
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
from zjhvo.conversion.convert import convert, ConvertOptions
res = convert([sys.argv[1]], sys.argv[2], ConvertOptions(progress=False))
assert res[0].status == "converted", res[0].error
print(res[0].frames)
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


def run_child(code: str, *args: str) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MiB, stdout) of ``python -c code args`` in its own process.

    Peak RSS is the child's own VmHWM after exec (rusage would include the parent's pages
    shared before exec)."""
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True, check=True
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gb", type=float, default=1.0)
    ap.add_argument("--small-gb", type=float, default=0.25)
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-convert")
    ap.add_argument("--keep", action="store_true")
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
            "frames": int(out.strip() or 0),
            "inspect_s": insp_s,
            "inspect_rss_mib": insp_rss,
        }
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
