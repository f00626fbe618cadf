"""The figures of BEV-ODOM2's released evaluation (``evaluate_trajectory`` in its
``bevodom2/utils/metrics.py``), written from their definitions.

The released code takes the relative poses between consecutive frames of the two trajectories
(N frames give N-1) and chains each from the identity, ``C_k = rel_0 @ ... @ rel_k``; the
identity itself (the first frame) is not among the chained poses. On those:

- ``rte`` (%) and ``rre`` (deg / 100 m): the KITTI devkit's segment errors in float64 and their
  **mean**: segments of each length (100 .. 800 m in the released code) start every ``step``
  (10) chained frames; a segment ends at the first frame whose ground-truth path exceeds the
  start's by more than the length (``dist_j - dist_f > L``); ``E = inv(inv(P_f) P_j) @
  inv(Q_f) Q_j``, ``|E_t| / L`` and ``acos((tr E_R - 1) / 2) / L``.
- ``t_err_avg`` (m) and ``R_err_avg`` (deg): per relative pose ``E_k = G_k @ inv(P_k)`` (ground
  truth ``G``, prediction ``P``), the **planar** translation ``hypot(E_x, E_y)`` and the angle
  ``acos((tr E_R - 1) / 2)``, each averaged (mean) over the relative poses. The released code
  rounds ``inv(P_k)`` to float32 (``arithmetic="released"`` reproduces that; ``"float64"``, the
  default, does not).
- ``ate_se3`` and ``ate_sim3`` (m): the **mean** (not the RMSE) position error after one
  Umeyama alignment (SE(3), Sim(3)) of the chained positions of the prediction onto the ground
  truth's. Beside them, not in the released code: the RMSE of the same errors (``*_rmse``, the
  wording of the paper's text) and ``ate_scaled_se3`` (the paper's ATE**: the prediction scaled
  so its path over the first ``scale_first_m`` of ground-truth path, from the chain's origin,
  matches, then SE(3)).

Rotations are taken as given (``Trajectory.T`` holds them projected onto SO(3), as the released
code's quaternion round trip does).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import ZjhvoError
from ..geometry import se3_inverse
from .metrics import _SEGMENT_CHUNK as _CHUNK
from .metrics import KITTI_LENGTHS_M, _segment_errors, path_scale
from .trajectory import position_errors

#: ``arithmetic`` of ``bevodom2_metrics``: ``float64``, or ``released`` (inv(P_k) in float32)
BEVODOM2_ARITHMETICS = ("float64", "released")
#: the keys ``evaluate_trajectory`` returns, in its units
RELEASED_KEYS = ("rte", "rre", "t_err_avg", "R_err_avg", "ate_se3", "ate_sim3")
#: every figure of ``bevodom2_metrics`` (the released keys, then zjhvo's additions)
FIGURE_KEYS = (
    *RELEASED_KEYS,
    "ate_scaled_se3",
    "ate_se3_rmse",
    "ate_sim3_rmse",
    "ate_scaled_se3_rmse",
)


def definitions(lengths_m: tuple[float, ...], step: int, arithmetic: str, frame: str) -> dict:
    """What each figure of ``bevodom2_metrics`` is (for the report): mean or RMSE, over what,
    which alignment, in which frame."""
    lens = ", ".join(f"{x:g}" for x in lengths_m)
    chained = (
        "on the relative poses between consecutive matched frames (N frames give N-1), each "
        "trajectory chained from the identity: the first frame is not among the chained poses"
    )
    f32 = (
        " with inv(P_k) rounded to float32 as the released code does"
        if arithmetic == "released"
        else " in float64 (the released code rounds inv(P_k) to float32: --bevodom2-arithmetic "
        "released)"
    )
    return {
        "source": "BEV-ODOM2's released bevodom2/utils/metrics.py, evaluate_trajectory",
        "chaining": chained,
        "frame": frame,
        "rte": f"mean over segments of {lens} m starting every {step} chained frames of "
        "|E_t| / length, in %, float64 (the KITTI devkit's segments; not the RMSE of the "
        "paper's text)",
        "rre": "mean over the same segments of acos((tr E_R - 1) / 2) / length, in deg per "
        "100 m, float64",
        "t_err_avg": "mean over the relative poses of the planar translation (x and y of "
        f"{frame}) of E_k = T_gt_rel @ inv(T_pred_rel), in m{f32}",
        "R_err_avg": "mean over the relative poses of the angle acos((tr E_R - 1) / 2) of the "
        f"same E_k, in deg{f32}",
        "ate_se3": "mean (not RMSE) position error after one SE(3) Umeyama alignment of the "
        "chained positions, in m",
        "ate_sim3": "mean position error after one Sim(3) Umeyama alignment, in m",
        "ate_scaled_se3": "ATE**: mean position error after scaling the prediction on the first "
        "scale_first_m of ground-truth path (from the chain's origin), then SE(3); not in the "
        "released code",
        "*_rmse": "the root mean square of the same position errors (the paper's text says RMSE)",
    }


def relative_poses(T: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` absolute poses -> ``(N-1, 4, 4)`` ``rel_k = inv(T_k) @ T_{k+1}``."""
    T = np.asarray(T, dtype=np.float64)
    return se3_inverse(T[:-1]) @ T[1:]


def chain(rel: np.ndarray) -> np.ndarray:
    """``(M, 4, 4)`` relative poses -> ``(M, 4, 4)`` ``C_k = rel_0 @ ... @ rel_k`` (the
    identity, the chain's origin, not among them). A prefix product in ``log2(M)`` batched
    steps, each pose multiplied on the right of the poses before it."""
    out = np.array(rel, dtype=np.float64, copy=True)
    shift = 1
    while shift < len(out):
        out[shift:] = out[:-shift] @ out[shift:]  # the right side is evaluated first: a copy
        shift *= 2
    return out


def _path(p: np.ndarray) -> np.ndarray:
    """Cumulative path length ``(M,)`` of positions ``(M, 3)`` (float64, 0 first)."""
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(d)])


def _segment_ends(dist: np.ndarray, first: np.ndarray, length: float) -> np.ndarray:
    """Per start ``f`` the first ``j >= f`` with ``dist[j] - dist[f] > length`` (``len(dist)``:
    none). ``searchsorted`` of ``dist[f] + length`` first, then moved to where the difference
    itself crosses (they differ only within rounding)."""
    n = len(dist)
    j = np.searchsorted(dist, dist[first] + length, side="right")

    def over(k: np.ndarray) -> np.ndarray:
        return dist[np.minimum(k, n - 1)] - dist[first] > length

    while True:  # back while the frame before also crosses
        back = (j - 1 >= first) & over(j - 1)
        if not back.any():
            break
        j = j - back
    while True:  # on while this frame does not cross
        on = (j < n) & ~over(j)
        if not on.any():
            break
        j = j + on
    return j


def _segments(
    Q: np.ndarray, P: np.ndarray, lengths_m: tuple[float, ...], step: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per segment ``(t_err, r_err)`` (fraction, rad / m) in the devkit's order; the errors are
    the devkit's in float64 (``metrics._segment_errors``), only the end frames are this code's."""
    m = len(Q)
    if m == 0:
        return np.zeros(0), np.zeros(0)
    dist = _path(Q[:, :3, 3])
    first = np.arange(0, m, step)
    ends = np.stack([_segment_ends(dist, first, L) for L in lengths_m], axis=1)
    ok = ends < m
    a = np.broadcast_to(first[:, None], ends.shape)[ok]  # row-major: start, then length
    b = ends[ok]
    L = np.broadcast_to(np.asarray(lengths_m, np.float64)[None, :], ends.shape)[ok]
    if a.size == 0:
        return np.zeros(0), np.zeros(0)
    parts = [
        _segment_errors(Q, P, a[k : k + _CHUNK], b[k : k + _CHUNK], L, k, False)
        for k in range(0, a.size, _CHUNK)
    ]
    return np.concatenate([t for t, _ in parts]), np.concatenate([r for _, r in parts])


def _inverse(P: np.ndarray, arithmetic: str) -> np.ndarray:
    """``inv(P_k)`` as ``[R^T, -R^T t]``; ``released``: rounded to float32 (the product with it
    is then taken in float64, as numpy promotes it in the released code)."""
    inv = se3_inverse(P)
    return inv.astype(np.float32) if arithmetic == "released" else inv


def _frame_errors(G: np.ndarray, P: np.ndarray, arithmetic: str) -> tuple[float, float]:
    if len(G) == 0:
        return math.nan, math.nan
    E = G @ _inverse(P, arithmetic)
    t = np.hypot(E[:, 0, 3], E[:, 1, 3])
    c = 0.5 * (np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1.0)
    r = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    return float(np.mean(t)), float(np.mean(r))


def first_path_scale(x: np.ndarray, y: np.ndarray, scale_first_m: float) -> float:
    """The scale that makes the path of positions ``x`` ``(M, 3)`` over the first
    ``scale_first_m`` of the path of ``y`` match, both paths from the origin (the chain's
    identity) through the positions."""
    zero = np.zeros((1, 3))
    return path_scale(_path(np.vstack([zero, y])), _path(np.vstack([zero, x])), scale_first_m)


def bevodom2_metrics(
    gt_rel: np.ndarray,
    pred_rel: np.ndarray,
    lengths_m: tuple[float, ...] = KITTI_LENGTHS_M,
    step: int = 10,
    arithmetic: str = "float64",
    scale_first_m: float = 10.0,
) -> dict[str, Any]:
    """The figures (see the module text) of the relative poses ``gt_rel`` and ``pred_rel``
    ``(M, 4, 4)``, pose k of one matching pose k of the other. ``rte``/``rre`` are NaN when no
    segment fits (the released code raises); every figure is NaN for ``M == 0``."""
    if arithmetic not in BEVODOM2_ARITHMETICS:
        raise ZjhvoError(
            f"unknown BEV-ODOM2 arithmetic {arithmetic!r}",
            hint=f"use one of {BEVODOM2_ARITHMETICS}",
        )
    if step < 1:
        raise ZjhvoError(f"step must be >= 1, got {step}")
    G = np.asarray(gt_rel, dtype=np.float64)
    P = np.asarray(pred_rel, dtype=np.float64)
    if G.shape != P.shape or G.shape[1:] != (4, 4):
        raise ZjhvoError(
            f"relative poses of shapes {G.shape} and {P.shape}",
            hint="give (M, 4, 4) for both, pose k of one matching pose k of the other",
        )
    m = len(G)
    nan = math.nan
    out: dict[str, Any] = dict.fromkeys(FIGURE_KEYS, nan)
    out.update(segments=0, relative_poses=m, sim3_scale=nan, first_scale=nan)
    if m == 0:
        return out
    Q, C = chain(G), chain(P)
    t_err, r_err = _segments(Q, C, tuple(lengths_m), step)
    if t_err.size:
        out["rte"] = float(np.mean(t_err)) * 100
        out["rre"] = float(np.mean(r_err)) * 18000 / math.pi
    out["segments"] = int(t_err.size)
    out["t_err_avg"], out["R_err_avg"] = _frame_errors(G, P, arithmetic)
    x, y = C[:, :3, 3], Q[:, :3, 3]
    e3, _ = position_errors(y, x, "se3")
    e7, s7 = position_errors(y, x, "sim3")
    c = first_path_scale(x, y, scale_first_m)
    e3s, _ = position_errors(y, c * x, "se3")
    for key, e in (("ate_se3", e3), ("ate_sim3", e7), ("ate_scaled_se3", e3s)):
        out[key] = float(np.mean(e))
        out[f"{key}_rmse"] = float(np.sqrt(np.mean(e**2)))
    out["sim3_scale"] = s7
    out["first_scale"] = c
    return out


def bevodom2_of(
    ref_T: np.ndarray,
    est_T: np.ndarray,
    lengths_m: tuple[float, ...] = KITTI_LENGTHS_M,
    step: int = 10,
    arithmetic: str = "float64",
    scale_first_m: float = 10.0,
) -> dict[str, Any]:
    """``bevodom2_metrics`` of two associated absolute trajectories ``(N, 4, 4)``: their
    relative poses between consecutive frames."""
    return bevodom2_metrics(
        relative_poses(ref_T), relative_poses(est_T), lengths_m, step, arithmetic, scale_first_m
    )
