"""Text files of numbers read streaming into typed arrays.

Pose files, stamp lists, INS logs and ground-truth CSVs come from other labs and may be hundreds
of megabytes. Read into Python lists (a ``str`` per line, a ``list`` of ``str`` per row, a
``float`` per number) they cost 10-30 times their size; read here they cost the arrays they
fill plus one block:

- ``blocks`` reads a regular file ``BLOCK_BYTES`` at a time and cuts each block into its lines,
  each at most ``MAX_LINE_CHARS`` long (a longer one, or a block without a line end that is
  already longer, is refused naming its line: a 100 MB line costs one block), never more than
  the file's bound in all;
- a reader parses a block's lines with numpy (``np.loadtxt`` or ``floats``: ``np.fromstring``,
  both rounding as ``float()`` does; ``decimal_stamps``: stamps read exactly to the nanosecond,
  digit by digit on the tokens as a byte matrix) into ``Growing`` arrays (grown in place by
  ``realloc``: no second copy while they grow);
- a block that the vectorised parse does not take as it is (a word where a number should be, a
  wrong count of fields, NaN, a number out of range, text that is not plain ASCII) is read again
  line by line by the format's own rules (the reader's slow path), which name the line of the
  first problem, so the readers answer exactly what a line-by-line reader answered.

Below ``sources``, ``evaluation`` and ``poses``: imports only ``errors`` and ``inputs``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .errors import SourceError
from .inputs import UnreadableInput, open_regular

#: Bytes read (and parsed) at a time: the memory a reader needs beyond its arrays is a few times
#: this (the block, its lines, their tokens).
BLOCK_BYTES = 1 << 20
#: The longest line of a text file of numbers: a KITTI pose line of 12 numbers at full
#: precision is ~300 characters, an Oxford ins.csv row ~250 (``read.release.MAX_LINE_CHARS``).
MAX_LINE_CHARS = 4096
#: The most lines a pose, INS or ground-truth file of a source tree may have (``file_blocks``'s
#: ``max_lines``): 5.5 hours at 100 Hz. ``convert`` holds ~0.2 KiB a localisation sample at its
#: peak (the stream's typed columns, the cleaned copy, ``poses.parquet`` written from them),
#: so a file at this bound converts in under 1 GiB (``tests/test_untrusted_text.py``).
MAX_POSE_LINES = 2_000_000
#: A stamp token longer than this is read by the slow path (a stamp is ~20 characters).
_MAX_STAMP_CHARS = 40
INT64_MAX = (1 << 63) - 1
#: Whole seconds beyond this do not fit int64 nanoseconds.
MAX_SECONDS = INT64_MAX // 1_000_000_000
_NS_LEFT = INT64_MAX - MAX_SECONDS * 1_000_000_000  # the nanoseconds MAX_SECONDS may add
#: ASCII that ``str`` takes for whitespace and ``bytes`` does not (``str.split`` splits there),
#: and NUL (numpy's byte strings drop it at a token's end)
_NOT_PLAIN = (b"\x1c", b"\x1d", b"\x1e", b"\x1f", b"\x00")


def _plain(body: bytes) -> bool:
    """Whether ``bytes`` rules read ``body`` as ``str`` rules read its text: ASCII, none of
    ``_NOT_PLAIN`` (else the slow path reads it, UTF-8 checked)."""
    return body.isascii() and not any(c in body for c in _NOT_PLAIN)


@dataclass(frozen=True, slots=True)
class Block:
    """Lines ``first``, ``first + 1``, ... of a file (bytes, without their line ends; a CR
    before a LF stays unless the file was read with universal newlines); ``plain``: ``bytes``
    rules read the block as ``str`` rules read it (``_plain``: what the vectorised parse
    takes)."""

    first: int
    lines: list[bytes]
    plain: bool

    def numbers(self) -> range:
        return range(self.first, self.first + len(self.lines))


def too_long_error(what: str) -> Callable[[Path, int, int], SourceError]:
    """The error of a line over the limit, as ``read.release.text_lines`` words it."""

    def make(path: Path, line: int, limit: int) -> SourceError:
        return SourceError(
            f"line {line} is longer than {limit} characters (no {what} has such lines)",
            path=path,
            hint="the file is damaged or not the file its name says",
        )

    return make


def blocks(
    f: BinaryIO,
    path: Path,
    max_bytes: int,
    what: str = "file",
    *,
    max_line: int = MAX_LINE_CHARS,
    universal: bool = False,
    too_long: Callable[[Path, int, int], SourceError] | None = None,
) -> Iterator[Block]:
    """The lines of the open binary file ``f`` (of ``path``), a block at a time. A line over
    ``max_line`` characters (CR and LF not counted) is a ``SourceError`` naming it (``too_long``
    words it), as soon as the block holding it is read; more than ``max_bytes`` in all (a file
    that grew while read) is one too. ``universal``: CR, LF and CRLF all end lines (Python's
    text mode), else LF alone (CRs stay at the lines' ends, as ``readline`` in binary)."""
    too_long = too_long or too_long_error(what)
    carry = b""
    first = 1
    total = 0
    ahead = f.read(BLOCK_BYTES)  # one block read ahead: the last line joins the last block
    while True:
        chunk = ahead
        ahead = f.read(BLOCK_BYTES) if chunk else b""
        total += len(chunk)
        if total > max_bytes:
            raise SourceError(f"the {what} grew past {max_bytes} bytes", path=path)
        buf = carry + chunk if carry else chunk
        hold = b""
        if universal:
            if ahead and buf.endswith(b"\r"):  # perhaps the CR of a CRLF cut by the block
                buf, hold = buf[:-1], b"\r"
            if b"\r" in buf:
                buf = buf.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        if not ahead:  # the end: the last line has no line end after it, or is empty
            lines = buf.split(b"\n")
            if lines[-1] == b"":
                lines.pop()
            if lines:
                _check_lengths(lines, first, path, max_line, too_long)
                yield Block(first, lines, _plain(buf))
            return
        cut = buf.rfind(b"\n")
        if cut < 0:
            if len(buf.rstrip(b"\r")) > max_line:
                raise too_long(path, first, max_line)
            carry = buf + hold
            continue
        body, carry = buf[:cut], buf[cut + 1 :] + hold
        lines = body.split(b"\n")
        _check_lengths(lines, first, path, max_line, too_long)
        if len(carry.rstrip(b"\r")) > max_line:  # the next line is already too long
            raise too_long(path, first + len(lines), max_line)
        yield Block(first, lines, _plain(body))
        first += len(lines)


def _reason(err: OSError) -> str:
    """Why a file cannot be read, in words (as ``read.release`` says it)."""
    if isinstance(err, UnreadableInput):
        return str(err)
    if isinstance(err, IsADirectoryError):
        return "a folder, not a regular file"
    return err.strerror or str(err)


def file_blocks(
    path: Path,
    max_bytes: int,
    what: str = "file",
    max_line: int = MAX_LINE_CHARS,
    max_lines: int | None = None,
) -> Iterator[Block]:
    """``blocks`` of the regular file ``path`` of at most ``max_bytes``, with the errors of
    ``read.release.text_lines`` (a FIFO, folder or device is refused before anything is read:
    "cannot read the pose file: a FIFO (named pipe), not a regular file"). ``max_lines``: a
    file of more lines is refused as soon as a block read shows it (``lines_error``)."""
    try:
        f = open_regular(path, max_bytes)
    except OSError as err:
        raise SourceError(f"cannot read the {what}: {_reason(err)}", path=path) from err
    with f:
        try:
            for b in blocks(f, path, max_bytes, what, max_line=max_line):
                if max_lines is not None and b.first + len(b.lines) - 1 > max_lines:
                    raise lines_error(path, what, max_lines)
                yield b
        except OSError as err:
            raise SourceError(f"cannot read the {what}: {_reason(err)}", path=path) from err


def lines_error(path: Path, what: str, max_lines: int) -> SourceError:
    """The error of a file of more than ``max_lines`` lines."""
    return SourceError(
        f"the {what} has more than {max_lines:,} lines (line {max_lines + 1:,} and on): no "
        f"published {what} is so long",
        path=path,
        hint="split the recording, or subsample the file",
    )


def decoded(block: Block, path: Path, what: str = "file") -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of each line of ``block`` as ``read.release.text_lines`` gives
    them (UTF-8, a CR before the LF removed): the slow paths read these."""
    for n, raw in zip(block.numbers(), block.lines, strict=True):
        try:
            yield n, raw.rstrip(b"\r\n").decode("utf-8")
        except UnicodeDecodeError:
            raise SourceError(
                f"line {n} is not UTF-8 text (the {what} is damaged)", path=path
            ) from None


def _check_lengths(
    lines: list[bytes],
    first: int,
    path: Path,
    max_line: int,
    too_long: Callable[[Path, int, int], SourceError],
) -> None:
    if lines and max(map(len, lines)) > max_line:
        for k, ln in enumerate(lines):
            if len(ln.rstrip(b"\r")) > max_line:
                raise too_long(path, first + k, max_line)


class Growing:
    """A typed array of rows ``(n, *shape)`` that grows by half its size at a time, in place
    where nothing else holds it (``ndarray.resize``: ``realloc``, so no second copy exists
    while it grows), else by a copy."""

    def __init__(self, shape: tuple[int, ...] = (), dtype: type | np.dtype = np.float64) -> None:
        self.shape = shape
        self._a = np.empty((1024, *shape), dtype)
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def _reserve(self, need: int) -> None:
        if need <= len(self._a):
            return
        size = (max(need, len(self._a) * 3 // 2), *self.shape)
        try:
            self._a.resize(size, refcheck=True)
        except ValueError:  # a view of it is alive: grow by a copy
            a = np.empty(size, self._a.dtype)
            a[: self.n] = self._a[: self.n]
            self._a = a

    def extend(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows)
        self._reserve(self.n + len(rows))
        self._a[self.n : self.n + len(rows)] = rows
        self.n += len(rows)

    def append(self, row: object) -> None:
        self._reserve(self.n + 1)
        self._a[self.n] = row
        self.n += 1

    def trim(self) -> None:
        """Drop the room grown ahead (in place where nothing else holds the array)."""
        if len(self._a) > self.n:
            with contextlib.suppress(ValueError):  # a view is alive: keep the room
                self._a.resize((self.n, *self.shape), refcheck=True)

    def view(self) -> np.ndarray:
        """The rows so far (a view: valid until the next append)."""
        return self._a[: self.n]

    def take(self) -> np.ndarray:
        """The rows, trimmed to their count (in place where it can); the ``Growing`` is empty
        afterwards."""
        a, n = self._a, self.n
        self._a, self.n = np.empty((0, *self.shape), a.dtype), 0
        try:
            a.resize((n, *self.shape), refcheck=True)
        except ValueError:
            a = a[:n].copy()
        return a


def floats(text: bytes, count: int, sep: str = " ") -> np.ndarray | None:
    """The ``count`` numbers of ``text`` (separated by whitespace, or by ``sep`` and
    whitespace) as float64, rounded as ``float()`` rounds; ``None`` when ``text`` is not
    exactly ``count`` numbers (a word, an empty field, ``1_0``: the slow path decides)."""
    if count == 0:
        return np.empty(0)
    if not text.strip():
        return None  # np.fromstring reads whitespace alone as [-1.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            a = np.fromstring(text, dtype=np.float64, sep=sep)
        except (ValueError, DeprecationWarning):
            return None
    return a if a.size == count else None


@dataclass(frozen=True, slots=True)
class Stamps:
    """Stamp tokens read by ``decimal_stamps``: ``is_int`` (digits only), ``int_value`` (their
    integer, 0 elsewhere), ``ns`` (the stamp as seconds, in ns: ``parse_stamp_ns``) and ``fits``
    (``ns`` within int64; elsewhere ``ns`` is 0)."""

    is_int: np.ndarray
    int_value: np.ndarray
    ns: np.ndarray
    fits: np.ndarray


def _token_array(tokens: Sequence[bytes] | np.ndarray) -> np.ndarray | None:
    """ASCII ``tokens`` as an ``S`` array of at most ``_MAX_STAMP_CHARS`` a token; ``None``
    when one is longer."""
    s = np.asarray(tokens, dtype=np.bytes_)
    if s.dtype.itemsize > _MAX_STAMP_CHARS:
        if bool((np.char.str_len(s) > _MAX_STAMP_CHARS).any()):
            return None
        s = s.astype(f"S{_MAX_STAMP_CHARS}")
    return np.ascontiguousarray(s)


_POW10 = 10 ** np.arange(19, dtype=np.int64)


def decimal_stamps(tokens: Sequence[bytes] | np.ndarray) -> Stamps | None:
    """``read.release.parse_stamp_ns`` of ASCII ``tokens`` (bytes, or an ``S`` array),
    vectorised: digits with up to nine decimals exactly, any other number as
    ``round(float(text) * 1e9)``. ``None`` when a token needs the slow path: no finite number,
    a stamp whose seconds do not fit a float's nanoseconds (``OverflowError`` there), more than
    18 integer digits or over ``_MAX_STAMP_CHARS`` characters. Plain numpy on the tokens as a
    byte matrix, digit by digit (no per-token Python work; numpy 1.24 and 2 alike)."""
    n = len(tokens)
    if n == 0:
        z = np.zeros(0, np.int64)
        return Stamps(np.zeros(0, bool), z, z, np.zeros(0, bool))
    s = _token_array(tokens)
    if s is None:
        return None
    a = s.view(np.uint8).reshape(n, s.dtype.itemsize)
    length = (a != 0).sum(axis=1)
    width = int(length.max())
    a = a[:, :width]
    digit = (a >= 48) & (a <= 57)
    dot = a == 46
    n_dots = dot.sum(axis=1)
    at_dot = np.where(n_dots > 0, dot.argmax(axis=1), length)  # the integer part's length
    inside = np.arange(width) < length[:, None]
    # digits, at most one dot, a digit first; after a dot one to nine digits
    form = ((digit | dot) | ~inside).all(axis=1) & (n_dots <= 1) & digit[:, 0]
    is_int = form & (n_dots == 0)
    frac_len = length - at_dot - 1
    is_dec = form & (n_dots == 1) & (frac_len >= 1) & (frac_len <= 9)
    exact = is_int | is_dec
    if bool((exact & (at_dot > 18)).any()):
        return None
    whole = np.zeros(n, np.int64)
    frac = np.zeros(n, np.int64)
    ns = np.zeros(n, np.int64)
    fits = np.zeros(n, bool)
    e = np.flatnonzero(exact)
    if e.size:
        d = a[e].astype(np.int64) - 48
        at, end = at_dot[e], length[e]
        w, f = np.zeros(e.size, np.int64), np.zeros(e.size, np.int64)
        for j in range(width):  # digit by digit, every row at once
            w = np.where(j < at, w * 10 + d[:, j], w)
            f = np.where((j > at) & (j < end), f * 10 + d[:, j], f)
        f = np.where(is_dec[e], f * _POW10[np.clip(9 - frac_len[e], 0, 9)], 0)
        whole[e], frac[e] = w, f
        fits[e] = (w < MAX_SECONDS) | ((w == MAX_SECONDS) & (f <= _NS_LEFT))
        ns[e] = np.where(fits[e], w * 1_000_000_000 + f, 0)
    k = np.flatnonzero(~exact)
    if k.size:
        try:  # as float() reads them (``S`` items are cast by it)
            x = s[k].astype(np.float64)
        except ValueError:
            return None
        if not np.isfinite(x).all():
            return None
        with np.errstate(over="ignore", invalid="ignore"):
            r = np.rint(x * 1e9)
        if not np.isfinite(r).all():
            return None  # parse_stamp_ns: OverflowError (the slow path words it)
        ok = np.abs(r) < 2.0**63
        fits[k] = ok
        ns[k] = np.where(ok, r, 0).astype(np.int64)
    return Stamps(is_int, np.where(is_int, whole, 0), ns, fits)


def integer_tokens(tokens: Sequence[bytes], most: int = INT64_MAX) -> np.ndarray | None:
    """Tokens of digits only (spaces around allowed) of at most 18 digits and at most ``most``
    as int64; ``None`` when any is not (the slow path decides)."""
    if not tokens:
        return np.zeros(0, np.int64)
    if max(map(len, tokens)) > _MAX_STAMP_CHARS:
        return None
    s = np.char.strip(np.array(tokens, dtype=np.bytes_))
    if not (np.char.isdigit(s) & (np.char.str_len(s) <= 18)).all():
        return None
    v = s.astype(np.int64)
    return v if (v <= most).all() else None


def first_bad(mask: np.ndarray) -> int | None:
    """The index of the first row where ``mask`` (``(n,)`` or ``(n, c)``) is true, else None."""
    rows = mask if mask.ndim == 1 else mask.any(axis=1)
    k = np.flatnonzero(rows)
    return int(k[0]) if k.size else None


__all__ = [
    "BLOCK_BYTES",
    "MAX_LINE_CHARS",
    "MAX_POSE_LINES",
    "Block",
    "Growing",
    "Stamps",
    "blocks",
    "decimal_stamps",
    "decoded",
    "file_blocks",
    "first_bad",
    "floats",
    "integer_tokens",
    "lines_error",
    "too_long_error",
]
