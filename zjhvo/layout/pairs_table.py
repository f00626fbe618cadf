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

from ..errors import LayoutError, PairsError
from .files import create_temporary
from .names import FRAMES, SEQUENCE_JSON
from .tables import TableFile, arrow_schema, column_numpy, count_rows, numpy_dtype, open_table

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


def _pairs_error(err: LayoutError) -> PairsError:
    """A table error of ``pairs.parquet`` as the ``PairsError`` its readers expect (a pairs file
    that cannot be read is rebuilt by build-pairs)."""
    return PairsError(
        err.problem, path=err.path, hint=err.hint or "rebuild: zjhvo build-pairs --overwrite"
    )


@contextlib.contextmanager
def _open(path: Path) -> Iterator[TableFile]:
    """``pairs.parquet`` open within the bounds of ``layout.tables`` (no link, footer checked);
    its errors are ``PairsError``s."""
    try:
        with open_table(path) as f:
            yield f
    except LayoutError as err:
        raise _pairs_error(err) from err


def read_pairs_meta(path: Path) -> dict[str, Any]:
    """The build's metadata (params, frames digest, summary) from the footer of ``path``."""
    with _open(path) as f:
        md = f.metadata.metadata or {}
    if META_KEY not in md:
        raise PairsError(
            "pairs.parquet has no zjhvo metadata",
            path=path,
            hint="rebuild: zjhvo build-pairs --overwrite",
        )
    try:
        meta = json.loads(md[META_KEY], parse_constant=_no_constant)
    except (ValueError, RecursionError) as err:
        meta = err
    if not isinstance(meta, dict):
        raise PairsError(
            "pairs.parquet's zjhvo metadata is not a JSON object",
            path=path,
            hint="rebuild: zjhvo build-pairs --overwrite",
        )
    return meta


def _no_constant(name: str) -> Any:
    raise ValueError(f"holds {name}")


def frame_count_beside(path: Path) -> int | None:
    """The frames of the sequence ``pairs.parquet`` belongs to: the rows of the
    ``frames.parquet`` beside it (``None`` for a file outside a sequence folder, one without
    ``sequence.json``)."""
    frames = path.parent / FRAMES
    if not os.path.lexists(path.parent / SEQUENCE_JSON):
        return None
    try:
        return count_rows(frames)
    except LayoutError as err:
        raise _pairs_error(err).with_context(
            problem=f"cannot check pairs.parquet against {FRAMES}: {err.problem}"
        ) from err


def check_pair_frames(
    path: Path, i: np.ndarray, j: np.ndarray, n_frames: int, first: int = 0
) -> None:
    """A ``PairsError`` naming the first pair whose ``i`` or ``j`` is not a frame
    ``0..n_frames - 1`` (``first``: the number of the first pair given)."""
    for name, x in (("i", np.asarray(i)), ("j", np.asarray(j))):
        bad = np.flatnonzero((x < 0) | (x >= n_frames))
        if bad.size:
            k = int(bad[0])
            frames = f"0..{n_frames - 1}" if n_frames else "the sequence has none"
            raise PairsError(
                f"pair {first + k}: {name} is {int(x[k])}, not a frame ({frames})",
                path=path,
                hint="the pairs do not belong to these frames: zjhvo build-pairs --overwrite",
            )


def check_pairs(path: Path, n_frames: int) -> None:
    """Every pair of ``pairs.parquet`` names frames ``0..n_frames - 1`` (read a row group at a
    time, ``i`` and ``j`` only); a ``PairsError`` naming the first that does not."""
    with _open(path) as f:
        first = 0
        for g in range(f.metadata.num_row_groups):
            t = f.read(["i", "j"], row_groups=[g])
            if t.num_columns == 2:
                check_pair_frames(path, column_numpy(t["i"]), column_numpy(t["j"]), n_frames, first)
            first += t.num_rows


def read_pairs(
    path: Path, columns: list[str] | None = None, n_frames: int | None = None
) -> dict[str, np.ndarray]:
    """Columns of ``pairs.parquet`` (either version; default: those its schema names) as numpy,
    within the bounds of ``layout.tables``; ``kind`` becomes a bool ``high``. ``i`` and ``j``,
    when read, must be frames of the sequence: ``0..n_frames - 1``, by default the rows of the
    ``frames.parquet`` beside it (a ``PairsError`` naming the first pair that is not)."""
    with _open(path) as f:
        t = f.read(columns)
    out: dict[str, np.ndarray] = {}
    for n in t.column_names:
        col = t.column(n)
        if n == "kind":
            out["high"] = kind_is_high(col, path)
        else:
            out[n] = column_numpy(col)
    if n_frames is None:
        n_frames = frame_count_beside(path)
    if n_frames is not None and "i" in out and "j" in out:
        check_pair_frames(path, out["i"], out["j"], n_frames)
    return out


def kind_is_high(col: pa.ChunkedArray, path: Path | None = None) -> np.ndarray:
    """A ``kind`` column (dictionary or string) as bool ``(P,)``: True for ``high``."""
    if pa.types.is_dictionary(col.type):
        parts = []
        for chunk in col.chunks:
            names = np.asarray(chunk.dictionary.to_pylist(), dtype=object)
            idx = column_numpy(pa.chunked_array([chunk.indices], type=chunk.indices.type))
            if idx.size and (idx.min() < 0 or idx.max() >= names.size):
                raise PairsError(
                    f"kind holds index {int(idx.max() if idx.max() >= names.size else idx.min())}"
                    f", outside its dictionary of {names.size}",
                    path=path,
                    hint="rebuild: zjhvo build-pairs --overwrite",
                )
            parts.append(names[idx] == "high")
        return np.concatenate(parts) if parts else np.zeros(0, bool)
    return np.asarray(col.to_numpy(zero_copy_only=False)) == "high"


def count_pairs(path: Path) -> int:
    """Rows of ``pairs.parquet`` (from its footer, nothing else read)."""
    with _open(path) as f:
        return f.rows


def iter_pair_batches(path: Path, batch_rows: int = 1 << 20) -> Iterator[pa.RecordBatch]:
    """The pairs a row group at a time (each within the bounds), in batches of ``batch_rows``."""
    with _open(path) as f:
        for g in range(f.metadata.num_row_groups):
            t = f.read(row_groups=[g])
            yield from t.to_batches(max_chunksize=batch_rows)
