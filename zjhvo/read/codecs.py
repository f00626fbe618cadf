"""Cheap structural checks of stored images by codec (JPEG or PNG): signature and size, no decoding.

Stored images are decoded only as the codec the layout names for their camera (``images.h5``
attribute ``codec``, ``jpeg`` when absent), never as whatever the bytes happen to be.
"""

from __future__ import annotations

import zlib
from typing import TYPE_CHECKING

from .jpeg import is_jpeg, jpeg_size

if TYPE_CHECKING:
    import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def is_png(data: bytes | memoryview | np.ndarray) -> bool:
    return bytes(data[:8]) == PNG_SIGNATURE


def png_size(data: bytes | memoryview) -> tuple[int, int] | str:
    """``(width, height)`` from a sound PNG header (signature, IHDR with its CRC, IEND at the end),
    else the reason."""
    b = bytes(data[:33])
    if not is_png(b):
        return "no PNG signature"
    if len(b) < 33 or b[12:16] != b"IHDR" or int.from_bytes(b[8:12], "big") != 13:
        return "PNG without an IHDR header"
    if zlib.crc32(b[12:29]) != int.from_bytes(b[29:33], "big"):
        return "PNG header CRC mismatch"
    if bytes(data[-12:])[4:8] != b"IEND":
        return "no PNG end chunk (truncated image)"
    w, h = int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    if w == 0 or h == 0:
        return f"PNG header gives size {w}x{h}"
    return w, h


def image_size(data: bytes | memoryview, codec: str) -> tuple[int, int] | str:
    """``(width, height)`` of a structurally sound image of ``codec``, else the reason."""
    if codec == "png":
        return png_size(data)
    if codec == "jpeg":
        return jpeg_size(data)
    return f"unknown codec {codec!r}"


def has_codec(data: bytes | memoryview | np.ndarray, codec: str) -> bool:
    """Whether ``data`` starts as an image of ``codec`` does."""
    return is_png(data) if codec == "png" else codec == "jpeg" and is_jpeg(data)
