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

import io
import logging
import re
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SourceError, ZjhvoError
from ..geometry import MAX_POSE_VALUE, make_T, rotmat_to_quat
from ..layout import atomic_write_text
from ..read.release import parse_stamp_ns
from ..textarrays import Block, Growing, Stamps, blocks, decimal_stamps, first_bad
from .options import ALIGNS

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
        """The poses at ``idx`` (``self`` itself when ``idx`` is every pose in order: the
        arrays are never written, so they are shared rather than copied)."""
        idx = np.asarray(idx)
        if idx.dtype != bool and idx.shape == (len(self),) and _is_every(idx):
            return self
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
            if scale == 1.0:  # the same numbers without the scaled copy
                return S @ T
            out = np.empty(np.broadcast_shapes(np.shape(S), T.shape))
            for a in range(0, len(T), _CHUNK):  # the scaled copy a chunk at a time
                c = T[a : a + _CHUNK].copy()
                c[:, :3, 3] *= scale
                out[a : a + _CHUNK] = S @ c
            return out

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


def _is_every(idx: np.ndarray) -> bool:
    """Whether the integer indices ``idx`` ``(N,)`` are ``0, 1, ..., N - 1``."""
    return idx.size == 0 or (
        int(idx[0]) == 0 and int(idx[-1]) == idx.size - 1 and bool(np.all(np.diff(idx) == 1))
    )


def project_so3(R: np.ndarray) -> np.ndarray:
    """The nearest rotations ``(..., 3, 3)`` (Frobenius norm, via SVD) of matrices ``(..., 3, 3)``."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


#: The longest line a pose file may have: a KITTI line of 12 numbers at full precision is ~300.
MAX_LINE_CHARS = 4096
#: The most bytes a trajectory file (or a ``--times`` file) may have: a TUM file of an hour at
#: 100 Hz is ~40 MB, KITTI's poses/NN.txt < 1 MB. A file of short rows reaches
#: ``MAX_TRAJECTORY_POSES`` first.
MAX_TRAJECTORY_BYTES = 512 << 20
#: The most poses (rows) a trajectory file may hold: ~2.8 hours at 100 Hz. Reading costs
#: ~0.3 KiB a pose at its peak (137 bytes a pose kept); ``eval`` of two such files, the
#: ground truth and the estimate, peaks at ~0.6 KiB (TUM) to ~0.9 KiB (relative) a pose, so
#: this bound keeps it under 1 GiB (``tests/test_untrusted_text.py``).
MAX_TRAJECTORY_POSES = 1_000_000
#: The most stamps a ``--times`` file may hold: only the first (one a pose) are kept, the
#: others read, checked and counted (a ``times.txt`` of a longer sequence than the poses).
MAX_TIMES_STAMPS = 20_000_000
_TEXT_HINT = "give a TUM, KITTI or relative-3-DoF text file"
_STAMP_HINT = "stamps are seconds (1700000000.123) or integer nanoseconds"
_INT_RE = re.compile(r"^\d+$")
_MAX_S = np.iinfo(np.int64).max // 1_000_000_000  # seconds beyond this do not fit int64 ns
_INT64_MAX = int(np.iinfo(np.int64).max)
_FORMAT_COLUMNS = {8: 1, 12: 0, 5: 2}  # TUM, KITTI, relative: columns -> stamp columns
_MAX_STAMP_TEXT = 40  # textarrays' longest stamp token: a longer one goes the slow path


def _too_long(path: Path, line: int, limit: int) -> SourceError:
    return SourceError(
        f"line {line} is longer than {limit} characters: not a pose file",
        path=path,
        hint="give a TUM, KITTI or relative-3-DoF text file (one pose per line)",
    )


def _is_float(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


class _StampColumn:
    """A column of stamps read as ``parse_stamps`` reads them, streaming: every token is kept
    both as an integer (while all are digits only: perhaps nanoseconds) and as seconds in ns;
    ``finish`` decides the unit as ``parse_stamps`` does, from all of them."""

    def __init__(self, path: Path, keep: int | None = None) -> None:
        self.path = path
        self.keep = keep  # store the first ``keep`` stamps only (the rest are checked, counted)
        self.count = 0
        self.ints = True  # every token so far is digits only
        self.int_value: Growing | None = Growing((), np.int64)
        self.ns = Growing((), np.int64)
        self.biggest = 0
        self.smallest: int | None = None
        self.int_overflow: int | None = None  # the line of the first integer past int64
        self.too_large: tuple[int, str] | None = None  # the first stamp past int64 as seconds

    def _not_ints(self) -> None:
        self.ints, self.int_value = False, None

    def _room(self, n: int) -> int:
        """How many of ``n`` further stamps are stored."""
        return n if self.keep is None else max(0, min(n, self.keep - len(self.ns)))

    def add(self, st: Stamps, tokens: Sequence[bytes] | np.ndarray, lines: Sequence[int]) -> None:
        """``decimal_stamps`` of ``tokens`` (on ``lines``), committed."""
        room = self._room(len(tokens))
        self.count += len(tokens)
        if self.ints and not st.is_int.all():
            self._not_ints()
        if self.int_value is not None and len(tokens):
            self.int_value.extend(st.int_value[:room])
            lo = int(st.int_value.min())
            self.biggest = max(self.biggest, int(st.int_value.max()))
            self.smallest = lo if self.smallest is None else min(self.smallest, lo)
        if self.too_large is None and not st.fits.all():
            k = int(np.argmin(st.fits))
            self.too_large = (lines[k], bytes(tokens[k]).decode())
        self.ns.extend(st.ns[:room])

    def add_text(self, f: str, line: int) -> None:
        """One token, read by ``parse_stamps``'s rules (the slow path)."""
        store = self._room(1) == 1
        self.count += 1
        if _INT_RE.match(f):
            v = int(f)
            if self.int_value is not None:
                if v > _INT64_MAX:
                    self.int_overflow = self.int_overflow or line
                if store:
                    self.int_value.append(v if v <= _INT64_MAX else 0)
                self.biggest = max(self.biggest, v)
                self.smallest = v if self.smallest is None else min(self.smallest, v)
            ns = v * 1_000_000_000
        else:
            if not (_is_float(f) and np.isfinite(float(f))):
                raise SourceError(
                    f"line {line}: {f!r} is not a timestamp", path=self.path, hint=_STAMP_HINT
                )
            self._not_ints()
            try:
                ns = parse_stamp_ns(f)
            except (ValueError, OverflowError) as err:
                raise SourceError(
                    f"line {line}: not a timestamp: {err}", path=self.path, hint=_STAMP_HINT
                ) from err
        if abs(ns) > _INT64_MAX:
            self.too_large = self.too_large or (line, f)
            ns = 0
        if store:
            self.ns.append(ns)

    def finish(self) -> tuple[np.ndarray, str]:
        """``(t_ns int64, unit)`` as ``parse_stamps`` gives them."""
        if self.int_value is not None and self.count and self.biggest > _MAX_S:
            if self.int_overflow is not None:
                raise SourceError(
                    f"line {self.int_overflow}: integer stamps too large for nanoseconds",
                    path=self.path,
                )
            big, small = self.biggest, self.smallest or 0
            if 10**14 <= big < 10**17 and small >= 10**14:
                unit = "microseconds" if big >= 10**15 else "tenths of microseconds or so"
                raise SourceError(
                    f"integer stamps of {len(str(big))} digits ({big}) look like epoch "
                    f"{unit}: neither seconds nor nanoseconds",
                    path=self.path,
                    hint="write the stamps in seconds (1547209615.123456) or integer nanoseconds",
                )
            return self.int_value.take(), "ns"
        if self.too_large is not None:
            line, f = self.too_large
            raise SourceError(
                f"line {line}: stamp {f} is too large for seconds (past the year 2262)",
                path=self.path,
                hint="stamps are seconds or integer nanoseconds",
            )
        return self.ns.take(), "s"


def parse_stamps(
    fields: list[str], path: Path, lines: list[int] | None = None
) -> tuple[np.ndarray, str]:
    """Stamps of a trajectory file -> ``(t_ns int64, unit)``. Decimal seconds are read exactly.
    Integers are seconds while they can be (up to ~9.2e9 s, the year 2262); larger ones are
    nanoseconds, except 15- and 16-digit epoch stamps, which are microseconds (or milliseconds)
    and refused with a hint: as nanoseconds they would fall in 1970. ``lines``: the file's line
    number of each field, named by the errors (default 1, 2, ...). The file readers stream the
    same rules (``_StampColumn``)."""
    col = _StampColumn(path)
    for k, f in enumerate(fields):
        col.add_text(f, lines[k] if lines is not None else k + 1)
    return col.finish()


class _TextColumns:
    """The data rows of a trajectory file, read streaming (``zjhvo.textarrays``): every line
    that is not blank or a ``#`` comment, commas read as spaces. The first data rows (the first
    block) tell the column count, the format's: a count of no format is refused there (a file
    of 1,333 columns costs one block), every other row must have it, and an odd row is named.
    ``first_only``: only the first field of each row (a ``--times`` file), any count; ``keep``:
    the stamps stored (the first ``keep``; the others are read, checked and counted).

    ``line_no`` ``(N,)``: the line of each row; ``stamps(c)``: stamp column ``c`` as
    ``parse_stamps`` reads it; ``numbers()`` ``(N, C)``: the other columns as float64.

    A block of plain text is parsed by ``np.loadtxt`` (C; numbers as ``float()`` rounds them),
    its stamps as text by ``textarrays.decimal_stamps``; a block it refuses (a word, a count of
    fields off the format's, ``1_0``, text that is not ASCII) is read again row by row by the
    rules of the line-by-line reader this replaced (``_slow``), which name the first problem."""

    def __init__(
        self, path: Path, first_only: bool = False, max_rows: int = 0, keep: int | None = None
    ) -> None:
        self.path = path
        self.first_only = first_only
        self.max_rows = max_rows or (MAX_TIMES_STAMPS if first_only else MAX_TRAJECTORY_POSES)
        self.cols: int | None = None
        self.n_stamps = 1 if first_only else 0
        self.rows = 0  # data rows read
        self.line_no = Growing((), np.int64)
        self.values: Growing | None = None
        self.stamp_cols = [_StampColumn(path, keep)] if first_only else []
        self._dtype: np.dtype | None = None
        self._read()

    # ------------------------------------------------------------------- reading
    def _read(self) -> None:
        from ..inputs import open_regular

        path = self.path
        try:
            f = open_regular(path, MAX_TRAJECTORY_BYTES)
        except FileNotFoundError as err:
            raise SourceError(
                "no such trajectory file",
                path=path,
                hint="the arguments go GT PRED [GT PRED ...]: a sequence name is a ground truth "
                "(with --root ROOT), a prediction is a file",
            ) from err
        except OSError as err:
            raise SourceError(f"cannot read trajectory: {err.strerror}", path=path) from err
        with f:
            try:
                for b in blocks(
                    f,
                    path,
                    MAX_TRAJECTORY_BYTES,
                    "pose file",
                    max_line=MAX_LINE_CHARS,
                    universal=True,
                    too_long=_too_long,
                ):
                    self._block(b)
            except OSError as err:
                raise SourceError(f"cannot read trajectory: {err.strerror}", path=path) from err

    def _block(self, b: Block) -> None:
        if not b.plain:
            self._slow_block(b)
            return
        nums: Sequence[int] = b.numbers()
        lines = b.lines
        text = b"\n".join(lines)
        if b"#" in text:  # comment lines among them: left out
            keep = [(n, ln) for n, ln in zip(nums, lines, strict=True) if ln.lstrip()[:1] != b"#"]
            nums, lines = [n for n, _ in keep], [ln for _, ln in keep]
            text = b"\n".join(lines)
        if b"," in text:
            text = text.replace(b",", b" ")
        if self.cols is None and not self.first_only:  # the first data rows tell the format
            data = [(n, ln) for n, ln in zip(nums, lines, strict=True) if ln.strip()]
            if not data:
                return
            counts = [len(ln.replace(b",", b" ").split()) for _, ln in data]
            self._check_counts([n for n, _ in data], counts)
        got = self._parse(text)
        if got is None:
            self._slow_block(b)
            return
        if len(got) != len(nums):  # blank lines among them (np.loadtxt skips them)
            nums = [n for n, ln in zip(nums, lines, strict=True) if ln.strip()]
            if len(got) != len(nums):  # a line of commas alone: no fields (the slow path)
                self._slow_block(b)
                return
        if not len(got):
            return
        self._check_rows(nums)
        tokens = [got] if self.first_only else [got[f"t{c}"] for c in range(self.n_stamps)]
        stamps = []
        for tok in tokens:
            st = decimal_stamps(tok)
            if st is None:
                self._slow_block(b)
                return
            stamps.append(st)
        for col, st, tok in zip(self.stamp_cols, stamps, tokens, strict=True):
            col.add(st, tok, nums)
        if self.values is not None:
            self.values.extend(got["v"])
        self._commit(nums)

    def _parse(self, text: bytes) -> np.ndarray | None:
        """``text`` (plain ASCII, no comments) as the format's rows: stamps as text (``S41``:
        a longer one is truncated to 41 and so refused by ``decimal_stamps``), numbers as
        float64; ``None`` when ``np.loadtxt`` refuses it (the slow path words why)."""
        if b"_" in text:  # float() reads 1_0 as 10, np.loadtxt refuses it: the slow path
            return None
        if self._dtype is None:
            stamp = f"S{_MAX_STAMP_TEXT + 1}"
            if self.first_only:
                self._dtype = np.dtype(stamp)
            else:
                cols = self.cols or 0
                fields = [(f"t{c}", stamp) for c in range(self.n_stamps)]
                self._dtype = np.dtype([*fields, ("v", np.float64, (cols - self.n_stamps,))])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data"
                return np.loadtxt(
                    io.StringIO(text.decode("ascii")),
                    dtype=self._dtype,
                    comments=None,
                    usecols=0 if self.first_only else None,
                    ndmin=1,
                )
        except ValueError:
            return None

    def _slow_block(self, b: Block) -> None:
        """The block read row by row by the line-by-line reader's rules (the first problem
        named with its line)."""
        rows, nums = [], []
        for n, ln in zip(b.numbers(), b.lines, strict=True):
            try:
                s = ln.decode("utf-8").strip()
            except UnicodeDecodeError:
                raise SourceError(
                    f"line {n} is not UTF-8: not a text file", path=self.path, hint=_TEXT_HINT
                ) from None
            if s and not s.startswith("#"):
                nums.append(n)
                rows.append(s.replace(",", " ").split())
        if not rows:
            return
        if not self.first_only:
            self._check_counts(nums, [len(r) for r in rows])
        self._check_rows(nums)
        k = self.n_stamps
        for n, r in zip(nums, rows, strict=True):
            if len(r) < k:  # a --times line of commas alone
                raise SourceError(f"line {n}: no stamp", path=self.path, hint=_STAMP_HINT)
            for c in range(k):
                self.stamp_cols[c].add_text(r[c], n)
            if self.values is not None:
                try:
                    self.values.append([float(x) for x in r[k:]])
                except ValueError:
                    bad = next(x for x in r[k:] if not _is_float(x))
                    raise SourceError(
                        f"line {n}: {bad!r} is not a number", path=self.path
                    ) from None
        self._commit(nums)

    def _commit(self, nums: Sequence[int]) -> None:
        self.rows += len(nums)
        if not self.first_only:  # a --times file's lines are never named
            self.line_no.extend(np.asarray(nums, np.int64))

    def _check_rows(self, nums: Sequence[int]) -> None:
        if self.rows + len(nums) > self.max_rows:
            what = "stamps" if self.first_only else "poses"
            raise SourceError(
                f"more than {self.max_rows} {what} (line {nums[self.max_rows - self.rows]})",
                path=self.path,
                hint="split the trajectory, or subsample it",
            )

    def _check_counts(self, nums: Sequence[int], counts: list[int]) -> None:
        """The field counts ``counts`` of the rows on lines ``nums``: the first rows tell the
        format, every later row must have its count."""
        if self.cols is None:  # the first rows: they tell the format
            if counts.count(counts[0]) != len(counts):
                n = set(counts)
                # the odd line is one off the most common count (a format's own count on a
                # tie), not off the first line's: a broken first line must not make its good
                # neighbour "the odd one"
                expect = max(n, key=lambda c: (counts.count(c), c in (5, 8, 12), -counts.index(c)))
                bad = next(ln for ln, c in zip(nums, counts, strict=True) if c != expect)
                raise SourceError(
                    f"lines have different numbers of columns {sorted(n)} (first odd one: "
                    f"line {bad})",
                    path=self.path,
                )
            self.cols = counts[0]
            if self.cols not in _FORMAT_COLUMNS:
                raise SourceError(
                    f"{self.cols} columns: not TUM (8), KITTI (12) or relative 3-DoF (5)",
                    path=self.path,
                )
            self.n_stamps = _FORMAT_COLUMNS[self.cols]
            self.values = Growing((self.cols - self.n_stamps,), np.float64)
            self.stamp_cols = [_StampColumn(self.path) for _ in range(self.n_stamps)]
        elif counts.count(self.cols) != len(counts):
            k = next(i for i, c in enumerate(counts) if c != self.cols)
            raise SourceError(
                f"lines have different numbers of columns {sorted({self.cols, counts[k]})} "
                f"(first odd one: line {nums[k]})",
                path=self.path,
            )

    # ------------------------------------------------------------------- results
    def stamps(self, c: int = 0) -> np.ndarray:
        return self.stamp_cols[c].finish()[0]

    def numbers(self) -> np.ndarray:
        """The value columns ``(N, C)``; a number beyond ``MAX_POSE_VALUE`` is named."""
        out = self.values.take() if self.values is not None else np.zeros((0, 0))
        with np.errstate(invalid="ignore"):
            huge = np.isfinite(out) & (np.abs(out) > MAX_POSE_VALUE)
        k = first_bad(huge)
        if k is not None:
            raise SourceError(
                f"line {self.line_no.view()[k]}: {out[k][huge[k]][0]:g} is beyond "
                f"{MAX_POSE_VALUE:g} in magnitude (no pose file holds such numbers; the "
                "alignment's arithmetic would lose them)",
                path=self.path,
            )
        return out


#: Poses built at a time from the numbers read (their temporaries: ~0.2 KiB a pose).
_CHUNK = 1 << 16


def _chunked(make: Callable[[int, int], np.ndarray], n: int) -> np.ndarray:
    """``make(a, b)`` (poses ``a..b`` as ``(b - a, 4, 4)``) for every chunk, in one array."""
    T = np.empty((n, 4, 4))
    for a in range(0, n, _CHUNK):
        T[a : a + _CHUNK] = make(a, min(a + _CHUNK, n))
    return T


def _finite(v: np.ndarray, lines: np.ndarray, path: Path) -> None:
    k = first_bad(~np.isfinite(v))
    if k is not None:
        raise SourceError(f"non-finite values on line {lines[k]}", path=path)


def read_trajectory(
    spec: str | Path, times: str | Path | None = None, start: np.ndarray | None = None
) -> Trajectory:
    """Read a TUM, KITTI or relative file, or ``ROOT::SEQUENCE`` (format told by the columns).

    Repeated stamps keep their first pose (as evo does) and are reported in ``warnings`` (and
    logged) with their line numbers; poses out of time order are sorted. KITTI rotations are
    projected onto SO(3) for ``T`` and kept as read in ``T_raw``. Files are read streaming
    (``zjhvo.textarrays``): at most ``MAX_TRAJECTORY_BYTES`` and ``MAX_TRAJECTORY_POSES``.
    """
    s = str(spec)
    if "::" in s and not Path(s).exists():
        from ..layout.root import Root

        root, name = s.split("::", 1)
        return sequence_trajectory(Root(root)[name])
    path = Path(s)
    rows = _TextColumns(path)
    if rows.cols is None:
        raise SourceError("trajectory file holds no poses", path=path)
    cols = rows.cols
    try:
        if cols == 8:
            t = rows.stamps()
            v = rows.numbers()
            lines = rows.line_no.take()
            _finite(v, lines, path)
            q = v[:, 3:]
            bad_q = np.abs(np.linalg.norm(q, axis=1) - 1) > 1e-3
            if np.any(bad_q):
                raise SourceError(
                    f"quaternions are not unit length (line {lines[bad_q][0]})",
                    path=path,
                    hint="is this a TUM file (timestamp x y z qx qy qz qw)?",
                )
            T = _chunked(lambda a, b: make_T(v[a:b, :3], q[a:b]), len(v))
            del v, q
            return _sorted(Trajectory(t, T, path.stem, kind="tum"), path, lines)
        if cols == 12:
            m = rows.numbers().reshape(-1, 3, 4)
            lines = rows.line_no.take()
            _finite(m.reshape(len(m), -1), lines, path)
            T = np.zeros((len(m), 4, 4))
            T[:, :3, :] = m
            T[:, 3, 3] = 1.0
            del m
            notes: tuple[str, ...] = ()
            if times is not None:  # its first len(T) stamps are kept, the others checked
                stamp_list = _TextColumns(Path(times), first_only=True, keep=len(T))
                t, n_stamps = stamp_list.stamps(), stamp_list.rows
                if n_stamps < len(T):
                    raise SourceError(
                        f"{n_stamps} stamps for {len(T)} poses of {path}",
                        path=times,
                        hint="give the times.txt of the same sequence",
                    )
                if n_stamps > len(T):  # a prediction of the first frames only
                    notes = (
                        f"{len(T)} poses for the {n_stamps} stamps of {Path(times).name}: taken "
                        f"as frames 0..{len(T) - 1}",
                    )
                stamped = True
            else:
                t = np.arange(len(T), dtype=np.int64)  # frame numbers (NUMBERED_NOTE)
                stamped = False
            P = T.copy()
            for a in range(0, len(T), _CHUNK):  # the SVDs' temporaries a chunk at a time
                P[a : a + _CHUNK, :3, :3] = project_so3(T[a : a + _CHUNK, :3, :3])
            kitti = Trajectory(t, P, path.stem, T, notes, kind="kitti", stamped=stamped)
            return _sorted(kitti, path, lines)
        ti, tj = rows.stamps(0), rows.stamps(1)
        v = rows.numbers()
        lines = rows.line_no.take()
        _finite(v, lines, path)
        return chain_relative(ti, tj, v, start, path.stem, path)
    except ValueError as err:
        raise SourceError(f"not numeric: {err}", path=path) from err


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


def chain_planar(pose3: np.ndarray) -> np.ndarray:
    """The poses ``(N + 1, 4, 4)`` from the identity through the relative motions ``pose3``
    ``(N, 3)`` = ``(tx, ty, yaw)`` (``T_rel`` maps ego i into ego i+1): ``T_{k+1} = T_k @
    inv(T_rel_k)``, vectorised. A planar pose is a unit complex number (its rotation) and a
    complex one (its position), so the chain is a running product (``np.cumprod``: the
    rotations, as the loop of matrix products multiplies them, with the same rounding) and a
    running sum (``np.cumsum``: each step's translation ``-Rz(-yaw_k) t_k`` turned by the
    rotation before it, summed in the loop's order). It agrees with that loop to ~1e-14 of
    the path's extent (``tests/test_untrusted_text.py``)."""
    tx, ty, yaw = (np.asarray(pose3[:, c], np.float64) for c in range(3))
    c, s = np.cos(yaw), np.sin(yaw)
    step = -(c * tx + s * ty) + 1j * (s * tx - c * ty)  # inv(T_rel)'s translation
    turn = np.concatenate([[1.0 + 0.0j], np.cumprod(c - 1j * s)])  # Rz of the heading
    at = np.concatenate([[0.0j], np.cumsum(turn[:-1] * step)])
    T = np.zeros((len(turn), 4, 4))
    T[:, 0, 0], T[:, 0, 1] = turn.real, -turn.imag
    T[:, 1, 0], T[:, 1, 1] = turn.imag, turn.real
    T[:, 0, 3], T[:, 1, 3] = at.real, at.imag
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    return T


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
    T = chain_planar(pose3)
    if start is not None:
        T = np.asarray(start, np.float64) @ T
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
    src: np.ndarray, dst: np.ndarray, with_scale: bool, planar: bool = False, lift: bool = True
) -> tuple[np.ndarray, float]:
    """``(S (4, 4), s)`` minimising ``||dst - (s R src + t)||``; ``planar``: rotation about z
    only, fitted on x and y; then ``lift`` shifts z by the mean difference (the 4-DoF solution:
    about z the rotation leaves z alone, so z's least-squares shift is its mean), else z is not
    moved (SE(2))."""
    if planar:
        src2, dst2 = src[:, :2], dst[:, :2]
        R2, t2, s = _umeyama(src2, dst2, with_scale)
        S = np.eye(4)
        S[:2, :2] = R2
        S[:2, 3] = t2
        if lift:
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


def _fit(ref_p: np.ndarray, est_p: np.ndarray, method: str) -> tuple[np.ndarray, float]:
    """``(S, s)`` of ``method`` (not ``none``) aligning positions ``est_p`` onto ``ref_p``."""
    if method not in ALIGNS or method == "none":
        raise ZjhvoError(f"unknown alignment {method!r}", hint=f"use one of {', '.join(ALIGNS)}")
    return umeyama(
        est_p,
        ref_p,
        with_scale=method == "sim3",
        planar=method in ("se2", "4dof"),
        lift=method == "4dof",
    )


def align(
    ref: Trajectory, est: Trajectory, method: str = "se3"
) -> tuple[Trajectory, np.ndarray, float]:
    """Align associated ``est`` to ``ref`` by positions (z is the gravity axis where it
    matters): ``se3``; ``sim3``; ``4dof`` (a rotation about z and a shift in x, y and z: the
    gravity axis is known, as for a ground robot or VIO); ``se2`` (a rotation about z and a shift
    in x and y: z is not moved; its ATE is measured in the plane); ``none``."""
    if method == "none":
        return est, np.eye(4), 1.0
    S, s = _fit(ref.positions, est.positions, method)
    return est.transformed(S, s), S, s


def position_errors(
    ref_p: np.ndarray, est_p: np.ndarray, method: str = "se3"
) -> tuple[np.ndarray, float]:
    """Per position ``(N,)`` the error of ``est_p`` ``(N, 3)`` aligned onto ``ref_p`` as
    ``align`` aligns it (``se2``: measured in the plane), and the scale; positions only, no
    pose is transformed."""
    if method == "none":
        return np.linalg.norm(ref_p - est_p, axis=1), 1.0
    S, s = _fit(ref_p, est_p, method)
    d = ref_p - (s * est_p @ S[:3, :3].T + S[:3, 3])
    return np.linalg.norm(d[:, :2] if method == "se2" else d, axis=1), s
