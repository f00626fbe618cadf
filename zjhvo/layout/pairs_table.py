"""``pairs.parquet``: written chunk by chunk as row groups, with the build's metadata in the footer.

Version 2 stores ``kind`` as a dictionary column (int8 indices into ``["standard", "high"]``) and
the derived ``dt_s``, ``dist_m``, ``yaw_deg`` as float32; ``tx``, ``ty``, ``dyaw`` stay float64.
Version 1 (``kind`` a string column, every float float64) is read too (validate, migrate).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import PairsError
from .files import create_temporary
from .tables import arrow_schema, column_numpy, numpy_dtype

META_KEY = b"zjhvo"
KIND_NAMES = ("standard", "high")
FLOAT32 = ("dt_s", "dist_m", "yaw_deg")


def pairs_schema() -> pa.Schema:
    return arrow_schema("pairs")


class _HashingFile(io.RawIOBase):
    """A write-only file that hashes what passes through it (the sha256 for checksums.sha256
    without reading the file again)."""

    def __init__(self, fd: int) -> None:
        self._f = os.fdopen(fd, "wb", buffering=1 << 20)
        self.sha = hashlib.sha256()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.sha.update(b)
        return self._f.write(b)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
        super().close()


class PairsWriter:
    """Writes ``pairs.parquet`` to a temporary file: ``write(chunk)`` per chunk of columns
    (``i j dt_s dist_m yaw_deg tx ty dyaw`` and a bool ``high``), ``finish(meta)`` adds the
    metadata (known only once every chunk is counted) and renames it into place; ``sha256`` is
    then the file's digest. Chunks are encoded and written in a thread of their own (pyarrow and
    hashlib release the GIL), at most two ahead of the caller; ``prepare(part)`` (making the
    columns) and ``on_chunk(c)`` (statistics) run there too, before each chunk is written.
    ``write`` takes a chunk or a list of chunks (joined in that thread into one row group)."""

    def __init__(
        self,
        path: Path,
        on_chunk: Callable[[dict[str, np.ndarray]], None] | None = None,
        prepare: Callable[[Any], dict[str, np.ndarray]] | None = None,
    ) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.path = Path(path)
        self.schema = pairs_schema()
        fd, self._tmp = create_temporary(self.path)
        self._file = _HashingFile(fd)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="pairs-writer")
        self._pending: list[Any] = []
        self.sha256: str | None = None
        self._on_chunk = on_chunk
        self._prepare = prepare
        self._writer = pq.ParquetWriter(
            self._file,
            self.schema,
            compression={
                n: ("zstd" if n in ("i", "j", "kind") else "none") for n in self.schema.names
            },
            use_dictionary=["i", "kind"],
            write_statistics=["i", "j"],
        )
        self._kinds = pa.array(KIND_NAMES)
        self.rows = 0

    def write(self, c: Any) -> None:
        """Queue a chunk (or a list of chunks): column dicts, or what ``prepare`` turns into one."""
        parts = c if isinstance(c, list) else [c]
        while len(self._pending) >= 2:
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write, parts))

    def _write(self, parts: list[Any]) -> None:
        if self._prepare is not None:
            parts = [self._prepare(p) for p in parts]
        self.rows += sum(len(x["i"]) for x in parts)
        if len(parts) == 1:
            c = parts[0]
        else:
            c = {k: np.concatenate([x[k] for x in parts]) for k in parts[0]}
        if self._on_chunk is not None:
            self._on_chunk(c)
        arrays = []
        for f in self.schema:
            if f.name == "kind":
                arrays.append(
                    pa.DictionaryArray.from_arrays(
                        pa.array(np.asarray(c["high"]).view(np.int8)), self._kinds
                    )
                )
            else:
                arrays.append(pa.array(np.asarray(c[f.name], numpy_dtype(f.type))))
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))

    def drain(self) -> None:
        """Wait until every chunk given is written (and ``on_chunk`` has seen it)."""
        for f in self._pending:
            f.result()
        self._pending.clear()

    def finish(self, meta: dict[str, Any]) -> None:
        self.drain()
        self._pool.shutdown(wait=True)
        if self.rows == 0:
            self._writer.write_table(self.schema.empty_table())
        self._writer.add_key_value_metadata({META_KEY.decode(): json.dumps(meta)})
        self._writer.close()
        self._file.close()
        self.sha256 = self._file.sha.hexdigest()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Close and remove the temporary file (``path`` is left as it was)."""
        try:
            for f in self._pending:
                f.cancel()
            self._pool.shutdown(wait=True, cancel_futures=True)
            with contextlib.suppress(Exception):  # the error being raised is the one to report
                self._writer.close()
            with contextlib.suppress(Exception):
                self._file.close()
        finally:
            self._tmp.unlink(missing_ok=True)


def read_pairs_meta(path: Path) -> dict[str, Any]:
    """The build's metadata (params, frames digest, summary) from the footer of ``path``."""
    md = pq.read_metadata(path).metadata or {}
    if META_KEY not in md:
        raise PairsError(
            "pairs.parquet has no zjhvo metadata",
            path=path,
            hint="rebuild: zjhvo build-pairs --overwrite",
        )
    return json.loads(md[META_KEY])


def read_pairs(path: Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """Columns of ``pairs.parquet`` (either version) as numpy; ``kind`` becomes a bool ``high``."""
    with pq.ParquetFile(path) as f:
        t = f.read(columns=columns)
    out: dict[str, np.ndarray] = {}
    for n in t.column_names:
        col = t.column(n)
        if n == "kind":
            out["high"] = kind_is_high(col)
        else:
            out[n] = column_numpy(col)
    return out


def kind_is_high(col: pa.ChunkedArray) -> np.ndarray:
    """A ``kind`` column (dictionary or string) as bool ``(P,)``: True for ``high``."""
    if pa.types.is_dictionary(col.type):
        parts = []
        for chunk in col.chunks:
            names = np.asarray(chunk.dictionary.to_pylist(), dtype=object)
            idx = column_numpy(pa.chunked_array([chunk.indices], type=chunk.indices.type))
            parts.append(names[idx] == "high")
        return np.concatenate(parts) if parts else np.zeros(0, bool)
    return np.asarray(col.to_numpy(zero_copy_only=False)) == "high"


def count_pairs(path: Path) -> int:
    """Rows of ``pairs.parquet`` (from its footer, nothing else read)."""
    return int(pq.read_metadata(path).num_rows)


def iter_pair_batches(path: Path, batch_rows: int = 1 << 20) -> Iterator[pa.RecordBatch]:
    yield from pq.ParquetFile(path).iter_batches(batch_size=batch_rows)
