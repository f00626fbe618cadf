"""Evaluate a model over test trajectories in one loop: FrameDataset's consecutive pairs ->
predictions writer -> ``zjhvo eval`` metrics. The "model" here is a trivial constant-velocity
guess (0.3 m/s straight ahead), so the numbers are bad on purpose; swap in your network.

    python examples/evaluate_model.py [--root zjhvo-demo/data] [--stride 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from zjhvo import FrameDataset, collate
from zjhvo.evaluation.run import EvalOptions, evaluate, markdown_table
from zjhvo.evaluation.summary import notes, warnings
from zjhvo.evaluation.writer import RelativePredictionWriter


def constant_velocity_model(t_ns: torch.Tensor, speed_mps: float = 0.3) -> torch.Tensor:
    """``(B, 2)`` stamps -> ``(B, 3)`` relative motion (tx, ty, yaw) of ego i in ego j.

    Driving forward by d moves a point of ego i backwards in ego j: tx = -d (DESIGN's T_rel)."""
    dt = (t_ns[:, 1] - t_ns[:, 0]).double() / 1e9
    return torch.stack([-speed_mps * dt, torch.zeros_like(dt), torch.zeros_like(dt)], 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--root", default="zjhvo-demo/data")
    ap.add_argument("--stride", type=int, default=8)
    ap.add_argument(
        "--split", default=None, help="evaluate a split's test part (default: every sequence)"
    )
    ap.add_argument("--out", default="eval_out")
    a = ap.parse_args()
    root = Path(a.root)
    if not (root / "zjhvo.json").exists():
        from zjhvo.demo import run_demo

        run_demo(root.parent, echo=lambda s: None)
    out = Path(a.out)
    out.mkdir(exist_ok=True)
    ds = FrameDataset(
        root,
        split=a.split,
        mode="consecutive",
        stride=a.stride,
        cameras=("cam_front_left",),
        size=(90, 144),
    )
    pairs = []
    for name in ds.names:
        sub = FrameDataset(
            root,
            sequences=[name],
            mode="consecutive",
            stride=a.stride,
            cameras=("cam_front_left",),
            size=(90, 144),
        )
        pred = out / f"{name}_pred.txt"
        with RelativePredictionWriter(pred) as w:
            for batch in DataLoader(sub, batch_size=32, collate_fn=collate, num_workers=2):
                w.add(batch["t_ns"], constant_velocity_model(batch["t_ns"]))
        pairs.append((f"{root}::{name}", pred))
    rep = evaluate(
        pairs,
        EvalOptions(preset="zjhvo"),
        names=list(ds.names),
        output=out / "report.json",
        plots=out,
    )
    print(markdown_table(rep))
    for line in [f"note: {n}" for n in notes(rep)] + [f"warning: {w}" for w in warnings(rep)]:
        print(line)
    print(f"report: {out / 'report.json'}; plots: {', '.join(rep['plots'])}")


if __name__ == "__main__":
    main()
