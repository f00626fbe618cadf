"""Pictures of flow: the standard colour-wheel coding (Baker et al., Middlebury)."""

from __future__ import annotations

import numpy as np


def _wheel() -> np.ndarray:
    ry, yg, gc, cb, bm, mr = 15, 6, 4, 11, 13, 6
    cols: list[tuple[float, float, float]] = []
    cols += [(255, 255 * i / ry, 0) for i in range(ry)]
    cols += [(255 - 255 * i / yg, 255, 0) for i in range(yg)]
    cols += [(0, 255, 255 * i / gc) for i in range(gc)]
    cols += [(0, 255 - 255 * i / cb, 255) for i in range(cb)]
    cols += [(255 * i / bm, 0, 255) for i in range(bm)]
    cols += [(255, 0, 255 - 255 * i / mr) for i in range(mr)]
    return np.array(cols, dtype=np.float64)


_WHEEL = _wheel()


def flow_to_rgb(
    flow: np.ndarray, valid: np.ndarray | None = None, max_mag: float | None = None
) -> np.ndarray:
    """``(2, h, w)`` flow -> ``(h, w, 3)`` uint8 colour-wheel image (hue = direction, saturation =
    magnitude relative to ``max_mag``, default the largest valid magnitude); invalid cells black."""
    fu, fv = np.asarray(flow[0], float), np.asarray(flow[1], float)
    mag = np.hypot(fu, fv)
    ok = np.ones_like(mag, bool) if valid is None else np.asarray(valid, bool)
    m = max_mag if max_mag is not None else (float(mag[ok].max()) if ok.any() else 1.0)
    m = max(m, 1e-9)
    rad = np.clip(mag / m, 0, 1)
    ang = np.arctan2(-fv, -fu) / np.pi
    fk = (ang + 1) / 2 * (len(_WHEEL) - 1)
    k0 = np.floor(fk).astype(int)
    k1 = (k0 + 1) % len(_WHEEL)
    f = (fk - k0)[..., None]
    col = (1 - f) * _WHEEL[k0] / 255 + f * _WHEEL[k1] / 255
    col = 1 - rad[..., None] * (1 - col)
    out = (col * 255).astype(np.uint8)
    out[~ok] = 0
    return out


def flow_legend(size: int = 64) -> np.ndarray:
    """``(size, size, 3)`` uint8: the colour wheel itself (a cell's colour for a flow pointing from
    the centre to it; +u right, +v down), to show beside coded flow."""
    c = (size - 1) / 2
    v, u = np.mgrid[0:size, 0:size].astype(float)
    fu, fv = u - c, v - c
    inside = np.hypot(fu, fv) <= c
    img = flow_to_rgb(np.stack([fu, fv]), inside, max_mag=c)
    img[~inside] = 255
    return img
