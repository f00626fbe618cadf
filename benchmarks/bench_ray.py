"""``convert --ray`` on a real local cluster: four recordings on two single-CPU nodes against
one single-CPU node (goal: >= 1.6x faster), and ``--ray`` on one node against ``--jobs 1``
without Ray (goal: <= 1.2x slower), all in one run, on the same recordings.

The recordings are another rig's raw 640x400 RGB images, which conversion encodes (so each task
is CPU-bound, as NCLT's and Oxford's undistortion and re-encoding are). Each node is pinned to
one core (``taskset``; OpenCV's encoder would otherwise use every core of this one machine and
hide the second node), and ``--jobs 1`` runs on one core too. The cluster is
``tests/raycluster.RayCluster``: nodes inside a network namespace that holds only 127.0.0.1,
with a HOME, an auth mode and a token of their own (so it comes up where an earlier Ray left
``~/.ray/auth_token``, and never reads it); every command runs there too. Needs the ``ray``
extra and a machine of two cores or more.

    python benchmarks/bench_ray.py [--seconds 180] [--workdir /tmp/zjhvo-bench-ray]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from raycluster import RayCluster, can_run  # noqa: E402

SAME = r"""
import sys, h5py, numpy as np, pyarrow.parquet as pq
from pathlib import Path
a, b = Path(sys.argv[1]), Path(sys.argv[2])
names = sorted(p.name for p in a.iterdir() if p.is_dir())
same = names == sorted(p.name for p in b.iterdir() if p.is_dir())
for n in names:
    for t in ("frames.parquet", "poses.parquet"):
        same = same and pq.read_table(a / n / t).equals(pq.read_table(b / n / t))
    with h5py.File(a / n / "images.h5") as x, h5py.File(b / n / "images.h5") as y:
        same = same and all(np.array_equal(x[c]["bytes"][:], y[c]["bytes"][:]) for c in x)
print(same)
"""


def make(wd: Path, seconds: float) -> tuple[list[Path], Path]:
    from zjhvo.inspection import inspect, write_profile
    from zjhvo.synth.other_rig import OtherCamera, OtherRig, synthesize_other_rig

    cam = OtherCamera("rear", "/rear_cam/image", "/rear_cam/camera_info", "rgb8", 640, 400)
    recs = []
    for k in range(4):
        path = wd / f"rec{k}.bag"
        if not path.exists():
            synthesize_other_rig(path, "ros1", OtherRig(cameras=(cam,), duration_s=seconds, seed=k))
        recs.append(path)
    (rep,) = inspect([recs[0]])
    return recs, write_profile(rep, wd / "profile.yaml")


def timed(c: RayCluster, args: list[str]) -> float:
    t = time.perf_counter()
    run = c.run(args, timeout_s=3600)
    if run.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed: {run.stderr[-3000:]}")
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=180.0, help="of each recording")
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-ray")
    a = ap.parse_args()
    why = can_run()
    if why:
        raise SystemExit(f"cannot run a cluster here: {why}")
    wd = Path(a.workdir)
    wd.mkdir(parents=True, exist_ok=True)
    recs, prof = make(wd, a.seconds)
    for p in wd.glob("out_*"):
        shutil.rmtree(p)

    def convert(out: str, *more: str) -> list[str]:
        return [sys.executable, "-m", "zjhvo", "-q", "convert", *map(str, recs)] + [
            "-o",
            str(wd / out),
            "--profile",
            str(prof),
            "--no-progress",
            *more,
        ]

    with RayCluster(workers=0, cpus=1, pin=True) as c:
        jobs1 = timed(c, ["taskset", "-c", "0", *convert("out_jobs1")])  # one core, as a node
        one = timed(c, convert("out_ray1", "--ray", c.address))
        c.add_worker()
        two = timed(c, convert("out_ray2", "--ray", c.address))
        same = [
            c.python(SAME, str(wd / "out_jobs1"), str(wd / o)).stdout.strip()
            for o in ("out_ray1", "out_ray2")
        ]
    res = {
        "recordings": len(recs),
        "seconds_each": a.seconds,
        "jobs1_s": jobs1,
        "ray_one_node_s": one,
        "ray_two_nodes_s": two,
        "speedup_two_nodes": one / two,
        "overhead_one_node": one / jobs1,
        "roots_equal": same,
    }
    print(
        f"--jobs 1: {jobs1:.1f} s; --ray on one node: {one:.1f} s "
        f"(overhead {one / jobs1:.2f}x, goal <= 1.2x); on two nodes: {two:.1f} s "
        f"(speed-up {one / two:.2f}x, goal >= 1.6x); roots equal to --jobs 1: {same}"
    )
    (wd / "result.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
