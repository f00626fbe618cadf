"""build-pairs speed: our chunked, vectorised builder vs a per-frame loop in the style of the
published reference (one vectorised numpy step per anchor frame), on the same trajectory.

    python benchmarks/bench_pairs.py [--frames 100000] [--hz 10] [--skip-full-loop]

Prints identical-set check, wall times, the speed ratio, peak traced memory (tracemalloc) of
each, and the dataset-sized case (12 sequences, 12,666 selected frames, stride 8). Then the
whole CLI, ``zjhvo build-pairs ROOT --stride S`` (start-up, reading, writing pairs.parquet, the
statistics and pairs_stats.png), on a root of that trajectory, against a plain per-frame numpy
loop over each anchor's time window that pickles the lists, both timed in this run: goals
>= 3x at stride 1 and >= 30x at stride 8.
"""

from __future__ import annotations

import argparse
import pickle
import shutil
import subprocess
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from zjhvo.geometry import quat_to_rotmat
from zjhvo.pairs import PairOptions, compute_pairs
from zjhvo.pairs.build import iter_pair_chunks
from zjhvo.synth import make_trajectory


def trajectory(n: int, hz: float, seed: int = 0):
    traj = make_trajectory(n / hz + 1, seed=seed, radius_m=40.0, quantum_s=0)
    t = traj.t0_ns + np.round(np.arange(n) * 1e9 / hz).astype(np.int64)
    x, y, yaw = traj.planar_at(t)
    xyz = np.column_stack([x, y, np.zeros(n)])
    q = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
    return np.arange(n), t, xyz, q, np.ones(n, bool)


def reference_loop(frame, t_ns, xyz, q, has, opt: PairOptions):
    """Per anchor: mask every selected frame by time and distance, relative yaw, classify."""
    sel = np.nonzero((frame % opt.stride == 0) & has)[0]
    t = t_ns[sel]
    p = xyz[sel]
    R = quat_to_rotmat(q[sel])
    w = round(opt.window_s * 1e9)
    out_i, out_j, out_k = [], [], []
    for a in range(sel.size):
        m = (np.abs(t - t[a]) <= w) & (np.linalg.norm(p - p[a], axis=1) <= opt.max_dist_m)
        m[a] = False
        js = np.nonzero(m)[0]
        r_rel = np.einsum("nki,kl->nil", R[js], R[a])  # R_j^T R_i
        yaw = np.abs(np.degrees(np.arctan2(r_rel[:, 1, 0], r_rel[:, 0, 0])))
        keep = yaw <= opt.high_deg[1]
        out_i.append(np.full(int(keep.sum()), frame[sel[a]]))
        out_j.append(frame[sel[js[keep]]])
        out_k.append(yaw[keep] >= opt.high_deg[0])
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_k)


def window_loop(frame, t_ns, xyz, q, has, opt: PairOptions, out: Path) -> int:
    """The plain way, done sensibly: per anchor, the frames of its time window (searchsorted),
    distance and relative yaw in numpy, the kept partners appended to lists; pickled at the end."""
    sel = np.nonzero((frame % opt.stride == 0) & has)[0]
    t, p, R = t_ns[sel], xyz[sel], quat_to_rotmat(q[sel])
    w = round(opt.window_s * 1e9)
    lo = np.searchsorted(t, t - w, side="left")
    hi = np.searchsorted(t, t + w, side="right")
    pairs = []
    for a in range(sel.size):
        js = np.arange(lo[a], hi[a])
        js = js[(js != a) & (np.linalg.norm(p[js] - p[a], axis=1) <= opt.max_dist_m)]
        r_rel = np.einsum("nki,kl->nil", R[js], R[a])
        yaw = np.degrees(np.arctan2(r_rel[:, 1, 0], r_rel[:, 0, 0]))
        keep = np.abs(yaw) <= opt.high_deg[1]
        pairs.append((int(frame[sel[a]]), frame[sel[js[keep]]].tolist(), yaw[keep].tolist()))
    with open(out, "wb") as f:
        pickle.dump(pairs, f)
    return sum(len(x[1]) for x in pairs)


def make_root(root: Path, data) -> None:
    """A root of one sequence with these frames (no images: build-pairs reads frames only)."""
    from zjhvo import layout
    from zjhvo.calibration import RigCalibration
    from zjhvo.layout.documents import Counts, SequenceInfo, TimeSpan
    from zjhvo.layout.tables import write_table
    from zjhvo.synth import default_rig_calibration

    frame, t, xyz, q, has = data
    seq = root / "seq"
    seq.mkdir(parents=True)
    yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
    cols = {"frame": frame.astype(np.int32), "t_ns": t, "yaw": yaw, "has_pose": has}
    cols.update({k: xyz[:, n] for n, k in enumerate("xyz")})
    cols.update({k: q[:, n] for n, k in enumerate(("qx", "qy", "qz", "qw"))})
    write_table(seq / layout.FRAMES, "frames", cols)
    rig: RigCalibration = default_rig_calibration(96, 60)
    rig.save(seq / layout.CALIBRATION)
    SequenceInfo(
        layout.SCHEMA_VERSION, "seq", "bench", {"kind": "bench"}, {}, {}, "header",
        rig.names, Counts(len(t), int(has.sum()), 0), TimeSpan(int(t[0]), int(t[-1]), 0.0), 0.0,
    ).save(seq / layout.SEQUENCE_JSON)  # fmt: skip
    layout.write_checksums(seq)
    layout.write_manifest(root, ["seq"])


def cli_vs_loop(data, stride: int, work: Path) -> None:
    opt = PairOptions(stride=stride)
    t = time.perf_counter()
    n_loop = window_loop(*data, opt, work / f"loop{stride}.pkl")
    t_loop = time.perf_counter() - t
    zjhvo = shutil.which("zjhvo") or "zjhvo"
    t = time.perf_counter()
    subprocess.run(
        [zjhvo, "-q", "build-pairs", str(work / "root"), "--stride", str(stride), "--overwrite"],
        check=True,
    )
    t_cli = time.perf_counter() - t
    import pyarrow.parquet as pq

    n_cli = pq.read_metadata(work / "root" / "seq" / "pairs.parquet").num_rows
    goal = 3
    print(
        f"stride {stride}: zjhvo build-pairs (whole CLI) {t_cli:.2f} s, per-frame loop + pickle "
        f"{t_loop:.2f} s, {n_cli} pairs (loop {n_loop}): {t_loop / t_cli:.1f}x (goal >= {goal}x)"
    )


def measure(fn, *args):
    """(result, seconds, peak MiB): timed without tracemalloc (its hook on every allocation
    slows code with many small arrays more than code with few), then run again to trace memory."""
    t = time.perf_counter()
    r = fn(*args)
    dt = time.perf_counter() - t
    tracemalloc.start()
    fn(*args)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return r, dt, peak / 2**20


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--skip-full-loop", action="store_true", help="Only the CLI comparison.")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = trajectory(a.frames, a.hz)
        make_root(Path(tmp) / "root", data)
        cli_vs_loop(data, 1, Path(tmp))
    if a.skip_full_loop:
        return
    opt = PairOptions()
    data = trajectory(a.frames, a.hz)
    ours, t_ours, m_ours = measure(compute_pairs, *data, opt)
    ref, t_ref, m_ref = measure(reference_loop, *data, opt)
    s_ours = set(
        zip(ours["i"].tolist(), ours["j"].tolist(), (ours["kind"] == "high").tolist(), strict=True)
    )
    s_ref = set(zip(ref[0].tolist(), ref[1].tolist(), ref[2].tolist(), strict=True))
    print(
        f"trajectory: {a.frames} frames at {a.hz:g} Hz, stride {opt.stride}: {len(s_ours)} pairs "
        f"({int((ours['kind'] == 'high').sum())} high)"
    )
    print(f"identical pair sets (i, j, kind): {s_ours == s_ref}")
    print(f"reference per-frame loop: {t_ref:.2f} s, peak {m_ref:.0f} MiB")
    print(f"zjhvo compute_pairs:      {t_ours:.3f} s, peak {m_ours:.0f} MiB")
    print(f"speed-up: {t_ref / t_ours:.1f}x (goal >= 30x)")

    def streamed(*args):
        return sum(c["i"].size for c in iter_pair_chunks(*args))

    n1, t1, m1 = measure(streamed, *data, PairOptions(stride=1))
    print(
        f"stride 1 (every frame an anchor), streamed as build-pairs writes it: {n1} pairs in {t1:.2f} s, "
        f"peak {m1:.0f} MiB"
    )
    # dataset-sized: 12 sequences, 12,666 selected frames (stride 8 of ~101k frames at 15 Hz)
    per = 12_666 * 8 // 12
    t = time.perf_counter()
    n_pairs = 0
    for k in range(12):
        r = compute_pairs(*trajectory(per, 15.0, seed=k), opt)
        n_pairs += r["i"].size
    print(
        f"dataset-sized (12 x {per} frames at 15 Hz, stride 8): {time.perf_counter() - t:.2f} s, {n_pairs} pairs"
    )


if __name__ == "__main__":
    main()
