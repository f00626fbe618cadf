"""The odometry metrics, numeric core only (no I/O). Each takes associated trajectories
(``ref`` and ``est`` with equal length, pose k of one matching pose k of the other).

KITTI protocol (``kitti_segment_errors``), as the published numbers are computed (KITTI devkit
``evaluate_odometry``): start frames every ``step`` frames; for each segment length L, the end
frame is the first whose reference path length exceeds the start's by more than L; the error pose
is ``E = inv(inv(P_a) P_b) @ inv(Q_a) Q_b`` (P estimate, Q reference); the translation error is
``||E_t|| / L`` and the rotation error ``angle(E_R) / L``. ``rte_pct`` is the mean over all
segments of the translation error in percent; ``rre_deg_per_100m`` the mean rotation error in
degrees per 100 m. The ``*_rmse`` variants are the root mean square over the same segments (the
wording of the BEV-ODOM2 paper's text). Segment lengths longer than the trajectory are skipped
and reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry import se3_inverse
from .trajectory import Trajectory

KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
SHORT_LENGTHS_M = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)  # indoor preset: KITTI / 10
DR_CEILINGS_M = (3.66, 1.83, 0.50, 0.25)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotations ``(..., 3, 3)``, as the KITTI devkit computes it."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))


@dataclass
class SegmentErrors:
    lengths_m: tuple[float, ...]
    used_lengths_m: list[float]
    skipped_lengths_m: list[float]
    t_err: np.ndarray  # per segment, translation error / length (fraction)
    r_err: np.ndarray  # per segment, rotation error / length (rad / m)
    seg_len: np.ndarray
    start: np.ndarray

    def summary(self) -> dict[str, float]:
        if self.t_err.size == 0:
            nan = float("nan")
            return {"rte_pct": nan, "rre_deg_per_100m": nan, "rte_rmse_pct": nan, "rre_rmse_deg_per_100m": nan,
                    "segments": 0}
        return {
            "rte_pct": float(np.mean(self.t_err) * 100),
            "rre_deg_per_100m": float(np.degrees(np.mean(self.r_err)) * 100),
            "rte_rmse_pct": float(np.sqrt(np.mean(self.t_err**2)) * 100),
            "rre_rmse_deg_per_100m": float(np.degrees(np.sqrt(np.mean(self.r_err**2))) * 100),
            "segments": int(self.t_err.size),
        }


def kitti_segment_errors(ref: Trajectory, est: Trajectory, lengths_m: tuple[float, ...] = KITTI_LENGTHS_M,
                         step: int = 10) -> SegmentErrors:
    dist = ref.path_lengths()
    total = dist[-1] if dist.size else 0.0
    t_err, r_err, seg, starts, used = [], [], [], [], []
    skipped = [L for L in lengths_m if total <= L]
    for L in lengths_m:
        if total <= L:
            continue
        a = np.arange(0, len(ref), step)
        b = np.searchsorted(dist, dist[a] + L, side="right")  # first index with dist > dist[a] + L
        ok = b < len(ref)
        a, b = a[ok], b[ok]
        if a.size == 0:
            skipped.append(L)
            continue
        used.append(L)
        dq = se3_inverse(ref.T[a]) @ ref.T[b]
        dp = se3_inverse(est.T[a]) @ est.T[b]
        E = se3_inverse(dp) @ dq
        t_err.append(np.linalg.norm(E[:, :3, 3], axis=1) / L)
        r_err.append(rotation_angle(E[:, :3, :3]) / L)
        seg.append(np.full(a.size, L))
        starts.append(a)
    cat = lambda x: np.concatenate(x) if x else np.zeros(0)  # noqa: E731
    return SegmentErrors(tuple(lengths_m), used, sorted(set(skipped)), cat(t_err), cat(r_err), cat(seg),
                         cat(starts).astype(int))


def ate(ref: Trajectory, est_aligned: Trajectory) -> dict[str, float]:
    """Absolute trajectory error of positions after alignment: RMSE, mean, median, max (m)."""
    e = np.linalg.norm(ref.positions - est_aligned.positions, axis=1)
    return {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(np.mean(e)), "median": float(np.median(e)),
            "max": float(np.max(e))}


def rpe_by_distance(ref: Trajectory, est: Trajectory, delta_m: float, from_reference: bool = True
                    ) -> dict[str, np.ndarray]:
    """Relative pose error over consecutive pairs about ``delta_m`` of path apart (evo's rule:
    walk the path, close a pair when the accumulated distance reaches ``delta_m``).
    Returns per-pair translation (m) and rotation (deg) errors of ``inv(Q_rel) @ P_rel``."""
    base = ref if from_reference else est
    ids = [0]
    acc = 0.0
    p = base.positions
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    for k, d in enumerate(steps, start=1):
        acc += float(d)
        if acc >= delta_m:
            ids.append(k)
            acc = 0.0
    a, b = np.array(ids[:-1], int), np.array(ids[1:], int)
    q_rel = se3_inverse(ref.T[a]) @ ref.T[b]
    p_rel = se3_inverse(est.T[a]) @ est.T[b]
    E = se3_inverse(q_rel) @ p_rel
    return {"trans_m": np.linalg.norm(E[:, :3, 3], axis=1), "rot_deg": np.degrees(rotation_angle(E[:, :3, :3])),
            "i": a, "j": b}


def scale_first_distance(ref: Trajectory, est: Trajectory, distance_m: float = 10.0) -> float:
    """Scale for ``est`` so its path over the frames of the first ``distance_m`` of ``ref`` matches."""
    dr, de = ref.path_lengths(), est.path_lengths()
    k = int(np.searchsorted(dr, distance_m))
    k = min(max(k, 1), len(ref) - 1)
    return float(dr[k] / de[k]) if de[k] > 0 else 1.0


def scale_drift(ref: Trajectory, est: Trajectory, window_m: float = 10.0, step: int = 1) -> dict[str, np.ndarray]:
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
    starts: int = 0


def dead_reckoning_lateral(ref: Trajectory, est: Trajectory, horizons_s: tuple[float, ...] = (5, 10, 15, 20, 25, 30),
                           max_starts: int = 500, ceilings_m: tuple[float, ...] = DR_CEILINGS_M) -> DeadReckoning:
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
            out.availability[h] = {str(c): float("nan") for c in ceilings_m}
            continue
        starts = cand[np.linspace(0, cand.size - 1, min(max_starts, cand.size)).astype(int)]
        e = ends[starts]
        # chaining the estimated steps s..e from the true start pose = ref_s @ inv(est_s) @ est_e
        T_end = ref.T[starts] @ se3_inverse(est.T[starts]) @ est.T[e]
        d = T_end[:, :3, 3] - ref.T[e][:, :3, 3]
        heading = ref.T[e][:, :3, 0]
        left = np.stack([-heading[:, 1], heading[:, 0], np.zeros(len(e))], 1)  # z x heading
        nl = np.linalg.norm(left, axis=1)
        lat = np.where(nl > 1e-9, np.abs(np.einsum("ij,ij->i", d, left) / np.maximum(nl, 1e-12)),
                       np.linalg.norm(d[:, :2], axis=1))
        out.median_m[h] = float(np.median(lat))
        out.availability[h] = {f"{c:g}": float(np.mean(lat < c)) for c in ceilings_m}
        out.starts = max(out.starts, int(starts.size))
    return out
