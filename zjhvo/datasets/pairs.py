"""``PairDataset``: one item per anchor frame, its partner drawn 70/30 from the high/standard
rotation lists, with images, relative pose, BEV flow and its mask, and the camera geometry.

Reproducibility: the partner of ``(seed, epoch, anchor)`` is a pure function (see
``zjhvo.pairs.sampler``), HDF5 files are opened lazily in each worker, and no global random state
is used, so items are the same with 0, 2 or 4 workers and across ranks. Call ``set_epoch(e)``
before each epoch's iterator is created (as with ``DistributedSampler``): the epoch lives in
shared memory, so persistent workers see it too. ``PairSampler(dataset)`` shares the same epoch
and yields ``(index, epoch)`` keys.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from ..errors import PairsError, ProfileError
from ..flow.grid import BevGrid, Region
from ..flow.render import camera_footprint_np, flow_mask, flow_numpy, ground_points
from ..geometry import pose3_of, relative_pose
from ..layout.root import Root, open_root
from ..pairs.index import check_stride, load_pair_index
from ..pairs.sampler import SharedEpoch, draw_epoch, stable_key
from ..pairs.splits import select_sequences
from .common import CameraSet, set_opencv_threads

log = logging.getLogger(__name__)


class PairDataset(TorchDataset):
    """Training pairs. Items:

    ``images`` ``(2, N_cam, 3, H, W)`` (frame i then j; uint8, or float in [0, 1]),
    ``T_rel`` ``(4, 4)`` (ego i -> ego j), ``pose3`` ``(3,)`` = (tx, ty, yaw),
    ``flow`` ``(2, h, w)`` and ``flow_valid`` ``(h, w)`` on ``grid`` cropped to ``region``,
    ``K`` ``(N_cam, 3, 3)`` and ``T_ego_cam`` ``(N_cam, 4, 4)`` after the resize,
    ``kind`` ("high"/"standard"), and the ids ``sequence``, ``i``, ``j``.

    ``reverse_prob``: probability of presenting the pair reversed (j, i) — a geometric
    augmentation applied consistently to images, ``T_rel``, ``pose3`` and the flow.

    ``opencv_threads``: OpenCV's thread pool size, set in *this* process before any DataLoader
    forks (default 1: the workers are the parallelism, and a larger pool per worker oversubscribes
    the cores). Setting it inside forked workers instead can deadlock. ``None`` leaves it alone.

    ``root``: a folder, a ``Root``, or a URL (``s3://bucket/zjhvo``) read with
    ``storage_options`` and a local image cache of ``cache_bytes`` (see ``Root``); each batch's
    images are then fetched together, by concurrent ranged GETs.
    """

    def __init__(
        self,
        root: str | Path | Root,
        split: str | None = "train",
        split_file: str | Path | None = None,
        sequences: list[str] | None = None,
        cameras: str | tuple[str, ...] = ("cam_front_left",),
        size: int | tuple[int, int] | None = (224, 384),
        stride: int = 8,
        p_high: float = 0.7,
        grid: BevGrid | None = None,
        region: str | Region = "front",
        flow_camera: str | None = None,
        seed: int = 0,
        image_dtype: str = "uint8",
        reverse_prob: float = 0.0,
        opencv_threads: int | None = 1,
        storage_options: dict[str, Any] | None = None,
        cache_bytes: int | None = None,
    ) -> None:
        if image_dtype not in ("uint8", "float32"):
            raise ProfileError("image_dtype must be 'uint8' or 'float32'")
        if not 0.0 <= p_high <= 1.0 or not 0.0 <= reverse_prob <= 1.0:
            raise ProfileError(
                f"p_high and reverse_prob must be in [0, 1], got {p_high}, {reverse_prob}"
            )
        if int(stride) != stride or stride < 1:
            raise ProfileError(f"stride must be a whole number >= 1, got {stride!r}")
        set_opencv_threads(opencv_threads)
        self.root = open_root(root, storage_options, cache_bytes)
        self.names = select_sequences(self.root, split, split_file, sequences)
        grid = grid or BevGrid()
        self.grid, self.region = grid, grid.region(region)
        self.p_high, self.seed = float(p_high), int(seed)
        self._epoch_cell = SharedEpoch()
        self.image_dtype, self.reverse_prob = image_dtype, float(reverse_prob)
        self.flow_camera = flow_camera
        self._cams = {n: CameraSet(self.root[n], cameras, size) for n in self.names}
        self._index = {}
        anchors, keys, n_high, n_std = [], [], [], []
        for k, n in enumerate(self.names):
            idx = load_pair_index(self.root[n])
            check_stride(idx, self.root[n], stride)
            self._index[n] = idx
            a = idx.anchors()
            anchors.append(np.stack([np.full(a.size, k), a], 1))
            keys.append(stable_key(n, a))
            n_high.append(idx.counts("high")[a])
            n_std.append(idx.counts("standard")[a])
        self._anchors = np.concatenate(anchors) if anchors else np.zeros((0, 2), np.int64)
        self._keys = np.concatenate(keys) if keys else np.zeros(0, np.uint64)
        self._n_high = np.concatenate(n_high) if n_high else np.zeros(0, np.int64)
        self._n_std = np.concatenate(n_std) if n_std else np.zeros(0, np.int64)
        self._warn_unmet_p_high()

    @property
    def high_share(self) -> float:
        """The expected share of high-rotation pairs among the items: ``p_high`` where an anchor
        has both kinds of partners, 1 or 0 where it has only one kind."""
        if not len(self._anchors):
            return 0.0
        both = (self._n_high > 0) & (self._n_std > 0)
        only_high = (self._n_high > 0) & (self._n_std == 0)
        return float((both * self.p_high + only_high).mean())

    def _warn_unmet_p_high(self) -> None:
        share = self.high_share
        if self.p_high > 0 and share < self.p_high - 0.05:
            lacking = [
                n
                for k, n in enumerate(self.names)
                if not (self._n_high[self._anchors[:, 0] == k] > 0).any()
            ]
            log.warning(
                "p_high=%.2f cannot be met: %.0f %% of the anchors have no high-rotation partner, "
                "so about %.0f %% of the items are high-rotation pairs%s",
                self.p_high,
                100 * float((self._n_high == 0).mean()),
                100 * share,
                f" (no high-rotation pairs at all in {lacking})" if lacking else "",
            )

    def __repr__(self) -> str:
        return (
            f"PairDataset({self.root.url!r}, sequences={len(self.names)}, items={len(self)}, "
            f"cameras={self._camera_names()}, size={self._out_size()}, "
            f"high_share={self.high_share:.2f} (p_high={self.p_high}), epoch={self.epoch})"
        )

    def _camera_names(self) -> tuple[str, ...]:
        return tuple(self._cams[self.names[0]].names) if self.names else ()

    def _out_size(self) -> tuple[int, int] | None:
        return self._cams[self.names[0]].out_hw if self.names else None

    def __len__(self) -> int:
        return len(self._anchors)

    @property
    def epoch(self) -> int:
        """The epoch of items asked for by plain index (shared with workers and ``PairSampler``)."""
        return self._epoch_cell.value

    def set_epoch(self, epoch: int) -> None:
        """Call before each epoch's ``iter(loader)``; reaches persistent workers."""
        self._epoch_cell.set(epoch)

    def _draws(self, epoch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole epoch's draw, vectorised once and cached (it is a pure function of the epoch)."""
        cache = self.__dict__.setdefault("_draw_cache", {})
        if epoch not in cache:
            use_high, pick, rev = draw_epoch(
                self._n_high,
                self._n_std,
                self._keys,
                self.seed,
                epoch,
                self.p_high,
                self.reverse_prob,
            )
            if len(cache) >= 2:
                cache.pop(next(iter(cache)))
            cache[epoch] = (use_high, pick, rev)
        return cache[epoch]

    def partner(self, index: int, epoch: int | None = None) -> tuple[str, int, int, str]:
        """``(sequence, i, j, kind)`` for anchor ``index`` at ``epoch`` (a pure function)."""
        e = self.epoch if epoch is None else epoch
        k, i = (int(x) for x in self._anchors[index])
        use_high, pick, _ = self._draws(e)
        kind = "high" if use_high[index] else "standard"
        name = self.names[k]
        j = int(self._index[name].partners(i, kind)[int(pick[index])])
        return name, i, j, kind

    def _resolve(self, key: int | tuple[int, int]) -> tuple[str, int, int, str, bool]:
        index, epoch = key if isinstance(key, tuple) else (key, None)
        index = int(index)
        if epoch is not None and self._epoch_cell.was_set and epoch != self.epoch:
            self._warn_epoch_mismatch(int(epoch))
        e = self.epoch if epoch is None else epoch
        name, i, j, kind = self.partner(index, e)
        reverse = bool(self._draws(e)[2][index])
        return (name, j, i, kind, True) if reverse else (name, i, j, kind, False)

    def _warn_epoch_mismatch(self, key_epoch: int) -> None:
        seen = self.__dict__.setdefault("_epoch_warned", set())
        if (key_epoch, self.epoch) not in seen:
            seen.add((key_epoch, self.epoch))
            log.warning(
                "the sampler asks for epoch %d but set_epoch(%d) was called on the dataset: the "
                "sampler's epoch is used. Build the sampler as PairSampler(dataset) to share one "
                "epoch, or call set_epoch on the sampler too",
                key_epoch,
                self.epoch,
            )

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        return self.__getitems__([key])[0]

    def __getitems__(self, keys: list) -> CollatedBatch:
        """A whole batch at once (the DataLoader calls this with each batch's keys): images are
        decoded straight into one (shared-memory, in a worker) tensor, so no per-item tensors are
        made and ``collate`` has nothing left to copy. Returns a list of per-item views that also
        carries the stacked batch."""
        picks = [self._resolve(k) for k in keys]
        b = len(picks)
        cams0 = self._cams[picks[0][0]]
        shape = (b, 2, len(cams0.src), 3, *cams0.out_hw)
        if any(
            self._cams[p[0]].out_hw != cams0.out_hw or len(self._cams[p[0]].src) != len(cams0.src)
            for p in picks
        ):
            raise PairsError(
                "sequences in one batch give images of different sizes; pass size=(H, W)"
            )
        images = _new_tensor(shape, torch.uint8)
        ims = images.numpy()
        T_rel = np.empty((b, 4, 4))
        reg = self.region
        flow = _new_tensor((b, 2, reg.height, reg.width), torch.float32)
        valid = _new_tensor((b, reg.height, reg.width), torch.bool)
        fl, va = flow.numpy(), valid.numpy()
        frames: dict[str, list[int]] = {}
        for name, i, j, _, _ in picks:
            frames.setdefault(name, []).extend((i, j))
        for name, fs in frames.items():  # a remote root: the batch's images in one round
            self._cams[name].prefetch(self.root[name], fs)
        for k, (name, i, j, _, _) in enumerate(picks):
            seq = self.root[name]
            cams = self._cams[name]
            T_rel[k] = relative_pose(seq.T_map_ego[i], seq.T_map_ego[j])
            fl[k], va[k] = self._flow(name, T_rel[k])
            cams.images(seq, i, ims[k, 0])
            cams.images(seq, j, ims[k, 1])
        batch = {
            "images": images if self.image_dtype == "uint8" else images.float().div_(255.0),
            "T_rel": torch.from_numpy(T_rel.astype(np.float32)),
            "pose3": torch.from_numpy(pose3_of(T_rel).astype(np.float32)),
            "flow": flow,
            "flow_valid": valid,
            "K": torch.stack([self._cams[p[0]].K for p in picks]),
            "T_ego_cam": torch.stack([self._cams[p[0]].T_ego_cam for p in picks]),
            "kind": [p[3] for p in picks],
            "reversed": torch.tensor([p[4] for p in picks], dtype=torch.bool),
            "sequence": [p[0] for p in picks],
            "i": torch.tensor([p[1] for p in picks], dtype=torch.int64),
            "j": torch.tensor([p[2] for p in picks], dtype=torch.int64),
        }
        return CollatedBatch(Batch(batch))

    def _flow(self, name: str, T_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flow ``(2, h, w)`` float32 and mask ``(h, w)`` of one pair, in numpy (cheaper than torch
        for a single pair); equal to ``flow_and_mask`` (tested)."""
        flow = flow_numpy(T_rel, self.grid, self.region, dtype=np.float64)
        valid = flow_mask(flow, self.grid, self.region)
        if self.flow_camera:
            fp = self.__dict__.setdefault("_footprint", {})
            if name not in fp:  # ground points and what the camera sees of them in frame i
                cam = self.root[name].calibration[self.flow_camera]
                pts = ground_points(self.grid, self.region).numpy()
                fp[name] = (pts, camera_footprint_np(pts, cam), cam)
            pts, in_i, cam = fp[name]
            valid &= in_i & camera_footprint_np(pts @ T_rel.T, cam)
        return flow.astype(np.float32), valid


_SMALL_BYTES = 1 << 16


def _unpack_batch(items: list[tuple[str, Any, bool]]) -> Batch:
    out = Batch()
    for k, v, packed in items:
        if packed:
            raw, dtype, shape = v
            out[k] = torch.from_numpy(np.frombuffer(raw, dtype=dtype).reshape(shape).copy())
        else:
            out[k] = v
    return out


class Batch(dict):
    """A batch (a plain ``dict`` for users). When it crosses from a DataLoader worker to the main
    process, its small tensors travel pickled by value instead of as shared-memory file
    descriptors: each of those costs a socket round trip, which dominated small-tensor transfer."""

    def __reduce__(self):
        items = []
        for k, v in self.items():
            if (
                isinstance(v, torch.Tensor)
                and v.numel() * v.element_size() <= _SMALL_BYTES
                and v.device.type == "cpu"
            ):
                a = v.numpy()
                items.append((k, (a.tobytes(), a.dtype.str, a.shape), True))
            else:
                items.append((k, v, False))
        return _unpack_batch, (items,)


class CollatedBatch(list):
    """A batch made by ``PairDataset.__getitems__``: a list of per-item dicts (views into the
    stacked tensors, for any collate function) that also carries the stacked ``batch``, which
    ``collate`` returns as it is."""

    def __init__(self, batch: dict[str, Any]) -> None:
        n = len(batch["i"])
        super().__init__(_item_view(batch, k) for k in range(n))
        self.batch = batch


def _item_view(batch: dict[str, Any], k: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, v in batch.items():
        if isinstance(v, torch.Tensor):
            out[key] = v[k].item() if v.ndim == 1 and key in ("reversed", "i", "j") else v[k]
        else:
            out[key] = v[k]
    return out


def _new_tensor(shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """An empty tensor, in shared memory when inside a DataLoader worker (so sending it costs no copy)."""
    from torch.utils.data import get_worker_info

    if get_worker_info() is not None:
        n = int(np.prod(shape))
        storage = torch.empty(0, dtype=dtype)._typed_storage()._new_shared(n)
        return torch.empty(0, dtype=dtype).new(storage).view(shape)
    return torch.empty(shape, dtype=dtype)


def _stack(vals: list[torch.Tensor]) -> torch.Tensor:
    """``torch.stack``; inside a DataLoader worker straight into shared memory (saves a copy)."""
    if vals[0].device.type != "cpu":
        return torch.stack(vals)
    return torch.stack(vals, out=_new_tensor((len(vals), *vals[0].shape), vals[0].dtype))


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack tensors along a new batch axis; numbers become tensors; strings stay lists.
    A ``CollatedBatch`` (from ``PairDataset.__getitems__``) is returned as it is."""
    if isinstance(items, CollatedBatch):
        return items.batch
    out: dict[str, Any] = Batch()
    for k in items[0]:
        vals = [it[k] for it in items]
        if isinstance(vals[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in vals}
            if len(shapes) > 1:
                raise PairsError(
                    f"the items' {k!r} have different shapes ({', '.join(map(str, sorted(shapes)))}"
                    "): sequences in one batch give images of different sizes; pass size=(H, W)"
                )
            out[k] = _stack(vals)
        elif isinstance(vals[0], (bool, np.bool_)):
            out[k] = torch.tensor(vals, dtype=torch.bool)
        elif isinstance(vals[0], (int, np.integer)):
            out[k] = torch.tensor(vals, dtype=torch.int64)
        elif isinstance(vals[0], float):
            out[k] = torch.tensor(vals)
        else:
            out[k] = vals
    return out
