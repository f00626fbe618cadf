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
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from .. import layout
from ..errors import PairsError
from ..geometry import quat_to_rotmat
from ..layout.pairs_table import PairsWriter, read_pairs_meta
from ..layout.root import Root, Sequence
from ..layout.schema import SCHEMA_VERSION
from .options import PairOptions

BOUND_TOL = 1e-9
#: candidate comparisons per step of the pair search (a cache-sized working set)
CHUNK_CANDIDATES = 1 << 15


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
    options: PairOptions = PairOptions(),  # noqa: B008 - frozen (zjhvo.pairs.options)
    chunk_candidates: int = CHUNK_CANDIDATES,
    block: int | None = None,
) -> dict[str, np.ndarray]:
    """All pairs of a sequence as columns ``i j dt_s dist_m yaw_deg tx ty dyaw kind`` sorted by (i, j).

    Args:
        frame: ``(N,)`` frame numbers; t_ns: ``(N,)`` int64 sorted stamps; xyz: ``(N, 3)``;
        q_xyzw: ``(N, 4)``; has_pose: ``(N,)`` bool.

    ``kind`` is an object array of ``"high"`` / ``"standard"``; ``_selected`` holds the number of
    selected frames. For bounded memory at any size use ``iter_pair_chunks``.
    """
    parts = list(
        iter_pair_chunks(frame, t_ns, xyz, q_xyzw, has_pose, options, chunk_candidates, block)
    )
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


@dataclass(frozen=True, slots=True, eq=False)
class _Selected:
    """The selected frames in time order, as 1-D arrays (1-D gathers are several times cheaper
    than (n, 3) ones): frame ids, stamps, positions, first (``a*``) and second (``b*``) columns
    of each rotation, and each frame's time window ``[lo, hi)``."""

    fid: np.ndarray
    t: np.ndarray
    p: np.ndarray
    px: np.ndarray
    py: np.ndarray
    pz: np.ndarray
    a0: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    b0: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def _select(frame, t_ns, xyz, q_xyzw, has_pose, options: PairOptions) -> _Selected | None:
    frame = np.asarray(frame)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    sel = np.nonzero((frame % options.stride == 0) & np.asarray(has_pose, bool))[0]
    if sel.size > 1 and np.any(np.diff(t_ns[sel]) < 0):
        sel = sel[np.argsort(t_ns[sel], kind="stable")]
    if sel.size < 2:
        return None
    t = t_ns[sel]
    p = np.asarray(xyz, np.float64)[sel]
    R = quat_to_rotmat(np.asarray(q_xyzw, np.float64)[sel])
    w_ns = round(options.window_s * 1e9)
    a = [np.ascontiguousarray(R[:, k, 0]) for k in range(3)]
    b = [np.ascontiguousarray(R[:, k, 1]) for k in range(3)]
    return _Selected(
        fid=frame[sel].astype(np.int32),
        t=t,
        p=p,
        px=np.ascontiguousarray(p[:, 0]),
        py=np.ascontiguousarray(p[:, 1]),
        pz=np.ascontiguousarray(p[:, 2]),
        a0=a[0],
        a1=a[1],
        a2=a[2],
        b0=b[0],
        b1=b[1],
        b2=b[2],
        lo=np.searchsorted(t, t - w_ns, side="left"),
        hi=np.searchsorted(t, t + w_ns, side="right"),
    )


def iter_pair_chunks(
    frame: np.ndarray,
    t_ns: np.ndarray,
    xyz: np.ndarray,
    q_xyzw: np.ndarray,
    has_pose: np.ndarray,
    options: PairOptions = PairOptions(),  # noqa: B008 - frozen (zjhvo.pairs.options)
    chunk_candidates: int = CHUNK_CANDIDATES,
    block: int | None = None,
):
    """Yield the pairs in (i, j) order as column dicts (with a bool ``high`` column), one chunk of
    anchors at a time; memory is O(chunk_candidates). See ``_pair_indices`` for how."""
    s = _select(frame, t_ns, xyz, q_xyzw, has_pose, options)
    if s is None:
        return
    for ii, jj, dyaw in _pair_indices(s, options, chunk_candidates, block):
        yield _pair_columns(s, options, ii, jj, dyaw)


def _pair_columns(
    s: _Selected, options: PairOptions, ii: np.ndarray, jj: np.ndarray, dyaw: np.ndarray
) -> dict[str, np.ndarray]:
    """The columns of the pairs (ii, jj) (positions in ``s``) whose relative yaw is ``dyaw``."""
    dx, dy, dz = s.px[ii] - s.px[jj], s.py[ii] - s.py[jj], s.pz[ii] - s.pz[jj]
    d2 = dx * dx  # summed as in _pair_indices: the same numbers it compared
    d2 += dy * dy
    d2 += dz * dz
    yaw_deg = np.abs(np.degrees(dyaw))
    # t_rel = R_j^T (p_i - p_j)
    return {
        "i": s.fid[ii],
        "j": s.fid[jj],
        "dt_s": (s.t[jj] - s.t[ii]).astype(np.float64) / 1e9,
        "dist_m": np.sqrt(d2),
        "yaw_deg": yaw_deg,
        "tx": s.a0[jj] * dx + s.a1[jj] * dy + s.a2[jj] * dz,
        "ty": s.b0[jj] * dx + s.b1[jj] * dy + s.b2[jj] * dz,
        "dyaw": dyaw,
        "high": yaw_deg >= options.high_deg[0] - BOUND_TOL,
    }


def _pair_indices(
    s: _Selected, options: PairOptions, chunk_candidates: int, block: int | None
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(ii, jj, dyaw)`` per chunk: positions in ``s`` of every pair, in (i, j) order, and its
    relative yaw; the columns are made by ``_pair_columns`` (in another thread, by build-pairs).

    Selected frames (in time order) are grouped in blocks of ``block`` frames (default: about a
    quarter of ``max_dist_m`` of path, see ``_block_size``), each with a centre and a radius. A
    block of anchors and a block of candidates inside its time window are compared at all only
    when their centres are within ``max_dist + r_a + r_c`` (a bound that never drops a pair), so
    the work follows the pairs found, not the frames in the window.
    """
    m = s.t.size
    p, px, py, pz, lo, hi = s.p, s.px, s.py, s.pz, s.lo, s.hi
    a0, a1, a2, b0, b1, b2 = s.a0, s.a1, s.a2, s.b0, s.b1, s.b2
    hi_deg = options.high_deg[1]
    max_d = options.max_dist_m + BOUND_TOL
    max_d2 = max_d * max_d
    # blocks of B frames: centre and radius (the largest distance of a member from the centre)
    B = _block_size(p, options.max_dist_m) if block is None else max(1, int(block))
    nb = -(-m // B)
    starts = np.arange(nb) * B
    counts = np.diff(np.append(starts, m))
    cen = np.add.reduceat(p, starts, axis=0) / counts[:, None]
    rad = np.maximum.reduceat(np.linalg.norm(p - np.repeat(cen, counts, 0), axis=1), starts)
    # near block pairs (A, C): C overlaps the union of A's windows and the bound allows a pair
    first_c = lo[starts] // B
    last_c = (hi[starts + counts - 1] - 1) // B
    n_c = last_c - first_c + 1
    A = np.repeat(np.arange(nb), n_c)
    C = np.arange(A.size) - np.repeat(np.cumsum(n_c) - n_c, n_c) + np.repeat(first_c, n_c)
    d = cen[A] - cen[C]
    slack = 1e-9 * (1.0 + np.abs(cen[A]).max(1) + np.abs(cen[C]).max(1))  # rounding of the bound
    near = np.einsum("ij,ij->i", d, d) <= (max_d + rad[A] + rad[C] + slack) ** 2
    A, C = A[near], C[near]
    k_of = np.bincount(A, minlength=nb)
    k_pos = np.arange(A.size) - np.repeat(np.cumsum(k_of) - k_of, k_of)
    a_first = np.cumsum(k_of) - k_of  # first near pair of each anchor block
    # padded per-frame arrays: block nb is all NaN (a distance to it is never <= max_d), and
    # the slots after the last frame are NaN too; they have an empty window
    P = (nb + 1) * B
    pad = [np.full(P, np.nan) for _ in range(3)]
    for k, v in enumerate((px, py, pz)):
        pad[k][:m] = v
    qx, qy, qz = pad
    lo_p, hi_p = np.zeros(P, np.int64), np.zeros(P, np.int64)
    lo_p[:m], hi_p[:m] = lo, hi
    ar = np.arange(B)
    budget = max(int(chunk_candidates), 1)
    a = 0
    while a < nb:
        # anchor blocks a..b with (b - a) * B * Kmax * B <= budget (at least one)
        b, kmax = a + 1, max(int(k_of[a]), 1)
        while b < nb and (b + 1 - a) * B * B * max(kmax, int(k_of[b])) <= budget:
            kmax = max(kmax, int(k_of[b]))
            b += 1
        nA = b - a
        Cs = np.full((nA, kmax), nb, np.int64)  # near blocks of each anchor block, ascending
        sl = slice(int(a_first[a]), int(a_first[b - 1] + k_of[b - 1]))
        Cs[A[sl] - a, k_pos[sl]] = C[sl]
        a = b
        anchors = (np.arange(b - nA, b) * B)[:, None] + ar  # (nA, B)
        cands = ((Cs * B)[:, :, None] + ar).reshape(nA, 1, kmax * B)  # i-major, j ascending
        ia = anchors[:, :, None]  # (nA, B, 1)
        dx = qx[ia] - qx[cands]  # (nA, B, kmax * B)
        dy = qy[ia] - qy[cands]
        dz = qz[ia] - qz[cands]
        d2 = dx * dx
        d2 += dy * dy
        d2 += dz * dz
        ok = d2 <= max_d2
        ok &= lo_p[ia] <= cands
        ok &= hi_p[ia] > cands
        ok &= cands != ia
        f = np.flatnonzero(ok)
        if f.size == 0:
            continue
        row = f // (kmax * B)  # (anchor block, anchor) of each pair, flattened
        ii = anchors.ravel()[row]
        jj = cands.ravel()[(row // B) * (kmax * B) + f % (kmax * B)]
        # R_rel = R_j^T R_i: [1,0] = b_j . a_i, [0,0] = a_j . a_i
        ai0, ai1, ai2 = a0[ii], a1[ii], a2[ii]
        c = a0[jj] * ai0
        c += a1[jj] * ai1
        c += a2[jj] * ai2
        sn = b0[jj] * ai0
        sn += b1[jj] * ai1
        sn += b2[jj] * ai2
        dyaw = np.arctan2(sn, c)
        keep = np.flatnonzero(np.abs(np.degrees(dyaw)) <= hi_deg + BOUND_TOL)
        if keep.size != dyaw.size:
            ii, jj, dyaw = ii[keep], jj[keep], dyaw[keep]
        yield ii, jj, dyaw


def _block_size(p: np.ndarray, max_dist_m: float) -> int:
    """Frames per block: about a quarter of ``max_dist_m`` of path at the median step (so the
    bound prunes well), between 8 and 64 (fewer frames cost more in bookkeeping than they save)."""
    if p.shape[0] < 2:
        return 8
    step = float(np.median(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    if step <= 0 or not np.isfinite(step):
        return 64
    return int(np.clip(round(max_dist_m / 4 / step), 8, 64))


_KIND_NAMES = np.array(["standard", "high"], dtype=object)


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
        i = c["i"]
        if i.size == 0:
            return
        a, b = int(i.min()), int(i.max()) + 1  # a chunk holds a run of anchors: count there
        self.n_high[a:b] += np.bincount(i[h] - a, minlength=b - a)
        self.n_std[a:b] += np.bincount(i[~h] - a, minlength=b - a)
        # equal-width bins (the last one closed, as np.histogram's), by index arithmetic
        yb = np.minimum((c["yaw_deg"] * (60 / 45.0)).astype(np.intp), 59)
        db = np.minimum((np.minimum(c["dist_m"], 4.0) * (40 / 4.0)).astype(np.intp), 39)
        code_y = yb + 60 * h
        code_d = db + 40 * h
        ny = np.bincount(code_y, minlength=120)
        nd = np.bincount(code_d, minlength=80)
        self.hist["standard"][0] += ny[:60]
        self.hist["high"][0] += ny[60:]
        self.hist["standard"][1] += nd[:40]
        self.hist["high"][1] += nd[40:]


def _batched(chunks, rows: int = 1 << 20):
    """Consecutive chunks in lists of at least ``rows`` pairs (the computation works in
    cache-sized chunks; the file wants row groups of about a million rows)."""
    buf: list[Any] = []
    n = 0
    for c in chunks:
        buf.append(c)
        n += (c["i"] if isinstance(c, dict) else c[0]).size
        if n >= rows:
            yield buf
            buf, n = [], 0
    if buf:
        yield buf


def _write_pairs_streaming(
    path: Path, chunks, meta_of, n_frames: int, prepare=None
) -> tuple[_PairStats, str]:
    """Write chunks as row groups to a temporary file, then rename; ``meta_of(stats)`` gives the
    metadata once every chunk is counted (parquet footers are written last, so that works).
    Returns the statistics and the file's sha256."""
    stats = _PairStats(n_frames)
    writer = PairsWriter(path, on_chunk=stats.add, prepare=prepare)  # counted in its thread
    try:
        for c in chunks:
            writer.write(c)
        writer.drain()  # every chunk counted: the metadata can be made
        writer.finish(meta_of(stats))
    except BaseException:
        writer.abort()
        raise
    if writer.sha256 is None:  # finish() sets it
        raise RuntimeError("pairs.parquet was finished without its digest")
    return stats, writer.sha256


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
    sel = _select(
        fr["frame"],
        fr["t_ns"],
        np.stack([fr["x"], fr["y"], fr["z"]], 1),
        np.stack([fr["qx"], fr["qy"], fr["qz"], fr["qw"]], 1),
        fr["has_pose"],
        options,
    )
    # the pairs are found here; their columns are made in the writer's thread (the other core)
    chunks = _batched(
        _pair_indices(sel, options, CHUNK_CANDIDATES, None) if sel is not None else iter(())
    )

    def columns(raw: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
        if sel is None:  # no chunks are made without a selection
            raise RuntimeError("pair columns asked for without a selection")
        return _pair_columns(sel, options, *raw)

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

    stats, digest_pairs = _write_pairs_streaming(
        path, chunks, meta_of, len(fr["frame"]), prepare=columns
    )
    if plots:
        from .stats_plot import plot_pair_stats

        plot_pair_stats(seq, stats, seq.dir / layout.PAIRS_STATS, options.stride)
    else:
        (seq.dir / layout.PAIRS_STATS).unlink(missing_ok=True)  # it would describe other pairs
    layout.update_checksums(
        seq.dir, [layout.PAIRS, layout.PAIRS_STATS], known={layout.PAIRS: digest_pairs}
    )
    summ.seconds = time.perf_counter() - t0
    return summ


def _import_pyplot() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401


def build_pairs(
    root: str | Path,
    sequences: list[str] | str | None = None,
    options: PairOptions | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plots: bool = True,
) -> list[PairSummary]:
    """Build ``pairs.parquet`` for every (or the named) sequence of ``root`` (a folder, or an
    ``s3://`` URL: ``zjhvo.pairs.remote.build_pairs_at_url``)."""
    opt = options or PairOptions()
    from ..storage import is_url

    if is_url(root):
        from .remote import build_pairs_at_url

        return build_pairs_at_url(str(root), sequences, opt, overwrite, progress, plots)
    ds = Root(root)
    names = ds.select(sequences)
    if plots:  # matplotlib loads in the background while the first pairs are computed
        import threading

        threading.Thread(target=_import_pyplot, daemon=True).start()
    from tqdm import tqdm

    return [
        build_sequence_pairs(ds[n], opt, overwrite, plots)
        for n in tqdm(names, desc="pairs", unit="seq", disable=not progress or len(names) < 2)
    ]
