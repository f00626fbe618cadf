"""The Parquet tables of a sequence (frames, poses, pairs): typed by ``schema/``, written atomically,
read within bounds.

A table of a root may be hostile: a few KB of Parquet can decode to gigabytes (one dictionary
value repeated, pages of zeros compressed with zstd, a footer declaring millions of constant
rows), and a footer can understate what its pages hold. So a table is read (``TableFile``):

- from a regular file that is no link (opened ``O_NOFOLLOW`` and handed to pyarrow as that open
  file: nothing can be swapped in between), with a footer of at most ``MAX_FOOTER_BYTES``;
- only the columns asked for: by default those ``schema/<table>.json`` names (another column is
  never read, however large; ``validate`` reports it);
- after adding up, before any page is read, what the columns will take: each column chunk's
  pages as their own headers declare them (walked from the file; a footer that understates them
  is refused), the compressed bytes and the decoded values (rows x width); strings are read as
  dictionaries and spelled out only when their decoded length fits too. All of it within
  ``max(TABLE_BYTES_FLOOR, MAX_TABLE_EXPANSION x the file's size)``: a table of 1 MB may take
  128 MiB, one of 100 MB 6.4 GB (a real table expands less than 10 times, see the limits).
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import LayoutError
from ..inputs import kind_of, open_fd
from .files import atomic_output
from .schema import table_columns

#: The most bytes a Parquet footer (the file's metadata) may have: ours are a few KB (a pairs
#: table of 10^8 rows: ~1 MB); pyarrow parses the footer whole.
MAX_FOOTER_BYTES = 16 << 20
#: What reading a table may take in memory (pages, compressed bytes and decoded values of the
#: columns read), whatever its size: a frames table of 1.4 million frames (13 h at 30 Hz)...
TABLE_BYTES_FLOOR = 128 << 20
#: ... and beyond that, at most this many times the file's size: zjhvo's tables expand about
#: 9 times at most (frames of constant poses with zstd), pairs less than 2 times.
MAX_TABLE_EXPANSION = 64
#: The most bytes one page header may have (pyarrow writes ~30, with statistics of 4 KB at most).
MAX_PAGE_HEADER_BYTES = 64 << 10
#: The most pages, and page header bytes, the columns read may have: pyarrow writes a page per
#: 20,000 rows or 1 MiB (10^7 pairs: 4,600 pages, 140 KB of headers); each header is read before
#: the table (a crafted header costs ~0.8 s a MiB to skip: these bound it to ~3 s).
MAX_TABLE_PAGES = 1 << 18
MAX_TABLE_HEADER_BYTES = 4 << 20

#: the tables of a sequence, by file name: the columns read unless others are asked for
SCHEMA_OF = {"frames.parquet": "frames", "poses.parquet": "poses", "pairs.parquet": "pairs"}

_ARROW = {
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
    "string": pa.string(),
    "dictionary": pa.dictionary(pa.int8(), pa.string()),
}


def arrow_schema(name: str, metadata: dict[bytes, bytes] | None = None) -> pa.Schema:
    """The pyarrow schema of table ``name`` from ``schema/<name>.json``."""
    return pa.schema(
        [
            pa.field(c["name"], _ARROW[c["type"]], nullable=not c.get("required", False))
            for c in table_columns(name)
        ],
        metadata=metadata,
    )


def write_table(
    path: Path, name: str, columns: dict[str, Any], metadata: dict[bytes, bytes] | None = None
) -> None:
    """Write table ``name`` (typed by ``schema/<name>.json``) atomically; optional columns may be
    left out, a required one missing is a ``LayoutError``."""
    full = arrow_schema(name, metadata)
    missing = [f.name for f in full if not f.nullable and f.name not in columns]
    if missing:
        raise LayoutError(f"table {name} lacks required columns {missing}", path=path)
    schema = pa.schema([f for f in full if f.name in columns], metadata=full.metadata)
    arrays = [
        pa.array(
            np.asarray(columns[f.name]) if f.type != pa.string() else list(columns[f.name]),
            type=f.type,
        )
        for f in schema
    ]
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic_output(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.0f} MiB"


class _Short(Exception):
    """A page header runs past the bytes fetched so far."""


class _Thrift:
    """Just enough of Thrift's compact protocol to read a ``PageHeader``'s two sizes and skip
    the rest (statistics, encodings), in bytes fetched from the file."""

    def __init__(self, buf: bytes) -> None:
        self.buf, self.pos = buf, 0

    def byte(self) -> int:
        if self.pos >= len(self.buf):
            raise _Short
        self.pos += 1
        return self.buf[self.pos - 1]

    def skip(self, n: int) -> None:
        if n < 0:
            raise ValueError("a negative length")
        self.pos += n
        if self.pos > len(self.buf):
            raise _Short

    def varint(self) -> int:
        out = shift = 0
        while True:
            b = self.byte()
            out |= (b & 0x7F) << shift
            if not b & 0x80:
                return out
            shift += 7
            if shift > 63:
                raise ValueError("a varint of more than 10 bytes")

    def zigzag(self) -> int:
        n = self.varint()
        return (n >> 1) ^ -(n & 1)

    def value(self, kind: int, depth: int, in_list: bool = False) -> int | None:
        """Read (ints) or skip a value of compact type ``kind``."""
        if kind in (1, 2):  # a bool: in the field header of a struct, a byte in a list
            if in_list:
                self.byte()
            return None
        if kind == 3:
            self.skip(1)
        elif kind in (4, 5, 6):
            return self.zigzag()
        elif kind == 7:
            self.skip(8)
        elif kind == 8:
            self.skip(self.varint())
        elif kind in (9, 10):  # list, set
            b = self.byte()
            size = b >> 4 if b >> 4 != 15 else self.varint()
            for _ in range(size):  # each element takes a byte or more: bounded by the buffer
                self.value(b & 0x0F, depth + 1, in_list=True)
        elif kind == 11:  # map
            size = self.varint()
            if size:
                kv = self.byte()
                for _ in range(size):
                    self.value(kv >> 4, depth + 1, in_list=True)
                    self.value(kv & 0x0F, depth + 1, in_list=True)
        elif kind == 12:
            self.struct(depth + 1)
        else:
            raise ValueError(f"a value of unknown type {kind}")
        return None

    def struct(self, depth: int = 0) -> dict[int, int | None]:
        if depth > 32:
            raise ValueError("structures nested more than 32 deep")
        fields: dict[int, int | None] = {}
        last = 0
        while True:
            b = self.byte()
            if b == 0:
                return fields
            delta, kind = b >> 4, b & 0x0F
            last = last + delta if delta else self.zigzag()
            fields[last] = self.value(kind, depth)


class TableFile:
    """A Parquet file of a root, open for reading within bounds (see the module text): a regular
    file that is no link, its footer checked; ``read`` reads columns, ``rows`` counts them.
    Errors are ``LayoutError``s naming the file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            fd = open_fd(self.path, follow=False)
        except OSError as err:
            raise LayoutError(f"cannot read table: {err.strerror or err}", path=self.path) from err
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise LayoutError(
                    f"cannot read table: {kind_of(st.st_mode)}, not a regular file", path=self.path
                )
            self.size = st.st_size
            self._check_footer(fd)
            self.file = os.fdopen(fd, "rb")
        except BaseException:
            os.close(fd)
            raise
        try:
            self.pf = pq.ParquetFile(self.file)
            self.metadata = self.pf.metadata
            self.schema = self.pf.schema_arrow
        except Exception as err:
            self.file.close()
            raise LayoutError(f"cannot read table: {err}", path=self.path) from err

    def __enter__(self) -> TableFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.file.close()

    @property
    def rows(self) -> int:
        return int(self.metadata.num_rows)

    @property
    def budget(self) -> int:
        """What reading this table may take in memory (bytes)."""
        return max(TABLE_BYTES_FLOOR, MAX_TABLE_EXPANSION * self.size)

    def _check_footer(self, fd: int) -> None:
        tail = os.pread(fd, 8, self.size - 8) if self.size >= 12 else b""
        if len(tail) != 8 or tail[4:] != b"PAR1":
            raise self._error("not a Parquet file (no PAR1 at its end)")
        length = int.from_bytes(tail[:4], "little", signed=True)
        if not 0 < length <= min(MAX_FOOTER_BYTES, self.size - 12):
            raise self._error(
                f"its footer declares {length} bytes, more than the file or the "
                f"{MAX_FOOTER_BYTES} a footer may have"
            )
        self._data_end = self.size - 8 - length

    def _error(self, problem: str) -> LayoutError:
        """A file that is damaged or no table zjhvo writes (``unreadable: ...``, as validate
        reports any table it cannot read)."""
        return LayoutError(
            f"unreadable: {problem}",
            path=self.path,
            hint="the file is damaged or not a zjhvo table; re-convert it",
        )

    def columns(self, names: list[str] | None) -> list[str]:
        """``names`` (default: those the table's schema names, else every column) that the file
        holds (a missing one is for the caller to report)."""
        if names is None:
            table = SCHEMA_OF.get(self.path.name)
            if table is None:
                return list(self.schema.names)
            names = [c["name"] for c in table_columns(table)]
        return [n for n in names if n in self.schema.names]

    def undeclared(self, table: str) -> list[str]:
        """The file's columns that ``schema/<table>.json`` does not name."""
        known = {c["name"] for c in table_columns(table)}
        return [n for n in self.schema.names if n not in known]

    def _pages(self, start: int, length: int, name: str, budget: list[int]) -> int:
        """The bytes the pages of the column chunk at ``start`` declare uncompressed, their
        headers included (what pyarrow allocates to decompress them), from the headers
        themselves; ``budget``: ``[pages left, header bytes left]``."""
        pos, end, total = start, start + length, 0
        fd = self.file.fileno()
        while pos < end:
            budget[0] -= 1
            if budget[0] < 0 or budget[1] < 0:
                raise self._error(
                    f"its columns have more than {MAX_TABLE_PAGES} pages or "
                    f"{MAX_TABLE_HEADER_BYTES} bytes of page headers (zjhvo writes a page per "
                    "20,000 rows or 1 MiB, with headers of ~30 bytes)"
                )
            want = min(256, end - pos)
            while True:
                r = _Thrift(os.pread(fd, want, pos))
                try:
                    header = r.struct()
                    break
                except _Short:
                    if want >= min(MAX_PAGE_HEADER_BYTES, end - pos):
                        raise self._error(
                            f"column {name!r}: a page header at byte {pos} is cut or longer than "
                            f"{MAX_PAGE_HEADER_BYTES} bytes"
                        ) from None
                    want = min(want * 4, MAX_PAGE_HEADER_BYTES, end - pos)
                except (ValueError, IndexError) as err:
                    raise self._error(f"column {name!r}: a damaged page header ({err})") from None
            unc, comp = header.get(2), header.get(3)
            if not isinstance(unc, int) or not isinstance(comp, int) or unc < 0 or comp < 0:
                raise self._error(f"column {name!r}: a page header without valid sizes")
            total += r.pos + unc
            pos += r.pos + comp
            budget[1] -= r.pos
        if pos != end:
            raise self._error(f"column {name!r}: a page runs past the end of its column chunk")
        return total

    def _cost(self, names: list[str], groups: list[int]) -> tuple[int, list[str]]:
        """What reading ``names`` of row groups ``groups`` takes before strings are spelled out
        (bytes), and the string columns (read as dictionaries, spelled out after a check)."""
        md = self.metadata
        leaf = {md.schema.column(k).path: k for k in range(md.num_columns)}
        cost, strings, pages = 0, [], [MAX_TABLE_PAGES, MAX_TABLE_HEADER_BYTES]
        for name in names:
            t = self.schema.field(name).type
            if pa.types.is_dictionary(t):
                width = t.index_type.bit_width // 8  # the values: in the pages' bytes
            elif any(
                f(t) for f in (pa.types.is_string, pa.types.is_large_string, pa.types.is_binary)
            ) or pa.types.is_large_binary(t):
                width = 8  # a dictionary index, then a pointer per row once spelled out
                strings.append(name)
            elif pa.types.is_boolean(t):
                width = 1
            elif pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_temporal(t):
                width = t.bit_width // 8
            else:
                raise self._error(f"column {name!r} is {t}, a type zjhvo's tables never hold")
            if name not in leaf:
                raise self._error(f"column {name!r} is nested, which zjhvo's tables never are")
            for g in groups:
                rg = md.row_group(g)
                c = rg.column(leaf[name])
                if c.file_path:
                    raise self._error(f"column {name!r} is stored in another file")
                # where the chunk starts: its dictionary page, if any, else its first data page
                # (an empty chunk has only a dictionary page, and data_page_offset 0)
                starts = [c.data_page_offset]
                if c.has_dictionary_page:
                    starts.append(c.dictionary_page_offset or 0)
                start = min((o for o in starts if o and o > 0), default=0)
                length = c.total_compressed_size
                if length == 0:  # a chunk without pages (pyarrow: 0 rows, no dictionary)
                    held = 0
                elif start < 4 or length < 0 or start + length > self._data_end:
                    raise self._error(f"column {name!r}: a column chunk outside the file's data")
                else:
                    held = self._pages(start, length, name, pages)
                if held > c.total_uncompressed_size:
                    raise self._error(
                        f"column {name!r}: its pages hold {held} bytes uncompressed, more than "
                        f"the {c.total_uncompressed_size} its footer declares"
                    )
                cost += held + length + rg.num_rows * width
        return cost, strings

    def read(
        self,
        columns: list[str] | None = None,
        max_rows: int | None = None,
        row_groups: list[int] | None = None,
    ) -> pa.Table:
        """``columns`` (default: as ``columns``) of ``row_groups`` (default: all), within the
        bounds; ``max_rows``: a ``LayoutError`` before anything is read when the footer declares
        more rows (a table of a few KB can declare millions of constant rows)."""
        _check_rows(self.path, self.rows, max_rows)
        names = self.columns(columns)
        groups = list(range(self.metadata.num_row_groups)) if row_groups is None else row_groups
        cost, strings = self._cost(names, groups)
        budget = self.budget
        if cost > budget:
            rows = sum(self.metadata.row_group(g).num_rows for g in groups)
            raise self._too_large(f"its {rows} rows would take {_mib(cost)}", budget)
        try:
            pf = pq.ParquetFile(self.file, read_dictionary=strings) if strings else self.pf
            # one thread: pyarrow reads a Python file object through the GIL, and with its
            # thread pool doing so pyarrow 20 can abort at interpreter exit ("terminate called
            # without an active exception", seen in the lowest-versions run)
            t = (
                pf.read(columns=names, use_threads=False)
                if row_groups is None
                else pf.read_row_groups(groups, columns=names, use_threads=False)
            )
        except Exception as err:
            raise LayoutError(f"cannot read table: {err}", path=self.path) from err
        for name in strings:
            col = t.column(name)
            spelled = sum(_spelled_bytes(chunk) for chunk in col.chunks)
            cost += spelled
            if cost > budget:
                raise self._too_large(f"column {name!r} would take {_mib(spelled)}", budget)
            k = t.schema.get_field_index(name)
            t = t.set_column(k, self.schema.field(name), col.cast(self.schema.field(name).type))
        return t

    def _too_large(self, what: str, budget: int) -> LayoutError:
        return LayoutError(
            f"{what} in memory, more than the {_mib(budget)} a table of {self.size} bytes may "
            f"take (the larger of {_mib(TABLE_BYTES_FLOOR)} and {MAX_TABLE_EXPANSION} times its "
            "size)",
            path=self.path,
            hint="zjhvo never writes such a table: re-convert the sequence",
        )


def _spelled_bytes(chunk: pa.Array) -> int:
    """The bytes a dictionary-encoded string column takes once spelled out (every value's
    length, and an offset a row)."""
    import pyarrow.compute as pc

    if not isinstance(chunk, pa.DictionaryArray):
        return int(chunk.nbytes)
    lengths = pc.binary_length(chunk.dictionary)
    total = pc.sum(pc.take(lengths, chunk.indices)).as_py() or 0
    return int(total) + 8 * len(chunk)


@contextlib.contextmanager
def open_table(path: str | Path) -> Iterator[TableFile]:
    """A ``TableFile`` of ``path``, closed on leaving."""
    f = TableFile(path)
    try:
        yield f
    finally:
        f.close()


def read_table(
    path: Path, max_rows: int | None = None, columns: list[str] | None = None
) -> pa.Table:
    """Columns of a Parquet table of a root (default: those its schema names) within the bounds
    of the module text; ``max_rows``: see ``TableFile.read``."""
    with open_table(path) as f:
        return f.read(columns, max_rows)


def read_schema(path: Path) -> pa.Schema:
    """The Arrow schema of a Parquet file of a root, from its footer."""
    with open_table(path) as f:
        return f.schema


def count_rows(path: Path, max_rows: int | None = None) -> int:
    """The rows a Parquet table of a root holds (from its footer; ``max_rows``: as
    ``TableFile.read``)."""
    with open_table(path) as f:
        _check_rows(path, f.rows, max_rows)
        return f.rows


def undeclared_columns(path: Path, table: str) -> str | None:
    """The finding for columns of ``path`` that ``schema/<table>.json`` does not name, if any."""
    with open_table(path) as f:
        extra = f.undeclared(table)
    if not extra:
        return None
    shown = extra if len(extra) <= 5 else [*extra[:5], f"... ({len(extra)} in all)"]
    return (
        f"holds columns {shown} that schema/{table}.json does not name (zjhvo never writes "
        "them; its readers skip them)"
    )


def _check_rows(path: Path, rows: int, max_rows: int | None) -> None:
    if max_rows is not None and rows > max_rows:
        raise LayoutError(
            f"declares {rows} rows, more than the {max_rows} sequence.json counts",
            path=path,
            hint="the table does not belong to this sequence; re-convert it",
        )


def read_columns(
    path: Path, columns: list[str] | None = None, max_rows: int | None = None
) -> dict[str, np.ndarray]:
    """Columns of a Parquet table of a root as numpy arrays (default: those its schema names;
    ``LayoutError`` naming the file if unreadable or past the bounds; ``max_rows``: as
    ``read_table``)."""
    try:  # ParquetFile, not pq.read_table: that builds a dataset (imports pyarrow.dataset, ~1 s)
        t = read_table(path, max_rows, columns)
    except LayoutError:
        raise
    except Exception as err:
        raise LayoutError(f"cannot read table: {err}", path=path) from err
    return {n: column_numpy(t.column(n)) for n in t.column_names}


def numpy_dtype(t: pa.DataType) -> np.dtype:
    """The numpy dtype of a fixed-width Arrow type, without pandas: ``DataType.to_pandas_dtype``
    imports pandas (no dependency of zjhvo), and fails where it is not installed, in pyarrow 20
    and earlier."""
    return pa.array([], type=t).to_numpy(zero_copy_only=False).dtype


def column_numpy(col: pa.ChunkedArray) -> np.ndarray:
    """A column as numpy. Fixed-width numbers and bools without nulls are read from the Arrow
    buffers directly: pyarrow's ``to_numpy`` imports pandas (about a second at start-up)."""
    parts = []
    for a in col.chunks:
        t = a.type
        if a.null_count == 0 and (pa.types.is_integer(t) or pa.types.is_floating(t)):
            dt = numpy_dtype(t)
            buf = a.buffers()[1]
            parts.append(np.frombuffer(buf, dt, count=len(a), offset=a.offset * dt.itemsize))
        elif a.null_count == 0 and pa.types.is_boolean(t):
            bits = np.frombuffer(a.buffers()[1], np.uint8)
            parts.append(
                np.unpackbits(bits, bitorder="little")[a.offset : a.offset + len(a)].astype(bool)
            )
        else:
            parts.append(a.to_numpy(zero_copy_only=False))
    if not parts:
        return col.to_numpy()
    return parts[0].copy() if len(parts) == 1 else np.concatenate(parts)
