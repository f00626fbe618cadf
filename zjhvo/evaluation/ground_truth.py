"""The ground truth of an evaluation: a trajectory file, or a converted sequence with what its
``sequence.json`` says about it (every frame's stamp, and where the dataset's ground truth sits in
the ego frame)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import LayoutError, SourceError
from ..geometry import is_rotation
from .trajectory import Trajectory, read_trajectory, sequence_trajectory

#: what each dataset publishes as ground truth (``source.kind`` of sequence.json)
DATASET_GT = {
    "kitti": "KITTI's camera 0 (poses/NN.txt)",
    "nclt": "NCLT's body (x forward, y right, z down)",
    "oxford": "Oxford's INS (x forward, y right, z down)",
}


@dataclass(frozen=True, slots=True, eq=False)
class GroundTruth:
    """``trajectory``: the poses (of a sequence: its frames with a pose, in the ego frame);
    ``name``: the sequence's name (of a file: its stem); ``spec``: as given.

    Of a converted sequence only (``is_sequence``): ``frame_t_ns`` ``(F,)`` the stamp of every
    frame, with or without a pose (a KITTI file without stamps pairs with them by index);
    ``T_ego_gt`` ``(4, 4)`` the dataset's ground-truth body in the ego frame (``None``: the
    ground truth is the ego itself); ``dataset_gt`` says what that body is. ``sha256``: of the
    file, or of the sequence's ``frames.parquet``."""

    trajectory: Trajectory
    name: str
    spec: str
    is_sequence: bool = False
    frame_t_ns: np.ndarray | None = None
    T_ego_gt: np.ndarray | None = None
    dataset_gt: str = "the ground truth"
    sha256: str | None = None

    @property
    def frames(self) -> int:
        """Frames of the sequence (lines of a file)."""
        return len(self.frame_t_ns) if self.frame_t_ns is not None else len(self.trajectory)

    @property
    def score_frame_name(self) -> str:
        """What the metrics are scored in by default: the dataset's ground-truth body."""
        return self.dataset_gt if self.T_ego_gt is not None else "the ego frame"


def sha256_of(path: Path) -> str | None:
    """The sha256 of a file (``None`` for anything else)."""
    from ..layout.checksums import sha256_file

    return sha256_file(path) if path.is_file() else None


def _rigid(value: Any, path: Path) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        T = np.zeros(0)
    ok = (
        T.shape == (4, 4)
        and bool(np.isfinite(T).all())
        and is_rotation(T[:3, :3], 1e-5)
        and bool(np.allclose(T[3], [0, 0, 0, 1]))
    )
    if not ok:
        raise LayoutError(
            "source.frames.T_ego_gt is not a rigid 4x4 transform",
            path=path,
            hint="re-convert the sequence with zjhvo convert ... --overwrite",
        )
    return T


def read_sequence_gt(root: str | Path, name: str) -> GroundTruth:
    """The ground truth of sequence ``name`` of a converted ``root``."""
    from ..layout.root import Root

    return sequence_gt(Root(root)[name], f"{root}::{name}")


def sequence_gt(seq: Any, spec: str = "") -> GroundTruth:
    """The ground truth of an open ``Sequence`` (``spec``: how it was named)."""
    from ..layout.names import FRAMES, SEQUENCE_JSON

    frames = seq.info.source.get("frames")
    E = None
    if isinstance(frames, dict) and "T_ego_gt" in frames:
        E = _rigid(frames["T_ego_gt"], seq.dir / SEQUENCE_JSON)
    kind = str(seq.info.source.get("kind", ""))
    name = seq.dir.name
    return GroundTruth(
        sequence_trajectory(seq),
        name,
        spec or name,
        True,
        np.asarray(seq.t_ns, dtype=np.int64),
        E,
        DATASET_GT.get(kind, f"the {kind} ground truth") if E is not None else "the ego",
        sha256_of(seq.dir / FRAMES),
    )


def read_ground_truth(spec: str | Path, times: str | Path | None = None) -> GroundTruth:
    """A ground truth: ``ROOT::SEQUENCE`` or a trajectory file (``times``: for a KITTI file)."""
    s = str(spec)
    if "::" in s and not Path(s).exists():
        root, name = s.split("::", 1)
        return read_sequence_gt(root, name)
    if not Path(s).exists():
        raise SourceError(
            f"no ground truth {s}: neither a file nor a sequence",
            path=s,
            hint="a sequence name needs --root ROOT (or write ROOT::SEQUENCE); the arguments go "
            "GT PRED [GT PRED ...], the ground truth first",
        )
    tr = read_trajectory(s, times=times)
    return GroundTruth(tr, Path(s).stem, s, sha256=sha256_of(Path(s)))
