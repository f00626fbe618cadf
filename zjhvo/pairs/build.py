"""``zjhvo build-pairs``: every pair within the window and distance, classified by rotation.

Rules (DESIGN "Pairs"): selected frames are ``frame % stride == 0`` with a pose. For every selected
i, every other selected j with ``|t_j - t_i| <= window`` and ``||p_i - p_j|| <= max_dist``;
``T_rel = inv(T_j) @ T_i``; ``yaw_deg = |atan2(R_rel[1,0], R_rel[0,0])|`` in degrees:
``high`` if ``lo <= yaw_deg <= hi``, ``standard`` if ``yaw_deg < lo``, dropped above ``hi``.

Bounds are inclusive and honoured under floating-point noise: a distance or angle within
``BOUND_TOL`` (1e-9 m / 1e-9 deg) above a bound counts as on it, so a pair built to turn exactly
15 degrees is ``high`` even when its computed angle is 14.999999999999998.

The computation is vectorised and chunked: anchors are processed in groups whose candidate
count (frames inside the time window) stays under ``chunk_candidates``, so memory is
O(chunk + output), never O(N^2).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from .. import layout
from ..dataset import Dataset, Sequence
from ..errors import PairsError, ProfileError
from ..geometry import quat_to_rotmat
from ..schema import SCHEMA_VERSION

META_KEY = b"zjhvo"
BOUND_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class PairOptions:
    """Pair rules; defaults are the BEV-ODOM2 paper's."""

    stride: int = 8
    window_s: float = 60.0
    max_dist_m: float = 4.0
    high_deg: tuple[float, float] = (15.0, 45.0)

    def __post_init__(self) -> None:
        lo, hi = self.high_deg
        import math

        finite = all(math.isfinite(x) for x in (self.window_s, self.max_dist_m, lo, hi))
        if (
            not finite
            or self.stride < 1
            or self.window_s < 0
            or self.max_dist_m < 0
            or not 0 <= lo <= hi <= 180
        ):
            raise ProfileError(
                f"invalid pair options {self}",
                hint="stride >= 1, window/dist >= 0, 0 <= lo <= hi <= 180",
            )
        object.__setattr__(self, "high_deg", (float(lo), float(hi)))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["high_deg"] = list(self.high_deg)
        return d


@dataclass
class PairSummary:
    sequence: str
    status: str  # built | unchanged
    selected: int = 0
    anchors: int = 0
    pairs_standard: int = 0
    pairs_high: int = 0
    anchors_without_high: int = 0
    seconds: float = 0.0


def frames_digest(frames: dict[str, np.ndarray]) -> str:
    """sha256 of the frame stamps and poses the pairs depend on."""
    h = hashlib.sha256()
    for c in ("frame", "t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "has_pose"):
        h.update(c.encode())
        h.update(np.ascontiguousarray(frames[c]).tobytes())
    return h.hexdigest()


def compute_pairs(
    frame: np.ndarray,
    t_ns: np.ndarray,
    xyz: np.ndarray,
    q_xyzw: np.ndarray,
    has_pose: np.ndarray,
    options: PairOptions = PairOptions(),
    chunk_candidates: int = 1_000_000,
) -> dict[str, np.ndarray]:
    """All pairs of a sequence as columns ``i j dt_s dist_m yaw_deg tx ty dyaw kind`` sorted by (i, j).

    Args:
        frame: ``(N,)`` frame numbers; t_ns: ``(N,)`` int64 sorted stamps; xyz: ``(N, 3)``;
        q_xyzw: ``(N, 4)``; has_pose: ``(N,)`` bool.

    ``kind`` is an object array of ``"high"`` / ``"standard"``; ``_selected`` holds the number of
    selected frames. For bounded memory at any size use ``iter_pair_chunks``.
    """
    parts = list(iter_pair_chunks(frame, t_ns, xyz, q_xyzw, has_pose, options, chunk_candidates))
    names = ("i", "j", "dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw", "high")
    cols = {k: np.concatenate([c[k] for c in parts]) if parts else np.zeros(0) for k in names}
    cols["i"] = cols["i"].astype(np.int32)
    cols["j"] = cols["j"].astype(np.int32)
    high = cols.pop("high").astype(bool)
    cols["kind"] = _KIND_NAMES[high.astype(np.intp)]  # object array of two shared strings
    cols["_selected"] = np.array([_count_selected(frame, has_pose, options)])
    return cols


def _count_selected(frame: np.ndarray, has_pose: np.ndarray, options: PairOptions) -> int:
    return int(((np.asarray(frame) % options.stride == 0) & np.asarray(has_pose, bool)).sum())


def iter_pair_chunks(
    frame: np.ndarray,
    t_ns: np.ndarray,
    xyz: np.ndarray,
    q_xyzw: np.ndarray,
    has_pose: np.ndarray,
    options: PairOptions = PairOptions(),
    chunk_candidates: int = 1_000_000,
):
    """Yield the pairs in (i, j) order as column dicts (with a bool ``high`` column), one chunk of
    anchors at a time; memory is O(chunk_candidates)."""
    frame = np.asarray(frame)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    sel = np.nonzero((frame % options.stride == 0) & np.asarray(has_pose, bool))[0]
    if sel.size > 1 and np.any(np.diff(t_ns[sel]) < 0):
        order = np.argsort(t_ns[sel], kind="stable")
        sel = sel[order]
    fid = frame[sel].astype(np.int32)
    t = t_ns[sel]
    p = np.ascontiguousarray(np.asarray(xyz, np.float64)[sel])
    R = quat_to_rotmat(np.asarray(q_xyzw, np.float64)[sel])
    c0 = np.ascontiguousarray(R[:, :, 0])  # first column of each R (M, 3)
    c1 = np.ascontiguousarray(R[:, :, 1])
    w_ns = round(options.window_s * 1e9)
    lo = np.searchsorted(t, t - w_ns, side="left")
    hi = np.searchsorted(t, t + w_ns, side="right")
    counts = hi - lo
    lo_deg, hi_deg = options.high_deg
    max_d = options.max_dist_m + BOUND_TOL
    m = sel.size
    csum = np.concatenate([[0], np.cumsum(counts)])
    a = 0
    while a < m:
        # the largest b with candidates(a..b) <= budget (at least one anchor)
        b = int(np.searchsorted(csum, csum[a] + chunk_candidates, side="right")) - 1
        b = min(max(b, a + 1), m)
        cnt = counts[a:b]
        ii = np.repeat(np.arange(a, b), cnt)
        jj = np.arange(ii.size) + np.repeat(lo[a:b] - (csum[a:b] - csum[a]), cnt)
        d = p[ii] - p[jj]
        d2 = np.einsum("ij,ij->i", d, d)
        dist = np.sqrt(d2)
        keep = np.nonzero((dist <= max_d) & (jj != ii))[0]
        ii, jj, d, dist = ii[keep], jj[keep], d[keep], dist[keep]
        # R_rel = R_j^T R_i: [1,0] = c1_j . c0_i, [0,0] = c0_j . c0_i; t_rel = R_j^T (p_i - p_j)
        c0i, c0j, c1j = c0[ii], c0[jj], c1[jj]
        dyaw = np.arctan2(np.einsum("ij,ij->i", c1j, c0i), np.einsum("ij,ij->i", c0j, c0i))
        yaw_deg = np.abs(np.degrees(dyaw))
        keep = np.nonzero(yaw_deg <= hi_deg + BOUND_TOL)[0]
        ii, jj, d, dist, dyaw, yaw_deg = (
            ii[keep],
            jj[keep],
            d[keep],
            dist[keep],
            dyaw[keep],
            yaw_deg[keep],
        )
        yield {
            "i": fid[ii],
            "j": fid[jj],
            "dt_s": (t[jj] - t[ii]).astype(np.float64) / 1e9,
            "dist_m": dist,
            "yaw_deg": yaw_deg,
            "tx": np.einsum("ij,ij->i", c0j[keep], d),
            "ty": np.einsum("ij,ij->i", c1j[keep], d),
            "dyaw": dyaw,
            "high": yaw_deg >= lo_deg - BOUND_TOL,
        }
        a = b


_KIND_NAMES = np.array(["standard", "high"], dtype=object)


_PAIR_SCHEMA = pa.schema(
    [
        ("i", pa.int32()),
        ("j", pa.int32()),
        ("dt_s", pa.float64()),
        ("dist_m", pa.float64()),
        ("yaw_deg", pa.float64()),
        ("tx", pa.float64()),
        ("ty", pa.float64()),
        ("dyaw", pa.float64()),
        ("kind", pa.string()),
    ]
)


class _PairStats:
    """Counts and histograms accumulated chunk by chunk (for the summary and pairs_stats.png)."""

    def __init__(self, n_frames: int) -> None:
        self.n_high = np.zeros(n_frames, np.int64)
        self.n_std = np.zeros(n_frames, np.int64)
        self.yaw_edges = np.linspace(0, 45, 61)
        self.dist_edges = np.linspace(0, 4, 41)
        self.hist = {
            k: [np.zeros(60, np.int64), np.zeros(40, np.int64)] for k in ("standard", "high")
        }

    def add(self, c: dict[str, np.ndarray]) -> None:
        h = c["high"]
        self.n_high += np.bincount(c["i"][h], minlength=self.n_high.size)
        self.n_std += np.bincount(c["i"][~h], minlength=self.n_std.size)
        for k, sel in (("high", h), ("standard", ~h)):
            self.hist[k][0] += np.histogram(c["yaw_deg"][sel], self.yaw_edges)[0]
            self.hist[k][1] += np.histogram(np.minimum(c["dist_m"][sel], 4.0), self.dist_edges)[0]


def _write_pairs_streaming(path: Path, chunks, meta_of, n_frames: int) -> _PairStats:
    """Write chunks as row groups to a temporary file, then rename; ``meta_of(stats)`` gives the
    metadata once every chunk is counted (parquet footers are written last, so that works)."""
    stats = _PairStats(n_frames)
    kinds = pa.array(["standard", "high"])
    with layout.atomic_output(path) as tmp:
        writer = None
        for c in chunks:
            stats.add(c)
            kind = pa.DictionaryArray.from_arrays(pa.array(c["high"].astype(np.int8)), kinds).cast(
                pa.string()
            )
            arrays = [
                pa.array(c[n].astype(np.int32) if n in ("i", "j") else c[n])
                for n in _PAIR_SCHEMA.names[:-1]
            ]
            batch = pa.Table.from_arrays([*arrays, kind], schema=_PAIR_SCHEMA)
            if writer is None:
                writer = pq.ParquetWriter(tmp, _PAIR_SCHEMA, compression="zstd")
            writer.write_table(batch)
        if writer is None:
            writer = pq.ParquetWriter(tmp, _PAIR_SCHEMA, compression="zstd")
            writer.write_table(_PAIR_SCHEMA.empty_table())
        writer.add_key_value_metadata({META_KEY.decode(): json.dumps(meta_of(stats))})
        writer.close()
    return stats


def read_pairs_meta(path: Path) -> dict[str, Any]:
    md = pq.read_metadata(path).metadata or {}
    if META_KEY not in md:
        raise PairsError(
            "pairs.parquet has no zjhvo metadata",
            path=path,
            hint="rebuild: zjhvo build-pairs --overwrite",
        )
    return json.loads(md[META_KEY])


def build_sequence_pairs(
    seq: Sequence, options: PairOptions, overwrite: bool = False, plots: bool = True
) -> PairSummary:
    import time

    t0 = time.perf_counter()
    path = seq.dir / layout.PAIRS
    fr = seq.frames
    digest = frames_digest(fr)
    outputs = [layout.PAIRS, *([layout.PAIRS_STATS] if plots else [])]
    layout.remove_partial_files(seq.dir, [layout.PAIRS, layout.PAIRS_STATS, layout.CHECKSUMS])
    status = "built"
    if path.is_file():
        try:
            meta = read_pairs_meta(path)
        except (PairsError, OSError, pa.ArrowException):
            meta = {}  # unreadable (a killed run cannot leave one, but a damaged disk can): rebuild
        same_params = meta.get("params") == options.to_dict()
        same_frames = meta.get("frames_digest") == digest
        if same_params and same_frames and not overwrite:
            if layout.checksums_match(seq.dir, outputs):
                s = meta.get("summary", {})
                return PairSummary(seq.name, "unchanged", **s)
            overwrite, status = True, "repaired"  # a run killed before its last step: finish it
        elif not meta:
            overwrite, status = True, "repaired"
        if not overwrite:
            why = (
                ("it was built with other parameters " + json.dumps(meta.get("params")))
                if not same_params
                else "the frames changed since it was built (stale)"
            )
            raise PairsError(
                f"pairs.parquet exists and {why}", path=path, hint="pass --overwrite to rebuild it"
            )
    chunks = iter_pair_chunks(
        fr["frame"],
        fr["t_ns"],
        np.stack([fr["x"], fr["y"], fr["z"]], 1),
        np.stack([fr["qx"], fr["qy"], fr["qz"], fr["qw"]], 1),
        fr["has_pose"],
        options,
    )
    summ = PairSummary(
        seq.name, status, selected=_count_selected(fr["frame"], fr["has_pose"], options)
    )

    def meta_of(st: _PairStats) -> dict[str, Any]:
        any_p = (st.n_high + st.n_std) > 0
        summ.anchors = int(any_p.sum())
        summ.pairs_high, summ.pairs_standard = int(st.n_high.sum()), int(st.n_std.sum())
        summ.anchors_without_high = int((any_p & (st.n_high == 0)).sum())
        return {
            "schema_version": SCHEMA_VERSION,
            "writer": layout.writer_id(),
            "params": options.to_dict(),
            "frames_digest": digest,
            "n_frames": len(fr["frame"]),
            "summary": {
                k: v for k, v in asdict(summ).items() if k not in ("sequence", "status", "seconds")
            },
        }

    stats = _write_pairs_streaming(path, chunks, meta_of, len(fr["frame"]))
    if plots:
        from .stats_plot import plot_pair_stats

        plot_pair_stats(seq, stats, seq.dir / layout.PAIRS_STATS, options.stride)
    else:
        (seq.dir / layout.PAIRS_STATS).unlink(missing_ok=True)  # it would describe other pairs
    layout.update_checksums(seq.dir, [layout.PAIRS, layout.PAIRS_STATS])
    summ.seconds = time.perf_counter() - t0
    return summ


def build_pairs(
    root: str | Path,
    sequences: list[str] | None = None,
    options: PairOptions | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plots: bool = True,
) -> list[PairSummary]:
    """Build ``pairs.parquet`` for every (or the named) sequence of ``root``."""
    ds = Dataset(root)
    names = ds.select(sequences)
    opt = options or PairOptions()
    return [
        build_sequence_pairs(ds[n], opt, overwrite, plots)
        for n in tqdm(names, desc="pairs", unit="seq", disable=not progress or len(names) < 2)
    ]
