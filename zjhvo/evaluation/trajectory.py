"""Trajectories (stamped SE(3) poses), their files, association by stamp, and alignment.

Formats read by ``read_trajectory``:
- TUM: ``timestamp x y z qx qy qz qw`` (seconds, any precision, read exactly to ns; or integer
  nanoseconds, told by their 17+ digits).
- KITTI: 12 numbers per line (3x4 row-major ``T_world_cam``), no stamps: frames are numbered;
  give ``times`` (one stamp per line, KITTI ``times.txt``) to attach stamps.
- Relative 3-DoF: ``t_i t_j tx ty yaw`` per line (what a BEV odometry network predicts; header
  ``# zjhvo-relative``): ``T_rel`` maps ego i into ego j (DESIGN), so the trajectory is chained as
  ``T_j = T_i @ inv(T_rel)`` from the first stamp (identity, or a given start pose).
- ``ROOT::SEQUENCE``: the frame poses of a converted sequence.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SourceError, ZjhvoError
from ..geometry import MAX_POSE_VALUE, make_T, planar_T, rotmat_to_quat, se3_inverse
from ..layout import atomic_write_text
from ..read.release import parse_stamp_ns

log = logging.getLogger(__name__)


#: what a report says of a trajectory whose stamps are frame numbers (``Trajectory.stamped``)
NUMBERED_NOTE = (
    "KITTI poses without --times: numbered, not stamped; the dead-reckoning horizons (seconds) "
    "need the sequence's times.txt"
)


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """``t_ns`` ``(N,)`` int64 and ``T`` = ``T_world_body`` ``(N, 4, 4)``.

    ``T`` has rotations projected onto SO(3) (evo's metrics assume that); ``T_raw``, when set,
    keeps the matrices exactly as read (a KITTI file's 7-digit rotations are not orthonormal): the
    KITTI-protocol metrics use those, as the devkit does. ``warnings`` says what reading changed.
    ``kind``: the format read (``tum``, ``kitti``, ``relative``, ``sequence``; empty when built in
    code); ``stamped``: ``False`` when ``t_ns`` are frame numbers (a KITTI file without times).
    """

    t_ns: np.ndarray
    T: np.ndarray
    name: str = ""
    T_raw: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    kind: str = ""
    stamped: bool = True

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def positions(self) -> np.ndarray:
        return self.T[:, :3, 3]

    @property
    def T_as_read(self) -> np.ndarray:
        """The matrices as read (``T`` where nothing was projected)."""
        return self.T if self.T_raw is None else self.T_raw

    def path_lengths(self) -> np.ndarray:
        """Cumulative path length ``(N,)`` in metres."""
        d = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(d)])

    def subset(self, idx: np.ndarray) -> Trajectory:
        raw = None if self.T_raw is None else self.T_raw[idx]
        return replace(self, t_ns=self.t_ns[idx], T=self.T[idx], T_raw=raw)

    def with_stamps(self, t_ns: np.ndarray) -> Trajectory:
        """The same poses at other stamps (``(N,)`` int64), e.g. a KITTI file paired by index."""
        t = np.asarray(t_ns, dtype=np.int64)
        if t.shape != self.t_ns.shape:
            raise ValueError(f"{t.size} stamps for {len(self)} poses")
        return replace(self, t_ns=t, stamped=True)

    def transformed(self, S: np.ndarray, scale: float = 1.0) -> Trajectory:
        """``S @ T`` with positions scaled by ``scale`` first (a new trajectory)."""

        def apply(T: np.ndarray) -> np.ndarray:
            T = T.copy()
            T[:, :3, 3] *= scale
            return S @ T

        raw = None if self.T_raw is None else apply(self.T_raw)
        return replace(self, T=apply(self.T), T_raw=raw)

    def with_frames(self, C_world: np.ndarray, C_body: np.ndarray) -> Trajectory:
        """``C_world @ T @ inv(C_body)``: the same motion in other world and body axes."""
        Cb_inv = np.linalg.inv(C_body)
        raw = None if self.T_raw is None else C_world @ self.T_raw @ Cb_inv
        return replace(self, T=C_world @ self.T @ Cb_inv, T_raw=raw)

    def write_tum(self, path: str | Path) -> None:
        q = rotmat_to_quat(self.T[:, :3, :3])
        lines = ["# timestamp x y z qx qy qz qw\n"]
        for t, p, qq in zip(self.t_ns, self.positions, q, strict=True):
            sec, ns = divmod(int(t), 1_000_000_000)
            lines.append(f"{sec}.{ns:09d} " + " ".join(f"{v:.9f}" for v in (*p, *qq)) + "\n")
        atomic_write_text(Path(path), "".join(lines))


def project_so3(R: np.ndarray) -> np.ndarray:
    """The nearest rotations ``(..., 3, 3)`` (Frobenius norm, via SVD) of matrices ``(..., 3, 3)``."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


#: The longest line a pose file may have: a KITTI line of 12 numbers at full precision is ~300.
MAX_LINE_CHARS = 4096


def _lines(path: Path) -> Iterator[str]:
    """The lines of the regular file ``path`` (a FIFO or device is refused, not waited on), each
    at most ``MAX_LINE_CHARS`` long: a SourceError names the first longer one."""
    from ..inputs import require_regular

    require_regular(path)
    with path.open(encoding="utf-8", newline=None) as f:
        for n, line in enumerate(iter(lambda: f.readline(MAX_LINE_CHARS + 2), ""), 1):
            if len(line.rstrip("\r\n")) > MAX_LINE_CHARS:
                raise SourceError(
                    f"line {n} is longer than {MAX_LINE_CHARS} characters: not a pose file",
                    path=path,
                    hint="give a TUM, KITTI or relative-3-DoF text file (one pose per line)",
                )
            yield line


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    """``(line number, fields)`` of every non-empty, non-comment line."""
    try:
        text = list(_lines(path))
    except UnicodeDecodeError as err:
        raise SourceError(
            "not a text file", path=path, hint="give a TUM, KITTI or relative-3-DoF text file"
        ) from err
    except FileNotFoundError as err:
        raise SourceError(
            "no such trajectory file",
            path=path,
            hint="the arguments go GT PRED [GT PRED ...]: a sequence name is a ground truth "
            "(with --root ROOT), a prediction is a file",
        ) from err
    except OSError as err:
        raise SourceError(f"cannot read trajectory: {err.strerror}", path=path) from err
    out = []
    for n, ln in enumerate(text, 1):
        if ln.strip() and not ln.lstrip().startswith("#"):
            out.append((n, ln.replace(",", " ").split()))
    return out


_INT_RE = re.compile(r"^\d+$")


def _numbers(rows: list[tuple[int, list[str]]], first: int, path: Path) -> np.ndarray:
    """The fields from column ``first`` on of every row as floats ``(N, C)``; a ``SourceError``
    naming the line of the first field that is no number."""
    out = np.empty((len(rows), len(rows[0][1]) - first))
    for k, (ln, r) in enumerate(rows):
        try:
            out[k] = [float(x) for x in r[first:]]
        except ValueError:
            bad = next(x for x in r[first:] if not _is_float(x))
            raise SourceError(f"line {ln}: {bad!r} is not a number", path=path) from None
    huge = np.isfinite(out) & (np.abs(out) > MAX_POSE_VALUE)
    if np.any(huge):
        k = int(np.nonzero(huge.any(1))[0][0])
        raise SourceError(
            f"line {rows[k][0]}: {out[k][huge[k]][0]:g} is beyond {MAX_POSE_VALUE:g} in magnitude "
            "(no pose file holds such numbers; the alignment's arithmetic would lose them)",
            path=path,
        )
    return out


def _is_float(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


_MAX_S = np.iinfo(np.int64).max // 1_000_000_000  # seconds beyond this do not fit int64 ns


def parse_stamps(
    fields: list[str], path: Path, lines: list[int] | None = None
) -> tuple[np.ndarray, str]:
    """Stamps of a trajectory file -> ``(t_ns int64, unit)``. Decimal seconds are read exactly.
    Integers are seconds while they can be (up to ~9.2e9 s, the year 2262); larger ones are
    nanoseconds, except 15- and 16-digit epoch stamps, which are microseconds (or milliseconds)
    and refused with a hint: as nanoseconds they would fall in 1970. ``lines``: the file's line
    number of each field, named by the errors."""

    def at(k: int) -> str:
        return f"line {lines[k]}: " if lines is not None else ""

    for k, f in enumerate(fields):  # a field that is no finite number, before any unit guess
        if not _INT_RE.match(f) and not (_is_float(f) and np.isfinite(float(f))):
            raise SourceError(
                f"{at(k)}{f!r} is not a timestamp",
                path=path,
                hint="stamps are seconds (1700000000.123) or integer nanoseconds",
            )
    ints = bool(fields) and all(_INT_RE.match(f) for f in fields)
    biggest = max((int(f) for f in fields), default=0) if ints else 0
    if ints and biggest > _MAX_S:
        if biggest > np.iinfo(np.int64).max:
            k = next(i for i, f in enumerate(fields) if int(f) > np.iinfo(np.int64).max)
            raise SourceError(f"{at(k)}integer stamps too large for nanoseconds", path=path)
        if 10**14 <= biggest < 10**17 and min(int(f) for f in fields) >= 10**14:
            unit = "microseconds" if biggest >= 10**15 else "tenths of microseconds or so"
            raise SourceError(
                f"integer stamps of {len(str(biggest))} digits ({biggest}) look like epoch "
                f"{unit}: neither seconds nor nanoseconds",
                path=path,
                hint="write the stamps in seconds (1547209615.123456) or integer nanoseconds",
            )
        return np.array([int(f) for f in fields], dtype=np.int64), "ns"
    vals = []
    for k, f in enumerate(fields):
        try:
            vals.append(parse_stamp_ns(f))
        except (ValueError, OverflowError) as err:
            raise SourceError(
                f"{at(k)}not a timestamp: {err}",
                path=path,
                hint="stamps are seconds (1700000000.123) or integer nanoseconds",
            ) from err
    if any(abs(v) > np.iinfo(np.int64).max for v in vals):
        k = next(i for i, v in enumerate(vals) if abs(v) > np.iinfo(np.int64).max)
        raise SourceError(
            f"{at(k)}stamp {fields[k]} is too large for seconds (past the year 2262)",
            path=path,
            hint="stamps are seconds or integer nanoseconds",
        )
    return np.array(vals, dtype=np.int64), "s"


def read_trajectory(
    spec: str | Path, times: str | Path | None = None, start: np.ndarray | None = None
) -> Trajectory:
    """Read a TUM, KITTI or relative file, or ``ROOT::SEQUENCE`` (format told by the columns).

    Repeated stamps keep their first pose (as evo does) and are reported in ``warnings`` (and
    logged) with their line numbers; poses out of time order are sorted. KITTI rotations are
    projected onto SO(3) for ``T`` and kept as read in ``T_raw``.
    """
    s = str(spec)
    if "::" in s and not Path(s).exists():
        from ..layout.root import Root

        root, name = s.split("::", 1)
        return sequence_trajectory(Root(root)[name])
    path = Path(s)
    rows = _rows(path)
    if not rows:
        raise SourceError("trajectory file holds no poses", path=path)
    n = {len(r) for _, r in rows}
    if len(n) > 1:
        lens = [len(r) for _, r in rows]
        # the odd line is one off the most common count (a format's own count on a tie), not off
        # the first line's: a broken first line must not make its good neighbour "the odd one"
        expect = max(n, key=lambda c: (lens.count(c), c in (5, 8, 12), -lens.index(c)))
        bad = next(ln for ln, r in rows if len(r) != expect)
        raise SourceError(
            f"lines have different numbers of columns {sorted(n)} (first odd one: line {bad})",
            path=path,
        )
    cols = len(rows[0][1])
    lines = np.array([ln for ln, _ in rows])
    try:
        if cols == 8:
            t, _ = parse_stamps([r[0] for _, r in rows], path, lines.tolist())
            v = _numbers(rows, 1, path)
            if not np.all(np.isfinite(v)):
                raise SourceError(
                    f"non-finite values on line {lines[~np.isfinite(v).all(1)][0]}", path=path
                )
            q = v[:, 3:]
            bad_q = np.abs(np.linalg.norm(q, axis=1) - 1) > 1e-3
            if np.any(bad_q):
                raise SourceError(
                    f"quaternions are not unit length (line {lines[bad_q][0]})",
                    path=path,
                    hint="is this a TUM file (timestamp x y z qx qy qz qw)?",
                )
            tum = Trajectory(t, make_T(v[:, :3], q), path.stem, kind="tum")
            return _sorted(tum, path, lines)
        if cols == 12:
            m = _numbers(rows, 0, path).reshape(-1, 3, 4)
            if not np.all(np.isfinite(m)):
                bad_line = lines[~np.isfinite(m).reshape(len(m), -1).all(1)][0]
                raise SourceError(f"non-finite values on line {bad_line}", path=path)
            T = np.tile(np.eye(4), (len(m), 1, 1))
            T[:, :3, :] = m
            notes: tuple[str, ...] = ()
            if times is not None:
                trows = _rows(Path(times))
                t, _ = parse_stamps([r[0] for _, r in trows], Path(times), [ln for ln, _ in trows])
                if len(t) < len(T):
                    raise SourceError(
                        f"{len(t)} stamps for {len(T)} poses of {path}",
                        path=times,
                        hint="give the times.txt of the same sequence",
                    )
                if len(t) > len(T):  # a prediction of the first frames only
                    notes = (
                        f"{len(T)} poses for the {len(t)} stamps of {Path(times).name}: taken as "
                        f"frames 0..{len(T) - 1}",
                    )
                    t = t[: len(T)]
                stamped = True
            else:
                t = np.arange(len(T), dtype=np.int64)  # frame numbers (NUMBERED_NOTE)
                stamped = False
            P = T.copy()
            P[:, :3, :3] = project_so3(T[:, :3, :3])
            kitti = Trajectory(t, P, path.stem, T, notes, kind="kitti", stamped=stamped)
            return _sorted(kitti, path, lines)
        if cols == 5:
            ti, _ = parse_stamps([r[0] for _, r in rows], path, lines.tolist())
            tj, _ = parse_stamps([r[1] for _, r in rows], path, lines.tolist())
            v = _numbers(rows, 2, path)
            if not np.all(np.isfinite(v)):
                raise SourceError(
                    f"non-finite values on line {lines[~np.isfinite(v).all(1)][0]}", path=path
                )
            return chain_relative(ti, tj, v, start, path.stem, path)
    except ValueError as err:
        raise SourceError(f"not numeric: {err}", path=path) from err
    raise SourceError(f"{cols} columns: not TUM (8), KITTI (12) or relative 3-DoF (5)", path=path)


def sequence_trajectory(seq: Any) -> Trajectory:
    """The frames with a pose of a converted ``Sequence``, in its ego frame (a SourceError naming
    the first frame whose pose is not finite or beyond ``MAX_POSE_VALUE``: never aligned)."""
    ok = np.asarray(seq.has_pose, bool)
    T = seq.T_map_ego[ok]
    bad = ~(np.isfinite(T) & (np.abs(T) <= MAX_POSE_VALUE)).all((1, 2))
    if np.any(bad):
        k = int(np.nonzero(ok)[0][np.argmax(bad)])
        raise SourceError(
            f"frame {k}'s pose is not finite or beyond {MAX_POSE_VALUE:g} m",
            path=seq.dir / "frames.parquet",
            hint=f"run zjhvo validate {seq.dir.parent}",
        )
    return Trajectory(np.asarray(seq.t_ns)[ok], T, seq.dir.name, kind="sequence")


def _sorted(tr: Trajectory, path: Path, lines: np.ndarray) -> Trajectory:
    """Poses in time order; of repeated stamps the first (in file order) is kept, with a warning."""
    notes = list(tr.warnings)
    if len(tr) > 1 and np.any(np.diff(tr.t_ns) <= 0):
        order = np.argsort(tr.t_ns, kind="stable")
        if np.any(np.diff(tr.t_ns) < 0):
            notes.append("poses were not in time order: sorted by stamp")
        ts = tr.t_ns[order]
        dup = np.concatenate([[False], ts[1:] == ts[:-1]])
        if dup.any():
            where = np.sort(lines[order][dup])
            shown = ", ".join(str(x) for x in where[:20]) + (" ..." if where.size > 20 else "")
            notes.append(
                f"{where.size} repeated timestamps (lines {shown}): kept the first pose of each, as evo does"
            )
        tr = tr.subset(order[~dup])
    for w in notes[len(tr.warnings) :]:
        log.warning("%s: %s", path, w)
    return replace(tr, warnings=tuple(notes))


def chain_relative(
    ti: np.ndarray,
    tj: np.ndarray,
    pose3: np.ndarray,
    start: np.ndarray | None = None,
    name: str = "",
    path: Path | None = None,
) -> Trajectory:
    """Absolute poses from consecutive relative motions (``t_j`` of row k is ``t_i`` of row k+1)."""
    if len(ti) > 1 and not np.array_equal(ti[1:], tj[:-1]):
        raise SourceError(
            "relative motions are not consecutive (t_j of a row must be t_i of the next)",
            path=path,
            hint="write one row per consecutive frame pair (FrameDataset mode='consecutive')",
        )
    T_rel = planar_T(pose3[:, 0], pose3[:, 1], pose3[:, 2])
    step = se3_inverse(T_rel)  # T_j = T_i @ inv(T_rel)
    T = np.empty((len(ti) + 1, 4, 4))
    T[0] = np.eye(4) if start is None else start
    for k in range(len(ti)):
        T[k + 1] = T[k] @ step[k]
    return Trajectory(np.concatenate([ti[:1], tj]), T, name, kind="relative")


def match_indices(
    ref: Trajectory, est: Trajectory, max_dt_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(ref index, est index)`` of the estimated poses matched to the reference pose nearest in
    time (within ``max_dt_ns``), at most one estimate per reference pose, in time order."""
    if len(ref) == 0 or len(est) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    k = (
        np.clip(np.searchsorted(ref.t_ns, est.t_ns), 1, len(ref) - 1)
        if len(ref) > 1
        else np.zeros(len(est), int)
    )
    if len(ref) > 1:
        left = k - 1
        k = np.where(np.abs(ref.t_ns[left] - est.t_ns) <= np.abs(ref.t_ns[k] - est.t_ns), left, k)
    dt = np.abs(ref.t_ns[k] - est.t_ns)
    ok = dt <= max_dt_ns
    _, first = np.unique(k[ok], return_index=True)  # one estimate per reference pose
    idx = np.nonzero(ok)[0][first]
    return k[idx], idx


def _span(tr: Trajectory) -> str:
    if not tr.stamped:
        return f"frames 0..{len(tr) - 1}"
    return f"{tr.t_ns[0] / 1e9:.3f}..{tr.t_ns[-1] / 1e9:.3f} s"


def associate(
    ref: Trajectory,
    est: Trajectory,
    max_dt_ns: int = 10_000_000,
    min_matches: int = 10,
    min_share: float = 0.5,
) -> tuple[Trajectory, Trajectory]:
    """Match each estimated pose to the reference pose nearest in time (within ``max_dt_ns``).

    Raises ``ZjhvoError`` when either trajectory holds fewer than ``min_matches`` poses, or fewer
    than ``min_matches`` or ``min_share`` of the estimates match.
    """
    a, b = match_indices(ref, est, max_dt_ns)
    check_matches(ref, est, a.size, max_dt_ns, min_matches, min_share)
    return ref.subset(a), est.subset(b)


def check_matches(
    ref: Trajectory,
    est: Trajectory,
    matched: int,
    max_dt_ns: int,
    min_matches: int = 10,
    min_share: float = 0.5,
) -> None:
    """The errors of ``associate``, each stating the real problem."""
    for what, tr in (("ground truth", ref), ("prediction", est)):
        if len(tr) < min_matches:
            raise ZjhvoError(
                f"the {what} holds {len(tr)} pose{'s' * (len(tr) != 1)}: the metrics need at "
                f"least {min_matches}",
                hint=f"give a {what} of the whole sequence",
            )
    if matched < min_matches or matched < min_share * len(est):
        raise ZjhvoError(
            f"only {matched} of {len(est)} estimated poses match a ground-truth pose within "
            f"{max_dt_ns / 1e6:g} ms (prediction {_span(est)}, ground truth {_span(ref)})",
            hint="check that both use the same clock and unit (TUM stamps are seconds), or raise "
            "--max-dt-ms",
        )


def umeyama(
    src: np.ndarray, dst: np.ndarray, with_scale: bool, planar: bool = False
) -> tuple[np.ndarray, float]:
    """``(S (4, 4), s)`` minimising ``||dst - (s R src + t)||``; ``planar``: rotation about z only."""
    if planar:
        src2, dst2 = src[:, :2], dst[:, :2]
        R2, t2, s = _umeyama(src2, dst2, with_scale)
        S = np.eye(4)
        S[:2, :2] = R2
        S[:2, 3] = t2
        S[2, 3] = float(np.mean(dst[:, 2] - s * src[:, 2]))
        return S, s
    R, t, s = _umeyama(src, dst, with_scale)
    S = np.eye(4)
    S[:3, :3] = R
    S[:3, 3] = t
    return S, s


def _umeyama(
    x: np.ndarray, y: np.ndarray, with_scale: bool
) -> tuple[np.ndarray, np.ndarray, float]:
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    cov = yc.T @ xc / len(x)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(x.shape[1])
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[-1, -1] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (xc**2).sum(1).mean()) if with_scale else 1.0
    t = my - s * R @ mx
    return R, t, s


def align(
    ref: Trajectory, est: Trajectory, method: str = "se3"
) -> tuple[Trajectory, np.ndarray, float]:
    """Align associated ``est`` to ``ref``: ``se3``, ``sim3``, ``se2`` (planar) or ``none``."""
    if method == "none":
        return est, np.eye(4), 1.0
    if method not in ("se3", "sim3", "se2"):
        raise ZjhvoError(f"unknown alignment {method!r}", hint="use se3, sim3, se2 or none")
    S, s = umeyama(
        est.positions, ref.positions, with_scale=method == "sim3", planar=method == "se2"
    )
    return est.transformed(S, s), S, s
