"""The storage interface below ``layout``: a root's objects by their relative names, whether the
root is a folder or a URL.

Names are ``/``-separated and relative to the root (``zjhvo.json``, ``Floor_00/images.h5``);
they come from the layout's own constants and from checked sequence names, never from a user.
``LocalStorage`` is a folder (reads with ``os.pread``, writes atomically, never through a link);
``zjhvo.storage.objects.ObjectStorage`` is a bucket or an HTTP server (ranged GETs, conditional
PUTs). Callers above never ask which one they have.
"""

from __future__ import annotations

import abc
import os
import secrets
from collections.abc import Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

from ..errors import LayoutError, StorageError

#: Bytes of one streamed read (``stream``): checksums of multi-GB objects in constant memory.
STREAM_BYTES = 8 << 20


@dataclass(frozen=True)
class ObjectMeta:
    """What the store says of one object: its ``size`` (bytes) and a version tag ``etag`` that
    changes when the object is rewritten (a folder: its size, mtime and inode)."""

    name: str
    size: int
    etag: str


class Storage(abc.ABC):
    """A root's objects. ``url`` is what messages show; ``where(name)`` names one object."""

    url: str

    @property
    def is_local(self) -> bool:
        """Whether objects are files of this machine (``local_path`` works)."""
        return False

    def where(self, name: str) -> str:
        return f"{self.url.rstrip('/')}/{name}"

    @abc.abstractmethod
    def head(self, name: str) -> ObjectMeta | None:
        """The object's size and tag, or None where there is none."""

    @abc.abstractmethod
    def read(self, name: str, max_bytes: int) -> bytes:
        """The whole object; a ``LayoutError`` where it is larger than ``max_bytes`` (checked
        before its bytes are fetched) or missing."""

    @abc.abstractmethod
    def read_ranges(
        self,
        name: str,
        ranges: Sequence[tuple[int, int]],
        etag: str | None = None,
        fast: bool = False,
    ) -> list[bytes]:
        """Bytes ``[a, b)`` of the object for each range, fetched concurrently; ``etag``: the
        version read before (a ``StorageError`` where the object has changed since). A range cut
        short (the object is shorter) is a ``StorageError``. ``fast``: many small reads to come
        (images), served the cheapest way the store has."""

    def submit_ranges(
        self, name: str, ranges: Sequence[tuple[int, int]], etag: str | None = None
    ) -> list[Future[bytes]]:
        """``read_ranges(..., fast=True)`` started, a future each (in order): a reader takes
        each range as it comes back (``result``). Here: read at once."""
        out: list[Future[bytes]] = []
        for data in self.read_ranges(name, ranges, etag, fast=True):
            f: Future[bytes] = Future()
            f.set_result(data)
            out.append(f)
        return out

    def result(self, future: Future[bytes], name: str) -> bytes:
        """A range of ``submit_ranges``, once it is in (its errors as ``read_ranges`` gives)."""
        return future.result()

    @abc.abstractmethod
    def stream(self, name: str) -> Iterator[bytes]:
        """The object's bytes in pieces of at most ``STREAM_BYTES`` (constant memory)."""

    @abc.abstractmethod
    def put(self, name: str, data: bytes | Path, *, if_absent: bool = False) -> None:
        """Write the object whole (readers see the old one or the new one, never a part);
        ``data``: bytes or a local file to upload. ``if_absent``: refuse (``StorageError``)
        where it exists."""

    @abc.abstractmethod
    def put_if(self, name: str, data: bytes, etag: str | None) -> bool:
        """Write the object only if it is still the version ``etag`` (None: only if there is
        none); False where another writer came first."""

    def names(self, prefix: str = "") -> list[str]:
        """The objects under ``prefix`` (names relative to the root)."""
        return [m.name for m in self.listing(prefix)]

    @abc.abstractmethod
    def listing(self, prefix: str = "") -> list[ObjectMeta]:
        """The objects under ``prefix``, sorted by name, with their sizes (one listing)."""

    @abc.abstractmethod
    def delete(self, name: str) -> None:
        """Remove the object (none there: nothing to do)."""

    def local_path(self, name: str) -> Path:
        raise StorageError(f"{self.where(name)} is not a local file")  # pragma: no cover


def check_ranges(name: str, ranges: Sequence[tuple[int, int]], size: int, where: str) -> None:
    """``StorageError`` unless each range lies in ``[0, size]`` with ``a <= b``."""
    for a, b in ranges:
        if not 0 <= a <= b <= size:
            raise StorageError(
                f"range {a}..{b} is outside the object's {size} bytes (cut short or changed?)",
                path=where,
                hint="run zjhvo validate on the root",
            )


class LocalStorage(Storage):
    """A folder of this machine."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder).expanduser()
        self.url = str(self.folder)

    @property
    def is_local(self) -> bool:
        return True

    def local_path(self, name: str) -> Path:
        return self.folder / name

    def where(self, name: str) -> str:
        return str(self.folder / name)

    def head(self, name: str) -> ObjectMeta | None:
        try:
            st = os.stat(self.folder / name, follow_symlinks=False)
        except FileNotFoundError:
            return None
        return ObjectMeta(name, st.st_size, f"{st.st_size}-{st.st_mtime_ns}-{st.st_ino}")

    def read(self, name: str, max_bytes: int) -> bytes:
        from ..inputs import DocumentError, read_bytes

        try:
            return read_bytes(self.folder / name, max_bytes, follow=False)
        except FileNotFoundError as err:
            raise LayoutError("no such file", path=self.folder / name) from err
        except (OSError, DocumentError) as err:
            raise LayoutError(f"cannot read: {err}", path=self.folder / name) from err

    def read_ranges(
        self,
        name: str,
        ranges: Sequence[tuple[int, int]],
        etag: str | None = None,
        fast: bool = False,
    ) -> list[bytes]:
        path = self.folder / name
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        try:
            size = os.fstat(fd).st_size
            check_ranges(name, ranges, size, str(path))
            return [os.pread(fd, b - a, a) for a, b in ranges]
        finally:
            os.close(fd)

    def stream(self, name: str) -> Iterator[bytes]:
        fd = os.open(self.folder / name, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as f:
            while piece := f.read(STREAM_BYTES):
                yield piece

    def put(self, name: str, data: bytes | Path, *, if_absent: bool = False) -> None:
        path = self.folder / name
        if if_absent and (path.exists() or path.is_symlink()):
            raise StorageError("exists already", path=path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
        try:
            with os.fdopen(os.open(tmp, flags, 0o666), "wb") as f:
                if isinstance(data, Path):
                    with open(data, "rb") as src:
                        while piece := src.read(STREAM_BYTES):
                            f.write(piece)
                else:
                    f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)  # never through a link planted at path: it is replaced
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def put_if(self, name: str, data: bytes, etag: str | None) -> bool:
        # a folder has its root lock (layout.manifest.root_lock); this is for object stores
        meta = self.head(name)
        if (meta.etag if meta else None) != etag:
            return False
        self.put(name, data)
        return True

    def listing(self, prefix: str = "") -> list[ObjectMeta]:
        base = self.folder / prefix if prefix else self.folder
        if not base.is_dir():
            return []
        names = sorted(
            str(p.relative_to(self.folder)).replace(os.sep, "/")
            for p in base.rglob("*")
            if p.is_file() and not p.is_symlink()
        )
        return [m for m in map(self.head, names) if m is not None]

    def delete(self, name: str) -> None:
        (self.folder / name).unlink(missing_ok=True)
