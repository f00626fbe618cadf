"""The dense BEV flow of a relative pose, in closed form, for numpy and torch.

Convention (DESIGN "BEV flow ground truth")
-------------------------------------------
For the cell (u, v): ``p = [(o_y - v) r, s (u - o_x) r, 0, 1]`` (ego i), ``p' = T_rel @ p`` (ego j),
``u' = o_x + s p'_y / r``, ``v' = o_y - p'_x / r``; ``flow[0] = u' - u``, ``flow[1] = v' - v``;
``s = grid.sign`` (+1 for the ``paper`` convention, DESIGN's formula; -1 for ``top-view``).
``T_rel = inv(T_map_ego[j]) @ T_map_ego[i]`` maps ego i into ego j. Arrays are ``(2, H, W)``
per pair and ``(B, 2, H, W)`` per batch, float32 by default. Because ``p`` lies on the ground,
the flow is an affine function of (u, v), so it is computed with broadcasting, no loops.

Validity: a cell is valid when its target ``(u', v')`` lies inside the region's cells,
``-0.5 <= u' - u0 < w - 0.5`` and likewise for ``v'`` (a target that falls in some cell), and,
when a camera is given, when the ground point is seen by that camera in both frames.
"""

from __future__ import annotations

import sys
from functools import lru_cache
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ..errors import ShapeError
from .grid import BevGrid, Region

if TYPE_CHECKING:
    import torch

    from ..calibration import CameraCalibration


def _is_tensor(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch for numpy input)."""
    torch_mod = sys.modules.get("torch")
    return torch_mod is not None and isinstance(x, torch_mod.Tensor)


def affine_coefficients(T: np.ndarray | torch.Tensor, grid: BevGrid):
    """Per pair ``C`` ``(B, 2, 3)`` with ``flow_u = C[0] . (1, u, v)`` and ``flow_v = C[1] . (1, u, v)``.

    From DESIGN's formula with ``p`` on the ground and ``s = grid.sign``: ``flow_u = o_x
    + s R10 (o_y - v) + R11 (u - o_x) + s t_y / r - u`` and ``flow_v = o_y - R00 (o_y - v)
    - s R01 (u - o_x) - t_x / r - v``.
    """
    r, ox, oy, s = grid.resolution_m, grid.o_x, grid.o_y, grid.sign
    R00, R01, R10, R11 = T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1]
    tx, ty = T[..., 0, 3], T[..., 1, 3]
    cu = (ox + s * R10 * oy - R11 * ox + s * ty / r, R11 - 1, -s * R10)
    cv = (oy - R00 * oy + s * R01 * ox - tx / r, -s * R01, R00 - 1)
    if _is_tensor(T):
        import torch

        return torch.stack([torch.stack(cu, -1), torch.stack(cv, -1)], -2)
    return np.stack([np.stack(cu, -1), np.stack(cv, -1)], -2)


def flow_numpy(
    T_rel: np.ndarray, grid: BevGrid, region: str | Region = "full", dtype=np.float32
) -> np.ndarray:
    """Flow ``(2, h, w)`` (or ``(B, 2, h, w)`` for ``T_rel`` ``(B, 4, 4)``) of the region's cells."""
    T = np.asarray(T_rel, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3):
        raise ShapeError(f"T_rel has shape {T.shape}, expected (4, 4) or (B, 4, 4)")
    reg = grid.region(region)
    single = T.ndim == 2
    C = affine_coefficients(T[None] if single else T, grid)  # (B, 2, 3)
    out = (C @ _basis_np(reg)).reshape(-1, 2, reg.height, reg.width).astype(dtype)
    return out[0] if single else out


@lru_cache(maxsize=16)
def _basis_np(reg: Region) -> np.ndarray:
    """``(3, h*w)`` rows ``1, u, v`` of the region's cells (read-only, cached)."""
    v, u = np.meshgrid(
        np.arange(reg.v0, reg.v0 + reg.height, dtype=np.float64),
        np.arange(reg.u0, reg.u0 + reg.width, dtype=np.float64),
        indexing="ij",
    )
    basis = np.stack([np.ones_like(u), u, v]).reshape(3, -1)
    basis.setflags(write=False)
    return basis


def _cells(reg: Region, device: Any, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Column ``u`` and row ``v`` grid coordinates ``(h, w)`` of the region's cells."""
    import torch

    v = (
        torch.arange(reg.v0, reg.v0 + reg.height, device=device, dtype=dtype)
        .view(-1, 1)
        .expand(reg.height, reg.width)
    )
    u = (
        torch.arange(reg.u0, reg.u0 + reg.width, device=device, dtype=dtype)
        .view(1, -1)
        .expand(reg.height, reg.width)
    )
    return u, v


def _basis(reg: Region, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    import torch

    u, v = _cells(reg, device, dtype)
    return torch.stack([torch.ones_like(u), u, v]).reshape(3, -1)


def flow_torch(
    T_rel: torch.Tensor,
    grid: BevGrid,
    region: str | Region = "full",
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Flow ``(B, 2, h, w)`` for ``T_rel`` ``(B, 4, 4)`` on ``T_rel``'s device.

    The per-pair affine coefficients are formed in float64 (float32 on devices without it) and
    the dense field is one batched matmul in the output dtype (default: ``T_rel``'s floating
    dtype; float32 for integer input). float32 results agree with float64 to ~1e-5 px.
    """
    import torch

    if T_rel.ndim != 3 or T_rel.shape[-2:] != (4, 4):
        raise ShapeError(f"T_rel has shape {tuple(T_rel.shape)}, expected (B, 4, 4)")
    out_dtype = dtype or (T_rel.dtype if T_rel.is_floating_point() else torch.float32)
    work = torch.float64 if T_rel.device.type != "mps" else torch.float32
    reg = grid.region(region)
    C = affine_coefficients(T_rel.to(work), grid).to(out_dtype)  # (B, 2, 3)
    flow = torch.matmul(C, _basis(reg, T_rel.device, out_dtype))  # (B, 2, h*w)
    return flow.view(-1, 2, reg.height, reg.width)


def flow_mask(flow: torch.Tensor | np.ndarray, grid: BevGrid, region: str | Region = "full"):
    """Valid ``(…, h, w)`` bool: the target of each cell lies inside the region's cells."""
    reg = grid.region(region)
    h, w = flow.shape[-2:]
    if (h, w) != (reg.height, reg.width):
        raise ShapeError(f"flow is {h}x{w} but region {reg.name} is {reg.height}x{reg.width}")
    uu: torch.Tensor | np.ndarray
    vv: torch.Tensor | np.ndarray
    if _is_tensor(flow):
        import torch

        t = cast("torch.Tensor", flow)
        uu = torch.arange(w, device=t.device, dtype=t.dtype).view(1, w)
        vv = torch.arange(h, device=t.device, dtype=t.dtype).view(h, 1)
    else:
        a = cast(np.ndarray, flow)
        uu = np.arange(w, dtype=a.dtype).reshape(1, w)
        vv = np.arange(h, dtype=a.dtype).reshape(h, 1)
    tu = flow[..., 0, :, :] + uu
    tv = flow[..., 1, :, :] + vv
    return (tu >= -0.5) & (tu < w - 0.5) & (tv >= -0.5) & (tv < h - 0.5)


def ground_points(
    grid: BevGrid, region: str | Region = "full", device=None, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """Ego coordinates ``(h, w, 4)`` of the region's cells on the ground (z = 0, homogeneous);
    ``dtype`` default float64."""
    import torch

    reg = grid.region(region)
    u, v = _cells(reg, device, dtype or torch.float64)
    x = (grid.o_y - v) * grid.resolution_m
    y = grid.sign * (u - grid.o_x) * grid.resolution_m
    return torch.stack([x, y, torch.zeros_like(x), torch.ones_like(x)], dim=-1)


def _seen(pc, K, width: int, height: int):
    """Bool ``(…)``: camera-frame points ``(…, 4)`` in front of the camera and inside its image
    (numpy or torch, whichever ``pc`` is)."""
    xp: Any = sys.modules["torch"] if _is_tensor(pc) else np
    z = pc[..., 2]
    front = z > 1e-6
    pix = pc[..., :3] @ K.T
    zs = xp.where(front, z, 1.0)
    uu, vv = pix[..., 0] / zs, pix[..., 1] / zs
    return front & (uu >= -0.5) & (uu < width - 0.5) & (vv >= -0.5) & (vv < height - 0.5)


def camera_footprint(
    points_ego: torch.Tensor,
    cam: CameraCalibration,
    T_ego_cam: torch.Tensor | None = None,
    K: torch.Tensor | None = None,
) -> torch.Tensor:
    """Bool ``(…)``: ego points ``(…, 4)`` in front of ``cam`` and inside its image."""
    import torch

    dev, dt = points_ego.device, points_ego.dtype
    T = (
        torch.tensor(np.array(cam.T_ego_cam), device=dev, dtype=dt)
        if T_ego_cam is None
        else T_ego_cam.to(dev, dt)
    )
    Kt = torch.tensor(np.array(cam.K), device=dev, dtype=dt) if K is None else K.to(dev, dt)
    return _seen(points_ego @ torch.linalg.inv(T).T, Kt, cam.width, cam.height)


def camera_footprint_np(points_ego: np.ndarray, cam: CameraCalibration) -> np.ndarray:
    """``camera_footprint`` in numpy (cheaper for a single pair): bool ``(…)`` for ``(…, 4)``."""
    from ..geometry import se3_inverse

    return _seen(points_ego @ se3_inverse(cam.T_ego_cam).T, cam.K, cam.width, cam.height)


def flow_and_mask(
    T_rel: torch.Tensor,
    grid: BevGrid,
    region: str | Region = "full",
    camera: CameraCalibration | None = None,
    dtype: torch.dtype | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(flow (B, 2, h, w), valid (B, h, w))``; with ``camera``, valid also needs the ground point
    seen by that camera in frame i and its image ``T_rel @ p`` seen in frame j."""
    import torch

    flow = flow_torch(T_rel, grid, region, dtype)
    valid = flow_mask(flow, grid, region)
    if camera is not None:
        p = ground_points(grid, region, device=T_rel.device, dtype=torch.float64)
        in_i = camera_footprint(p, camera)
        pj = torch.einsum("bij,hwj->bhwi", T_rel.to(torch.float64), p)
        in_j = camera_footprint(pj, camera)
        valid = valid & in_i.unsqueeze(0) & in_j
    return flow, valid
