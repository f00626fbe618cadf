"""Write a model's relative 3-DoF predictions as the file ``zjhvo eval`` reads."""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType

import numpy as np


class RelativePredictionWriter:
    """Rows ``t_i t_j tx ty yaw`` (stamps in seconds with ns digits; ``T_rel`` maps ego i into
    ego j, metres and radians). Use one writer per sequence, rows in time order::

        with RelativePredictionWriter("pred.txt") as w:
            for batch in loader:  # FrameDataset(mode="consecutive")
                w.add(batch["t_ns"], model(batch["images"]))
    """

    HEADER = "# zjhvo-relative t_i t_j tx ty yaw\n"

    def __init__(self, path: str | Path) -> None:
        from ..layout import create_temporary, ensure_parent

        self.path = Path(path)
        ensure_parent(self.path)
        fd, self.tmp = create_temporary(self.path)  # exclusive, no links, the umask's mode
        self.f = os.fdopen(fd, "w")
        self.f.write(self.HEADER)
        self.rows = 0

    def add(self, t_ns: np.ndarray, pose3: np.ndarray) -> None:
        """``t_ns`` ``(B, 2)`` int stamps of (i, j); ``pose3`` ``(B, 3)`` predicted (tx, ty, yaw)."""
        t = np.asarray(t_ns.cpu() if hasattr(t_ns, "cpu") else t_ns, dtype=np.int64).reshape(-1, 2)
        p = np.asarray(
            pose3.detach().cpu() if hasattr(pose3, "detach") else pose3, dtype=np.float64
        ).reshape(-1, 3)
        for (ti, tj), (x, y, w) in zip(t, p, strict=True):
            si, ni = divmod(int(ti), 1_000_000_000)
            sj, nj = divmod(int(tj), 1_000_000_000)
            self.f.write(f"{si}.{ni:09d} {sj}.{nj:09d} {x:.9f} {y:.9f} {w:.12f}\n")
            self.rows += 1

    def close(self) -> None:
        if not self.f.closed:
            self.f.close()
            os.replace(self.tmp, self.path)

    def __enter__(self) -> RelativePredictionWriter:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if et is None:
            self.close()
        else:
            self.f.close()
            self.tmp.unlink(missing_ok=True)
