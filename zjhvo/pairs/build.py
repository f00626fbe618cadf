"""``zjhvo build-pairs``: every pair within the window and distance, classified by rotation.

Rules (DESIGN "Pairs"): selected frames are ``frame % stride == 0`` with a pose. For every selected
i, every other selected j with ``|t_j - t_i| <= window`` and ``||p_i - p_j|| <= max_dist``;
``T_rel = inv(T_j) @ T_i``; ``yaw_deg = |atan2(R_rel[1,0], R_rel[0,0])|`` in degrees:
``high`` if ``lo <= yaw_deg <= hi``, ``standard`` if ``yaw_deg < lo``, dropped above ``hi``.

The computation is vectorised and chunked: anchors are processed in groups whose candidate
count (frames inside the time window) stays under ``chunk_candidates``, so memory is
O(chunk + output), never O(N^2).
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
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


@dataclass(frozen=True, slots=True)
class PairOptions:
    """Pair rules; defaults are the BEV-ODOM2 paper's."""

    stride: int = 8
    window_s: float = 60.0
    max_dist_m: float = 4.0
    high_deg: tuple[float, float] = (15.0, 45.0)

    def __post_init__(self) -> None:
        lo, hi = self.high_deg
        if self.stride < 1 or self.window_s < 0 or self.max_dist_m < 0 or not 0 <= lo <= hi <= 180:
            raise ProfileError(f"invalid pair options {self}", hint="stride >= 1, window/dist >= 0, 0 <= lo <= hi <= 180")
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


def compute_pairs(frame: np.ndarray, t_ns: np.ndarray, xyz: np.ndarray, q_xyzw: np.ndarray, has_pose: np.ndarray,
                  options: PairOptions = PairOptions(), chunk_candidates: int = 2_000_000) -> dict[str, np.ndarray]:
    """All pairs of a sequence as columns ``i j dt_s dist_m yaw_deg tx ty dyaw kind`` sorted by (i, j).

    Args:
        frame: ``(N,)`` frame numbers; t_ns: ``(N,)`` int64 sorted stamps; xyz: ``(N, 3)``;
        q_xyzw: ``(N, 4)``; has_pose: ``(N,)`` bool.
    """
    frame = np.asarray(frame)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    sel = np.nonzero((frame % options.stride == 0) & np.asarray(has_pose, bool))[0]
    if sel.size > 1 and np.any(np.diff(t_ns[sel]) < 0):
        order = np.argsort(t_ns[sel], kind="stable")
        sel = sel[order]
    fid = frame[sel].astype(np.int32)
    t = t_ns[sel]
    p = np.asarray(xyz, np.float64)[sel]
    R = quat_to_rotmat(np.asarray(q_xyzw, np.float64)[sel])
    w_ns = round(options.window_s * 1e9)
    lo = np.searchsorted(t, t - w_ns, side="left")
    hi = np.searchsorted(t, t + w_ns, side="right")
    counts = hi - lo
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("i", "j", "dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw", "high")}
    lo_deg, hi_deg = options.high_deg
    max_d = options.max_dist_m
    m = sel.size
    a = 0
    csum = np.concatenate([[0], np.cumsum(counts)])
    while a < m:
        # largest b with candidates(a..b) <= budget (at least one anchor)
        b = int(np.searchsorted(csum, csum[a] + chunk_candidates, side="right")) - 1
        b = min(max(b, a + 1), m)
        cnt = counts[a:b]
        tot = int(cnt.sum())
        ii = np.repeat(np.arange(a, b), cnt)
        starts = np.repeat(csum[a:b] - csum[a], cnt)
        jj = lo[ii] + (np.arange(tot) - starts)
        keep = jj != ii
        ii, jj = ii[keep], jj[keep]
        d = p[ii] - p[jj]
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        keep = dist <= max_d
        ii, jj, dist = ii[keep], jj[keep], dist[keep]
        Rj = R[jj]
        # R_rel = R_j^T R_i ; t_rel = R_j^T (p_i - p_j)
        r10 = np.einsum("nk,nk->n", Rj[:, :, 1], R[ii][:, :, 0])
        r00 = np.einsum("nk,nk->n", Rj[:, :, 0], R[ii][:, :, 0])
        dyaw = np.arctan2(r10, r00)
        yaw_deg = np.abs(np.degrees(dyaw))
        keep = yaw_deg <= hi_deg
        ii, jj, dist, dyaw, yaw_deg, Rj = ii[keep], jj[keep], dist[keep], dyaw[keep], yaw_deg[keep], Rj[keep]
        dp = p[ii] - p[jj]
        tx = np.einsum("nk,nk->n", Rj[:, :, 0], dp)
        ty = np.einsum("nk,nk->n", Rj[:, :, 1], dp)
        out["i"].append(fid[ii])
        out["j"].append(fid[jj])
        out["dt_s"].append((t[jj] - t[ii]).astype(np.float64) / 1e9)
        out["dist_m"].append(dist)
        out["yaw_deg"].append(yaw_deg)
        out["tx"].append(tx)
        out["ty"].append(ty)
        out["dyaw"].append(dyaw)
        out["high"].append(yaw_deg >= lo_deg)
        a = b
    cols = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in out.items()}
    cols["i"] = cols["i"].astype(np.int32)
    cols["j"] = cols["j"].astype(np.int32)
    high = cols.pop("high").astype(bool)
    cols["kind"] = np.where(high, "high", "standard")
    cols["_selected"] = np.array([m])  # type: ignore[assignment]
    return cols


def _write_pairs(path: Path, cols: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    kind = pa.DictionaryArray.from_arrays(pa.array(np.where(cols["kind"] == "high", 1, 0).astype(np.int8)),
                                          pa.array(["standard", "high"])).cast(pa.string())
    arrays = [pa.array(cols[c]) for c in ("i", "j", "dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw")] + [kind]
    names = ["i", "j", "dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw", "kind"]
    table = pa.Table.from_arrays(arrays, names=names).replace_schema_metadata({META_KEY: json.dumps(meta).encode()})
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def read_pairs_meta(path: Path) -> dict[str, Any]:
    md = pq.read_schema(path).metadata or {}
    if META_KEY not in md:
        raise PairsError("pairs.parquet has no zjhvo metadata", path=path, hint="rebuild: zjhvo build-pairs --overwrite")
    return json.loads(md[META_KEY])


def build_sequence_pairs(seq: Sequence, options: PairOptions, overwrite: bool = False, plots: bool = True) -> PairSummary:
    import time

    t0 = time.perf_counter()
    path = seq.dir / layout.PAIRS
    fr = seq.frames
    digest = frames_digest(fr)
    if path.is_file():
        meta = read_pairs_meta(path)
        same_params = meta.get("params") == options.to_dict()
        same_frames = meta.get("frames_digest") == digest
        if same_params and same_frames and not overwrite:
            s = meta.get("summary", {})
            return PairSummary(seq.name, "unchanged", **s)
        if not overwrite:
            why = ("it was built with other parameters " + json.dumps(meta.get("params"))) if not same_params \
                else "the frames changed since it was built (stale)"
            raise PairsError(f"pairs.parquet exists and {why}", path=path, hint="pass --overwrite to rebuild it")
    cols = compute_pairs(fr["frame"], fr["t_ns"], np.stack([fr["x"], fr["y"], fr["z"]], 1),
                         np.stack([fr["qx"], fr["qy"], fr["qz"], fr["qw"]], 1), fr["has_pose"], options)
    selected = int(cols.pop("_selected")[0])
    high = cols["kind"] == "high"
    anchors = np.unique(cols["i"])
    with_high = np.unique(cols["i"][high])
    summ = PairSummary(seq.name, "built", selected=selected, anchors=int(anchors.size),
                       pairs_standard=int((~high).sum()), pairs_high=int(high.sum()),
                       anchors_without_high=int(anchors.size - with_high.size))
    meta = {"schema_version": SCHEMA_VERSION, "writer": layout.writer_id(), "params": options.to_dict(),
            "frames_digest": digest, "n_frames": len(fr["frame"]),
            "summary": {k: v for k, v in asdict(summ).items() if k not in ("sequence", "status", "seconds")}}
    _write_pairs(path, cols, meta)
    if plots:
        from .stats_plot import plot_pair_stats

        plot_pair_stats(seq, cols, seq.dir / "pairs_stats.png", options.stride)
    layout.write_checksums(seq.dir)
    summ.seconds = time.perf_counter() - t0
    return summ


def build_pairs(root: str | Path, sequences: list[str] | None = None, options: PairOptions | None = None,
                overwrite: bool = False, progress: bool = True, plots: bool = True) -> list[PairSummary]:
    """Build ``pairs.parquet`` for every (or the named) sequence of ``root``."""
    ds = Dataset(root)
    names = sequences or ds.names
    for n in names:
        ds[n]  # raises with the list of sequences when unknown
    opt = options or PairOptions()
    return [build_sequence_pairs(ds[n], opt, overwrite, plots)
            for n in tqdm(names, desc="pairs", unit="seq", disable=not progress or len(names) < 2)]
