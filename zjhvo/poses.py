"""The localisation stream: collect, reject bad samples (counted), sort, interpolate at frames.

Below both ``sources`` (which fill a ``PoseStream`` or a ``TfChain``) and ``conversion`` (which
interpolates the frames' poses): it imports only ``geometry`` and ``textarrays`` (the typed
arrays a stream grows in: 64 bytes a sample, where lists of tuples took ~360)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np

from .geometry import interpolate_poses, make_T, rotmat_to_quat, se3_inverse, yaw_from_quat
from .textarrays import Growing

#: Quaternion norms below this are no rotation; further than this from 1, a broken sample.
ZERO_QUATERNION = 1e-6
UNIT_TOLERANCE = 1e-3


class Column(Sequence[Any]):
    """A column of samples in a growing typed array (``textarrays.Growing``) that reads as the
    list it replaced: ``len``, truth, indexing (a number, or a row as a tuple), iteration,
    ``append``; ``np.asarray`` gives the array itself (a view, no copy)."""

    def __init__(self, width: int, dtype: type, rows: Iterable[Any] = ()) -> None:
        self._rows = Growing((width,) if width else (), dtype)
        for r in rows:
            self._rows.append(r)

    def append(self, row: Any) -> None:
        self._rows.append(row)

    def extend_array(self, rows: np.ndarray) -> None:
        self._rows.extend(rows)

    def trim(self) -> None:
        self._rows.trim()

    def __len__(self) -> int:
        return len(self._rows)

    @overload
    def __getitem__(self, k: int) -> Any: ...
    @overload
    def __getitem__(self, k: slice) -> list[Any]: ...
    def __getitem__(self, k: int | slice) -> Any:
        v = self._rows.view()[k]
        if isinstance(k, slice):
            return v.tolist() if v.ndim == 1 else [tuple(r) for r in v.tolist()]
        return v.item() if v.ndim == 0 else tuple(v.tolist())

    def __iter__(self) -> Iterator[Any]:
        return (self[k] for k in range(len(self)))

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        a = self._rows.view()
        if dtype is not None and a.dtype != dtype:
            return a.astype(dtype)
        return a.copy() if copy else a

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, (Column, list, tuple, np.ndarray)):
            return NotImplemented
        return bool(np.array_equal(np.asarray(self), np.asarray(other)))

    __hash__ = None  # type: ignore[assignment]


def _t_column() -> Column:
    return Column(0, np.int64)


def _xyz_column() -> Column:
    return Column(3, np.float64)


def _q_column() -> Column:
    return Column(4, np.float64)


@dataclass
class PoseStream:
    """Accumulates localisation samples; ``finish`` cleans and sorts them. ``absent``: why a
    source has no localisation at all (KITTI's test sequences): its frames are written with
    ``has_pose = false`` instead of failing the conversion.

    ``t_ns``, ``xyz``, ``q``: the samples kept, in typed columns (``Column``: 64 bytes a
    sample); lists given instead (``dataclasses.replace``) are read the same way."""

    source: str
    t_ns: Sequence[int] = field(default_factory=_t_column)
    xyz: Sequence[tuple[float, float, float]] = field(default_factory=_xyz_column)
    q: Sequence[tuple[float, float, float, float]] = field(default_factory=_q_column)
    rejected: Counter[str] = field(default_factory=Counter)
    out_of_order: int = 0
    absent: str | None = None
    _last: int = -(2**62)

    def add(
        self, t_ns: int, xyz: tuple[float, float, float], q_xyzw: tuple[float, float, float, float]
    ) -> None:
        """One sample (the checks of ``extend``, without its array overhead per call)."""
        vals = np.array([*xyz, *q_xyzw], dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            self.rejected["nan"] += 1
            return
        a, b, c, d = vals[3:].tolist()
        n = math.sqrt(a * a + b * b + c * c + d * d)  # the same operations as extend's
        if n < ZERO_QUATERNION:
            self.rejected["zero_quaternion"] += 1
            return
        if abs(n - 1.0) > UNIT_TOLERANCE:
            self.rejected["non_unit_quaternion"] += 1
            return
        if t_ns < self._last:
            self.out_of_order += 1
        self._last = max(self._last, t_ns)
        ct, cx, cq = self._columns()
        ct.append(int(t_ns))
        cx.append(vals[:3])
        cq.append(vals[3:] / n)

    def _columns(self) -> tuple[Column, Column, Column]:
        """The typed columns (lists given to the constructor are taken into columns first)."""
        if not isinstance(self.t_ns, Column):
            self.t_ns = Column(0, np.int64, self.t_ns)
        if not isinstance(self.xyz, Column):
            self.xyz = Column(3, np.float64, self.xyz)
        if not isinstance(self.q, Column):
            self.q = Column(4, np.float64, self.q)
        return self.t_ns, self.xyz, self.q

    def extend(self, t_ns: np.ndarray, xyz: np.ndarray, q_xyzw: np.ndarray) -> None:
        """``add`` for many samples at once: ``t_ns (M,)``, ``xyz (M, 3)``, ``q_xyzw (M, 4)``
        (the same checks and counts, vectorised)."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
        finite = np.asarray(np.isfinite(xyz).all(axis=1) & np.isfinite(q).all(axis=1))
        qf = np.where(finite[:, None], q, 0.0)
        n = np.sqrt(
            qf[:, 0] * qf[:, 0] + qf[:, 1] * qf[:, 1] + qf[:, 2] * qf[:, 2] + qf[:, 3] * qf[:, 3]
        )
        zero = finite & (n < ZERO_QUATERNION)
        non_unit = finite & ~zero & (np.abs(n - 1.0) > UNIT_TOLERANCE)
        for reason, mask in (
            ("nan", ~finite),
            ("zero_quaternion", zero),
            ("non_unit_quaternion", non_unit),
        ):
            if mask.any():
                self.rejected[reason] += int(mask.sum())
        ok = finite & ~zero & ~non_unit
        t, xyz, q = t[ok], xyz[ok], q[ok] / n[ok, None]
        if t.size:
            before = np.maximum.accumulate(np.concatenate([[self._last], t[:-1]]))
            self.out_of_order += int((t < before).sum())
            self._last = max(self._last, int(t.max()))
        ct, cx, cq = self._columns()
        ct.extend_array(t)
        cx.extend_array(xyz)
        cq.extend_array(q)

    def __len__(self) -> int:
        return len(self.t_ns)

    def finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sorted ``(t_ns (M,), xyz (M, 3), q (M, 4))``; exact duplicate stamps keep the first.
        Samples already in order are not copied: ``t_ns`` and ``xyz`` may be read-only views
        of the stream's columns."""
        for col in (self.t_ns, self.xyz, self.q):
            if isinstance(col, Column):
                col.trim()  # the room grown ahead, given back
        t = np.asarray(self.t_ns, dtype=np.int64)
        xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(self.q, dtype=np.float64).reshape(-1, 4)
        if t.size > 1 and bool(np.any(t[1:] < t[:-1])):
            order = np.argsort(t, kind="stable")
            t, xyz, q = t[order], xyz[order], q[order]
        if t.size:
            keep = np.ones(t.size, bool)
            keep[1:] = t[1:] != t[:-1]
            dup = int((~keep).sum())
            if dup:
                self.rejected["duplicate_stamp"] += dup
                t, xyz, q = t[keep], xyz[keep], q[keep]
        t, xyz = t.view(), xyz.view()
        t.flags.writeable = xyz.flags.writeable = False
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
    """Localisation from tf: ``T_parent_child`` through the tf tree, a chain of any length.

    Dynamic edges come from the tf topic (``add``), static ones from ``/tf_static`` (``add_static``,
    the same tree the calibration uses); each hop may be walked against its direction (inverted).
    The chain is sampled at the stamps of its dynamic edge with the most samples; the other
    dynamic edges are interpolated there (linear + SLERP, same gap limit; samples they cannot
    cover are counted as ``chain_unmatched``) and everything is composed."""

    def __init__(self, parent: str, child: str, source: str) -> None:
        self.parent, self.child, self.source = parent, child, source
        self.edges: dict[tuple[str, str], PoseStream] = {}
        self.static: dict[tuple[str, str], np.ndarray] = {}

    def add(self, parent: str, child: str, t_ns: int, xyz: tuple, q_xyzw: tuple) -> None:
        self.edges.setdefault((parent, child), PoseStream(self.source)).add(t_ns, xyz, q_xyzw)

    def add_static(self, parent: str, child: str, T: np.ndarray) -> None:
        self.static[(parent, child)] = T

    def path(self) -> list[tuple[str, str, bool]] | None:
        """The hops ``(a, b, inverted)`` from parent to child over every edge, fewest first
        (``None``: no path)."""
        return _hops([*self.edges, *self.static], self.parent, self.child)

    def static_transform(self, parent: str, child: str) -> np.ndarray | None:
        """``T_parent_child`` through the static edges alone (the calibration's tree), or
        ``None`` when they do not connect the two frames."""
        if parent == child:
            return np.eye(4)
        hops = _hops(list(self.static), parent, child)
        if hops is None:
            return None
        T = np.eye(4)
        for a, b, inv in hops:
            E = self.static[(a, b)]
            T = T @ (se3_inverse(E) if inv else E)
        return T

    def resolve(self, max_gap_s: float) -> tuple[PoseStream, str | None]:
        """The stream of ``T_parent_child`` and, for a chain of several hops, its description."""
        direct = self.edges.get((self.parent, self.child))
        if direct is not None:
            return direct, None
        hops = self.path()
        dyn = [h for h in hops or [] if (h[0], h[1]) in self.edges]
        if not hops or not dyn:
            return PoseStream(self.source), None
        ref = max(dyn, key=lambda h: len(self.edges[(h[0], h[1])]))
        t_ref, _, _ = self.edges[(ref[0], ref[1])].finish()
        keep = np.ones(t_ref.size, bool)
        mats = []
        rejected: Counter[str] = Counter()
        for a, b, inv in hops:
            if (a, b) in self.edges:
                stream = self.edges[(a, b)]
                rejected += stream.rejected
                t, x, q = stream.finish()
                if (a, b) == (ref[0], ref[1]):
                    T = make_T(x, q)
                else:
                    px, pq, has = interpolate_poses(t, x, q, t_ref, round(max_gap_s * 1e9))
                    keep &= has
                    T = make_T(np.nan_to_num(px), np.where(has[:, None], pq, [0, 0, 0, 1.0]))
            else:
                T = np.broadcast_to(self.static[(a, b)], (t_ref.size, 4, 4))
            mats.append(se3_inverse(T) if inv else T)
        total = mats[0]
        for T in mats[1:]:
            total = total @ T
        out = PoseStream(self.source)
        out.rejected = rejected
        dropped = int((~keep).sum())
        if dropped:
            out.rejected["chain_unmatched"] += dropped
        out.extend(t_ref[keep], total[keep, :3, 3], rotmat_to_quat(total[keep, :3, :3]))
        frames = [self.parent] + [a if inv else b for a, b, inv in hops]
        return out, " -> ".join(frames)


def _hops(
    edges: list[tuple[str, str]], start: str, goal: str
) -> list[tuple[str, str, bool]] | None:
    """The fewest ``(a, b, inverted)`` hops from ``start`` to ``goal`` over ``edges`` (each
    ``a -> b``, walkable both ways), by breadth-first search; ``None`` when there is none."""
    adj: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append((b, (a, b), False))
        adj.setdefault(b, []).append((a, (a, b), True))
    prev: dict[str, tuple[str, tuple[str, str], bool] | None] = {start: None}
    todo = [start]
    while todo:
        nxt = []
        for cur in todo:
            for other, edge, inv in adj.get(cur, []):
                if other not in prev:
                    prev[other] = (cur, edge, inv)
                    nxt.append(other)
        todo = nxt
    if goal not in prev or goal == start:
        return None
    hops = []
    cur = goal
    while (step := prev[cur]) is not None:
        frm, edge, inv = step
        hops.append((edge[0], edge[1], inv))
        cur = frm
    return hops[::-1]
