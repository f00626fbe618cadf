"""The localisation stream: collect, reject bad samples (counted), sort, interpolate at frames."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..geometry import interpolate_poses, yaw_from_quat


@dataclass
class PoseStream:
    """Accumulates localisation samples; ``finish`` cleans and sorts them."""

    source: str
    t_ns: list[int] = field(default_factory=list)
    xyz: list[tuple[float, float, float]] = field(default_factory=list)
    q: list[tuple[float, float, float, float]] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    out_of_order: int = 0
    _last: int = -(2**62)

    def add(self, t_ns: int, xyz: tuple[float, float, float], q_xyzw: tuple[float, float, float, float]) -> None:
        vals = np.array([*xyz, *q_xyzw], dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            self.rejected["nan"] += 1
            return
        n = float(np.linalg.norm(vals[3:]))
        if n < 1e-6:
            self.rejected["zero_quaternion"] += 1
            return
        if abs(n - 1.0) > 1e-3:
            self.rejected["non_unit_quaternion"] += 1
            return
        if t_ns < self._last:
            self.out_of_order += 1
        self._last = max(self._last, t_ns)
        self.t_ns.append(int(t_ns))
        self.xyz.append(tuple(vals[:3]))
        self.q.append(tuple(vals[3:] / n))

    def __len__(self) -> int:
        return len(self.t_ns)

    def finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sorted ``(t_ns (M,), xyz (M, 3), q (M, 4))``; exact duplicate stamps keep the first."""
        t = np.asarray(self.t_ns, dtype=np.int64)
        xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(self.q, dtype=np.float64).reshape(-1, 4)
        order = np.argsort(t, kind="stable")
        t, xyz, q = t[order], xyz[order], q[order]
        if t.size:
            keep = np.ones(t.size, bool)
            keep[1:] = t[1:] != t[:-1]
            dup = int((~keep).sum())
            if dup:
                self.rejected["duplicate_stamp"] += dup
            t, xyz, q = t[keep], xyz[keep], q[keep]
        # keep quaternions in one hemisphere along the stream (q and -q are the same rotation)
        if q.shape[0] > 1:
            sign = np.ones(q.shape[0])
            dots = np.sum(q[1:] * q[:-1], axis=1)
            sign[1:] = np.cumprod(np.where(dots < 0, -1.0, 1.0))
            q = q * sign[:, None]
        return t, xyz, q


def frame_poses(t_src_ns: np.ndarray, xyz: np.ndarray, q: np.ndarray, frame_t_ns: np.ndarray,
                max_gap_s: float) -> dict[str, np.ndarray]:
    """Columns ``x y z qx qy qz qw yaw has_pose`` of the frames table, interpolated in SE(3)."""
    pxyz, pq, has = interpolate_poses(t_src_ns, xyz, q, frame_t_ns, round(max_gap_s * 1e9))
    yaw = np.where(has, yaw_from_quat(np.nan_to_num(pq)), np.nan)
    return {
        "x": pxyz[:, 0], "y": pxyz[:, 1], "z": pxyz[:, 2],
        "qx": pq[:, 0], "qy": pq[:, 1], "qz": pq[:, 2], "qw": pq[:, 3],
        "yaw": yaw, "has_pose": has,
    }
