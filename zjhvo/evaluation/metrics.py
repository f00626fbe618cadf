"""The odometry metrics, numeric core only (no I/O). Each takes associated trajectories
(``ref`` and ``est`` with equal length, pose k of one matching pose k of the other).

Two families, each computed the way its reference tool does:

KITTI protocol (``kitti_segment_errors``), as the KITTI odometry devkit's ``evaluate_odometry``
computes the published numbers, on the matrices *as read* (``Trajectory.T_as_read``; against a
ground truth held as rotations, such as a converted sequence, the estimate's projected ones): start
frames every ``step`` frames; for each start, every segment length L in order; the end frame is
the first whose reference path length exceeds the start's by more than L; the error pose is
``E = inv(inv(P_a) P_b) @ inv(Q_a) Q_b`` (P estimate, Q reference) with the general 4x4 inverse;
the translation error is ``||E_t|| / L`` and the rotation error ``acos((tr(E_R) - 1) / 2) / L``.
With ``arithmetic="devkit"`` (the default) the devkit's single-precision steps are reproduced
too: path lengths accumulated in float32, errors rounded to float32, means summed in float32 in
the devkit's order. ``"float64"`` keeps everything in double precision. ``rte_pct`` is the mean
over the segments of the translation error in percent, ``rre_deg_per_100m`` the mean rotation
error in degrees per 100 m; the ``*_rmse`` variants the root mean square over the same segments
(the wording of the BEV-ODOM2 paper's text). Lengths longer than the trajectory are skipped and
reported.

evo's metrics (``rpe``, ``ate``): on ``Trajectory.T``, whose rotations were projected onto SO(3)
when read; rotation angles as the norm of the rotation vector (stable for small angles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ZjhvoError
from ..geometry import se3_inverse
from .trajectory import Trajectory

KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
SHORT_LENGTHS_M = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)  # indoor preset: KITTI / 10
DR_CEILINGS_M = (3.66, 1.83, 0.50, 0.25)
ARITHMETICS = ("devkit", "float64")


def finite_mean(vals: list[float | None]) -> float:
    """The mean of the finite values (NaN for none): a sequence without a figure (NaN, or a
    report's null) is left out."""
    ok = [float(v) for v in vals if v is not None and math.isfinite(v)]
    return float(np.mean(ok)) if ok else float("nan")


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotations ``(..., 3, 3)`` from the trace (the KITTI devkit's formula)."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))


def so3_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotations ``(..., 3, 3)`` as ``|log(R)|``: ``atan2`` of the skew part and
    the trace, accurate for small angles (where ``acos`` of the trace loses half the digits)."""
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    return np.arctan2(0.5 * np.linalg.norm(v, axis=-1), 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1))


@dataclass
class SegmentErrors:
    """Per-segment KITTI errors, in the devkit's order (start frame, then length)."""

    lengths_m: tuple[float, ...]
    used_lengths_m: list[float]
    skipped_lengths_m: list[float]
    t_err: np.ndarray  # per segment, translation error / length (fraction)
    r_err: np.ndarray  # per segment, rotation error / length (rad / m)
    seg_len: np.ndarray
    start: np.ndarray
    arithmetic: str = "devkit"
    end: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # per segment, last frame

    @staticmethod
    def concat(parts: list[SegmentErrors]) -> SegmentErrors:
        """All segments of several sequences, in order (the devkit's pooled ``total_err``)."""
        if not parts:
            return SegmentErrors(
                (), [], [], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, int)
            )  # end: empty
        cat = np.concatenate
        used = sorted({x for p in parts for x in p.used_lengths_m})
        skipped = sorted({x for p in parts for x in p.skipped_lengths_m} - set(used))
        return SegmentErrors(
            parts[0].lengths_m,
            used,
            skipped,
            cat([p.t_err for p in parts]),
            cat([p.r_err for p in parts]),
            cat([p.seg_len for p in parts]),
            cat([p.start for p in parts]),
            parts[0].arithmetic,
            cat([p.end for p in parts]),
        )

    def _mean(self, x: np.ndarray) -> float:
        if self.arithmetic == "devkit":  # `float sum += e` in order, then `sum / (float)n`
            total = np.cumsum(x.astype(np.float32), dtype=np.float32)[-1]
            return float(np.float32(total) / np.float32(x.size))
        return float(np.mean(x.astype(np.float64)))

    def summary(self) -> dict[str, float]:
        if self.t_err.size == 0:
            nan = float("nan")
            return {
                "rte_pct": nan,
                "rre_deg_per_100m": nan,
                "rte_rmse_pct": nan,
                "rre_rmse_deg_per_100m": nan,
                "segments": 0,
            }
        t64, r64 = self.t_err.astype(np.float64), self.r_err.astype(np.float64)
        return {
            "rte_pct": self._mean(self.t_err) * 100,
            "rre_deg_per_100m": float(np.degrees(self._mean(self.r_err))) * 100,
            "rte_rmse_pct": float(np.sqrt(np.mean(t64**2)) * 100),
            "rre_rmse_deg_per_100m": float(np.degrees(np.sqrt(np.mean(r64**2))) * 100),
            "segments": int(self.t_err.size),
        }


def devkit_path_lengths(T: np.ndarray, arithmetic: str = "devkit") -> np.ndarray:
    """Cumulative path length ``(N,)`` as the devkit's ``trajectoryDistances``: per step the
    coordinate differences and their norm in float32, accumulated in float32 (``"float64"``:
    all in double)."""
    d = T[1:, :3, 3] - T[:-1, :3, 3]
    if arithmetic == "float64":
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
    step = _norm32(d)
    return np.concatenate([np.zeros(1, np.float32), np.cumsum(step, dtype=np.float32)])


def _norm32(v: np.ndarray) -> np.ndarray:
    """``sqrt(x*x + y*y + z*z)`` of ``(N, 3)`` rounded to float32 first, in float32 and in the
    devkit's order of operations."""
    v32 = v.astype(np.float32)
    return np.sqrt(v32[:, 0] * v32[:, 0] + v32[:, 1] * v32[:, 1] + v32[:, 2] * v32[:, 2])


#: Segments whose matrices are held at once (``kitti_segment_errors``): ~1 KiB each, so ~16 MiB.
_SEGMENT_CHUNK = 1 << 14


def _segment_errors(
    Q: np.ndarray,
    P: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    L_all: np.ndarray,
    at: int,
    f32: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """``(t_err, r_err)`` of the segments ``a -> b`` (``L_all[at:]``: their lengths)."""
    L = L_all[at : at + a.size]
    inv = np.linalg.inv
    dq = inv(Q[a]) @ Q[b]
    dp = inv(P[a]) @ P[b]
    E = inv(dp) @ dq
    if f32:
        # float a,b,c = diag(E); float d = 0.5*(a+b+c-1.0); acos(clamp(d)) -- all single precision
        dg = np.diagonal(E[:, :3, :3], axis1=1, axis2=2).astype(np.float32)
        tr = (dg[:, 0] + dg[:, 1]) + dg[:, 2]
        d = (0.5 * (tr.astype(np.float64) - 1.0)).astype(np.float32)
        r = np.arccos(np.clip(d, np.float32(-1), np.float32(1)))
        t = _norm32(E[:, :3, 3])
        return (t / L).astype(np.float32), (r / L).astype(np.float32)
    r_err = np.asarray(rotation_angle(E[:, :3, :3]) / L)
    t_err = np.asarray(np.linalg.norm(E[:, :3, 3], axis=1) / L)
    return t_err, r_err


def kitti_segment_errors(
    ref: Trajectory,
    est: Trajectory,
    lengths_m: tuple[float, ...] = KITTI_LENGTHS_M,
    step: int = 10,
    arithmetic: str = "devkit",
) -> SegmentErrors:
    """The KITTI devkit's per-segment errors of ``est`` against ``ref`` (see the module text)."""
    if arithmetic not in ARITHMETICS:
        raise ZjhvoError(f"unknown arithmetic {arithmetic!r}", hint=f"use one of {ARITHMETICS}")
    if step < 1:
        raise ZjhvoError(f"step must be >= 1, got {step}")
    # the matrices as read where both sides were read from text (the devkit's case); against a
    # ground truth held as rotations (a converted sequence, a TUM file) the estimate's rotations
    # are taken projected too: a 7-digit matrix's non-orthonormal part would otherwise show up as
    # rotation error in the devkit's float32 acos
    Q = ref.T_as_read
    P = est.T_as_read if ref.T_raw is not None else est.T
    n = len(ref)
    f32 = arithmetic == "devkit"
    dist = devkit_path_lengths(Q, arithmetic) if n else np.zeros(0)
    first = np.arange(0, n, step)
    lens = np.asarray(lengths_m, dtype=np.float32 if f32 else np.float64)
    # end frame of (start, length): first index with dist > dist[start] + L (float32 sum as the devkit)
    target = dist[first][:, None] + lens[None, :]
    last = np.searchsorted(dist, target.ravel(), side="right").reshape(target.shape)
    ok = last < n
    a = np.broadcast_to(first[:, None], last.shape)[ok]  # row-major: start frame, then length
    b = last[ok]
    L = np.broadcast_to(lens[None, :], last.shape)[ok]
    used = [float(x) for k, x in enumerate(lengths_m) if ok[:, k].any()]
    skipped = sorted({float(x) for x in lengths_m} - set(used))
    if a.size == 0:
        z = np.zeros(0, np.float32 if f32 else np.float64)
        return SegmentErrors(tuple(lengths_m), used, skipped, z, z, z, np.zeros(0, int), arithmetic)
    # a chunk of segments at a time: the same arithmetic per segment, ~1 KiB a segment held
    parts = [
        _segment_errors(Q, P, a[k : k + _SEGMENT_CHUNK], b[k : k + _SEGMENT_CHUNK], L, k, f32)
        for k in range(0, a.size, _SEGMENT_CHUNK)
    ]
    t_err = np.concatenate([t for t, _ in parts])
    r_err = np.concatenate([r for _, r in parts])
    return SegmentErrors(
        tuple(lengths_m),
        used,
        skipped,
        t_err,
        r_err,
        L.astype(np.float64),
        a.astype(int),
        arithmetic,
        b.astype(int),
    )


def ate(ref: Trajectory, est_aligned: Trajectory) -> dict[str, float]:
    """Absolute trajectory error of positions after alignment: RMSE, mean, median, max (m)."""
    e = np.linalg.norm(ref.positions - est_aligned.positions, axis=1)
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "max": float(np.max(e)),
    }


RPE_PAIRINGS = ("estimate", "reference")


def rpe_pairs(tr: Trajectory, delta: float, unit: str = "m") -> tuple[np.ndarray, np.ndarray]:
    """evo's consecutive pairs (``all_pairs=False``) on the path of ``tr``: ``unit="m"`` walks
    the path from the first pose and closes a pair when the accumulated distance reaches
    ``delta``; ``unit="frames"`` takes every ``delta``-th pose."""
    if unit == "frames":
        k = int(delta)
        if k < 1 or k != delta:
            raise ZjhvoError(f"an RPE delta in frames must be a whole number >= 1, got {delta}")
        ids = np.arange(0, len(tr), k)
    elif unit == "m":
        if not delta > 0:
            raise ZjhvoError(f"an RPE delta in metres must be > 0, got {delta}")
        ids_l = [0]
        acc = 0.0
        steps = np.linalg.norm(np.diff(tr.positions, axis=0), axis=1)
        for k, d in enumerate(steps, start=1):
            acc += float(d)
            if acc >= delta:
                ids_l.append(k)
                acc = 0.0
        ids = np.array(ids_l, int)
    else:
        raise ZjhvoError(f"unknown RPE unit {unit!r}", hint="use m or frames")
    return ids[:-1], ids[1:]


def rpe(
    ref: Trajectory,
    est: Trajectory,
    delta: float = 1.0,
    unit: str = "m",
    pairs_from: str = "estimate",
) -> dict[str, np.ndarray]:
    """Relative pose error as evo's ``RPE``: per pair the translation (m) and rotation (deg) of
    ``E = inv(Q_rel) @ P_rel``. ``pairs_from``: whose path the pairs are taken on: ``estimate``
    (evo's default) or ``reference`` (evo's ``pairs_from_reference``)."""
    if pairs_from not in RPE_PAIRINGS:
        raise ZjhvoError(f"unknown RPE pairing {pairs_from!r}", hint=f"use one of {RPE_PAIRINGS}")
    a, b = rpe_pairs(est if pairs_from == "estimate" else ref, delta, unit)
    q_rel = se3_inverse(ref.T[a]) @ ref.T[b]
    p_rel = se3_inverse(est.T[a]) @ est.T[b]
    E = se3_inverse(q_rel) @ p_rel
    return {
        "trans_m": np.linalg.norm(E[:, :3, 3], axis=1),
        "rot_deg": np.degrees(so3_angle(E[:, :3, :3])),
        "i": a,
        "j": b,
    }


def rpe_by_distance(
    ref: Trajectory, est: Trajectory, delta_m: float, pairs_from: str = "estimate"
) -> dict[str, np.ndarray]:
    """``rpe`` over ``delta_m`` metres of path."""
    return rpe(ref, est, delta_m, "m", pairs_from)


def scale_first_distance(ref: Trajectory, est: Trajectory, distance_m: float = 10.0) -> float:
    """Scale for ``est`` so its path over the frames of the first ``distance_m`` of ``ref`` matches."""
    return path_scale(ref.path_lengths(), est.path_lengths(), distance_m)


def path_scale(dr: np.ndarray, de: np.ndarray, distance_m: float) -> float:
    """``dr[k] / de[k]`` at the first frame ``k >= 1`` whose reference path ``dr`` (cumulative,
    ``(N,)``) reaches ``distance_m`` (the last frame if none does); 1 where ``de[k]`` is 0."""
    k = int(np.searchsorted(dr, distance_m))
    k = min(max(k, 1), len(dr) - 1)
    return float(dr[k] / de[k]) if de[k] > 0 else 1.0


def scale_drift(
    ref: Trajectory, est: Trajectory, window_m: float = 10.0, step: int = 1
) -> dict[str, np.ndarray]:
    """``log2(estimated / true distance)`` over sliding windows of ``window_m`` reference path."""
    dr, de = ref.path_lengths(), est.path_lengths()
    a = np.arange(0, len(ref), step)
    b = np.searchsorted(dr, dr[a] + window_m)
    ok = b < len(ref)
    a, b = a[ok], b[ok]
    true = dr[b] - dr[a]
    estd = de[b] - de[a]
    good = (true > 0) & (estd > 0)
    return {"at_m": dr[a][good], "log2_ratio": np.log2(estd[good] / true[good])}


@dataclass
class DeadReckoning:
    horizons_s: tuple[float, ...]
    median_m: dict[float, float] = field(default_factory=dict)
    availability: dict[float, dict[str, float]] = field(default_factory=dict)
    lateral_m: dict[float, np.ndarray] = field(default_factory=dict)  # per horizon, per start


def dead_reckoning_lateral(
    ref: Trajectory,
    est: Trajectory,
    horizons_s: tuple[float, ...] = (5, 10, 15, 20, 25, 30),
    max_starts: int = 500,
    ceilings_m: tuple[float, ...] = DR_CEILINGS_M,
) -> DeadReckoning:
    """From up to ``max_starts`` evenly spread start frames, integrate the estimated relative
    motion for each horizon from the true start pose, and measure the error across the true
    heading at the end (the lateral component). Median and availability (share under each
    ceiling) per horizon."""
    out = DeadReckoning(tuple(horizons_s))
    n = len(ref)
    t = ref.t_ns
    for h in horizons_s:
        ends = np.searchsorted(t, t + round(h * 1e9))
        cand = np.nonzero(ends < n)[0]
        if cand.size == 0:
            out.median_m[h] = float("nan")
            out.availability[h] = {f"{c:g}": float("nan") for c in ceilings_m}
            out.lateral_m[h] = np.zeros(0)
            continue
        starts = cand[np.linspace(0, cand.size - 1, min(max_starts, cand.size)).astype(int)]
        e = ends[starts]
        # chaining the estimated steps s..e from the true start pose = ref_s @ inv(est_s) @ est_e
        T_end = ref.T[starts] @ se3_inverse(est.T[starts]) @ est.T[e]
        d = T_end[:, :3, 3] - ref.T[e][:, :3, 3]
        heading = ref.T[e][:, :3, 0]
        left = np.stack([-heading[:, 1], heading[:, 0], np.zeros(len(e))], 1)  # z x heading
        nl = np.linalg.norm(left, axis=1)
        lat = np.where(
            nl > 1e-9,
            np.abs(np.einsum("ij,ij->i", d, left) / np.maximum(nl, 1e-12)),
            np.linalg.norm(d[:, :2], axis=1),
        )
        out.lateral_m[h] = lat
        out.median_m[h] = float(np.median(lat))
        out.availability[h] = {f"{c:g}": float(np.mean(lat < c)) for c in ceilings_m}
    return out
