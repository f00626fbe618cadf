"""Decompression with a ceiling: no size taken from a file decides how much memory is allocated.

A chunk of a recording declares its uncompressed size, and a compressed stream can expand by a
factor of thousands; both come from the file, so neither may size an allocation. Every
decompressor here produces at most ``limit`` bytes (streaming, with ``max_length`` or a bounded
reader) and raises ``DecompressionLimitError`` past it. ``rosbags_limits`` puts the same ceiling
on the decompressors that ``rosbags`` uses for ROS1 chunks (bz2, lz4), ROS2 MCAP-storage chunks
(lz4, zstd) and ROS2 per-message zstd, for as long as zjhvo reads a bag.

A ROS2 bag compressed as whole files (``compression_mode: file``) is decompressed by rosbags to a
temporary file; ``BoundedFile`` stops that copy at the size the storage file declares (an SQLite
database's header gives its page size and count) and never past ``FILE_RATIO`` times the
compressed file (or the limit, if larger), and refuses a stream that is neither an SQLite
database nor an MCAP file at its first bytes. rosbags removes the temporary folder on the error.

The ceiling bounds memory, not time: a 60 KB file can hold eight chunks that each expand to
255 MiB of zeros, and a chunk of 255 MiB can hold 8.6 M records of 31 bytes. So the cost of a
recording is bounded by what the file holds, not by what it declares:

- ``Budget``: all the blocks of one recording together expand to at most ``EXPANSION_RATIO``
  times its size on disk (or twice the ceiling, if that is more): real recordings expand 1-20
  times; a block past the budget is refused before it is decompressed. The readers pass their
  budget; ``charging`` lends one to rosbags' decompressors while zjhvo reads through them.
- ``head``: a decompressor stops at its first piece (1 MiB at most) when that piece is clearly no
  records (a chunk of zeros), so such a chunk costs a piece, never its declared size.
- The record loops take at most ``RECORDS_PER_BYTE`` records per compressed byte of a chunk
  (``max_records``): a real record never compresses below a few bytes.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import threading
from collections.abc import Callable, Iterator
from typing import Any

DEFAULT_MAX_CHUNK_BYTES = 256 << 20  # 256 MiB: far above real chunks (a few MiB), far below RAM


class DecompressionLimitError(ValueError):
    """A compressed block would expand past the limit (damaged or hostile input)."""

    def __init__(
        self, limit: int, declared: int | None = None, past_declared: bool = False
    ) -> None:
        self.limit = limit
        self.declared = declared
        if past_declared:
            msg = f"a compressed block expands past the {declared} bytes it declares"
        else:
            what = f"declares {declared} bytes" if declared is not None else "expands"
            msg = f"a compressed block {what}, over the limit of {limit} bytes"
        super().__init__(msg)


_PIECE = 1 << 20  # output is produced 1 MiB at a time, so nothing is allocated ahead of need
# a whole compressed storage file expands at most this many times (real bags: 1-10 times; a
# decompression bomb: thousands)
FILE_RATIO = 64
# the blocks of one recording expand at most this many times its size on disk, in all (real
# recordings: 1-20 times; eight 255 MiB chunks of zeros in a 60 KB file: 35,000 times)
EXPANSION_RATIO = 1000
# records a chunk may hold per byte of its compressed data, plus RECORDS_SLACK (the smallest real
# record, 31 bytes of an empty message, compresses to 3 bytes or more with zstd -19)
RECORDS_PER_BYTE = 1
RECORDS_SLACK = 64


def max_records(compressed: int) -> int:
    """The most records a chunk of ``compressed`` bytes may hold (``RECORDS_PER_BYTE``)."""
    return RECORDS_PER_BYTE * int(compressed) + RECORDS_SLACK


class ExpansionLimitError(DecompressionLimitError):
    """The blocks of one recording expand past its ``Budget``."""

    def __init__(self, budget: Budget) -> None:
        self.limit = budget.total
        self.declared = None
        ValueError.__init__(
            self,
            f"the recording's compressed blocks expand past {budget.total} bytes in all "
            f"({EXPANSION_RATIO} times its {budget.compressed} bytes on disk, or twice the memory "
            "limit if that is more)",
        )


class Budget:
    """What the decompressors of one recording may produce in all: ``EXPANSION_RATIO`` times its
    ``compressed`` bytes on disk, or twice ``limit`` (one chunk at the ceiling always fits)."""

    __slots__ = ("compressed", "left", "total")

    def __init__(self, compressed: int, limit: int) -> None:
        self.compressed = int(compressed)
        self.total = max(EXPANSION_RATIO * self.compressed, 2 * int(limit))
        self.left = self.total

    def check(self) -> None:
        """Refuse the next block at once when nothing is left."""
        if self.left <= 0:
            raise ExpansionLimitError(self)

    def charge(self, n: int) -> None:
        self.left -= n
        if self.left < 0:
            raise ExpansionLimitError(self)


_lent = threading.local()  # the Budget lent to rosbags' decompressors on this thread


@contextlib.contextmanager
def charging(budget: Budget | None) -> Iterator[None]:
    """While active, the bounded decompressors called on this thread without a budget of their
    own (rosbags' tables, see ``rosbags_limits``) charge ``budget``."""
    before = getattr(_lent, "budget", None)
    _lent.budget = budget
    try:
        yield
    finally:
        _lent.budget = before


def _budget(budget: Budget | None) -> Budget | None:
    return budget if budget is not None else getattr(_lent, "budget", None)


Head = Callable[[bytes], None]  # raises ValueError when a first piece is clearly no records


class _Sink:
    """Decompressed output, collected piece by piece within its bound, its budget charged and its
    first piece shown to ``head``."""

    def __init__(
        self,
        limit: int,
        declared: int | None,
        head: Head | None,
        budget: Budget | None,
    ) -> None:
        self.bound = _bound(limit, declared)
        self.limit, self.declared, self.head = limit, declared, head
        self.budget = _budget(budget)
        if self.budget is not None:
            self.budget.check()
        self.out = bytearray()

    def add(self, piece: bytes) -> None:
        self.out += piece
        try:
            if self.budget is not None:
                self.budget.charge(len(piece))
            _over(self.out, self.bound, self.limit, self.declared)
            if self.head is not None and self.out:
                head, self.head = self.head, None
                head(bytes(self.out[:_PIECE]))
        except BaseException:
            self.out.clear()  # a kept traceback keeps this frame, never the buffer
            raise

    def done(self) -> bytes:
        out = bytes(self.out)
        self.out.clear()
        return out


def _zstd_declared(data: bytes | memoryview) -> int | None:
    """The content size a zstd frame header declares, or ``None`` when it declares none."""
    import zstandard

    try:
        n = zstandard.frame_content_size(bytes(data[:18]))
    except zstandard.ZstdError:
        return None
    return None if n < 0 else int(n)


def zstd(
    data: bytes | memoryview,
    limit: int,
    declared: int | None = None,
    head: Head | None = None,
    budget: Budget | None = None,
) -> bytes:
    """At most ``limit`` bytes of a zstd stream; a truncated stream yields what it holds
    (``head``, ``budget``: see the module text)."""
    import zstandard

    if declared is None:
        declared = _zstd_declared(data)
        if declared is not None and declared <= limit:
            declared = None  # a frame may lie small: only the limit binds its output then
    sink = _Sink(limit, declared, head, budget)
    with zstandard.ZstdDecompressor().stream_reader(
        io.BytesIO(bytes(data)), read_across_frames=True
    ) as r:
        while piece := r.read(_PIECE):
            sink.add(piece)
    return sink.done()


def lz4(
    data: bytes | memoryview,
    limit: int,
    declared: int | None = None,
    head: Head | None = None,
    budget: Budget | None = None,
) -> bytes:
    """At most ``limit`` bytes of an lz4 frame; a truncated frame yields what it holds."""
    import lz4.frame

    return _drain(lz4.frame.LZ4FrameDecompressor(), data, _Sink(limit, declared, head, budget))


def bz2(
    data: bytes | memoryview,
    limit: int,
    declared: int | None = None,
    head: Head | None = None,
    budget: Budget | None = None,
) -> bytes:
    """At most ``limit`` bytes of a bz2 stream."""
    import bz2 as _bz2

    return _drain(_bz2.BZ2Decompressor(), data, _Sink(limit, declared, head, budget))


def _drain(d: Any, data: bytes | memoryview, sink: _Sink) -> bytes:
    """The output of a decompressor object with ``decompress(data, max_length)``, ``eof`` and
    ``needs_input`` (lz4.frame, bz2), taken ``_PIECE`` bytes at a time up to the bound."""
    sink.add(d.decompress(bytes(data), max_length=_PIECE))
    while not d.eof and not d.needs_input:
        sink.add(d.decompress(b"", max_length=_PIECE))
    return sink.done()


def _bound(limit: int, declared: int | None) -> int:
    """The most output allowed: the limit, and no more than a declared size."""
    if declared is not None and declared > limit:
        raise DecompressionLimitError(limit, declared)
    return limit if declared is None else declared


def _over(out: bytearray, bound: int, limit: int, declared: int | None) -> None:
    if len(out) > bound:
        out.clear()  # the error's traceback keeps this frame (a failed summary keeps the error)
        raise DecompressionLimitError(
            limit, declared, past_declared=declared is not None and bound == declared
        )


_lock = threading.Lock()


class _Active:
    depth = 0
    undo: list[Callable[[], None]] = []  # noqa: RUF012 - one shared set of patches


_active = _Active()  # nested or concurrent users share one set of patches


@contextlib.contextmanager
def rosbags_limits(limit: int = DEFAULT_MAX_CHUNK_BYTES) -> Iterator[None]:
    """While active, rosbags' chunk and message decompressors stop at ``limit`` bytes.

    rosbags looks its decompressors up in module-level tables; they are swapped for bounded ones
    on the first entry and restored when the last user leaves (the first user's limit applies
    while several overlap). Parts that a rosbags release lays out differently are left alone.
    """
    with _lock:
        if _active.depth == 0:
            undo: list[Callable[[], None]] = []
            _patch_tables(limit, undo)
            _patch_ros2_messages(limit, undo)
            _active.undo = undo
        _active.depth += 1
    try:
        yield
    finally:
        with _lock:
            _active.depth -= 1
            if _active.depth == 0:
                for u in reversed(_active.undo):
                    u()
                _active.undo = []


def _swap(table: dict[str, Any], key: str, fn: Any, undo: list[Callable[[], None]]) -> None:
    old = table[key]
    table[key] = fn
    undo.append(lambda: table.__setitem__(key, old))


# rosbags' decompressor tables: ROS1 chunk decompressors take (data); ROS2 MCAP-storage ones
# take (data, declared uncompressed size)
_TABLES = (
    ("rosbags.rosbag1.reader", "decompressors", (("bz2", bz2), ("lz4", lz4))),
    ("rosbags.rosbag2.storage_mcap", "DECOMPRESSORS", (("lz4", lz4), ("zstd", zstd))),
)


def _patch_tables(limit: int, undo: list[Callable[[], None]]) -> None:
    import importlib

    for module, attr, entries in _TABLES:
        try:
            table = getattr(importlib.import_module(module), attr, None)
        except ImportError:  # pragma: no cover
            continue
        if isinstance(table, dict):
            for key, fn in entries:
                if key in table:
                    bounded = functools.partial(_call_bounded, fn, limit)
                    _swap(table, key, bounded, undo)


def _call_bounded(
    fn: Callable[..., bytes], limit: int, data: bytes, declared: int | None = None
) -> bytes:
    return fn(data, limit, declared)


class _BoundedZstdModule:
    """Stands in for the ``zstd`` module rosbags' ROS2 reader uses: ``decompress`` is bounded,
    everything else (``open`` for whole-file compression, which streams to disk) passes through."""

    def __init__(self, real: Any, limit: int) -> None:
        self._real, self._limit = real, limit

    def decompress(self, data: bytes, *args: Any, **kwargs: Any) -> bytes:
        return zstd(data, self._limit)

    def open(self, file: Any, mode: str = "rb", *args: Any, **kwargs: Any) -> Any:
        real = self._real.open(file, mode, *args, **kwargs)
        if "r" not in mode:
            return real
        try:
            compressed = os.fstat(file.fileno()).st_size if hasattr(file, "fileno") else None
        except (OSError, ValueError):
            compressed = None
        if compressed is None:
            compressed = os.stat(file).st_size
        return BoundedFile(real, self._limit, compressed)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


class StorageFileError(ValueError):
    """A whole compressed storage file that is no storage file, or expands past its bound."""


_SQLITE = b"SQLite format 3\x00"
_MCAP = b"\x89MCAP0\r\n"
_HEAD = 100  # an SQLite header is 100 bytes


def sqlite_declared_size(head: bytes) -> int | None:
    """The size an SQLite database header declares (page size x page count), ``None`` where the
    header's page count is not valid (written by an SQLite before 3.7.0, or zero)."""
    if len(head) < _HEAD or not head.startswith(_SQLITE):
        return None
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    count = int.from_bytes(head[28:32], "big")
    if count == 0 or head[24:28] != head[92:96]:
        return None
    return page * count


class BoundedFile:
    """A decompressing file (``zstd.open``) read to at most its bound (see the module text)."""

    def __init__(self, real: Any, limit: int, compressed: int) -> None:
        self._real = real
        self.bound = max(int(limit), FILE_RATIO * int(compressed))
        self.declared: int | None = None
        self._head = b""
        self._count = 0

    def read(self, size: int = -1) -> bytes:
        want = _PIECE if size is None or size < 0 else min(size, _PIECE)
        data = self._real.read(want)
        if len(self._head) < _HEAD:
            self._head += data[: _HEAD - len(self._head)]
            if len(self._head) >= _HEAD or not data:
                self._check_head()
        self._count += len(data)
        if self._count > self.bound:
            if self.declared is not None:
                raise StorageFileError(
                    f"the compressed storage file expands past the {self.declared} bytes its "
                    "SQLite header declares"
                )
            raise StorageFileError(
                f"the compressed storage file expands past {self.bound} bytes ({FILE_RATIO} times "
                "its compressed size, or the memory limit if larger)"
            )
        return data

    def _check_head(self) -> None:
        head = self._head
        if head.startswith(_MCAP):
            return
        if not head.startswith(_SQLITE):
            raise StorageFileError(
                "the compressed storage file decompresses to neither an SQLite database nor an "
                "MCAP file"
            )
        declared = sqlite_declared_size(head)
        if declared is None:
            return
        if declared > self.bound:
            raise StorageFileError(
                f"the compressed storage file declares {declared} bytes (its SQLite header), more "
                f"than {FILE_RATIO} times its compressed size or the memory limit ({self.bound} "
                "bytes)"
            )
        self.declared = self.bound = declared

    def __enter__(self) -> BoundedFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self._real.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def _patch_ros2_messages(limit: int, undo: list[Callable[[], None]]) -> None:
    try:
        from rosbags.rosbag2 import reader as r2
    except ImportError:  # pragma: no cover
        return
    real = getattr(r2, "zstd", None)
    if real is None or isinstance(real, _BoundedZstdModule):
        return
    setattr(r2, "zstd", _BoundedZstdModule(real, limit))  # noqa: B010 - a module attribute
    undo.append(lambda: setattr(r2, "zstd", real))
