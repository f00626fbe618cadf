"""What the frame and pair datasets share: sequence selection, camera geometry after resize."""

from __future__ import annotations

import numpy as np
import torch

from ..calibration import CameraCalibration
from ..errors import LayoutError, ProfileError
from ..layout.root import Sequence
from .decode import decode_chw_into, decode_resized


def set_opencv_threads(n: int | None) -> None:
    """Size OpenCV's pool in this process (call before DataLoader workers fork; see PairDataset)."""
    if n is not None:
        from torch.utils.data import get_worker_info

        if get_worker_info() is None:  # never inside a forked worker: that can deadlock
            import cv2

            cv2.setNumThreads(int(n))


def camera_names(cameras: str | tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    """A camera name or names as a tuple: a string is *one* camera, never its characters."""
    if cameras is None:
        return ()
    if isinstance(cameras, str):
        return (cameras,)
    names = tuple(cameras)
    if not all(isinstance(c, str) for c in names):
        raise ProfileError(f"cameras must be a name or a sequence of names, got {cameras!r}")
    return names


def image_size(size: object) -> tuple[int, int] | None:
    """``size`` as ``(height, width)``: one int is a square, ``None`` the stored size; anything
    else (a float, a bool, three numbers, a non-positive side) is a ``ProfileError``."""
    if size is None:
        return None
    if isinstance(size, bool) or not isinstance(size, (int, tuple, list)):
        raise ProfileError(
            f"size must be (height, width) or one int for a square, got {size!r}",
            hint="e.g. size=(224, 384) or size=224",
        )
    hw = (size, size) if isinstance(size, int) else tuple(size)
    if len(hw) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) for x in hw):
        raise ProfileError(
            f"size must be (height, width) or one int for a square, got {size!r}",
            hint="e.g. size=(224, 384) or size=224",
        )
    if min(hw) < 1:
        raise ProfileError(f"size must be (height, width) with both >= 1, got {size!r}")
    return (int(hw[0]), int(hw[1]))


class CameraSet:
    """The chosen cameras of one sequence, resized (and optionally cropped) to the output size."""

    def __init__(
        self,
        seq: Sequence,
        cameras: str | tuple[str, ...] | None,
        size: int | tuple[int, int] | None,
        crop: tuple[int, int, int, int] | None = None,
    ) -> None:
        rig = seq.calibration
        self.names = camera_names(cameras) or rig.names
        unknown = [c for c in self.names if c not in rig.names]
        if unknown:
            raise LayoutError(
                f"no camera {unknown} in this sequence",
                path=seq.dir,
                hint=f"cameras here: {list(rig.names)}",
            )
        size = image_size(size)
        self.src = [rig[c] for c in self.names]
        self.size = size
        self.crop = crop
        out: list[CameraCalibration] = []
        for c in self.src:
            cc = c.resized(size[1], size[0]) if size else c
            if crop:
                top, left, h, w = crop
                cc = cc.cropped(left, top, w, h)
            out.append(cc)
        self.out = out
        self.K = torch.tensor(np.stack([c.K for c in out]), dtype=torch.float32)
        self.T_ego_cam = torch.tensor(np.stack([c.T_ego_cam for c in out]), dtype=torch.float32)

    @property
    def out_hw(self) -> tuple[int, int]:
        return (self.out[0].height, self.out[0].width)

    def prefetch(self, seq: Sequence, frames: list[int]) -> None:
        """Fetch the chosen cameras' images of ``frames`` together (a remote root: concurrent
        ranged GETs; a folder: nothing to do)."""
        seq.prefetch([(c.name, int(f)) for f in frames for c in self.src])

    def images(self, seq: Sequence, frame: int, out: np.ndarray | None = None) -> np.ndarray:
        """``(N_cam, 3, H, W)`` uint8 (written into ``out`` when given)."""
        if out is None:
            out = np.empty((len(self.src), 3, *self.out_hw), np.uint8)
        for k, c in enumerate(self.src):
            jpg = seq.jpeg_array(c.name, frame)
            codec = seq.codec(c.name)
            if self.crop:
                top, left, h, w = self.crop
                im = decode_resized(jpg, (c.width, c.height), self.size, codec)[
                    top : top + h, left : left + w
                ]
                np.copyto(out[k], im.transpose(2, 0, 1))
            else:
                decode_chw_into(out[k], jpg, (c.width, c.height), self.size, codec)
        return out


def to_image_tensor(a: np.ndarray, dtype: str) -> torch.Tensor:
    t = torch.from_numpy(a)
    return t if dtype == "uint8" else t.float().div_(255.0)
