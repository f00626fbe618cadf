"""The image store ``images.h5``: writer and reader, schema version 2 (and version 1 for reading).

Version 2, per camera group ``/<cam>/``:

- ``bytes``: 1-D uint8, the encoded images concatenated in frame order (chunked, unfiltered);
- ``offsets``: int64 ``(N + 1,)``, image k is ``bytes[offsets[k]:offsets[k + 1]]``;
- ``t_ns``: int64 ``(N,)``, the camera's own stamp of each frame;
- attributes ``codec`` (``jpeg``/``png``), ``encoded_by`` (``source``/``zjhvo``) and, for
  images zjhvo encoded, ``quality`` and ``raw_encoding``.

Version 1 kept each image as one element of a vlen-uint8 dataset ``/<cam>/jpeg``; it is read
(through h5py, element by element) only to validate and to migrate it.

Reads use public HDF5 calls only: the file position of each chunk of ``bytes`` comes from
``H5Dget_chunk_info_by_coord`` (h5py ``DatasetID.get_chunk_info_by_coord``; a contiguous dataset:
``get_offset``), checked once per process, then image k is one ``os.pread`` per chunk it spans.
Where the storage does not allow that (filters, unallocated chunks, a check that fails) the read
is an h5py slice, which is always right, only slower.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import LayoutError, ZjhvoError
from ..inputs import require_regular
from .schema import SCHEMA_VERSION

CODECS = ("jpeg", "png")
CHUNK_BYTES = 1 << 20


def local_dataset(f: h5py.File | h5py.Group, name: str, path: Path) -> h5py.Dataset:
    """The dataset ``name`` of ``f`` if its data lives inside the file: every link on the way a
    hard link (no external or soft link), not virtual, no external storage; else ``LayoutError``."""
    node: h5py.Group | h5py.Dataset = f
    parts = [p for p in name.split("/") if p]
    for k, part in enumerate(parts):
        link = node.get(part, getlink=True)
        here = "/" + "/".join(parts[: k + 1])
        if link is None:
            raise LayoutError(f"no {here} in images.h5", path=path, hint="re-convert the sequence")
        if not isinstance(link, h5py.HardLink):
            raise LayoutError(
                f"{here} is {'an' if type(link).__name__[0] in 'AEIOU' else 'a'} "
                f"{type(link).__name__} (a link to data outside the file is refused)",
                path=path,
                hint="re-convert the sequence; never link data into a root",
            )
        node = node[part]
    if not isinstance(node, h5py.Dataset):
        raise LayoutError(f"/{name} is not a dataset", path=path)
    if node.is_virtual or node.external:
        raise LayoutError(
            f"/{name} keeps its data outside the file (virtual or external storage): refused",
            path=path,
        )
    return node


def _attr_str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def group_codec(g: h5py.Group, path: Path) -> str:
    """A camera group's ``codec`` attribute (``jpeg`` where absent, as in early version-1 files)."""
    c = _attr_str(g.attrs.get("codec", "jpeg"))
    if c not in CODECS:
        raise LayoutError(
            f"camera {g.name.strip('/')} stores images as {c!r}; this zjhvo reads jpeg and png",
            path=path,
            hint="upgrade zjhvo",
        )
    return c


def file_version(f: h5py.File) -> int:
    """The schema version an ``images.h5`` was written with (its ``schema_version`` attribute;
    ``LayoutError`` when that is no integer)."""
    v = f.attrs.get("schema_version")
    if v is None:
        return 1
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise LayoutError(
            f"images.h5's schema_version attribute is {v!r}, not an integer", path=Path(f.filename)
        )
    return int(v)


def max_image_bytes(width: int, height: int) -> int:
    """The most bytes one stored image of ``width x height`` may have: 8 per pixel (16-bit RGBA
    uncompressed) and 1 MiB of headers, well above any JPEG or PNG of it."""
    return 8 * width * height + (1 << 20)


def chunk_size_for(batch_bytes: int) -> int:
    """Chunk size of a camera's ``bytes``: about an eighth of its first batch of images, a power
    of two between 16 KiB and 1 MiB. HDF5 allocates the last chunk whole, so small images get
    small chunks (a 100 KB sequence stays near 100 KB); an image spans at most a few chunks."""
    want = max(1, batch_bytes // 8)
    return int(min(CHUNK_BYTES, max(1 << 14, 1 << (want - 1).bit_length())))


class ImageWriter:
    """Appends encoded images per camera to a new ``images.h5`` (schema 2) in batches of
    ``batch`` frames (bounded memory); ``describe`` records each camera's codec. ``chunk_bytes``
    (default: ``chunk_size_for`` the first batch) sets the chunks of ``bytes``."""

    def __init__(
        self,
        path: Path,
        cameras: tuple[str, ...],
        batch: int = 64,
        chunk_bytes: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.f = h5py.File(self.path, "w")
        self.f.attrs["schema_version"] = SCHEMA_VERSION
        self.f.attrs["cameras"] = json.dumps(list(cameras))
        self.cameras = cameras
        self.n = 0
        self.batch = batch
        self._buf: list[tuple[dict[str, bytes], dict[str, int]]] = []
        self._end = dict.fromkeys(cameras, 0)
        self._chunk_bytes = chunk_bytes
        self._bytes: dict[str, h5py.Dataset] = {}  # made at the first flush (chunk size)
        self._off, self._t = {}, {}
        for c in cameras:
            g = self.f.create_group(c)
            self._off[c] = g.create_dataset(
                "offsets", shape=(1,), maxshape=(None,), dtype=np.int64, chunks=(1024,)
            )
            self._off[c][0] = 0
            self._t[c] = g.create_dataset(
                "t_ns", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(1024,)
            )

    def describe(self, cam: str, codec: str, encoded_by: str, **extra: Any) -> None:
        """Record a camera's codec (``jpeg``/``png``), who encoded it (``source``/``zjhvo``) and
        extras (``quality``, ``raw_encoding``) as attributes of its group."""
        g = self.f[cam]
        g.attrs["codec"] = codec
        g.attrs["encoded_by"] = encoded_by
        for k, v in extra.items():
            g.attrs[k] = v

    def append(self, images: dict[str, bytes], stamps: dict[str, int]) -> int:
        """Queue one frame (each camera's encoded bytes and stamp); returns its frame number."""
        self._buf.append((images, stamps))
        k = self.n + len(self._buf) - 1
        if len(self._buf) >= self.batch:
            self.flush()
        return k

    def flush(self) -> None:
        if not self._buf:
            return
        a, b = self.n, self.n + len(self._buf)
        for c in self.cameras:
            parts = [im[c] for im, _ in self._buf]
            sizes = np.fromiter((len(p) for p in parts), np.int64, len(parts))
            start = self._end[c]
            ends = start + np.cumsum(sizes)
            data = np.frombuffer(b"".join(parts), np.uint8)
            ds = self._bytes_of(c, data.size)
            ds.resize((int(ends[-1]),))
            if data.size:
                ds[start : int(ends[-1])] = data
            self._off[c].resize((b + 1,))
            self._off[c][a + 1 : b + 1] = ends
            self._t[c].resize((b,))
            self._t[c][a:b] = np.fromiter((s[c] for _, s in self._buf), np.int64, len(parts))
            self._end[c] = int(ends[-1])
        self.n = b
        self._buf.clear()

    def _bytes_of(self, cam: str, first_batch: int) -> h5py.Dataset:
        ds = self._bytes.get(cam)
        if ds is None:
            chunk = self._chunk_bytes or chunk_size_for(first_batch)
            ds = self._bytes[cam] = self.f[cam].create_dataset(
                "bytes", shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(chunk,)
            )
        return ds

    def close(self) -> None:
        if self.f.id.valid:
            self.flush()
            for c in self.cameras:  # a store without images still has every dataset
                self._bytes_of(c, 0)
            self.f.close()

    def abandon(self) -> None:
        """Close without flushing (the file is being discarded)."""
        if self.f.id.valid:
            self.f.close()


class _Camera:
    """One camera of an open version-2 file: its offsets and where its chunks lie in the file."""

    def __init__(self, f: h5py.File, cam: str, path: Path, max_images: int | None = None) -> None:
        self.name = cam
        self.ds = local_dataset(f, f"{cam}/bytes", path)
        bad = functools.partial(
            LayoutError, path=path, hint="re-convert the sequence; run zjhvo validate"
        )
        if self.ds.ndim != 1 or self.ds.dtype != np.uint8:
            raise bad(f"camera {cam}: bytes are {self.ds.shape} {self.ds.dtype}, not 1-D uint8")
        off = local_dataset(f, f"{cam}/offsets", path)
        if off.ndim != 1 or off.dtype.kind not in "iu":
            raise bad(f"camera {cam}: offsets are {off.shape} {off.dtype}, not 1-D integers")
        if max_images is not None and off.shape[0] > max_images + 1:
            raise bad(
                f"camera {cam}: offsets declare {off.shape[0] - 1} images, more than the "
                f"{max_images} frames of the sequence"
            )
        offsets = off[:].astype(np.int64)
        self.codec = group_codec(f[cam], path)
        self.n = offsets.size - 1
        if (
            offsets.size < 1
            or offsets[0] != 0
            or offsets[-1] != self.ds.shape[0]
            or np.any(np.diff(offsets) < 0)
        ):
            raise bad(
                f"camera {cam}: offsets do not describe its bytes (not 0..{self.ds.shape[0]}, "
                "non-decreasing)"
            )
        unwritten = _unwritten_chunks(self.ds)
        if unwritten:
            raise bad(
                f"camera {cam}: {unwritten} chunks of its bytes were never written (the offsets "
                "claim data the file does not hold)"
            )
        # where the chunk data lie: -1 not looked up yet, -2 not readable by offset
        self.chunk = self.ds.chunks[0] if self.ds.chunks else 0
        self.contiguous: int | None = None
        self.direct = self.ds.compression is None and not self.ds.shuffle and not self.ds.fletcher32
        if self.direct and not self.chunk:
            off = self.ds.id.get_offset()
            self.contiguous = None if off is None else int(off)
            self.direct = self.contiguous is not None
        n_chunks = -(-self.ds.shape[0] // self.chunk) if self.chunk else 0
        # Python ints, not numpy scalars: the read path runs once per image
        self.file_pos: list[int] = [-1] * n_chunks
        self.bounds: list[int] = offsets.tolist()

    def _chunk_pos(self, c: int) -> int:
        p = self.file_pos[c]
        if p == -1:
            info = self.ds.id.get_chunk_info_by_coord((c * self.chunk,))
            ok = (
                info.byte_offset is not None
                and info.filter_mask == 0
                and info.size == self.chunk * self.ds.dtype.itemsize
            )
            p = int(info.byte_offset) if ok else -2
            self.file_pos[c] = p
        return p

    def read_direct(self, fd: int, a: int, b: int) -> bytes | None:
        """Bytes ``[a, b)`` of the dataset by ``pread``, or None where storage does not allow."""
        if not self.direct:
            return None
        if self.contiguous is not None:
            return os.pread(fd, b - a, self.contiguous + a)
        if b == a:
            return b""
        C = self.chunk
        c0, c1 = a // C, (b - 1) // C
        if c0 == c1:  # the common case: one chunk, one pread
            p = self.file_pos[c0]
            if p == -1:
                p = self._chunk_pos(c0)
            return None if p < 0 else os.pread(fd, b - a, p + a % C)
        pieces = []
        for c in range(c0, c1 + 1):
            p = self._chunk_pos(c)
            if p < 0:
                return None
            lo, hi = max(a, c * C), min(b, (c + 1) * C)
            pieces.append(os.pread(fd, hi - lo, p + lo - c * C))
        return b"".join(pieces)


def _unwritten_chunks(ds: h5py.Dataset) -> int:
    """How many chunks of ``ds`` were never written (a resized dataset reads them as zeros);
    for contiguous storage, 1 when none was allocated although the dataset is not empty."""
    if ds.chunks:
        return -(-ds.shape[0] // ds.chunks[0]) - int(ds.id.get_num_chunks())
    return int(ds.shape[0] > 0 and ds.id.get_storage_size() == 0)


def check_camera(f: h5py.File, cam: str, path: Path, max_images: int | None = None) -> np.ndarray:
    """The image sizes (bytes) of ``cam`` in a version-2 file, after checking its datasets (inside
    the file, 1-D, fully written), its codec and that its offsets describe its bytes (at most
    ``max_images`` of them); ``LayoutError`` otherwise."""
    return np.diff(np.asarray(_Camera(f, cam, path, max_images).bounds, np.int64))


class ImageReader:
    """Reads images of one version-2 ``images.h5``: ``read(cam, k)`` is the stored bytes of frame
    k. Holds an h5py handle and a raw fd; make one per process (``Sequence`` does, after a fork)."""

    def __init__(self, path: str | Path, max_images: int | None = None) -> None:
        self.path = Path(path)
        self.max_images = max_images  # a camera declaring more images is refused
        try:
            require_regular(self.path)
            self.f = h5py.File(self.path, "r", rdcc_nbytes=4 << 20)
        except OSError as err:
            raise LayoutError(f"cannot open images.h5: {err}", path=self.path) from err
        version = file_version(self.f)
        if version != SCHEMA_VERSION:
            self.f.close()
            raise LayoutError(
                f"images.h5 has schema version {version}, this reader reads {SCHEMA_VERSION}",
                path=self.path,
                hint=f"run `zjhvo migrate {self.path.parent.parent}`",
            )
        self.fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        self._cams: dict[str, _Camera] = {}

    def camera(self, cam: str) -> _Camera:
        c = self._cams.get(cam)
        if c is None:
            if cam not in self.f:
                raise LayoutError(f"no camera {cam!r} in images.h5", path=self.path)
            c = self._cams[cam] = _Camera(self.f, cam, self.path, self.max_images)
            self._verify(c)
        return c

    def _verify(self, c: _Camera) -> None:
        """Compare the direct reads of the first and last image with h5py's; on any mismatch the
        camera is read through h5py only."""
        for k in {0, c.n - 1} if c.n else set():
            a, b = c.bounds[k], c.bounds[k + 1]
            got = c.read_direct(self.fd, a, b)
            if got is not None and got != c.ds[a:b].tobytes():
                c.direct = False

    def codec(self, cam: str) -> str:
        return self.camera(cam).codec

    def attrs(self, cam: str) -> dict[str, Any]:
        """The camera group's attributes (codec, encoded_by, quality, raw_encoding)."""
        self.camera(cam)
        return camera_attrs(self.f[cam])

    def count(self, cam: str) -> int:
        return self.camera(cam).n

    def t_ns(self, cam: str) -> np.ndarray:
        return local_dataset(self.f, f"{cam}/t_ns", self.path)[:]

    def read(self, cam: str, k: int) -> np.ndarray:
        """The stored bytes of ``cam``'s image ``k`` as a uint8 array."""
        c = self._cams.get(cam) or self.camera(cam)
        k = int(k)
        if not 0 <= k < c.n:
            raise IndexError(f"frame {k} out of range 0..{c.n - 1} for camera {cam}")
        a, b = c.bounds[k], c.bounds[k + 1]
        raw = c.read_direct(self.fd, a, b)
        if raw is None or len(raw) != b - a:
            return c.ds[a:b]
        return np.frombuffer(raw, np.uint8)

    def is_open(self, cam: str) -> bool:
        """Whether ``cam`` has been opened (and checked) in this reader."""
        return cam in self._cams

    def close(self) -> None:
        if self.f.id.valid:
            self.f.close()
        os.close(self.fd)


def v1_images(f: h5py.File, cam: str, path: Path) -> h5py.Dataset:
    """The vlen dataset ``/<cam>/jpeg`` of a version-1 file (``ds[k]`` is image k's bytes)."""
    return local_dataset(f, f"{cam}/jpeg", path)


def camera_attrs(g: h5py.Group) -> dict[str, Any]:
    """A camera group's attributes as plain Python values."""
    out: dict[str, Any] = {}
    for k, v in g.attrs.items():
        if isinstance(v, bytes):
            v = v.decode()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


def check_store(
    path: Path,
    cams: list[str],
    n: int | None,
    version: int,
    image_sizes: Mapping[str, tuple[int, int]] | None = None,
) -> list[str]:
    """Findings for ``images.h5`` of schema ``version``: every camera's datasets inside the file,
    one image and one stamp per frame (shapes checked before anything is read), offsets that
    describe fully written bytes, stamps increasing; with ``image_sizes`` (camera: width,
    height), no image larger than ``max_image_bytes`` of its size."""
    out: list[str] = []
    try:
        require_regular(path)
        with h5py.File(path, "r") as h:
            if file_version(h) != version:
                out.append(f"schema version {file_version(h)}, sequence.json says {version}")
                return out
            for c in cams:
                try:
                    ts = local_dataset(h, f"{c}/t_ns", path)
                    if ts.ndim != 1 or ts.dtype.kind not in "iu":
                        out.append(f"camera {c}: t_ns is {ts.shape} {ts.dtype}, not 1-D integers")
                        continue
                    if version == 1:
                        count = v1_images(h, c, path).shape[0]
                        sizes = None
                    else:
                        sizes = check_camera(h, c, path, n)
                        count = sizes.size
                except ZjhvoError as err:
                    out.append(f"camera {c}: {err.problem}")
                    continue
                if n is not None and (count != n or ts.shape[0] != n):
                    out.append(f"camera {c}: {count} images, {ts.shape[0]} stamps for {n} frames")
                    continue  # a length that does not fit is not read
                stamps = ts[:]
                if stamps.size > 1 and not np.all(np.diff(stamps) > 0):
                    out.append(f"camera {c}: t_ns is not strictly increasing")
                wh = (image_sizes or {}).get(c)
                if sizes is not None and sizes.size and wh is not None:
                    k = int(np.argmax(sizes))
                    if sizes[k] > max_image_bytes(*wh):
                        out.append(
                            f"camera {c}: image {k} claims {sizes[k]} bytes, more than a "
                            f"{wh[0]}x{wh[1]} image can take"
                        )
    except (OSError, ZjhvoError) as err:
        out.append(f"unreadable: {err.problem if isinstance(err, ZjhvoError) else err}")
    return out


@contextlib.contextmanager
def camera_images(path: Path, cam: str, version: int) -> Iterator[tuple[Callable[[int], Any], str]]:
    """(read(k) -> image k's bytes, codec) of one camera of an ``images.h5`` of ``version``."""
    if version == 1:
        with h5py.File(path, "r") as f:
            yield v1_images(f, cam, path).__getitem__, group_codec(f[cam], path)
        return
    r = ImageReader(path)
    try:
        yield (lambda k: r.read(cam, k)), r.codec(cam)
    finally:
        r.close()
