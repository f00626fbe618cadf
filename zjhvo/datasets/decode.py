"""JPEG decoding to a target size by the cheapest exact path.

When the target is at most half (a quarter, an eighth) of the source in both directions and the
source divides evenly, libjpeg's scaled IDCT (OpenCV ``IMREAD_REDUCED_COLOR_f``) decodes straight
to ``1/f`` size, already box-filtered; a pixel-centre-aligned resize then reaches the target:
``INTER_AREA`` for integer ratios, and ``INTER_LINEAR`` for the remaining factor in (1/2, 1]
(where it reads at most two source pixels per output pixel, so the DCT step has done the
anti-aliasing). Every step maps pixel centres as ``c -> (c + 0.5) s - 0.5``, so
``CameraCalibration.resized`` gives the exact intrinsics of the result.

OpenCV's own thread pool is left alone: calling ``cv2.setNumThreads`` in a forked DataLoader
worker after the parent used that pool deadlocks (a known OpenCV problem), so we never do.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import LayoutError
from ..read.codecs import has_codec

_REDUCED = {
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


def reduced_factor(src_wh: tuple[int, int], dst_hw: tuple[int, int] | None) -> int:
    """The largest libjpeg scale factor (1, 2, 4, 8) that is exact and not below the target."""
    if dst_hw is None:
        return 1
    w, h = src_wh
    th, tw = dst_hw
    for f in (8, 4, 2):
        if w % f == 0 and h % f == 0 and w // f >= tw and h // f >= th:
            return f
    return 1


def decode_bgr(
    jpeg: bytes | np.ndarray,
    src_wh: tuple[int, int],
    dst_hw: tuple[int, int] | None,
    codec: str = "jpeg",
) -> np.ndarray:
    """Decode ``jpeg`` (an image of ``codec``: ``jpeg`` or ``png``) of size ``src_wh`` to BGR
    ``(H, W, 3)`` uint8 at ``dst_hw`` (None: as is)."""
    buf = (
        np.frombuffer(jpeg, np.uint8) if isinstance(jpeg, (bytes, bytearray, memoryview)) else jpeg
    )
    if not has_codec(buf, codec):
        raise LayoutError(
            f"a stored image is not a {codec.upper()} (the codec images.h5 names for its camera)",
            hint="run zjhvo validate --decode on the root",
        )
    f = reduced_factor(src_wh, dst_hw) if codec == "jpeg" else 1
    img = cv2.imdecode(buf, _REDUCED[f] if f > 1 else cv2.IMREAD_COLOR)
    if img is None:
        raise LayoutError(
            f"a stored {codec.upper()} does not decode",
            hint="run zjhvo validate --decode on the root",
        )
    if dst_hw is not None and img.shape[:2] != tuple(dst_hw):
        h, w = img.shape[:2]
        integer = h % dst_hw[0] == 0 and w % dst_hw[1] == 0
        shrink_ok = dst_hw[0] * 2 > h and dst_hw[1] * 2 > w  # remaining factor in (1/2, 1]
        interp = cv2.INTER_AREA if integer or not shrink_ok else cv2.INTER_LINEAR
        img = cv2.resize(img, (dst_hw[1], dst_hw[0]), interpolation=interp)
    return img


def decode_resized(
    jpeg: bytes | np.ndarray,
    src_wh: tuple[int, int],
    dst_hw: tuple[int, int] | None,
    codec: str = "jpeg",
) -> np.ndarray:
    """Decode an image of size ``src_wh`` to RGB ``(H, W, 3)`` uint8 at ``dst_hw`` (None: as is)."""
    return cv2.cvtColor(decode_bgr(jpeg, src_wh, dst_hw, codec), cv2.COLOR_BGR2RGB)


def decode_chw_into(
    out: np.ndarray,
    jpeg: bytes | np.ndarray,
    src_wh: tuple[int, int],
    dst_hw: tuple[int, int] | None,
    codec: str = "jpeg",
) -> None:
    """Decode into ``out`` ``(3, H, W)`` uint8 as RGB, in one copy."""
    img = decode_bgr(jpeg, src_wh, dst_hw, codec)
    np.copyto(out, img[:, :, ::-1].transpose(2, 0, 1))
