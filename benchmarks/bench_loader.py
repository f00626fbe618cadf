"""Training-loader throughput: ``DataLoader(PairDataset, num_workers=2, batch_size=16)``

- vs the decode limit: the same number of JPEG decodes on the same decode path (libjpeg scaled
  decode + area resize), from bytes already in memory, in two processes, nothing else;
- vs a reference-style loader: per item a nearest-pose scan over a pandas table, one
  ``cv2.imread`` per file, full-size decode then resize (same DataLoader settings).

Data: a synthetic recording at 1152x720 (the ZJH-VO size), converted; target 224x384. With
``--codec png`` (or ``both``, the default) the same frames are also written as a KITTI-format
tree of PNG files, converted with the ``kitti`` source (PNG kept as is: how KITTI, NCLT's raw and
Oxford's images are stored by default), and measured the same way against the PNG decode limit.

    python benchmarks/bench_loader.py [--seconds 40] [--batches 30] [--codec both|jpeg|png]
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
from _data import synthetic_root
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


def _decode_worker(blobs: list[bytes], n: int, q, codec: str) -> None:
    t = time.perf_counter()
    for k in range(n):
        decode_resized(blobs[k % len(blobs)], (1152, 720), SIZE, codec)
    q.put(time.perf_counter() - t)


def decode_limit(blobs: list[bytes], n_decodes: int, codec: str = "jpeg") -> float:
    """Decodes per second of two processes doing nothing else."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    half = n_decodes // 2
    ps = [ctx.Process(target=_decode_worker, args=(blobs, half, q, codec)) for _ in range(2)]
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


def png_root(seq, cam: str, wd: Path, frames: int) -> Path:
    """The first ``frames`` frames of ``seq`` as a KITTI odometry tree of PNG files, converted
    with the kitti source (the PNGs kept as they are); pairs built."""
    from zjhvo.calibration import RigCalibration
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.geometry import se3_inverse
    from zjhvo.pairs import build_pairs

    root = wd / "png_data"
    if (root / "zjhvo.json").exists():
        return root
    sdir = wd / "kitti" / "dataset" / "sequences" / "00"
    shutil.rmtree(wd / "kitti", ignore_errors=True)
    (sdir / "image_2").mkdir(parents=True)
    n = min(frames, len(seq))
    for k in range(n):
        cv2.imwrite(str(sdir / "image_2" / f"{k:06d}.png"), seq.image(cam, k)[..., ::-1])
    t = np.asarray(seq.t_ns[:n]) - int(seq.t_ns[0])
    (sdir / "times.txt").write_text("".join(f"{v / 1e9:.9f}\n" for v in t))
    c = RigCalibration.load(seq.dir / "calibration.yaml")[cam]
    tr = se3_inverse(c.T_ego_cam)  # ego -> camera: KITTI's Tr
    P = np.hstack([c.K, np.zeros((3, 1))])
    lines = [f"P{i}: " + " ".join(f"{v:.12e}" for v in P.ravel()) for i in range(4)]
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in tr[:3].ravel()))
    (sdir / "calib.txt").write_text("\n".join(lines) + "\n")
    T = seq.T_map_ego[:n]
    cams = tr @ se3_inverse(T[0]) @ T @ se3_inverse(tr)
    (wd / "kitti" / "dataset" / "poses").mkdir()
    (wd / "kitti" / "dataset" / "poses" / "00.txt").write_text(
        "".join(" ".join(f"{v:.12e}" for v in m[:3].ravel()) + "\n" for m in cams)
    )
    convert([wd / "kitti"], root, ConvertOptions(progress=False))
    build_pairs(root, progress=False, plots=False)
    return root


def measure(label: str, ds, blobs: list[bytes], codec: str, a) -> tuple[float, float]:
    """Our loader against the decode limit of ``codec`` in alternating rounds: (ratio, samples/s)."""
    n = a.batches * 16
    rounds = []
    for _ in range(a.rounds):
        lim = decode_limit(blobs, 2 * n, codec) / 2  # two decodes per sample
        got, ours_hwm = run_loader(ds, a.batches, collate_with_mem)
        rounds.append((got / lim, got, lim))
    ratio, ours, limit = sorted(rounds)[len(rounds) // 2]
    size_kb = np.mean([len(b) for b in blobs]) / 1024
    print(
        f"[{label}] {size_kb:.0f} KiB per image; decode limit (2 processes, same decode path): "
        f"{limit:.0f} samples/s; PairDataset loader: {ours:.0f} samples/s = {ratio:.2f} of it "
        f"(goal >= 0.8; median of {len(rounds)} alternating rounds: "
        f"{', '.join(f'{r[0]:.2f}' for r in rounds)}); peak RSS per worker {ours_hwm:.0f} MiB"
    )
    return ratio, ours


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
    ap.add_argument("--codec", default="both", choices=["both", "jpeg", "png"])
    ap.add_argument("--png-frames", type=int, default=150, help="frames of the PNG variant")
    a = ap.parse_args()
    torch.multiprocessing.set_sharing_strategy(a.sharing)
    wd = Path(a.workdir)
    root = synthetic_root(wd, a.seconds)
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
    blobs = [seq.jpeg(cam, k) for k in range(0, len(seq), max(1, len(seq) // 64))]
    read_us, bare_us = image_read_us(seq, cam)
    size_kb = np.mean([len(b) for b in blobs]) / 1024
    print(
        f"image read (public HDF5 calls + pread, warm cache): {read_us:.1f} us per {size_kb:.0f} "
        f"KiB image (goal <= 25 us); a bare os.pread of the same bytes: {bare_us:.1f} us"
    )
    # this machine's speed drifts within minutes: the limit and our loader are measured in
    # alternation, a ratio per round, and the median reported
    print(
        f"data: {len(seq)} frames at 1152x720, {len(ds)} anchors; target {SIZE[0]}x{SIZE[1]}, "
        f"batch 16, 2 workers, sharing strategy {a.sharing}"
    )
    if a.codec in ("both", "jpeg"):
        ratio, ours = measure("jpeg", ds, blobs, "jpeg", a)
        theirs, ref_hwm = run_loader(ref, a.batches, None)
        ceiling, _ = run_loader(DecodeOnly(blobs, len(ds)), a.batches, collate_with_mem)
        print(
            f"[jpeg] decode-only dataset through the same DataLoader: {ceiling:.0f} samples/s; "
            f"PairDataset reaches {ours / ceiling:.2f} of it"
        )
        print(
            f"[jpeg] reference loader: {theirs:.0f} samples/s; peak RSS per worker {ref_hwm:.0f} MiB"
        )
        print(f"[jpeg] PairDataset / reference: {ours / theirs:.1f}x (goal >= 3x)")
    if a.codec in ("both", "png"):
        proot = png_root(seq, cam, wd, a.png_frames)
        pseq = Root(proot)["kitti_00"]
        pds = PairDataset(proot, split=None, cameras=("image_2",), size=SIZE)
        pblobs = [
            bytes(pseq.encoded("image_2", k)) for k in range(0, len(pseq), max(1, len(pseq) // 32))
        ]
        measure("png", pds, pblobs, "png", a)


if __name__ == "__main__":
    main()
