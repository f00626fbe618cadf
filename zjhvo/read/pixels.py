"""Raw ``sensor_msgs/Image`` pixels -> an encoded image, once, at conversion.

Encodings read: ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``, ``mono16`` (and ``8UC1``,
``8UC3``, ``16UC1``), ``bayer_{rggb,bggr,gbrg,grbg}8`` (demosaiced to colour). Rows may be
padded (``step``); big-endian 16-bit data is swapped. The result is JPEG (``quality``, default
95, without chroma subsampling: 4:4:4 keeps colour detail, about 40 dB PSNR even on noise-like
texture where 4:2:0 stays near 29 dB) or lossless PNG; ``mono16`` is always PNG (JPEG has no
16-bit form).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..errors import SourceError

# ROS names the Bayer pattern by its first row; OpenCV by the second row's middle pixels.
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR,
    "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR,
    "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}
_CHANNELS = {
    "rgb8": 3,
    "bgr8": 3,
    "8UC3": 3,
    "rgba8": 4,
    "bgra8": 4,
    "mono8": 1,
    "8UC1": 1,
    "mono16": 1,
    "16UC1": 1,
    **dict.fromkeys(_BAYER, 1),
}
RAW_ENCODINGS = tuple(_CHANNELS)
CODECS = ("jpeg", "png")


def to_array(msg: Any, topic: str = "") -> np.ndarray:
    """The pixels of an Image message as an OpenCV array: ``(H, W)`` mono (uint8 or uint16) or
    ``(H, W, 3)`` BGR uint8."""
    enc = str(msg.encoding)
    if enc not in _CHANNELS:
        raise SourceError(
            f"raw image encoding {enc!r} is not read",
            topic=topic,
            hint=f"supported: {list(RAW_ENCODINGS)}",
        )
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = _CHANNELS[enc]
    depth = 2 if enc in ("mono16", "16UC1") else 1
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * depth or data.size < step * h:
        raise SourceError(
            f"raw image of {w}x{h} ({enc}, step {step}) holds {data.size} bytes",
            topic=topic,
            hint="the message is damaged",
        )
    rows = data[: step * h].reshape(h, step)[:, : w * ch * depth]
    if depth == 2:
        dt = ">u2" if int(msg.is_bigendian) else "<u2"
        return np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.uint16)
    px = rows.reshape(h, w, ch) if ch > 1 else rows.reshape(h, w)
    if enc in _BAYER:
        return cv2.cvtColor(np.ascontiguousarray(px), _BAYER[enc])
    if enc == "rgb8":
        return np.ascontiguousarray(px[..., ::-1])
    if enc == "rgba8":
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_RGBA2BGR)
    if enc == "bgra8":
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(px)


def demosaic(px: np.ndarray, pattern: str) -> np.ndarray:
    """A one-channel Bayer mosaic ``(H, W)`` -> BGR ``(H, W, 3)``; ``pattern`` names the first two
    pixels of the first row and of the second (``rggb``, ``bggr``, ``gbrg``, ``grbg``)."""
    code = _BAYER.get(f"bayer_{pattern.lower()}8")
    if code is None:
        raise SourceError(
            f"unknown Bayer pattern {pattern!r}", hint="use one of rggb, bggr, gbrg, grbg"
        )
    return cv2.cvtColor(np.ascontiguousarray(px), code)


def encode(px: np.ndarray, codec: str, quality: int = 95) -> tuple[bytes, str]:
    """``(bytes, codec used)``; 16-bit images become PNG whatever ``codec`` says."""
    if codec not in CODECS:
        raise SourceError(f"unknown image codec {codec!r}", hint=f"use one of {CODECS}")
    if px.dtype == np.uint16:
        codec = "png"
    if codec == "jpeg":
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        if px.ndim == 3 and hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
            params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
        ok, buf = cv2.imencode(".jpg", px, params)
    else:
        ok, buf = cv2.imencode(".png", px, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise SourceError(f"OpenCV could not encode a {px.shape} image as {codec}")
    return buf.tobytes(), codec
