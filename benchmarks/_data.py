"""The benchmarks' shared data: a synthetic four-camera recording at the ZJH-VO size
(1152x720, JPEG q95), converted and with pairs built, made once per work folder."""

from __future__ import annotations

import shutil
from pathlib import Path


def synthetic_root(workdir: Path, seconds: float) -> Path:
    """``workdir/data``: made unless a previous run left it there."""
    root = workdir / "data"
    if (root / "zjhvo.json").exists():
        return root
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.pairs import build_pairs
    from zjhvo.synth import RigOptions, synthesize

    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    synthesize(
        workdir / "rec.mcap",
        "mcap-ros2",
        RigOptions(duration_s=seconds, width=1152, height=720, jpeg_quality=95, keep_images=False),
    )
    convert([workdir / "rec.mcap"], root, ConvertOptions(progress=False))
    build_pairs(root, progress=False, plots=False)
    return root
