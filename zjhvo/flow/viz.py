"""Pictures of flow: the standard colour-wheel coding (Baker et al., Middlebury)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .grid import BevGrid, Region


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


def region_extent_m(grid: BevGrid, region: str | Region = "full") -> list[float]:
    """``[left, right, bottom, top]`` in metres of the region's cells drawn with ``imshow``
    (``origin="upper"``): horizontal = ``(u - o_x) r`` (the robot's left for ``paper``, its
    right for ``top-view``), vertical = forward ``(o_y - v) r``; cell edges, not centres."""
    reg = grid.region(region)
    r = grid.resolution_m
    return [
        (reg.u0 - 0.5 - grid.o_x) * r,
        (reg.u0 + reg.width - 0.5 - grid.o_x) * r,
        (grid.o_y - reg.v0 - reg.height + 0.5) * r,
        (grid.o_y - reg.v0 + 0.5) * r,
    ]


def label_bev_axes(ax: Any, grid: BevGrid, fontsize: float = 8) -> None:
    """Axis labels in metres for a BEV panel drawn with ``region_extent_m``, and the ego marker
    (a red triangle at the origin, pointing forward)."""
    side = "left" if grid.convention == "paper" else "right"
    ax.set_xlabel(f"metres, +u = robot's {side} ({grid.convention} grid)", fontsize=fontsize)
    ax.set_ylabel("metres forward", fontsize=fontsize)
    ax.tick_params(labelsize=fontsize)
    ax.plot([0], [0], marker="^", color="red", markersize=9, markeredgecolor="white")


def draw_flow(
    ax: Any,
    flow: np.ndarray,
    valid: np.ndarray | None,
    grid: BevGrid,
    region: str | Region = "full",
    fontsize: float = 8,
) -> float:
    """Draw ``(2, h, w)`` flow (cells) of ``region`` on ``ax``: colour wheel coding, axes in
    metres, the ego marker and the wheel as a legend inset (top right) whose rim is the
    largest valid magnitude. Returns that magnitude (cells)."""
    ok = np.ones(flow.shape[1:], bool) if valid is None else np.asarray(valid, bool)
    mag = np.hypot(flow[0], flow[1])
    m = float(mag[ok].max()) if ok.any() else 0.0
    ext = region_extent_m(grid, region)
    ax.imshow(flow_to_rgb(flow, ok, max(m, 1e-9)), extent=ext, origin="upper")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    label_bev_axes(ax, grid, fontsize)
    ins = ax.inset_axes([0.78, 0.74, 0.2, 0.2])
    ins.imshow(flow_legend(64))
    ins.set_xticks([])
    ins.set_yticks([])
    ins.set_xlabel(
        f"rim {m:.2g} cells\n= {m * grid.resolution_m:.2g} m",
        fontsize=fontsize - 1,
        labelpad=1,
        bbox={"facecolor": "white", "edgecolor": "none", "pad": 1},
    )
    return m


def zoom_to(ax: Any, mask: np.ndarray, grid: BevGrid, region: str | Region = "full") -> None:
    """Limit a BEV panel (drawn with ``region_extent_m``) to the cells of ``mask`` ``(h, w)``,
    padded by a quarter of its size (at least 4 cells), squared up; unchanged when empty."""
    vv, uu = np.nonzero(np.asarray(mask, bool))
    if uu.size == 0:
        return
    reg, r = grid.region(region), grid.resolution_m
    x0 = (reg.u0 + uu.min() - 0.5 - grid.o_x) * r
    x1 = (reg.u0 + uu.max() + 0.5 - grid.o_x) * r
    y0 = (grid.o_y - reg.v0 - vv.max() - 0.5) * r
    y1 = (grid.o_y - reg.v0 - vv.min() + 0.5) * r
    half = max(x1 - x0, y1 - y0) * 0.75 + 4 * r
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    ext = region_extent_m(grid, region)
    ax.set_xlim(max(ext[0], cx - half), min(ext[1], cx + half))
    ax.set_ylim(max(ext[2], cy - half), min(ext[3], cy + half))
