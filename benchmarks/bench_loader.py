"""Training-loader throughput: ``DataLoader(PairDataset, num_workers=2, batch_size=16)``

- vs the decode limit: the same number of JPEG decodes on the same decode path (libjpeg scaled
  decode + area resize), from bytes already in memory, in two processes, nothing else;
- vs a reference-style loader: per item a nearest-pose scan over a pandas table, one
  ``cv2.imread`` per file, full-size decode then resize (same DataLoader settings).

Data: a synthetic recording at 1152x720 (the ZJH-VO size), converted; target 224x384.

    python benchmarks/bench_loader.py [--seconds 40] [--batches 30]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from zjhvo import PairDataset, Root, collate
from zjhvo.datasets.decode import decode_resized

SIZE = (224, 384)


def vmhwm_mib() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


def collate_with_mem(items):
    b = collate(items)
    b["worker_hwm_mib"] = vmhwm_mib()
    return b


class ReferenceLoader(Dataset):
    """What loaders look like today: pandas scan per item, files on disk, full decode, resize."""

    def __init__(
        self, files: list[str], frame_t: np.ndarray, poses, pairs: list[tuple[int, int]]
    ) -> None:
        self.files, self.frame_t, self.poses, self.pairs = files, frame_t, poses, pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def _pose(self, t: int):
        k = (self.poses["t_ns"] - t).abs().idxmin()  # nearest pose, scanning the table
        return self.poses.loc[k, ["x", "y", "z", "qx", "qy", "qz", "qw"]].to_numpy(dtype=float)

    def __getitem__(self, idx: int):
        i, j = self.pairs[idx]
        out = []
        for f in (i, j):
            img = cv2.imread(self.files[f], cv2.IMREAD_COLOR)
            img = cv2.resize(img, (SIZE[1], SIZE[0]), interpolation=cv2.INTER_AREA)
            out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB).transpose(2, 0, 1))
        pi, pj = self._pose(self.frame_t[i]), self._pose(self.frame_t[j])
        return {
            "images": torch.from_numpy(np.stack(out)),
            "pose": torch.tensor(np.stack([pi, pj])),
            "worker_hwm_mib": vmhwm_mib(),
        }


class DecodeOnly(Dataset):
    """The same two decodes per sample from bytes in memory, through the same DataLoader: the
    ceiling the DataLoader machinery itself leaves (worker IPC, collate, shared memory)."""

    def __init__(self, blobs: list[bytes], n: int) -> None:
        self.blobs, self.n = blobs, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        from zjhvo.datasets.decode import decode_chw_into

        out = np.empty((2, 1, 3, *SIZE), np.uint8)
        decode_chw_into(out[0, 0], self.blobs[i % len(self.blobs)], (1152, 720), SIZE)
        decode_chw_into(out[1, 0], self.blobs[(i + 7) % len(self.blobs)], (1152, 720), SIZE)
        return {"images": torch.from_numpy(out), "worker_hwm_mib": vmhwm_mib()}


def _decode_worker(blobs: list[bytes], n: int, q) -> None:
    t = time.perf_counter()
    for k in range(n):
        decode_resized(blobs[k % len(blobs)], (1152, 720), SIZE)
    q.put(time.perf_counter() - t)


def decode_limit(blobs: list[bytes], n_decodes: int) -> float:
    """Decodes per second of two processes doing nothing else."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    half = n_decodes // 2
    ps = [ctx.Process(target=_decode_worker, args=(blobs, half, q)) for _ in range(2)]
    t = time.perf_counter()
    for p in ps:
        p.start()
    for p in ps:
        p.join()
    return 2 * half / (time.perf_counter() - t)


def image_read_us(seq, cam: str, reps: int = 5) -> tuple[float, float]:
    """Microseconds per ``Sequence.encoded`` call and per bare ``os.pread`` of the same bytes
    (file offsets taken from h5py's chunk positions), over every frame, warm page cache."""
    import os

    import h5py

    n = len(seq)
    for k in range(n):
        seq.encoded(cam, k)
    t = time.perf_counter()
    for _ in range(reps):
        for k in range(n):
            seq.encoded(cam, k)
    ours = (time.perf_counter() - t) / (reps * n) * 1e6
    path = seq.dir / "images.h5"
    with h5py.File(path, "r") as f:
        ds, off = f[cam]["bytes"], f[cam]["offsets"][:]
        C = ds.chunks[0]
        pos = [ds.id.get_chunk_info_by_coord((int(off[k]) // C * C,)).byte_offset for k in range(n)]
    where = [(int(pos[k]) + int(off[k]) % C, int(off[k + 1] - off[k])) for k in range(n)]
    fd = os.open(path, os.O_RDONLY)
    t = time.perf_counter()
    for _ in range(reps):
        for o, size in where:
            os.pread(fd, size, o)
    bare = (time.perf_counter() - t) / (reps * n) * 1e6
    os.close(fd)
    return ours, bare


def run_loader(ds, batches: int, collate_fn) -> tuple[float, float]:
    loader = DataLoader(
        ds,
        batch_size=16,
        shuffle=True,
        num_workers=2,
        collate_fn=collate_fn,
        drop_last=True,
        generator=torch.Generator().manual_seed(0),
        persistent_workers=True,
        prefetch_factor=4,
    )

    def forever():
        while True:
            yield from loader

    it = forever()
    next(it)  # workers started and warm
    t = time.perf_counter()
    hwm, n = 0.0, 0
    for _ in range(batches):
        b = next(it)
        n += len(b["images"])
        hwm = max(hwm, float(torch.as_tensor(b["worker_hwm_mib"]).max()))
    return n / (time.perf_counter() - t), hwm


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--batches", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3, help="alternating limit/loader rounds")
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-loader-v2")
    ap.add_argument(
        "--sharing",
        default="file_descriptor",
        choices=["file_descriptor", "file_system"],
        help="torch.multiprocessing sharing strategy for the DataLoader batches",
    )
    a = ap.parse_args()
    torch.multiprocessing.set_sharing_strategy(a.sharing)
    wd = Path(a.workdir)
    root = wd / "data"
    if not (root / "zjhvo.json").exists():
        from zjhvo.conversion.convert import ConvertOptions, convert
        from zjhvo.pairs import build_pairs
        from zjhvo.synth import RigOptions, synthesize

        shutil.rmtree(wd, ignore_errors=True)
        wd.mkdir(parents=True)
        synthesize(
            wd / "rec.mcap",
            "mcap-ros2",
            RigOptions(
                duration_s=a.seconds, width=1152, height=720, jpeg_quality=95, keep_images=False
            ),
        )
        convert([wd / "rec.mcap"], root, ConvertOptions(progress=False))
        build_pairs(root, progress=False, plots=False)
    seq = Root(root)["rec"]
    cam = "cam_front_left"
    # the same JPEGs as files, for the reference loader
    files_dir = wd / "files"
    if not files_dir.exists():
        files_dir.mkdir()
        for k in range(len(seq)):
            (files_dir / f"{k:06d}.jpg").write_bytes(seq.jpeg(cam, k))
    files = [str(files_dir / f"{k:06d}.jpg") for k in range(len(seq))]
    import pandas as pd

    poses = pd.DataFrame({c: seq.poses[c] for c in ("t_ns", "x", "y", "z", "qx", "qy", "qz", "qw")})
    ds = PairDataset(root, split=None, cameras=(cam,), size=SIZE)
    pairs = [ds.partner(k)[1:3] for k in range(len(ds))]
    ref = ReferenceLoader(files, np.asarray(seq.t_ns), poses, pairs)
    n = a.batches * 16
    blobs = [seq.jpeg(cam, k) for k in range(0, len(seq), max(1, len(seq) // 64))]
    read_us, bare_us = image_read_us(seq, cam)
    size_kb = np.mean([len(b) for b in blobs]) / 1024
    print(
        f"image read (public HDF5 calls + pread, warm cache): {read_us:.1f} us per {size_kb:.0f} "
        f"KiB image (goal <= 25 us); a bare os.pread of the same bytes: {bare_us:.1f} us"
    )
    # this machine's speed drifts within minutes: the limit and our loader are measured in
    # alternation, a ratio per round, and the median reported
    rounds = []
    for _ in range(a.rounds):
        lim = decode_limit(blobs, 2 * n) / 2  # two decodes per sample
        got, ours_hwm = run_loader(ds, a.batches, collate_with_mem)
        rounds.append((got / lim, got, lim))
    ratio, ours, limit = sorted(rounds)[len(rounds) // 2]
    theirs, ref_hwm = run_loader(ref, a.batches, None)
    ceiling, _ = run_loader(DecodeOnly(blobs, len(ds)), a.batches, collate_with_mem)
    print(
        f"data: {len(seq)} frames at 1152x720, {len(ds)} anchors; target {SIZE[0]}x{SIZE[1]}, batch 16, 2 workers, "
        f"sharing strategy {a.sharing}"
    )
    print(f"decode limit (2 processes, same decode path): {limit:.0f} samples/s")
    print(
        f"PairDataset loader:  {ours:.0f} samples/s = {ratio:.2f} of the decode limit (goal >= 0.8; "
        f"median of {len(rounds)} alternating rounds: {', '.join(f'{r[0]:.2f}' for r in rounds)}); "
        f"peak RSS per worker {ours_hwm:.0f} MiB"
    )
    print(
        f"decode-only dataset through the same DataLoader: {ceiling:.0f} samples/s = {ceiling / limit:.2f} of the "
        f"decode limit (the DataLoader's own ceiling); PairDataset reaches {ours / ceiling:.2f} of it"
    )
    print(f"reference loader:    {theirs:.0f} samples/s; peak RSS per worker {ref_hwm:.0f} MiB")
    print(f"PairDataset / reference: {ours / theirs:.1f}x (goal >= 3x)")


if __name__ == "__main__":
    main()
