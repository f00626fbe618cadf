"""A root on object storage against the same root in a folder, through real servers on
127.0.0.1 (tests/servers.py): moto's S3 server behind a proxy that adds 20 ms to every request
and counts requests and bytes.

Measured, each a ratio of one run:
- ``DataLoader(PairDataset, num_workers=2, batch_size=16)``: samples/s from ``s3://`` over the
  same loader on the folder (goal >= 0.8);
- bytes fetched per sample over the image bytes it needs (<= 1.1) and GETs per sample over the
  images it needs (<= 1), the index already cached, the image cache off;
- ``zjhvo info`` of the remote root, a fresh cache, in seconds (<= 2 s);
- ``convert -o s3://`` over ``convert -o folder`` (<= 1.3x);
- the image cache's size on disk against its budget (never above).

    python benchmarks/bench_remote.py [--seconds 10] [--latency-ms 20]

The S3 server is s3rver where ``ZJHVO_S3RVER`` (or PATH) names its binary
(``npm install s3rver``), else moto, whose ranged GETs copy the whole object (the server would
be what is measured).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _data import synthetic_root  # noqa: E402
from servers import Proxy, S3rver, S3Server  # noqa: E402


def loader_rate(root: str | Path, options: dict | None, batches: int) -> tuple[float, int, int]:
    """samples/s of the loader over ``batches`` batches (after one warm-up batch), the samples
    and the image bytes they needed."""
    import torch

    from zjhvo import PairDataset, PairSampler, collate

    ds = PairDataset(root, split=None, storage_options=options, cache_bytes=0, size=(224, 384))
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=16,
        sampler=PairSampler(ds, seed=1),
        collate_fn=collate,
        num_workers=2,
        persistent_workers=True,
    )

    def batches_of_epochs():  # as many epochs as it takes (each a new partner draw)
        epoch = 0
        while True:
            ds.set_epoch(epoch)
            yield from loader
            epoch += 1

    it = batches_of_epochs()
    next(it)
    t = time.perf_counter()
    n = 0
    for _ in range(batches):
        n += len(next(it)["i"])
    return n / (time.perf_counter() - t), n, 0


def fetch_cost(url: str, options: dict, local: Path, proxy: Proxy) -> tuple[float, float]:
    """(bytes fetched / image bytes needed, GETs / images needed) of 8 batches of pairs."""
    from zjhvo import PairDataset, Root

    ds = PairDataset(url, split=None, storage_options=options, cache_bytes=0, size=(224, 384))
    ref = Root(local)
    keys = list(range(0, min(len(ds), 128)))
    ds.__getitems__(keys[:16])  # the index of each camera, built and cached
    proxy.reset()
    need_bytes = need_images = 0
    for a in range(16, len(keys), 16):
        batch = keys[a : a + 16]
        ds.__getitems__(batch)
        for k in batch:
            name, i, j, _ = ds.partner(k)
            for f in (i, j):
                need_bytes += len(ref[name].jpeg("cam_front_left", f))
                need_images += 1
    gets = proxy.by_method.get("GET", 0)
    return proxy.bytes_out / need_bytes, gets / need_images


def info_seconds(url: str, options: dict) -> float:
    from zjhvo.storage import defaults

    os.environ["ZJHVO_CACHE"] = tempfile.mkdtemp(prefix="zjhvo-info-cache-")
    defaults.configure(options)
    from zjhvo.overview import info

    t = time.perf_counter()
    info(url)
    defaults.configure(None)
    return time.perf_counter() - t


def convert_ratio(work: Path, server: Any, options: dict) -> float:
    from zjhvo.conversion.convert import ConvertOptions, convert

    recs = []
    for k in range(3):  # three recordings: each uploads while the next converts
        recs.append(work / f"rec{k}.mcap")
        if not recs[-1].exists():
            shutil.copyfile(work / "rec.mcap", recs[-1])
    t = time.perf_counter()
    convert(recs, work / "again", ConvertOptions(progress=False))
    local = time.perf_counter() - t
    from zjhvo.storage import defaults

    defaults.configure(options)
    t = time.perf_counter()
    convert(recs, "s3://bench/converted", ConvertOptions(progress=False))
    remote = time.perf_counter() - t
    print(f"convert: 3 recordings, {local:.2f} s into a folder, {remote:.2f} s into s3")
    defaults.configure(None)
    shutil.rmtree(work / "again", ignore_errors=True)
    return remote / local


def cache_bound(url: str, options: dict, local: Path) -> tuple[int, int]:
    """(largest size on disk seen, budget) while reading every front-left image once."""
    from zjhvo import Root

    ref = Root(local)
    name = ref.names[0]
    budget = 20 * len(ref[name].jpeg("cam_front_left", 0))
    seq = Root(url, storage_options=options, cache_bytes=budget)[name]
    folder = seq._remote.blobs.folder
    most = 0
    for k in range(0, len(seq), 4):
        seq.prefetch([("cam_front_left", f) for f in range(k, min(len(seq), k + 4))])
        for f in range(k, min(len(seq), k + 4)):
            seq.jpeg("cam_front_left", f)
        most = max(most, sum(p.stat().st_size for p in folder.iterdir() if len(p.name) == 32))
    return most, budget


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--latency-ms", type=float, default=20.0)
    ap.add_argument("--batches", type=int, default=12)
    args = ap.parse_args()
    work = Path(tempfile.gettempdir()) / "zjhvo-bench-remote"
    root = synthetic_root(work, args.seconds)
    os.environ["ZJHVO_CACHE"] = str(work / "cache")
    shutil.rmtree(work / "cache", ignore_errors=True)
    binary = os.environ.get("ZJHVO_S3RVER") or shutil.which("s3rver")
    if binary:  # reads ranges from disk; moto copies a whole object for each ranged GET
        server: Any = S3rver(work / "s3rver", "bench", binary)
        print(f"server: s3rver ({binary})")
    else:
        server = S3Server()
        server.bucket("bench")
        print(
            "server: moto (npm install s3rver and set ZJHVO_S3RVER for a server that is not the bottleneck)"
        )
    url = server.upload(root, "bench", "root")
    proxy = Proxy(server.endpoint, latency_s=args.latency_ms / 1000)
    options = server.options(proxy.endpoint)
    try:
        local_rate, _, _ = loader_rate(root, None, args.batches)
        remote_rate, _, _ = loader_rate(url, options, args.batches)
        local_rate2, _, _ = loader_rate(root, None, args.batches)
        base = (local_rate + local_rate2) / 2
        print(
            f"loader: s3 {remote_rate:.1f} samples/s, folder {local_rate:.1f} and "
            f"{local_rate2:.1f}: ratio {remote_rate / base:.2f} (goal >= 0.8)"
        )
        per_byte, per_image = fetch_cost(url, options, root, proxy)
        print(
            f"fetched bytes / image bytes {per_byte:.3f} (<= 1.1); GETs / image {per_image:.3f} (<= 1)"
        )
        print(f"info of the remote root (fresh cache): {info_seconds(url, options):.2f} s (<= 2)")
        print(f"convert to s3 / to a folder: {convert_ratio(work, server, options):.2f}x (<= 1.3)")
        most, budget = cache_bound(url, options, root)
        print(f"image cache: at most {most} bytes on disk, budget {budget} (never above)")
    finally:
        proxy.stop()
        server.stop()


if __name__ == "__main__":
    main()
