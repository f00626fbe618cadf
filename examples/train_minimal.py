"""A tiny BEV-odometry model trained for a few hundred steps on `zjhvo demo` data, on the CPU.

Loss = L1 on the 3-DoF pose (tx, ty, yaw) + L1 on the BEV flow, where the predicted flow is
rendered *differentiably* from the predicted pose with ``zjhvo.flow.flow_torch`` and compared
with the ground-truth flow on its valid cells. Prints the loss; it falls.

    python examples/train_minimal.py [--root zjhvo-demo/data] [--steps 300]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

from zjhvo import PairDataset, collate
from zjhvo.flow import BevGrid, flow_torch
from zjhvo.pairs import PairSampler

GRID = BevGrid(size=64, resolution_m=0.1)


def pose3_to_T(p: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` (tx, ty, yaw) -> ``(B, 4, 4)`` planar transforms (differentiable)."""
    c, s = torch.cos(p[:, 2]), torch.sin(p[:, 2])
    T = torch.zeros(p.shape[0], 4, 4, dtype=p.dtype)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1
    T[:, 0, 3], T[:, 1, 3] = p[:, 0], p[:, 1]
    return T


class TinyOdometry(nn.Module):
    def __init__(self) -> None:
        super().__init__()

        def block(i: int, o: int) -> nn.Module:
            return nn.Sequential(nn.Conv2d(i, o, 3, 2, 1), nn.BatchNorm2d(o), nn.ReLU(inplace=True))

        self.net = nn.Sequential(
            block(6, 16), block(16, 32), block(32, 64), block(64, 64), nn.AdaptiveAvgPool2d(1)
        )
        self.head = nn.Linear(64, 3)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        # images (B, 2, 1, 3, H, W) uint8 -> frames i and j stacked on channels
        x = images[:, :, 0].float().div(255).flatten(1, 2)
        return self.head(self.net(x).flatten(1)) * torch.tensor([0.5, 0.5, 0.5])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--root", default="zjhvo-demo/data")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    torch.manual_seed(0)
    root = Path(a.root)
    if not (root / "zjhvo.json").exists():
        from zjhvo.demo import run_demo

        print(f"no data at {root}: running the demo first")
        run_demo(root.parent, echo=lambda s: None)
    ds = PairDataset(
        root,
        split=None,
        cameras=("cam_front_left",),
        size=(72, 112),
        grid=GRID,
        region="front",
        flow_camera="cam_front_left",
        seed=0,
        reverse_prob=0.5,
    )
    sampler = PairSampler(ds, shuffle=True, seed=0)  # shares the dataset's epoch
    loader = DataLoader(
        ds,
        batch_size=a.batch,
        sampler=sampler,
        collate_fn=collate,
        num_workers=a.workers,
        persistent_workers=a.workers > 0,
        drop_last=True,
    )
    model = TinyOdometry()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    step, epoch, t0, first, hist = 0, 0, time.perf_counter(), None, []
    print(f"{len(ds)} anchors, batch {a.batch}, {a.steps} steps")
    while step < a.steps:
        ds.set_epoch(epoch)  # before iter(loader): reaches the persistent workers too
        for b in loader:
            pred = model(b["images"])
            pose_loss = (pred - b["pose3"]).abs().mean()
            flow_pred = flow_torch(pose3_to_T(pred), GRID, "front", dtype=torch.float32)
            v = b["flow_valid"].unsqueeze(1).float()
            flow_loss = ((flow_pred - b["flow"]).abs() * v).sum() / v.sum().clamp(min=1) / 2
            loss = pose_loss + 0.05 * flow_loss
            opt.zero_grad()
            loss.backward()
            opt.step()
            hist.append(loss.item())
            first = first if first is not None else loss.item()
            if step % 25 == 0:
                print(
                    f"step {step:4d}  loss {sum(hist[-25:]) / len(hist[-25:]):.4f}  (pose {pose_loss.item():.4f}, "
                    f"flow {flow_loss.item():.3f} cells)  {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            step += 1
            if step >= a.steps:
                break
        epoch += 1
    last = sum(hist[-25:]) / len(hist[-25:])
    first_avg = sum(hist[:25]) / len(hist[:25])
    print(
        f"mean loss of the first 25 steps {first_avg:.4f} -> last 25 steps {last:.4f} "
        f"({time.perf_counter() - t0:.0f} s)"
    )


if __name__ == "__main__":
    main()
