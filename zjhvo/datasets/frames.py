"""``FrameDataset``: single frames in order (inference, evaluation), or consecutive pairs
``(i, i + stride)`` for running a trained model over a trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from ..errors import ProfileError
from ..geometry import pose3_of, relative_pose
from ..layout.root import Root, open_root
from ..pairs.splits import select_sequences
from .common import CameraSet, set_opencv_threads, to_image_tensor


class FrameDataset(TorchDataset):
    """Items (``mode="frames"``): ``images`` ``(N_cam, 3, H, W)``, ``K`` ``(N_cam, 3, 3)``,
    ``T_ego_cam`` ``(N_cam, 4, 4)``, ``T_map_ego`` ``(4, 4)`` (NaN without pose), ``has_pose``,
    ``t_ns``, ``sequence``, ``frame``.

    ``mode="consecutive"``: pairs ``(i, i + stride)`` within a sequence (both with a pose, unless
    ``require_pose=False``): ``images`` ``(2, N_cam, 3, H, W)``, ``T_rel`` ``(4, 4)``, ``pose3`` ``(3,)``,
    ``t_ns`` ``(2,)``, ``i``, ``j``.
    """

    def __init__(
        self,
        root: str | Path | Root,
        sequences: list[str] | None = None,
        split: str | None = None,
        split_file: str | Path | None = None,
        cameras: str | tuple[str, ...] | None = None,
        size: int | tuple[int, int] | None = None,
        image_dtype: str = "uint8",
        mode: str = "frames",
        stride: int = 1,
        start: int = 0,
        require_pose: bool = True,
        opencv_threads: int | None = 1,
        storage_options: dict[str, Any] | None = None,
        cache_bytes: int | None = None,
    ) -> None:
        if mode not in ("frames", "consecutive"):
            raise ProfileError(f"mode must be 'frames' or 'consecutive', got {mode!r}")
        if image_dtype not in ("uint8", "float32"):
            raise ProfileError("image_dtype must be 'uint8' or 'float32'")
        set_opencv_threads(opencv_threads)
        self.root = open_root(root, storage_options, cache_bytes)
        self.names = select_sequences(self.root, split, split_file, sequences)
        self.mode, self.stride, self.image_dtype = mode, int(stride), image_dtype
        self._cams = {n: CameraSet(self.root[n], cameras, size) for n in self.names}
        rows = []
        for k, n in enumerate(self.names):
            seq = self.root[n]
            if mode == "frames":
                f = np.arange(start, len(seq), self.stride)
            else:
                f = np.arange(start, len(seq) - self.stride, self.stride)
                if require_pose:
                    f = f[seq.has_pose[f] & seq.has_pose[f + self.stride]]
            rows.append(np.stack([np.full(f.size, k), f], 1))
        self._items = np.concatenate(rows) if rows else np.zeros((0, 2), int)

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        first = self._cams[self.names[0]] if self.names else None
        cams = tuple(first.names) if first else ()
        size = first.out_hw if first else None
        how = "frames" if self.mode == "frames" else f"consecutive pairs (i, i + {self.stride})"
        return (
            f"FrameDataset({self.root.url!r}, sequences={len(self.names)}, "
            f"items={len(self)} {how}, cameras={cams}, size={size})"
        )

    def __getitem__(self, idx: int) -> dict[str, Any]:
        k, f = (int(x) for x in self._items[idx])
        name = self.names[k]
        seq = self.root[name]
        cams = self._cams[name]
        # copies: an item's tensors are its own (scaling one K in place leaves the others)
        out: dict[str, Any] = {
            "K": cams.K.clone(),
            "T_ego_cam": cams.T_ego_cam.clone(),
            "sequence": name,
        }
        cams.prefetch(seq, [f] if self.mode == "frames" else [f, f + self.stride])
        if self.mode == "frames":
            out.update(
                images=to_image_tensor(cams.images(seq, f), self.image_dtype),
                T_map_ego=torch.tensor(seq.T_map_ego[f], dtype=torch.float64),
                has_pose=bool(seq.has_pose[f]),
                t_ns=int(seq.t_ns[f]),
                frame=f,
            )
            return out
        j = f + self.stride
        T_rel = relative_pose(seq.T_map_ego[f], seq.T_map_ego[j])
        out.update(
            images=to_image_tensor(
                np.stack([cams.images(seq, f), cams.images(seq, j)]), self.image_dtype
            ),
            T_rel=torch.tensor(T_rel, dtype=torch.float32),
            pose3=torch.tensor(pose3_of(T_rel), dtype=torch.float32),
            t_ns=torch.tensor([seq.t_ns[f], seq.t_ns[j]]),
            i=f,
            j=j,
        )
        return out
