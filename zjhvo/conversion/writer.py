"""Write one sequence under a temporary folder; publish it with a single rename when complete."""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import layout
from ..errors import OutputError
from ..schema import SCHEMA_VERSION, table_columns

_ARROW = {
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
    "string": pa.string(),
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
    schema = arrow_schema(name, metadata)
    arrays = [
        pa.array(
            np.asarray(columns[f.name]) if f.type != pa.string() else list(columns[f.name]),
            type=f.type,
        )
        for f in schema
    ]
    table = pa.Table.from_arrays(arrays, schema=schema)
    with layout.atomic_output(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


class ImageStore:
    """Appends encoded images per camera to ``images.h5`` in batches (bounded memory); each camera
    group says how its images are encoded (``describe``)."""

    def __init__(self, path: Path, cameras: tuple[str, ...], batch: int = 64) -> None:
        self.f = h5py.File(path, "w")
        self.f.attrs["schema_version"] = SCHEMA_VERSION
        self.f.attrs["cameras"] = json.dumps(list(cameras))
        self.cameras = cameras
        self.n = 0
        self.batch = batch
        self._buf: list[tuple[dict[str, bytes], dict[str, int]]] = []
        vlen = h5py.vlen_dtype(np.uint8)
        self._jpeg = {
            c: self.f.create_dataset(
                f"{c}/jpeg", shape=(0,), maxshape=(None,), dtype=vlen, chunks=(64,)
            )
            for c in cameras
        }
        self._t = {
            c: self.f.create_dataset(
                f"{c}/t_ns", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(4096,)
            )
            for c in cameras
        }

    def describe(self, cam: str, codec: str, encoded_by: str, **extra: Any) -> None:
        """Record a camera's codec (``jpeg``/``png``), who encoded it (``source``/``zjhvo``) and
        extras (``quality``, ``raw_encoding``) as attributes of its group."""
        g = self.f[cam]
        g.attrs["codec"] = codec
        g.attrs["encoded_by"] = encoded_by
        for k, v in extra.items():
            g.attrs[k] = v

    def append(self, jpegs: dict[str, bytes], stamps: dict[str, int]) -> int:
        """Queue one frame; returns its frame number."""
        self._buf.append((jpegs, stamps))
        k = self.n + len(self._buf) - 1
        if len(self._buf) >= self.batch:
            self.flush()
        return k

    def flush(self) -> None:
        if not self._buf:
            return
        a, b = self.n, self.n + len(self._buf)
        for c in self.cameras:
            ds, ts = self._jpeg[c], self._t[c]
            ds.resize((b,))
            ts.resize((b,))
            arr = np.empty(len(self._buf), dtype=object)
            for i, (j, _) in enumerate(self._buf):
                arr[i] = np.frombuffer(j[c], dtype=np.uint8)
            if len({x.size for x in arr}) > 1:
                ds[a:b] = arr
            else:  # h5py would read equal-length rows as one 2-D array: write them one by one
                for i, x in enumerate(arr):
                    ds[a + i] = x
            ts[a:b] = np.array([s[c] for _, s in self._buf], dtype=np.int64)
        self.n = b
        self._buf.clear()

    def close(self) -> None:
        self.flush()
        self.f.close()


class SequenceDraft:
    """A sequence being written under ``<root>/.tmp-<name>-<id>``; ``publish`` makes it visible."""

    def __init__(self, root: Path, name: str) -> None:
        self.root = root
        self.name = name
        self.dir = root / (
            f"{layout.TMP_PREFIX}{name}-{layout.host_id()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        )
        try:
            self.dir.mkdir()
        except OSError as err:
            raise OutputError(f"cannot create a folder: {err.strerror}", path=self.dir) from err

    def write_json(self, filename: str, doc: dict[str, Any]) -> None:
        layout.atomic_write_text(
            self.dir / filename, json.dumps(doc, indent=2, default=_json_default) + "\n"
        )

    def publish(self, overwrite: bool) -> Path:
        """Checksum everything, then swap the draft into place (old copy removed only after)."""
        layout.write_checksums(self.dir)
        final = self.root / self.name
        old = None
        if final.exists():
            if not overwrite:
                raise OutputError(
                    "sequence exists already", path=final, hint="pass --overwrite to replace it"
                )
            old = self.root / f"{layout.OLD_PREFIX}{self.name}-{uuid.uuid4().hex[:6]}"
            os.rename(final, old)
        os.rename(self.dir, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def discard(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot write {type(o).__name__} to JSON")
