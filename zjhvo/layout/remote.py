"""A root behind a URL, read through ``zjhvo.storage``: its small files mirrored into the local
cache and checked by the same readers as a folder's, its images fetched by range.

``RemoteRoot(storage)`` reads ``zjhvo.json`` (one GET) and keys the cache by its bytes
(``storage.cache``). A sequence's documents and tables are fetched together the first time it
is opened (``sequence_dir``), into ``files/<sequence>/``, and from then on ``Sequence`` reads
them as files. ``images.h5`` is never downloaded: ``RemoteImageReader`` opens its HDF5 metadata
once per camera through a block-cached ``RangeFile``, checks it as ``ImageReader`` does (no
filter, no link, chunks as zjhvo writes them, offsets that describe the bytes), records each
camera's image bounds and chunk positions in ``index/`` (so every later process and DataLoader
worker skips HDF5 entirely), then serves image k by one ranged GET of the chunk bytes it spans,
with ``If-Match`` on the version it indexed: an object rewritten meanwhile is a
``StorageError``, never another image.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import LayoutError, NotARootError, StorageError, ZjhvoError
from ..inputs import MAX_DOCUMENT_BYTES
from ..storage.base import Storage
from ..storage.cache import DEFAULT_BUDGET_BYTES, BlobCache, digest, root_cache, write_file
from .names import CALIBRATION, CHECKSUMS, FRAMES, IMAGES, MANIFEST, PAIRS, POSES, SEQUENCE_JSON

log = logging.getLogger(__name__)

#: The files a reader needs of a sequence, with the most bytes each may have (checked from the
#: store's HEAD, before a byte is fetched; the readers then apply their own bounds).
MAX_TABLE_BYTES = 1 << 30
SEQUENCE_FILES = {
    SEQUENCE_JSON: MAX_DOCUMENT_BYTES,
    CALIBRATION: MAX_DOCUMENT_BYTES,
    FRAMES: MAX_TABLE_BYTES,
    POSES: MAX_TABLE_BYTES,
    PAIRS: MAX_TABLE_BYTES,
    CHECKSUMS: MAX_DOCUMENT_BYTES,
}
_COMPLETE = ".fetched"
#: Neighbouring ranges closer than this are fetched as one (the gap is read and dropped).
MERGE_GAP_BYTES = 4096
_INDEX_VERSION = 1


def merge_ranges(
    ranges: Iterable[tuple[int, int]], gap: int = MERGE_GAP_BYTES
) -> list[tuple[int, int]]:
    """Sorted ``[a, b)`` ranges with those at most ``gap`` apart joined."""
    out: list[list[int]] = []
    for a, b in sorted(r for r in ranges if r[1] > r[0]):
        if out and a <= out[-1][1] + gap:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _within(
    pieces: list[tuple[int, int]], merged: list[tuple[int, int]]
) -> list[tuple[int, int, int]]:
    """Where each file range of ``pieces`` lies in the ``merged`` ranges (sorted, disjoint, as
    ``merge_ranges`` gives, each piece inside one): ``(index, start, end)`` in that range."""
    starts = [a for a, _ in merged]
    out = []
    for a, b in pieces:
        m = int(np.searchsorted(starts, a, side="right")) - 1
        out.append((m, a - merged[m][0], b - merged[m][0]))
    return out


class RemoteRoot:
    """The cache-side half of a ``Root`` on object storage (see the module docstring)."""

    def __init__(
        self, storage: Storage, cache_bytes: int | None = None, cache_home: Path | None = None
    ) -> None:
        self.storage = storage
        try:
            manifest = storage.read(MANIFEST, MAX_DOCUMENT_BYTES)
        except LayoutError as err:
            raise self._not_a_root() from err
        self.folder = root_cache(storage.url, manifest, cache_home)
        self.files = self.folder / "files"
        path = self.files / MANIFEST
        if not path.is_file():
            write_file(path, manifest)
        budget = DEFAULT_BUDGET_BYTES if cache_bytes is None else int(cache_bytes)
        self.blobs = BlobCache(self.folder / "blobs", budget)

    def _not_a_root(self) -> ZjhvoError:
        try:
            missing = getattr(self.storage, "bucket_missing", lambda: False)()
        except StorageError as err:
            return err
        if missing:
            return StorageError(
                "no such bucket",
                path=self.storage.url,
                hint="check the bucket's name and endpoint_url in storage_options",
            )
        return NotARootError(
            "no zjhvo.json here",
            path=self.storage.url,
            hint="give the URL that zjhvo convert -o wrote (the folder that holds zjhvo.json)",
        )

    def shown(self, err: ZjhvoError) -> ZjhvoError:
        """``err`` naming the object's URL instead of its copy in the cache."""
        if err.path and err.path.startswith(str(self.files)):
            rel = err.path[len(str(self.files)) :].lstrip("/")
            return err.with_context(path=self.storage.where(rel) if rel else self.storage.url)
        return err

    def sequence_dir(self, name: str) -> Path:
        """``files/<name>``, holding the sequence's documents and tables (fetched once)."""
        folder = self.files / name
        if (folder / _COMPLETE).is_file():
            return folder
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(len(SEQUENCE_FILES)) as pool:
            heads = pool.map(lambda f: self.storage.head(f"{name}/{f}"), SEQUENCE_FILES)
            metas = dict(zip(SEQUENCE_FILES, heads, strict=True))
        wanted = {f: m for f, m in metas.items() if m is not None}
        for f, m in wanted.items():
            if m.size > SEQUENCE_FILES[f]:
                raise LayoutError(
                    f"is {m.size} bytes, more than the {SEQUENCE_FILES[f]} a {f} may have",
                    path=self.storage.where(f"{name}/{f}"),
                    hint="re-convert the sequence",
                )
        files = list(wanted)
        got = self._fetch_whole(name, files, [wanted[f] for f in files])
        for f, data in zip(files, got, strict=True):
            write_file(folder / f, data)
        if SEQUENCE_JSON in wanted:  # else Sequence says the sequence is incomplete
            write_file(
                folder / _COMPLETE, json.dumps({f: m.etag for f, m in wanted.items()}).encode()
            )
        else:
            folder.mkdir(parents=True, exist_ok=True)
        return folder

    def _fetch_whole(self, name: str, files: list[str], metas: list[Any]) -> list[bytes]:
        """Each file whole, concurrently (one GET each, pinned to the version seen)."""
        if not files:
            return []

        def one(k: int) -> bytes:
            m = metas[k]
            if m.size == 0:
                return b""
            return self.storage.read_ranges(f"{name}/{files[k]}", [(0, m.size)], m.etag)[0]

        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(len(files)) as pool:
            return list(pool.map(one, range(len(files))))

    def image_reader(self, name: str, max_images: int | None) -> RemoteImageReader:
        return RemoteImageReader(self, name, max_images)


class _RemoteCamera:
    """One camera's image bounds and where each chunk of its bytes lies in ``images.h5``."""

    def __init__(
        self,
        name: str,
        bounds: np.ndarray,
        chunk_pos: np.ndarray,
        chunk: int,
        contiguous: int | None,
        attrs: dict[str, Any],
        direct: bool,
    ) -> None:
        self.name = name
        self.bounds: list[int] = bounds.astype(np.int64).tolist()
        self.chunk_pos: list[int] = chunk_pos.astype(np.int64).tolist()
        self.n = len(self.bounds) - 1
        self.chunk, self.contiguous, self.direct = int(chunk), contiguous, direct
        self.attrs = attrs
        self.codec = str(attrs.get("codec", "jpeg"))

    def pieces(self, k: int) -> list[tuple[int, int]] | None:
        """The file ranges holding image k, in order (None: not readable by range)."""
        if not self.direct:
            return None
        from .images import chunk_ranges

        a, b = self.bounds[k], self.bounds[k + 1]
        return chunk_ranges(a, b, self.chunk, self.contiguous, self.chunk_pos.__getitem__)


class RemoteImageReader:
    """``ImageReader``'s interface for a remote ``images.h5`` (see the module docstring)."""

    def __init__(self, remote: RemoteRoot, sequence: str, max_images: int | None) -> None:
        self.remote, self.sequence, self.max_images = remote, sequence, max_images
        self.object = f"{sequence}/{IMAGES}"
        self.where = remote.storage.where(self.object)
        meta = remote.storage.head(self.object)
        if meta is None:
            raise LayoutError("no images.h5", path=self.where, hint="re-convert the sequence")
        self.size, self.etag = meta.size, meta.etag
        self.index = remote.folder / "index" / sequence
        self._tag = digest(f"{self.etag}:{self.size}")[:16]
        self._h5: Any = None
        self._cams: dict[str, _RemoteCamera] = {}
        self._ready: dict[tuple[str, int], bytes] = {}
        self._pending: dict[tuple[str, int], list[tuple[Any, int, int]]] = {}

    # -- HDF5 metadata, once per camera and cache ------------------------------------------
    def _file(self) -> Any:
        if self._h5 is None:
            import h5py

            from ..storage.rangefile import RangeFile
            from .images import file_version
            from .schema import SCHEMA_VERSION

            raw = RangeFile(self.remote.storage, self.object, self.size, self.etag)
            try:
                self._h5 = h5py.File(raw, "r")
            except OSError as err:
                raise LayoutError(f"cannot open images.h5: {err}", path=self.where) from err
            version = file_version(self._h5)
            if version != SCHEMA_VERSION:
                raise LayoutError(
                    f"images.h5 has schema version {version}, this reader reads {SCHEMA_VERSION}",
                    path=self.where,
                    hint="run zjhvo migrate on a copy in a folder, then upload it",
                )
        return self._h5

    def _index_files(self, cam: str) -> tuple[Path, Path]:
        base = self.index / f"{cam}-{self._tag}"
        return base.with_suffix(".json"), base.with_suffix(".npy")

    def _load_index(self, cam: str) -> _RemoteCamera | None:
        meta_path, arr_path = self._index_files(cam)
        try:
            meta = json.loads(meta_path.read_text())
            arrays = np.load(arr_path, allow_pickle=False)
        except (OSError, ValueError):
            return None
        if meta.get("version") != _INDEX_VERSION or arrays.ndim != 1:
            return None
        nb = int(meta["n_bounds"])
        return _RemoteCamera(
            cam,
            arrays[:nb],
            arrays[nb:],
            meta["chunk"],
            meta["contiguous"],
            meta["attrs"],
            meta["direct"],
        )

    def _build_index(self, cam: str) -> _RemoteCamera:
        from .images import _Camera, read_all

        f = self._file()
        if cam not in f:
            raise LayoutError(f"no camera {cam!r} in images.h5", path=self.where)
        c = _Camera(f, cam, self.where, self.max_images, size=self.size)
        n_chunks = len(c.file_pos)
        pos = np.asarray([c._chunk_pos(k) for k in range(n_chunks)], np.int64)
        out = _RemoteCamera(
            cam, np.asarray(c.bounds), pos, c.chunk, c.contiguous, dict(c.attrs), c.direct
        )
        for k in {0, out.n - 1} if out.n else set():  # ranged reads equal h5py's, or h5py only
            a, b = out.bounds[k], out.bounds[k + 1]
            if (
                self._fetch_pieces(out, [k]).get(k)
                != read_all(c.ds, self.where, slice(a, b)).tobytes()
            ):
                out.direct = False
        meta = {
            "version": _INDEX_VERSION,
            "n_bounds": out.n + 1,
            "chunk": out.chunk,
            "contiguous": out.contiguous,
            "attrs": out.attrs,
            "direct": out.direct,
        }
        meta_path, arr_path = self._index_files(cam)
        import io

        buf = io.BytesIO()
        np.save(buf, np.concatenate([np.asarray(out.bounds, np.int64), pos]), allow_pickle=False)
        write_file(arr_path, buf.getvalue())
        write_file(meta_path, json.dumps(meta).encode())
        return out

    def camera(self, cam: str) -> _RemoteCamera:
        c = self._cams.get(cam)
        if c is None:
            c = self._load_index(cam) or self._build_index(cam)
            if self.max_images is not None and c.n != self.max_images:
                raise LayoutError(
                    f"camera {cam}: offsets declare {c.n} images, not the {self.max_images} "
                    "frames of the sequence",
                    path=self.where,
                    hint="re-convert the sequence",
                )
            self._cams[cam] = c
        return c

    # -- image bytes -------------------------------------------------------------------------
    def _key(self, cam: str, k: int) -> str:
        return f"{self.remote.storage.url}|{self.object}|{self.etag}|{cam}|{k}"

    def _fetch_pieces(self, c: _RemoteCamera, frames: Sequence[int]) -> dict[int, bytes]:
        """Images ``frames`` of camera ``c`` by ranged GETs, neighbours coalesced, concurrent."""
        wanted = {k: c.pieces(k) for k in frames}
        merged = merge_ranges(r for p in wanted.values() if p for r in p)
        got = self.remote.storage.read_ranges(self.object, merged, self.etag, fast=True)
        return {
            k: b"".join(got[m][lo:hi] for m, lo, hi in _within(pieces, merged))
            for k, pieces in wanted.items()
            if pieces is not None
        }

    def prefetch(self, items: Iterable[tuple[str, int]]) -> None:
        """Start fetching these ``(camera, frame)`` images together (concurrent, coalesced GETs);
        ``read`` returns each as soon as its bytes are in, so the first images decode while the
        others still travel. They are kept until the next ``prefetch`` (memory holds one batch);
        the image cache answers first."""
        self._ready = {}
        self._pending = {}
        by_cam: dict[str, list[int]] = {}
        for cam, k in items:
            c = self.camera(cam)
            k = int(k)
            if not 0 <= k < c.n or (cam, k) in self._ready or k in by_cam.get(cam, ()):
                continue
            hit = self.remote.blobs.get(self._key(cam, k), c.bounds[k + 1] - c.bounds[k])
            if hit is not None:
                self._ready[(cam, k)] = hit
            else:
                by_cam.setdefault(cam, []).append(k)
        if not by_cam:
            return
        ranges = {cam: {k: self._cams[cam].pieces(k) for k in ks} for cam, ks in by_cam.items()}
        flat = merge_ranges(r for per in ranges.values() for p in per.values() if p for r in p)
        futures = self.remote.storage.submit_ranges(self.object, flat, self.etag)
        for cam, per in ranges.items():
            for k, pieces in per.items():
                if pieces is not None:
                    where = _within(pieces, flat)
                    self._pending[(cam, k)] = [(futures[m], lo, hi) for m, lo, hi in where]

    def _arrived(self, cam: str, k: int) -> bytes | None:
        """Image k of ``cam`` from the last ``prefetch``: waits for its GETs to come back."""
        data = self._ready.get((cam, k))
        if data is not None:
            return data
        parts = self._pending.pop((cam, k), None)
        if parts is None:
            return None
        data = b"".join(self.remote.storage.result(f, self.object)[a:b] for f, a, b in parts)
        self._ready[(cam, k)] = data
        self.remote.blobs.put(self._key(cam, k), data)
        return data

    def read(self, cam: str, k: int) -> np.ndarray:
        """The stored bytes of ``cam``'s image ``k`` as a uint8 array."""
        c = self._cams.get(cam) or self.camera(cam)
        k = int(k)
        if not 0 <= k < c.n:
            raise IndexError(f"frame {k} out of range 0..{c.n - 1} for camera {cam}")
        data = self._arrived(cam, k)
        if data is None:
            size = c.bounds[k + 1] - c.bounds[k]
            data = self.remote.blobs.get(self._key(cam, k), size)
            if data is None:
                data = self._fetch_pieces(c, [k]).get(k)
                if data is None:  # storage that ranges cannot serve: through h5py
                    from .images import local_dataset, read_all

                    ds = local_dataset(self._file(), f"{cam}/bytes", self.where)
                    return read_all(ds, self.where, slice(c.bounds[k], c.bounds[k + 1]))
                self.remote.blobs.put(self._key(cam, k), data)
        return np.frombuffer(data, np.uint8)

    def codec(self, cam: str) -> str:
        return self.camera(cam).codec

    def attrs(self, cam: str) -> dict[str, Any]:
        return dict(self.camera(cam).attrs)

    def count(self, cam: str) -> int:
        return self.camera(cam).n

    def t_ns(self, cam: str) -> np.ndarray:
        from .images import local_dataset, read_all

        self.camera(cam)
        return read_all(local_dataset(self._file(), f"{cam}/t_ns", self.where), self.where)

    def is_open(self, cam: str) -> bool:
        return cam in self._cams

    def close(self) -> None:
        if self._h5 is not None:
            try:
                self._h5.close()
            finally:
                self._h5 = None
        self._ready.clear()
        self._pending.clear()
