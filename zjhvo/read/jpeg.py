"""A cheap structural check of JPEG bytes: markers, frame header, size. No decoding."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_STANDALONE = {0x01, *range(0xD0, 0xD8)}


def is_jpeg(data: bytes | memoryview | np.ndarray) -> bool:
    """Whether ``data`` starts as a JPEG does (SOI then a marker): stored images are decoded only
    as the codec the layout names, never as whatever format the bytes happen to be."""
    head = bytes(data[:3])
    return head == b"\xff\xd8\xff"


def jpeg_size(data: bytes | memoryview) -> tuple[int, int] | str:
    """``(width, height)`` of a structurally sound baseline/progressive JPEG, else the reason.

    Checks the SOI marker, walks the marker segments up to the frame header (SOFn), requires a
    start-of-scan after it and the EOI marker at the end (trailing zero padding allowed).
    """
    b = bytes(data[:2]) if isinstance(data, memoryview) else data[:2]
    n = len(data)
    if n < 4 or b != b"\xff\xd8":
        return "no JPEG start-of-image marker"
    end = n
    while end > 2 and data[end - 1] == 0:
        end -= 1
    if data[end - 2] != 0xFF or data[end - 1] != 0xD9:
        return "no JPEG end-of-image marker (truncated image)"
    i = 2
    size: tuple[int, int] | None = None
    while i + 4 <= end:
        if data[i] != 0xFF:
            return f"bad JPEG marker at byte {i}"
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _STANDALONE:
            i += 2
            continue
        seg = (data[i + 2] << 8) | data[i + 3]
        if seg < 2 or i + 2 + seg > end:
            return f"JPEG segment at byte {i} runs past the end"
        if marker in _SOF:
            if seg < 8:
                return "JPEG frame header too short"
            h = (data[i + 5] << 8) | data[i + 6]
            w = (data[i + 7] << 8) | data[i + 8]
            if w == 0 or h == 0:
                return f"JPEG frame header gives size {w}x{h}"
            size = (w, h)
        elif marker == 0xDA:  # start of scan: entropy-coded data follows
            if size is None:
                return "JPEG scan before any frame header"
            return size
        elif marker == 0xD9:
            return "JPEG ends before any scan"
        i += 2 + seg
    return "JPEG has no start-of-scan"
