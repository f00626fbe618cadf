"""BEV flow rendering speed: batched torch (one matmul per batch) vs a per-pair loop of the
same function, at 128x128, on this machine's CPU threads (and on a GPU when one is present).

    python benchmarks/bench_flow.py [--batch 256] [--seconds 3] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from zjhvo.flow import BevGrid, flow_mask, flow_torch
from zjhvo.geometry import planar_T


def rate(fn, n_per_call: int, seconds: float, sync=lambda: None) -> float:
    fn()
    sync()
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    sync()
    return calls * n_per_call / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    dev = torch.device(a.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    grid = BevGrid(128, 0.8)
    rng = np.random.default_rng(0)
    T = torch.tensor(
        planar_T(rng.normal(0, 1, a.batch), rng.normal(0, 1, a.batch), rng.normal(0, 0.3, a.batch)),
        dtype=torch.float32,
        device=dev,
    )
    print(f"device {dev} ({torch.get_num_threads()} CPU threads), grid 128x128, batch {a.batch}")
    r_batch = rate(lambda: flow_torch(T, grid), a.batch, a.seconds, sync)
    r_mask = rate(lambda: flow_mask(flow_torch(T, grid), grid), a.batch, a.seconds, sync)
    r_loop = rate(
        lambda: [flow_torch(T[k : k + 1], grid) for k in range(a.batch)], a.batch, a.seconds, sync
    )
    print(f"batched flow:            {r_batch:,.0f} flows/s (goal >= 10,000/s on 2 CPU cores)")
    print(f"batched flow + mask:     {r_mask:,.0f} flows/s")
    print(f"per-pair loop:           {r_loop:,.0f} flows/s")
    print(f"batched / per-pair loop: {r_batch / r_loop:.1f}x")


if __name__ == "__main__":
    main()
