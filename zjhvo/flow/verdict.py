"""The verdict of a flow preview: does the ground-truth flow of a pair agree with its images?

Three answers, never a guess:

- ``pass``: on the export grid the flow explains the images clearly better (``PASS_RATIO``)
  than zero, inverted and swapped flow, and no nearby pose explains them better.
- ``coarse`` (a PASS, said as such): the flow agrees with the images, but the export grid's
  cells are too coarse for the scene's texture to tell it from zero flow; the verdict names the
  resolution (metres per cell) at which the check resolves it (``--resolution-m``).
- ``fail``: the flow disagrees with the images: a nearby pose (named, in metres and degrees)
  explains them better, or no resolution tried tells the flow from the alternatives. Check the
  calibration and the poses.

The checks at other resolutions use a ``LADDER_CELLS``-square grid centred on the ego (same
convention), halving the cell size from the export grid's down to ``FINEST_M``. The pose check
(``nudges``) moves ``T_rel`` by a few cells and a few degrees at the finest resolution that
tells the flow from zero flow.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..calibration import CameraCalibration
from ..geometry import planar_T
from .grid import BevGrid, Region
from .ipm import PhotometricCheck, bevs_to_score, flow_error, photometric_check
from .render import flow_torch, ground_points

log = logging.getLogger(__name__)

LADDER_CELLS = 128  # cells per side of the finer check grids
FINEST_M = 0.025  # the finest resolution tried (metres per cell)
MIN_CELLS = 30  # fewer scored cells than this cannot judge a level
MIN_NUDGE_CELLS = 100  # the pose check wants at least this many scored cells
NUDGE_CELLS = (2.0, 4.0, 8.0, 16.0)  # nudge sizes, in cells of the pose-check grid
MAX_NUDGE_YAW = np.radians(8.0)  # the largest yaw nudge (rad)
NUDGE_RATIO = 1.1  # a nudged pose must fit this much better to call the flow wrong


@dataclass(frozen=True, slots=True)
class Level:
    """The photometric check of one resolution (``resolution_m`` metres per cell)."""

    resolution_m: float
    check: PhotometricCheck

    @property
    def resolves(self) -> bool:
        """Enough cells, and the flow beats zero, inverted and swapped by ``PASS_RATIO``."""
        c = self.check
        if c.cells < MIN_CELLS or c.true != c.true:
            return False
        r = c.ratios()
        return all(r[k] >= c.PASS_RATIO for k in c.JUDGED if r[k] == r[k])


@dataclass(frozen=True, slots=True)
class Nudge:
    """The best nearby pose of the pose check: ``T_nudge = planar_T(dx, dy, dyaw) @ T_rel``
    (metres, metres, degrees, in ego j) and its error against the given pose's."""

    dx_m: float
    dy_m: float
    dyaw_deg: float
    error: float
    true_error: float
    resolution_m: float

    @property
    def ratio(self) -> float:
        """Given pose's error over the nudged pose's (> 1: the nudge fits better)."""
        return self.true_error / max(self.error, 1e-9)

    def describe(self) -> str:
        return f"dx={self.dx_m:+.2f} m, dy={self.dy_m:+.2f} m, dyaw={self.dyaw_deg:+.1f} deg"


@dataclass(frozen=True, slots=True)
class FlowVerdict:
    """``status`` (``pass`` | ``coarse`` | ``fail``), the one-line ``message``, the check on the
    export grid, the checks at finer resolutions, the pose check, and for ``coarse`` the
    resolution (metres per cell) that resolves the texture."""

    status: str
    message: str
    check: PhotometricCheck
    levels: tuple[Level, ...] = ()
    nudge: Nudge | None = None
    suggested_resolution_m: float | None = None
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """The flow agrees with the images (``pass``, or ``coarse``: shown at a finer grid)."""
        return self.status != "fail"


def ladder(grid: BevGrid) -> list[BevGrid]:
    """Finer check grids: ``LADDER_CELLS`` square, centred, cells halving from the export
    grid's down to ``FINEST_M`` (at most 6)."""
    out: list[BevGrid] = []
    r = grid.resolution_m / 2
    while r >= FINEST_M * 0.999 and len(out) < 6:
        out.append(BevGrid(LADDER_CELLS, r, convention=grid.convention))
        r /= 2
    return out


def nudges(step_m: float, range_m: float) -> list[tuple[float, float, float]]:
    """``(dx m, dy m, dyaw rad)`` moves of the pose: ``NUDGE_CELLS`` cells of ``step_m`` along
    ±x and ±y, and the yaw that moves a point at ``range_m`` as far."""
    out: list[tuple[float, float, float]] = []
    for k in NUDGE_CELLS:
        d = k * step_m
        a = min(d / max(range_m, d), MAX_NUDGE_YAW)
        out += [(d, 0, 0), (-d, 0, 0), (0, d, 0), (0, -d, 0), (0, 0, a), (0, 0, -a)]
    return out


def _pose_check(
    img_i: np.ndarray,
    img_j: np.ndarray,
    T_rel: np.ndarray,
    cam: CameraCalibration,
    grid: BevGrid,
) -> Nudge | None:
    """The best of ``nudges`` on ``grid`` (full region), or None when too few cells are scored."""
    import torch

    bev, _, scored = bevs_to_score(img_i, img_j, cam, grid, "full", 4)
    if int(scored.sum()) < MIN_NUDGE_CELLS:
        return None
    p = ground_points(grid)[..., :2].norm(dim=-1)
    range_m = float(p[scored].median())
    moves = nudges(grid.resolution_m, range_m)
    M = np.array(moves)
    Ts = np.concatenate([T_rel[None], planar_T(M[:, 0], M[:, 1], M[:, 2]) @ T_rel])
    flows = flow_torch(torch.as_tensor(Ts), grid)
    errs = [
        flow_error(bev[:1], bev[1:], scored, flows[k : k + 1].float(), grid, "full")[0]
        for k in range(len(Ts))
    ]
    true = errs[0]
    finite = [k for k in range(1, len(errs)) if errs[k] == errs[k]]
    if not finite or true != true:
        return None
    best = min(finite, key=lambda k: errs[k])
    dx, dy, a = moves[best - 1]
    return Nudge(dx, dy, float(np.degrees(a)), errs[best], true, grid.resolution_m)


def judge_flow(
    img_i: np.ndarray,
    img_j: np.ndarray,
    T_rel: np.ndarray,
    cam: CameraCalibration,
    grid: BevGrid,
    region: str | Region = "full",
) -> tuple[FlowVerdict, dict]:
    """The verdict of the flow of ``T_rel`` (4, 4) on ``grid``/``region`` against the images
    ``(H, W, 3)`` uint8 of ``cam``; also the export grid's tensors (for the preview)."""
    chk, tensors = photometric_check(img_i, img_j, T_rel, cam, grid, region)
    first = Level(grid.resolution_m, chk)
    levels = [first]
    grids = [grid, *ladder(grid)]
    for g in grids[1:]:
        levels.append(Level(g.resolution_m, photometric_check(img_i, img_j, T_rel, cam, g)[0]))
    nudge = None
    able = [
        (lv, g) for lv, g in zip(levels, grids, strict=True) if lv.check.cells >= MIN_NUDGE_CELLS
    ]
    if able:  # the finest resolution with enough cells: the most sensitive to a wrong pose
        g = able[-1][1]
        nudge = _pose_check(img_i, img_j, T_rel, cam, g)
    return _decide(first, tuple(levels), nudge), tensors


def _decide(first: Level, levels: tuple[Level, ...], nudge: Nudge | None) -> FlowVerdict:
    """The verdict from the checks (see the module text)."""
    chk = first.check
    r = first.resolution_m
    if nudge is not None and nudge.ratio >= NUDGE_RATIO:
        return FlowVerdict(
            "fail",
            f"FAIL: the flow disagrees with the images: a pose moved by {nudge.describe()} fits "
            f"them better (error {nudge.error:.1f} against {nudge.true_error:.1f} at "
            f"{nudge.resolution_m:g} m cells): check calibration and poses",
            chk,
            levels,
            nudge,
        )
    if first.resolves:
        rr = chk.ratios()
        worst = min(chk.JUDGED, key=lambda k: rr[k] if rr[k] == rr[k] else np.inf)
        return FlowVerdict(
            "pass",
            f"PASS at {r:g} m cells: the flow explains the images best ({worst} x"
            f"{rr[worst]:.1f} worse)"
            + (
                f"; no nearby pose fits them better (checked at {nudge.resolution_m:g} m cells)"
                if nudge
                else ""
            ),
            chk,
            levels,
            nudge,
        )
    fine = [lv for lv in levels[1:] if lv.resolves]
    if fine:
        s = fine[0]
        rz = s.check.ratios()["zero"]
        why = (
            f"zero flow fits as well, x{chk.ratios()['zero']:.1f}"
            if chk.cells >= MIN_CELLS
            else f"only {chk.cells} cells resolved by the camera"
        )
        return FlowVerdict(
            "coarse",
            f"PASS: the flow agrees with the images at {s.resolution_m:g} m cells, but {r:g} m "
            f"cells are too coarse for this scene's texture to show it ({why}); at "
            f"--resolution-m {s.resolution_m:g} it explains them (zero x{rz:.1f} worse)",
            chk,
            levels,
            nudge,
            s.resolution_m,
        )
    if max(lv.check.cells for lv in levels) < MIN_CELLS:
        return FlowVerdict(
            "fail",
            "FAIL: no ground cell is seen in both frames (check the camera, region and grid)",
            chk,
            levels,
            nudge,
        )
    tried = f"{levels[0].resolution_m:g}..{levels[-1].resolution_m:g} m"
    rr = chk.ratios()
    worst = min(chk.JUDGED, key=lambda k: rr[k] if rr[k] == rr[k] else np.inf)
    return FlowVerdict(
        "fail",
        f"FAIL: the flow disagrees with the images: at no resolution ({tried}) does it fit them "
        f"better than the alternatives ({worst} x{rr[worst]:.1f}): check calibration and poses",
        chk,
        levels,
        nudge,
    )
