"""The Parquet tables of a sequence (frames, poses, pairs): typed by ``schema/``, written atomically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import LayoutError
from ..inputs import require_regular
from .files import atomic_output
from .schema import table_columns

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


def read_table(path: Path, max_rows: int | None = None) -> pa.Table:
    """A whole Parquet table (``ParquetFile``: no dataset machinery) of a regular file;
    ``max_rows``: a ``LayoutError`` before anything is read when the footer declares more rows
    (a table of a few KB can declare millions of constant rows)."""
    require_regular(path)
    with pq.ParquetFile(path) as f:
        _check_rows(path, f.metadata.num_rows, max_rows)
        return f.read()


def read_schema(path: Path) -> pa.Schema:
    """The Arrow schema of a Parquet file, from its footer."""
    require_regular(path)
    return pq.read_schema(path)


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
    """Columns of a Parquet table as numpy arrays (``LayoutError`` naming the file if unreadable;
    ``max_rows``: as ``read_table``)."""
    try:  # ParquetFile, not read_table: that builds a dataset (imports pyarrow.dataset, ~1 s)
        require_regular(path)
        with pq.ParquetFile(path) as f:
            _check_rows(path, f.metadata.num_rows, max_rows)
            t = f.read(columns=columns)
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
