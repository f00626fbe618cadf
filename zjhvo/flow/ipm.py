"""Inverse perspective mapping: camera images warped onto the BEV ground grid (kornia), and the
photometric check that proves a flow convention against the images.

Convention: the homography ``H_img_bev`` maps region cell coordinates ``(u - u0, v - v0, 1)`` to
image pixels (OpenCV pixel centres), through the ground point ``p(u, v)`` of DESIGN's formula.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from ..calibration import CameraCalibration
from ..geometry import se3_inverse
from .grid import BevGrid, Region
from .render import camera_footprint, flow_mask, flow_torch, ground_points


def bev_homography(
    cam: CameraCalibration, grid: BevGrid, region: str | Region = "full"
) -> np.ndarray:
    """``H_img_bev`` (3, 3): region cell (u - u0, v - v0) -> pixel of ``cam`` (ground plane z = 0)."""
    reg = grid.region(region)
    r, s = grid.resolution_m, grid.sign
    # cell (a, b) of the region = grid cell (u0 + a, v0 + b) -> ego (x, y, 1)
    A = np.array(
        [
            [0.0, -r, (grid.o_y - reg.v0) * r],
            [s * r, 0.0, s * (reg.u0 - grid.o_x) * r],
            [0.0, 0.0, 1.0],
        ]
    )
    T_cam_ego = se3_inverse(cam.T_ego_cam)
    M = np.column_stack([T_cam_ego[:3, 0], T_cam_ego[:3, 1], T_cam_ego[:3, 3]])
    return cam.K @ M @ A


def warp_to_bev(
    images: torch.Tensor,
    H_img_bev: torch.Tensor | np.ndarray,
    grid: BevGrid,
    region: str | Region = "full",
    supersample: int = 1,
) -> torch.Tensor:
    """Images ``(B, C, H, W)`` float -> BEV ``(B, C, h, w)`` by ``kornia.geometry.warp_perspective``.

    ``supersample > 1`` warps onto an ``s`` times finer grid and averages ``s x s`` blocks, which
    removes the aliasing of thin ground markings when cells are coarser than image pixels.
    """
    from kornia.geometry.transform import warp_perspective

    reg = grid.region(region)
    Hm = torch.as_tensor(H_img_bev, dtype=torch.float64, device=images.device)
    if Hm.ndim == 2:
        Hm = Hm.expand(images.shape[0], 3, 3)
    s = int(supersample)
    if s > 1:
        # fine cell (a', b') covers coarse cell ((a' - (s-1)/2) / s, ...) : compose with that map
        S = torch.tensor(
            [[1 / s, 0, -(s - 1) / (2 * s)], [0, 1 / s, -(s - 1) / (2 * s)], [0, 0, 1]],
            dtype=torch.float64,
            device=images.device,
        )
        Hm = Hm @ S
    M = torch.linalg.inv(Hm).to(images.dtype)  # kornia wants src (image) -> dst (BEV)
    out = warp_perspective(
        images,
        M,
        (reg.height * s, reg.width * s),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=True,
    )
    return F.avg_pool2d(out, s) if s > 1 else out


def sample_at_flow(bev_j: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """``bev_j`` ``(B, C, h, w)`` sampled bilinearly at ``(u + flow_u, v + flow_v)`` -> ``(B, C, h, w)``."""
    b, _, h, w = bev_j.shape
    vv, uu = torch.meshgrid(
        torch.arange(h, device=flow.device, dtype=flow.dtype),
        torch.arange(w, device=flow.device, dtype=flow.dtype),
        indexing="ij",
    )
    tu = uu + flow[:, 0]
    tv = vv + flow[:, 1]
    g = torch.stack([2 * tu / (w - 1) - 1, 2 * tv / (h - 1) - 1], dim=-1)
    return F.grid_sample(
        bev_j, g.to(bev_j.dtype), mode="bilinear", padding_mode="zeros", align_corners=True
    )


@dataclass(frozen=True, slots=True)
class PhotometricCheck:
    """Mean absolute BEV photometric error (0-255 scale) under each flow hypothesis: the ground
    truth, zero flow, the inverse motion, u/v swapped, and the other axis convention (mirrored)."""

    true: float
    zero: float
    inverted: float
    swapped: float
    cells: int
    mirrored: float = float("nan")

    ALTERNATIVES = ("zero", "inverted", "swapped", "mirrored")
    # the verdict: each of these must be this much worse than the ground truth ("mirrored" equals
    # the truth for straight motion, so it only informs)
    JUDGED = ("zero", "inverted", "swapped")
    PASS_RATIO = 1.2

    def ratios(self) -> dict[str, float]:
        return {k: getattr(self, k) / max(self.true, 1e-9) for k in self.ALTERNATIVES}

    def verdict(self) -> tuple[bool, str]:
        """``(passed, one line)`` of this one resolution: PASS when the ground truth explains the
        images clearly better than every alternative (finite ratios >= ``PASS_RATIO``); else FAIL,
        saying which wins. The previews' verdict is ``zjhvo.flow.verdict.judge_flow``, which also
        tries finer grids and nearby poses before it calls a flow wrong."""
        if not self.cells or self.true != self.true:
            return (
                False,
                "FAIL: no ground cell is seen in both frames (check the camera, region and grid)",
            )
        r = {k: v for k, v in self.ratios().items() if v == v and k in self.JUDGED}
        if not r:
            return False, "FAIL: no alternative could be scored (too few cells seen in both frames)"
        worst = min(r, key=lambda k: r[k])
        if r[worst] >= self.PASS_RATIO:
            return (
                True,
                f"PASS: the ground truth explains the images best ({worst} x{r[worst]:.1f} worse)",
            )
        if worst == "zero":
            return False, (
                f"FAIL: zero flow explains the images about as well or better (zero x{r['zero']:.1f}): "
                "the motion is small against the cells; use a finer grid (--resolution-m) or a pair "
                "further apart"
            )
        return (
            False,
            f"FAIL: the {worst} hypothesis fits about as well (x{r[worst]:.1f}): check calibration and poses",
        )


def pixels_per_cell(
    cam: CameraCalibration, grid: BevGrid, region: str | Region = "full"
) -> torch.Tensor:
    """``(h, w)`` float64: how many pixels of ``cam`` one cell spans in its shortest direction
    (the smaller singular value of the Jacobian of ``H_img_bev`` at the cell; 0 where the cell is
    behind the camera). Below ~0.5 one pixel covers several cells: the warp there only smears
    the pixel along its ray (the far field, the horizon, the sky), so it says nothing at the
    grid's scale about where the ground went."""
    reg = grid.region(region)
    H = bev_homography(cam, grid, reg)
    b, a = np.mgrid[0 : reg.height, 0 : reg.width].astype(np.float64)
    w = H[2, 0] * a + H[2, 1] * b + H[2, 2]
    x = (H[0, 0] * a + H[0, 1] * b + H[0, 2]) / np.where(w == 0, 1.0, w)
    y = (H[1, 0] * a + H[1, 1] * b + H[1, 2]) / np.where(w == 0, 1.0, w)
    J = (
        np.stack(
            [
                np.stack([H[0, 0] - x * H[2, 0], H[0, 1] - x * H[2, 1]], -1),
                np.stack([H[1, 0] - y * H[2, 0], H[1, 1] - y * H[2, 1]], -1),
            ],
            -2,
        )
        / np.where(w == 0, 1.0, w)[..., None, None]
    )
    sv = np.linalg.svd(J, compute_uv=False)[..., -1]
    return torch.as_tensor(np.where(w > 0, sv, 0.0))


# cells where one pixel covers more than this many cells are not scored (see pixels_per_cell)
MIN_PIXELS_PER_CELL = 0.5


def bevs_to_score(
    img_i: np.ndarray,
    img_j: np.ndarray,
    cam: CameraCalibration,
    grid: BevGrid,
    region: str | Region,
    supersample: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(bev (2, 3, h, w) float, seen (h, w) bool, scored (h, w) bool)``: both images warped to
    the BEV (0-255), the cells in the camera's view, and the cells fit to score: seen, their
    whole supersampled footprint inside both images, and resolved (``MIN_PIXELS_PER_CELL``)."""
    ims = torch.stack([torch.as_tensor(img_i), torch.as_tensor(img_j)]).permute(0, 3, 1, 2).float()
    bev = warp_to_bev(ims, bev_homography(cam, grid, region), grid, region, supersample)
    seen = camera_footprint(ground_points(grid, region), cam)
    inside = F.avg_pool2d(bev.amax(1, keepdim=True).gt(0).float(), 3, 1, 1)[:, 0] > 0.999
    resolved = pixels_per_cell(cam, grid, region) >= MIN_PIXELS_PER_CELL
    return bev, seen, seen & inside[0] & inside[1] & resolved


def flow_error(
    bev_i: torch.Tensor, bev_j: torch.Tensor, scored: torch.Tensor, fl: torch.Tensor, grid, region
) -> tuple[float, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean |BEV_i - BEV_j(flow)| over the scored cells whose target is scored too:
    ``(error, valid (h, w), diff (h, w), warped (3, h, w))``; NaN error when no cell qualifies.
    ``bev_*``: ``(1, 3, h, w)``; ``fl``: ``(1, 2, h, w)`` cells."""
    scored_f = scored.to(torch.float32)[None, None]
    seen_j = sample_at_flow(scored_f, fl)[0, 0] > 0.999
    valid = flow_mask(fl, grid, region)[0] & scored & seen_j
    warped = sample_at_flow(bev_j, fl)[0]
    diff = (warped - bev_i[0]).abs().mean(0)
    err = float(diff[valid].mean()) if valid.any() else float("nan")
    return err, valid, diff, warped


def photometric_check(
    img_i: np.ndarray,
    img_j: np.ndarray,
    T_rel: np.ndarray,
    cam: CameraCalibration,
    grid: BevGrid,
    region: str | Region = "full",
    supersample: int = 4,
) -> tuple[PhotometricCheck, dict[str, torch.Tensor]]:
    """Warp both images to BEV, then compare BEV_i with BEV_j sampled at each convention's flow.

    ``img_*``: ``(H, W, 3)`` uint8. Returns the errors and the tensors used (for previews).
    Each hypothesis is scored on the cells seen by ``cam`` and resolved by it (one pixel covers
    at most ``1 / MIN_PIXELS_PER_CELL`` cells: the far field, the horizon and the sky are left
    out) whose target, under that hypothesis, is inside the region and scored too.
    """
    bev, seen, scored = bevs_to_score(img_i, img_j, cam, grid, region, supersample)
    bev_i, bev_j = bev[:1], bev[1:]
    T = torch.as_tensor(T_rel, dtype=torch.float64)[None]
    flows = {
        "true": flow_torch(T, grid, region),
        "zero": torch.zeros(1, 2, *scored.shape),
        "inverted": flow_torch(torch.linalg.inv(T), grid, region),
    }
    flows["swapped"] = flows["true"][:, [1, 0]]
    other = replace(grid, convention="top-view" if grid.convention == "paper" else "paper")
    flows["mirrored"] = flow_torch(T, other, region)
    errs: dict[str, float] = {}
    cells = 0
    # the IPM images show ground the camera sees: sky and cells behind it are masked out
    seen_f = seen.to(bev.dtype)
    out: dict[str, torch.Tensor] = {
        "bev_i": bev_i[0] * seen_f,
        "bev_j": bev_j[0] * seen_f,
        "footprint": scored,
        "seen": seen,
    }
    for name, fl in flows.items():
        errs[name], valid, diff, warped = flow_error(bev_i, bev_j, scored, fl, grid, region)
        if name == "true":
            cells = int(valid.sum())
            out.update({"flow": fl[0], "valid": valid, "warped": warped, "diff": diff * valid})
    return PhotometricCheck(
        errs["true"], errs["zero"], errs["inverted"], errs["swapped"], cells, errs["mirrored"]
    ), out
