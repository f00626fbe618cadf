"""``PairIndex``: a sequence's pairs in CSR form, so the partners of a frame are found in O(1)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import layout
from ..errors import PairsError
from ..layout.pairs_table import read_pairs, read_pairs_meta
from ..layout.root import Sequence
from .build import frames_digest

KINDS = ("standard", "high")


@dataclass(frozen=True, slots=True, eq=False)
class PairIndex:
    """Partners per anchor frame and kind.

    ``offsets[kind]`` ``(N + 1,)``: the partners of frame ``f`` of that kind are
    ``j[kind][offsets[kind][f]:offsets[kind][f + 1]]``, with ``pose3[kind]`` ``(P, 3)`` beside them.
    """

    sequence: str
    n_frames: int
    offsets: dict[str, np.ndarray]
    j: dict[str, np.ndarray]
    pose3: dict[str, np.ndarray]
    params: dict

    @classmethod
    def from_columns(
        cls,
        sequence: str,
        n_frames: int,
        i: np.ndarray,
        j: np.ndarray,
        kind: np.ndarray,
        pose3: np.ndarray,
        params: dict | None = None,
    ) -> PairIndex:
        """``kind``: ``(P,)`` strings (``"standard"``/``"high"``), or bool (True: high)."""
        kind = np.asarray(kind)
        masks = (
            {"high": kind, "standard": ~kind}
            if kind.dtype == bool
            else {k: kind == k for k in KINDS}
        )
        offsets, js, ps = {}, {}, {}
        for k in KINDS:
            sel = masks[k]
            ik, jk = i[sel], j[sel]
            order = np.lexsort((jk, ik))
            ik, jk = ik[order], jk[order]
            offsets[k] = np.concatenate(
                [[0], np.cumsum(np.bincount(ik, minlength=n_frames))]
            ).astype(np.int64)
            js[k] = jk.astype(np.int32)
            ps[k] = pose3[sel][order]
        return cls(sequence, n_frames, offsets, js, ps, params or {})

    def partners(self, frame: int, kind: str) -> np.ndarray:
        o = self.offsets[kind]
        return self.j[kind][o[frame] : o[frame + 1]]

    def counts(self, kind: str) -> np.ndarray:
        """``(N,)`` number of partners of each frame."""
        return np.diff(self.offsets[kind])

    def anchors(self) -> np.ndarray:
        """Frames with at least one partner of either kind (the ones training uses)."""
        return np.nonzero((self.counts("high") + self.counts("standard")) > 0)[0].astype(np.int32)


def load_pair_index(seq: Sequence, check_stale: bool = True) -> PairIndex:
    """Load ``pairs.parquet`` of ``seq``; refuse one built from other frames than today's."""
    path: Path = seq.dir / layout.PAIRS
    if not path.is_file():
        raise PairsError(
            "no pairs.parquet", path=seq.dir, hint=f"build it: zjhvo build-pairs {seq.dir.parent}"
        )
    meta = read_pairs_meta(path)
    if check_stale and meta.get("frames_digest") != frames_digest(seq.frames):
        raise PairsError(
            "pairs.parquet is stale: the frames changed since it was built",
            path=path,
            hint="rebuild: zjhvo build-pairs --overwrite",
        )
    t = read_pairs(path, columns=["i", "j", "tx", "ty", "dyaw", "kind"])
    kind = np.where(t["high"], "high", "standard")
    pose3 = np.stack([t["tx"], t["ty"], t["dyaw"]], 1)
    return PairIndex.from_columns(
        seq.name, len(seq), t["i"], t["j"], kind, pose3, meta.get("params")
    )


def load_pair_indices(
    root,
    split: str | None = None,
    split_file=None,
    sequences: list[str] | None = None,
    kind: str | None = None,
) -> dict[str, PairIndex]:
    """The pair indices of several sequences of ``root``, chosen by name or by split part
    (``"train"``/``"test"``); ``kind`` keeps only ``"high"`` or ``"standard"`` partners."""
    from ..layout.root import Root
    from .splits import load_split, split_sequences

    ds = Root(root)
    names = sequences or (
        split_sequences(load_split(split_file or "paper"), ds.names, split) if split else ds.names
    )
    out = {}
    for n in names:
        idx = load_pair_index(ds[n])
        if kind is not None:
            if kind not in KINDS:
                raise PairsError(f"kind must be one of {KINDS}, got {kind!r}")
            empty = np.zeros(idx.n_frames + 1, np.int64)
            idx = PairIndex(
                idx.sequence,
                idx.n_frames,
                {k: (idx.offsets[k] if k == kind else empty) for k in KINDS},
                {k: (idx.j[k] if k == kind else np.zeros(0, np.int32)) for k in KINDS},
                {k: (idx.pose3[k] if k == kind else np.zeros((0, 3))) for k in KINDS},
                idx.params,
            )
        out[n] = idx
    return out


def check_stride(idx: PairIndex, seq: Sequence, stride: int) -> None:
    """A ``PairsError`` unless ``seq``'s pairs were built with ``stride``."""
    if idx.params.get("stride") != stride:
        raise PairsError(
            f"pairs of {seq.dir.name} were built with stride {idx.params.get('stride')}, not {stride}",
            path=seq.dir,
            hint=f"zjhvo build-pairs --stride {stride} --overwrite, or pass stride=",
        )
