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
Where a check fails the read is an h5py slice, which is always right, only slower.

A store comes from elsewhere, so its storage is checked before its first read
(``check_storage``): zjhvo writes no HDF5 filter, so any filter pipeline is refused (a gzip
chunk can inflate to gigabytes, a filter HDF5 does not know makes it load a plugin); chunks must
have the lengths zjhvo's writers made (``MIN_CHUNK``, ``MAX_CHUNK_BYTES``; shorter ones only in a
dataset of at most ``MAX_SMALL_CHUNKS``), and a dataset no more data than the file holds. The
camera attributes are checked for their types (``camera_attrs``).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import LayoutError, ZjhvoError
from ..inputs import require_regular
from .schema import SCHEMA_VERSION

CODECS = ("jpeg", "png")
ENCODERS = ("source", "zjhvo")
CHUNK_BYTES = 1 << 20
#: The shortest chunks (elements) zjhvo's writers made, per dataset: ``bytes`` by
#: ``chunk_size_for`` (16 KiB; 1 MiB before it), ``offsets`` and ``t_ns`` 1024 (8192 before);
#: schema 1: ``jpeg`` 64, ``t_ns`` 4096.
MIN_CHUNK = {"bytes": 1 << 14, "offsets": 1024, "t_ns": 1024, "jpeg": 64}
#: The longest chunk (bytes as stored, a vlen element 16) any zjhvo writer made: ``CHUNK_BYTES``.
MAX_CHUNK_BYTES = CHUNK_BYTES
#: Shorter chunks than ``MIN_CHUNK`` (a store written with a small ``chunk_bytes``) are read in a
#: dataset of at most this many: HDF5's chunk lookup costs about 50 ns per chunk of the dataset
#: (``H5Dget_chunk_info_by_coord``, HDF5 2.0), so a dataset of n tiny chunks costs n**2 to read
#: (4096: under 1 s a camera; 330,000 4-byte chunks: hours).
MAX_SMALL_CHUNKS = 4096
#: A camera group's attributes: at most this many, text of at most this many characters.
MAX_CAMERA_ATTRS = 64
MAX_ATTR_CHARS = 256
#: HDF5's own filters by id (any other id is a plugin's)
_FILTER_NAMES = {
    1: "deflate",
    2: "shuffle",
    3: "fletcher32",
    4: "szip",
    5: "nbit",
    6: "scaleoffset",
}
_REPAIR = "re-convert the sequence; run zjhvo validate"


def local_dataset(f: h5py.File | h5py.Group, name: str, path: str | Path) -> h5py.Dataset:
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


def check_storage(ds: h5py.Dataset, path: str | Path, size: int | None = None) -> None:
    """``LayoutError`` unless the 1-D dataset ``ds`` is stored as zjhvo writes it, checked from
    its creation properties before any of its data is read: no filter at all; compact,
    contiguous, or chunks of ``MIN_CHUNK`` to ``MAX_CHUNK_BYTES`` (shorter ones in at most
    ``MAX_SMALL_CHUNKS`` chunks); and no more storage declared than ``path`` holds (``size``:
    its bytes, where it is no local file)."""
    dcpl = ds.id.get_create_plist()
    n_filters = dcpl.get_nfilters()
    if n_filters:
        ids = [dcpl.get_filter(k)[0] for k in range(min(n_filters, 8))]
        names = ", ".join(_FILTER_NAMES.get(i, f"filter {i}") for i in ids)
        raise LayoutError(
            f"{ds.name} is stored through HDF5 filters ({names}{', ...' * (n_filters > 8)}): "
            "zjhvo writes none and reads none (a filter can inflate a chunk without bound, or "
            "make HDF5 load a plugin); refused before reading",
            path=path,
            hint=_REPAIR,
        )
    item = ds.id.get_type().get_size()  # as stored: a vlen element is 16 bytes
    length = int(np.prod(ds.shape, dtype=np.int64)) if ds.shape else 0
    if dcpl.get_layout() == h5py.h5d.CHUNKED:
        chunk = int(np.prod(ds.chunks, dtype=np.int64))
        least = MIN_CHUNK.get(ds.name.rsplit("/", 1)[-1], 1)
        n_chunks = -(-length // chunk)
        if chunk * item > MAX_CHUNK_BYTES or (chunk < least and n_chunks > MAX_SMALL_CHUNKS):
            raise LayoutError(
                f"{ds.name} is chunked by {chunk} elements ({chunk * item} bytes), not as zjhvo "
                f"writes it ({least} elements and more, up to {MAX_CHUNK_BYTES} bytes; shorter "
                f"chunks in a dataset of at most {MAX_SMALL_CHUNKS}, not {n_chunks}); refused "
                "before reading",
                path=path,
                hint=_REPAIR,
            )
        declared = n_chunks * chunk * item
    else:
        start = ds.id.get_offset() if dcpl.get_layout() == h5py.h5d.CONTIGUOUS else None
        declared = length * item + (int(start) if start is not None else 0)
    size = os.stat(path).st_size if size is None else size
    if declared > size:
        raise LayoutError(
            f"{ds.name} declares {declared} bytes of storage, more than the file's {size}",
            path=path,
            hint=_REPAIR,
        )


def stored_dataset(f: h5py.File | h5py.Group, name: str, path: str | Path) -> h5py.Dataset:
    """``local_dataset`` of a 1-D dataset whose storage passed ``check_storage``."""
    ds = local_dataset(f, name, path)
    if ds.ndim != 1:
        raise LayoutError(f"/{name} is {ds.shape}, not 1-D", path=path, hint=_REPAIR)
    check_storage(ds, path)
    return ds


def read_all(ds: h5py.Dataset, path: str | Path, sel: Any = ()) -> Any:
    """``ds[sel]``; a ``LayoutError`` naming the dataset where HDF5 cannot read it (damage)."""
    try:
        return ds[sel]
    except OSError as err:
        raise LayoutError(
            f"{ds.name} cannot be read: {err}", path=path, hint="re-convert the sequence"
        ) from err


def _shown(v: object) -> str:
    """``repr(v)``, at most 60 characters (a value from a file: quoted, control characters
    escaped)."""
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _attr_value(g: h5py.Group, key: str, path: str | Path) -> Any:
    """One attribute of a camera group as a plain value (str, int, float or bool), its shape
    and type checked before it is read; ``LayoutError`` for anything else."""
    what = f"camera {g.name.strip('/')}: attribute {key if key.isidentifier() else _shown(key)}"
    aid = g.attrs.get_id(key)
    dt, shape = aid.dtype, aid.shape
    if shape != ():
        many = "no value" if shape is None else f"an array of {int(np.prod(shape))} {dt}"
        raise LayoutError(f"{what} is {many}, not one value", path=path, hint=_REPAIR)
    text = h5py.check_string_dtype(dt)
    if text is None and dt.kind not in "biuf":
        raise LayoutError(f"{what} is of type {dt}, not text or a number", path=path)
    if text is not None and text.length is not None and text.length > 4 * MAX_ATTR_CHARS:
        raise LayoutError(f"{what} is {text.length} bytes of text", path=path, hint=_REPAIR)
    v = g.attrs[key]
    if isinstance(v, bytes):
        try:
            v = v.decode()
        except UnicodeDecodeError:
            raise LayoutError(f"{what} is not UTF-8 text", path=path, hint=_REPAIR) from None
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, str) and len(v) > MAX_ATTR_CHARS:
        raise LayoutError(f"{what} is {len(v)} characters long", path=path, hint=_REPAIR)
    if isinstance(v, float) and not np.isfinite(v):
        raise LayoutError(f"{what} is {v!r}, not a finite number", path=path, hint=_REPAIR)
    return v


def camera_attrs(g: h5py.Group, path: str | Path | None = None) -> dict[str, Any]:
    """A camera group's attributes as plain Python values, checked before use (``LayoutError``
    otherwise): at most ``MAX_CAMERA_ATTRS``, each one text or number (text of at most
    ``MAX_ATTR_CHARS``); ``codec`` jpeg or png, ``encoded_by`` source or zjhvo, ``quality`` an
    integer 1..100."""
    path = Path(g.file.filename) if path is None else path
    cam = g.name.strip("/")
    if len(g.attrs) > MAX_CAMERA_ATTRS:
        raise LayoutError(
            f"camera {cam} has {len(g.attrs)} attributes, more than {MAX_CAMERA_ATTRS}",
            path=path,
            hint=_REPAIR,
        )
    out = {k: _attr_value(g, k, path) for k in g.attrs}
    for key, want, ok in (
        ("codec", "text (jpeg or png)", lambda v: isinstance(v, str)),
        ("encoded_by", "source or zjhvo", lambda v: v in ENCODERS),
        ("quality", "an integer 1..100", lambda v: type(v) is int and 1 <= v <= 100),
    ):
        if key in out and not ok(out[key]):
            raise LayoutError(
                f"camera {cam}: attribute {key} is {_shown(out[key])}, not {want}",
                path=path,
                hint=_REPAIR,
            )
    if out.get("codec", "jpeg") not in CODECS:
        raise LayoutError(
            f"camera {cam} stores images as {_shown(out['codec'])}; this zjhvo reads jpeg and png",
            path=path,
            hint="upgrade zjhvo",
        )
    return out


def group_codec(g: h5py.Group, path: Path) -> str:
    """A camera group's ``codec`` attribute (``jpeg`` where absent, as in early version-1 files),
    after ``camera_attrs``' checks."""
    return str(camera_attrs(g, path).get("codec", "jpeg"))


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
    """One camera of an open version-2 file: its offsets and where its chunks lie in the file.
    ``stamps``: also check the storage of its ``t_ns`` (``check_store`` checks them itself);
    ``size``: the file's bytes, where it is no local file (``path`` then only names it)."""

    def __init__(
        self,
        f: h5py.File,
        cam: str,
        path: str | Path,
        max_images: int | None = None,
        stamps: bool = True,
        size: int | None = None,
    ) -> None:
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
        self.attrs = camera_attrs(f[cam], path)  # their types, before any data
        self.codec = str(self.attrs.get("codec", "jpeg"))
        if stamps:
            ts = local_dataset(f, f"{cam}/t_ns", path)
            if ts.ndim != 1 or ts.dtype.kind not in "iu":
                raise bad(f"camera {cam}: t_ns is {ts.shape} {ts.dtype}, not 1-D integers")
            check_storage(ts, path, size)
        check_storage(off, path, size)
        offsets = read_all(off, path).astype(np.int64)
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
        check_storage(self.ds, path, size)  # no filter: chunk k's bytes lie in the file as written
        # where the chunk data lie: -1 not looked up yet, -2 not readable by offset
        self.chunk = self.ds.chunks[0] if self.ds.chunks else 0
        self.contiguous: int | None = None
        self.direct = True
        if not self.chunk:
            pos = self.ds.id.get_offset()  # None: compact (or empty)
            self.contiguous = None if pos is None else int(pos)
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
        ranges = chunk_ranges(a, b, C, None, self._chunk_pos)
        return None if ranges is None else b"".join(os.pread(fd, y - x, x) for x, y in ranges)


def chunk_ranges(
    a: int, b: int, chunk: int, contiguous: int | None, pos: Callable[[int], int]
) -> list[tuple[int, int]] | None:
    """The file ranges, in order, that hold elements ``[a, b)`` of an unfiltered 1-D uint8
    dataset: stored contiguously from file offset ``contiguous``, else in chunks of ``chunk``
    elements, chunk c at file offset ``pos(c)`` (negative: not readable by offset, then None).
    ``_Camera.read_direct`` reads them with ``pread``, ``layout.remote`` with ranged GETs."""
    if b == a:
        return []
    if contiguous is not None:
        return [(contiguous + a, contiguous + b)]
    out = []
    for c in range(a // chunk, (b - 1) // chunk + 1):
        p = pos(c)
        if p < 0:
            return None
        lo, hi = max(a, c * chunk), min(b, (c + 1) * chunk)
        out.append((p + lo - c * chunk, p + hi - c * chunk))
    return out


def _unwritten_chunks(ds: h5py.Dataset) -> int:
    """How many chunks of ``ds`` were never written (a resized dataset reads them as zeros);
    for contiguous storage, 1 when none was allocated although the dataset is not empty."""
    if ds.chunks:
        return -(-ds.shape[0] // ds.chunks[0]) - int(ds.id.get_num_chunks())
    return int(ds.shape[0] > 0 and ds.id.get_storage_size() == 0)


def check_camera(
    f: h5py.File,
    cam: str,
    path: str | Path,
    max_images: int | None = None,
    stamps: bool = True,
    size: int | None = None,
) -> np.ndarray:
    """The image sizes (bytes) of ``cam`` in a version-2 file, after checking its datasets (inside
    the file, 1-D, stored as zjhvo stores them, fully written; with ``stamps`` its ``t_ns`` too),
    its attributes and that its offsets describe its bytes (at most ``max_images`` of them);
    ``LayoutError`` otherwise."""
    bounds = _Camera(f, cam, path, max_images, stamps, size).bounds
    return np.diff(np.asarray(bounds, np.int64))


class ImageReader:
    """Reads images of one version-2 ``images.h5``: ``read(cam, k)`` is the stored bytes of frame
    k. Holds an h5py handle and a raw fd; make one per process (``Sequence`` does, after a fork)."""

    def __init__(self, path: str | Path, max_images: int | None = None) -> None:
        self.path = Path(path)
        self.max_images = max_images  # a camera declaring more or fewer images is refused
        try:
            require_regular(self.path, follow=False)  # a file of a root: never a link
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
            c = _Camera(self.f, cam, self.path, self.max_images)
            if self.max_images is not None and c.n < self.max_images:
                raise LayoutError(  # one image a frame: a loader must not run out midway
                    f"camera {cam}: offsets declare {c.n} images, fewer than the "
                    f"{self.max_images} frames of the sequence",
                    path=self.path,
                    hint=_REPAIR,
                )
            self._cams[cam] = c
            self._verify(c)
        return c

    def _verify(self, c: _Camera) -> None:
        """Compare the direct reads of the first and last image with h5py's; on any mismatch the
        camera is read through h5py only."""
        for k in {0, c.n - 1} if c.n else set():
            a, b = c.bounds[k], c.bounds[k + 1]
            got = c.read_direct(self.fd, a, b)
            if got is not None and got != read_all(c.ds, self.path, slice(a, b)).tobytes():
                c.direct = False

    def codec(self, cam: str) -> str:
        return self.camera(cam).codec

    def attrs(self, cam: str) -> dict[str, Any]:
        """The camera group's attributes (codec, encoded_by, quality, raw_encoding), checked
        (``camera_attrs``) when the camera was opened."""
        return dict(self.camera(cam).attrs)

    def count(self, cam: str) -> int:
        return self.camera(cam).n

    def t_ns(self, cam: str) -> np.ndarray:
        self.camera(cam)  # its storage checked
        return read_all(local_dataset(self.f, f"{cam}/t_ns", self.path), self.path)

    def read(self, cam: str, k: int) -> np.ndarray:
        """The stored bytes of ``cam``'s image ``k`` as a uint8 array."""
        c = self._cams.get(cam) or self.camera(cam)
        k = int(k)
        if not 0 <= k < c.n:
            raise IndexError(f"frame {k} out of range 0..{c.n - 1} for camera {cam}")
        a, b = c.bounds[k], c.bounds[k + 1]
        raw = c.read_direct(self.fd, a, b)
        if raw is None or len(raw) != b - a:
            return read_all(c.ds, self.path, slice(a, b))
        return np.frombuffer(raw, np.uint8)

    def is_open(self, cam: str) -> bool:
        """Whether ``cam`` has been opened (and checked) in this reader."""
        return cam in self._cams

    def prefetch(self, items: Iterable[tuple[str, int]]) -> None:
        """Nothing to do: a local read is one ``pread`` (``RemoteImageReader`` fetches ahead)."""

    def close(self) -> None:
        if self.f.id.valid:
            self.f.close()
        os.close(self.fd)


def v1_images(f: h5py.File, cam: str, path: str | Path) -> h5py.Dataset:
    """The vlen dataset ``/<cam>/jpeg`` of a version-1 file (``ds[k]`` is image k's bytes), its
    element type and storage (``check_storage``) checked."""
    ds = local_dataset(f, f"{cam}/jpeg", path)
    if ds.ndim != 1 or h5py.check_vlen_dtype(ds.dtype) != np.dtype(np.uint8):
        raise LayoutError(
            f"camera {cam}: jpeg is {ds.shape} {ds.dtype}, not 1-D variable-length uint8",
            path=path,
            hint=_REPAIR,
        )
    check_storage(ds, path)
    return ds


def check_store(
    path: str | Path,
    cams: list[str],
    n: int | None,
    version: int,
    image_sizes: Mapping[str, tuple[int, int]] | None = None,
    remote: tuple[Callable[[], Any], int] | None = None,
) -> list[str]:
    """Findings for ``images.h5`` of schema ``version``: every camera's datasets inside the file,
    one image and one stamp per frame (shapes checked before anything is read), stored as zjhvo
    stores them (``check_storage``: no filter, known chunks, checked before anything is read),
    camera attributes of the right types, offsets that describe fully written bytes, stamps
    increasing; with ``image_sizes`` (camera: width,
    height), no image larger than ``max_image_bytes`` of its size. ``remote``: ``(open, size)``
    for a store on object storage (``open()`` gives its file object; ``path`` names it)."""
    out: list[str] = []
    size = None if remote is None else remote[1]
    try:
        if remote is None:
            require_regular(Path(path), follow=False)
        with h5py.File(path if remote is None else remote[0](), "r") as h:
            if file_version(h) != version:
                out.append(f"schema version {file_version(h)}, sequence.json says {version}")
                return out
            for c in cams:
                try:
                    ts = local_dataset(h, f"{c}/t_ns", path)
                    if ts.ndim != 1 or ts.dtype.kind not in "iu":
                        out.append(f"camera {c}: t_ns is {ts.shape} {ts.dtype}, not 1-D integers")
                        continue
                    count: int | None = None
                    sizes = None
                    if version == 1:
                        jpeg = local_dataset(h, f"{c}/jpeg", path)
                        count = jpeg.shape[0] if jpeg.ndim == 1 else None  # else: v1_images says
                    else:
                        sizes = check_camera(h, c, path, n, stamps=False, size=size)
                        count = sizes.size
                    if n is not None and count is not None and (count != n or ts.shape[0] != n):
                        out.append(
                            f"camera {c}: {count} images, {ts.shape[0]} stamps for {n} frames"
                        )
                        continue  # a length that does not fit is not read
                    if version == 1:
                        v1_images(h, c, path)
                        camera_attrs(h[c], path)
                    check_storage(ts, path, size)  # before the stamps are read
                    stamps = read_all(ts, path)
                except ZjhvoError as err:
                    p = err.problem
                    named = p.startswith((f"camera {c}:", f"camera {c} "))
                    out.append(p if named else f"camera {c}: {p}")
                    continue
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
            ds = v1_images(f, cam, path)
            yield (lambda k: read_all(ds, path, k)), group_codec(f[cam], path)
        return
    r = ImageReader(path)
    try:
        yield (lambda k: r.read(cam, k)), r.codec(cam)
    finally:
        r.close()
