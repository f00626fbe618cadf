"""The localisation stream: collect, reject bad samples (counted), sort, interpolate at frames."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..geometry import interpolate_poses, make_T, rotmat_to_quat, yaw_from_quat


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

    def add(
        self, t_ns: int, xyz: tuple[float, float, float], q_xyzw: tuple[float, float, float, float]
    ) -> None:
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


def frame_poses(
    t_src_ns: np.ndarray, xyz: np.ndarray, q: np.ndarray, frame_t_ns: np.ndarray, max_gap_s: float
) -> dict[str, np.ndarray]:
    """Columns ``x y z qx qy qz qw yaw has_pose`` of the frames table, interpolated in SE(3)."""
    pxyz, pq, has = interpolate_poses(t_src_ns, xyz, q, frame_t_ns, round(max_gap_s * 1e9))
    yaw = np.where(has, yaw_from_quat(np.nan_to_num(pq)), np.nan)
    return {
        "x": pxyz[:, 0],
        "y": pxyz[:, 1],
        "z": pxyz[:, 2],
        "qx": pq[:, 0],
        "qy": pq[:, 1],
        "qz": pq[:, 2],
        "qw": pq[:, 3],
        "yaw": yaw,
        "has_pose": has,
    }


class TfChain:
    """Localisation from ``/tf``: the direct ``parent -> child`` transform, or, when the stream has
    none, the two-hop chain through one intermediate frame (``map -> odom -> base_link``). The
    chain is sampled at the stamps of the faster edge; the slower one is interpolated there (linear
    + SLERP, same gap limit) and the two are composed."""

    def __init__(self, parent: str, child: str, source: str) -> None:
        self.parent, self.child, self.source = parent, child, source
        self.edges: dict[tuple[str, str], PoseStream] = {}

    def add(self, parent: str, child: str, t_ns: int, xyz: tuple, q_xyzw: tuple) -> None:
        self.edges.setdefault((parent, child), PoseStream(self.source)).add(t_ns, xyz, q_xyzw)

    def resolve(self, max_gap_s: float) -> tuple[PoseStream, str | None]:
        """The stream of ``T_parent_child`` and, for a chain, its description."""
        direct = self.edges.get((self.parent, self.child))
        if direct is not None:
            return direct, None
        for (a, mid), first in self.edges.items():
            second = self.edges.get((mid, self.child))
            if a != self.parent or second is None:
                continue
            t1, x1, q1 = first.finish()
            t2, x2, q2 = second.finish()
            fast_is_second = len(t2) >= len(t1)
            (tf, xf, qf), (ts, xs, qs) = (
                ((t2, x2, q2), (t1, x1, q1)) if fast_is_second else ((t1, x1, q1), (t2, x2, q2))
            )
            pxyz, pq, has = interpolate_poses(ts, xs, qs, tf, round(max_gap_s * 1e9))
            Tf, Ts = make_T(xf[has], qf[has]), make_T(pxyz[has], pq[has])
            T = Ts @ Tf if fast_is_second else Tf @ Ts  # parent->mid @ mid->child
            out = PoseStream(self.source)
            out.rejected = first.rejected + second.rejected
            dropped = int((~has).sum())
            if dropped:
                out.rejected["chain_unmatched"] += dropped
            q = rotmat_to_quat(T[:, :3, :3])
            for t, p, qq in zip(tf[has], T[:, :3, 3], q, strict=True):
                out.add(int(t), tuple(p), tuple(qq))
            return out, f"{self.parent} -> {mid} -> {self.child}"
        return PoseStream(self.source), None
