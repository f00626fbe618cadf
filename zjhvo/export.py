"""Exports of converted data for other tools."""

from __future__ import annotations

from pathlib import Path

from .layout import atomic_write_text
from .layout.root import Root


def export_tum(root: str | Path, sequence: str, output: str | Path | None = None) -> str:
    """The frame poses of ``sequence`` (frames with a pose only) as TUM text; written to ``output``
    when given. Stamps are seconds with nanosecond digits, so nothing is rounded."""
    s = Root(root)[sequence]
    f = s.frames
    lines = ["# timestamp x y z qx qy qz qw"]
    for k in range(len(f["t_ns"])):
        if not f["has_pose"][k]:
            continue
        sec, ns = divmod(int(f["t_ns"][k]), 1_000_000_000)
        vals = " ".join(f"{f[c][k]:.9f}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw"))
        lines.append(f"{sec}.{ns:09d} {vals}")
    text = "\n".join(lines) + "\n"
    if output is not None:
        atomic_write_text(Path(output), text, mkdir=True)
    return text
