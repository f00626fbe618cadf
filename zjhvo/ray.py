"""A converted root as Ray Datasets, for mapping, filtering and shuffling at scale and for
training with ``Dataset.streaming_split`` or Ray Train.

``read_frames(root)``: one row per frame, with its stamp, pose and each camera's stored
(encoded) image bytes. ``read_pairs(root)``: one row per anchor frame of an epoch, its partner
drawn as ``PairDataset`` draws it (the same ``seed``, ``epoch``, ``p_high`` and
``reverse_prob`` give the same pairs), with both frames' bytes and the relative pose.
Rows are read by Ray tasks, a block of ``chunk_frames`` frames each, from a root on storage
every node sees, or on object storage (a URL); the bytes and poses are those ``Root`` reads.

Columns of a frame row: ``sequence``, ``frame``, ``t_ns``, ``x`` ``y`` ``z`` (m), ``qx`` ``qy``
``qz`` ``qw``, ``yaw`` (rad), ``has_pose`` (``T_map_ego``, NaN without a pose; as
``frames.parquet``), and ``image_<camera>`` (bytes; ``codec`` of the sequence's camera says
JPEG or PNG). A pair row: ``sequence``, ``i``, ``j`` (frame i, then j), ``kind`` (``high`` or
``standard``), ``reversed``, ``T_rel`` ``(4, 4)`` (ego i -> ego j), ``pose3`` ``(3,)`` =
(tx, ty, yaw), and ``image_i_<camera>``, ``image_j_<camera>``.

Needs the ``ray`` extra (``pip install "zjhvo[ray]"``; ``zjhvo.cluster`` imports it).
"""

from __future__ import annotations

from collections.abc import Sequence as Names
from pathlib import Path
from typing import Any

import numpy as np

from .cluster import import_ray
from .errors import LayoutError, ProfileError
from .geometry import pose3_of, relative_pose
from .layout.root import Root, open_root
from .pairs.index import check_stride, load_pair_index
from .pairs.sampler import draw_epoch, stable_key
from .pairs.splits import select_sequences

FRAME_COLUMNS = ("frame", "t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "yaw", "has_pose")
CHUNK_FRAMES = 64


def _cameras(root: Root, names: list[str], cameras: str | Names[str] | None) -> tuple[str, ...]:
    """The cameras to read: those given (a string is one camera), else the first sequence's;
    each must be in every sequence read (the rows share one schema)."""
    if isinstance(cameras, str):
        cams: tuple[str, ...] = (cameras,)
    elif cameras is None:
        cams = tuple(root[names[0]].cameras)
    else:
        cams = tuple(cameras)
    if not cams:
        raise ProfileError("cameras is empty", hint="name one camera or more, or leave it out")
    for n in names:
        missing = [c for c in cams if c not in root[n].cameras]
        if missing:
            raise LayoutError(
                f"sequence {n} has no camera {missing[0]!r} (its cameras: {list(root[n].cameras)})",
                path=root.root / n,
                hint="pass cameras= that every sequence read has, or sequences= that have them",
            )
    return cams


def _chunks(lengths: dict[str, int], size: int) -> list[dict[str, Any]]:
    if int(size) != size or size < 1:
        raise ProfileError(f"chunk_frames must be a whole number >= 1, got {size!r}")
    return [
        {"sequence": n, "start": a, "stop": min(a + size, length)}
        for n, length in lengths.items()
        for a in range(0, length, size)
    ]


class _ReadFrames:
    """One task's rows: the frames ``start:stop`` of one sequence (``map_batches``, one chunk
    description a batch)."""

    def __init__(
        self, root: str, cameras: tuple[str, ...], storage_options: dict[str, Any] | None = None
    ) -> None:
        self.root, self.cameras, self.storage_options = root, cameras, storage_options

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        r = Root(self.root, self.storage_options)
        parts = []
        for name, a, b in zip(batch["sequence"], batch["start"], batch["stop"], strict=True):
            seq = r[str(name)]
            f = seq.frames
            rows: dict[str, np.ndarray] = {"sequence": np.full(b - a, str(name), dtype=object)}
            rows.update({c: f[c][a:b] for c in FRAME_COLUMNS})
            seq.prefetch([(cam, k) for cam in self.cameras for k in range(a, b)])
            for cam in self.cameras:
                rows[f"image_{cam}"] = _bytes(seq.encoded(cam, k) for k in range(a, b))
            parts.append(rows)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


class _ReadPairs:
    """One task's rows: the drawn pairs ``start:stop`` of one sequence."""

    def __init__(
        self,
        root: str,
        cameras: tuple[str, ...],
        pairs: dict[str, dict[str, np.ndarray]],
        storage_options: dict[str, Any] | None = None,
    ) -> None:
        self.root, self.cameras, self.pairs = root, cameras, pairs
        self.storage_options = storage_options

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        r = Root(self.root, self.storage_options)
        parts = []
        for name, a, b in zip(batch["sequence"], batch["start"], batch["stop"], strict=True):
            seq = r[str(name)]
            p = self.pairs[str(name)]
            i, j = p["i"][a:b], p["j"][a:b]
            T = seq.T_map_ego
            T_rel = np.stack([relative_pose(T[x], T[y]) for x, y in zip(i, j, strict=True)])
            rows: dict[str, np.ndarray] = {
                "sequence": np.full(b - a, str(name), dtype=object),
                "i": i,
                "j": j,
                "kind": p["kind"][a:b],
                "reversed": p["reversed"][a:b],
                "T_rel": T_rel,
                "pose3": pose3_of(T_rel),
            }
            seq.prefetch([(cam, int(k)) for cam in self.cameras for k in (*i, *j)])
            for cam in self.cameras:
                rows[f"image_i_{cam}"] = _bytes(seq.encoded(cam, int(k)) for k in i)
                rows[f"image_j_{cam}"] = _bytes(seq.encoded(cam, int(k)) for k in j)
            parts.append(rows)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _bytes(arrays: Any) -> np.ndarray:
    """Encoded images as an object array of ``bytes`` (Arrow binary in the block)."""
    items = [a.tobytes() for a in arrays]
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out


def read_frames(
    root: str | Path,
    cameras: str | Names[str] | None = None,
    sequences: list[str] | tuple[str, ...] | None = None,
    split: str | None = None,
    split_file: str | Path | None = None,
    chunk_frames: int = CHUNK_FRAMES,
    storage_options: dict[str, Any] | None = None,
) -> Any:
    """The root's frames as a ``ray.data.Dataset`` (see the module text for its columns);
    ``cameras``: the cameras whose bytes each row carries (default: the first sequence's);
    ``sequences``, ``split`` and ``split_file`` choose the sequences as ``FrameDataset``
    does. Joins the cluster ``ray.init`` joined, or starts one on this machine. ``root`` may be
    a URL (``s3://bucket/zjhvo``): the tasks read it with ``storage_options``, so no node needs
    a shared folder."""
    ray = import_ray()
    r = open_root(root, storage_options)
    names = select_sequences(r, split, split_file, sequences)
    cams = _cameras(r, names, cameras)
    chunks = _chunks({n: len(r[n]) for n in names}, chunk_frames)
    return ray.data.from_items(chunks, override_num_blocks=max(len(chunks), 1)).map_batches(
        _ReadFrames(r.url, cams, r.storage_options), batch_size=1, batch_format="numpy"
    )


def draw_pairs(
    root: Root,
    names: list[str],
    stride: int = 8,
    p_high: float = 0.7,
    seed: int = 0,
    epoch: int = 0,
    reverse_prob: float = 0.0,
) -> dict[str, dict[str, np.ndarray]]:
    """Per sequence, the pairs of one epoch as ``PairDataset`` draws them: for each anchor in
    order, ``i``, ``j`` (swapped where ``reversed``), ``kind`` and ``reversed`` (arrays)."""
    if not 0.0 <= p_high <= 1.0 or not 0.0 <= reverse_prob <= 1.0:
        raise ProfileError(
            f"p_high and reverse_prob must be in [0, 1], got {p_high}, {reverse_prob}"
        )
    out = {}
    for n in names:
        idx = load_pair_index(root[n])
        check_stride(idx, root[n], stride)
        a = idx.anchors()
        use_high, pick, rev = draw_epoch(
            idx.counts("high")[a],
            idx.counts("standard")[a],
            stable_key(n, a),
            seed,
            epoch,
            p_high,
            reverse_prob,
        )
        kind = np.where(use_high, "high", "standard")
        j = np.array(
            [idx.partners(int(f), str(k))[int(p)] for f, k, p in zip(a, kind, pick, strict=True)],
            dtype=np.int64,
        )
        i = a.astype(np.int64)
        out[n] = {
            "i": np.where(rev, j, i),
            "j": np.where(rev, i, j),
            "kind": kind.astype(object),
            "reversed": rev,
        }
    return out


def read_pairs(
    root: str | Path,
    cameras: str | Names[str] | None = ("cam_front_left",),
    sequences: list[str] | tuple[str, ...] | None = None,
    split: str | None = "train",
    split_file: str | Path | None = None,
    stride: int = 8,
    p_high: float = 0.7,
    seed: int = 0,
    epoch: int = 0,
    reverse_prob: float = 0.0,
    chunk_frames: int = CHUNK_FRAMES,
    storage_options: dict[str, Any] | None = None,
) -> Any:
    """One epoch of ``PairDataset``'s pairs as a ``ray.data.Dataset`` (see the module text for
    its columns), drawn with the same arguments and defaults (``split="train"``, the
    front-left camera, stride 8, ``p_high`` 0.7); another ``epoch`` draws another epoch.
    The draw is made here, once (it is cheap); the images are read by the tasks (a URL root
    with ``storage_options``, as ``read_frames``)."""
    ray = import_ray()
    r = open_root(root, storage_options)
    names = select_sequences(r, split, split_file, sequences)
    cams = _cameras(r, names, cameras)
    pairs = draw_pairs(r, names, stride, p_high, seed, epoch, reverse_prob)
    chunks = _chunks({n: len(p["i"]) for n, p in pairs.items()}, chunk_frames)
    return ray.data.from_items(chunks, override_num_blocks=max(len(chunks), 1)).map_batches(
        _ReadPairs(r.url, cams, pairs, r.storage_options), batch_size=1, batch_format="numpy"
    )
