"""The local cache of remote roots: small files, image indexes and image bytes.

``<cache>/roots/<url digest>/<manifest digest>/`` holds what was fetched of one root *as its
manifest was*: a rewritten ``zjhvo.json`` (every conversion, build-pairs and migrate writes it)
is another folder, so a changed root is never served stale. Inside it:

- ``files/<sequence>/``: the sequence's documents and tables, fetched once;
- ``index/<sequence>/``: each camera's offsets and chunk positions in ``images.h5``;
- ``blobs/``: image bytes, at most ``budget_bytes`` in all (oldest written first out), shared by
  the processes of this machine under a lock.

The cache folder is ``$ZJHVO_CACHE``, else ``~/.cache/zjhvo``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

from ..errors import OutputError

#: Image bytes kept per root, unless told otherwise (``Root(..., cache_bytes=)``).
DEFAULT_BUDGET_BYTES = 2 << 30
_USAGE = "usage"
_LOCK = ".lock"


def cache_home() -> Path:
    env = os.environ.get("ZJHVO_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "zjhvo"


def digest(data: bytes | str) -> str:
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def root_cache(url: str, manifest: bytes, home: Path | None = None) -> Path:
    """The folder of ``url``'s root with this manifest (created)."""
    folder = (home or cache_home()) / "roots" / digest(url)[:20] / digest(manifest)[:20]
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"cannot create the cache folder: {err.strerror}",
            path=folder,
            hint="set ZJHVO_CACHE to a folder you can write",
        ) from err
    return folder


def write_file(path: Path, data: bytes) -> None:
    """``data`` at ``path`` by one rename (another process reads the old file or the new)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


class BlobCache:
    """Bytes by key in a folder, never more than ``budget_bytes`` of them (0: keep nothing).

    The total lives in the folder's ``usage`` file, updated under an ``flock`` by every process
    that writes; past the budget, the oldest blobs are removed until 90 % of it is left."""

    def __init__(self, folder: Path, budget_bytes: int) -> None:
        self.folder = Path(folder)
        self.budget_bytes = int(budget_bytes)
        if self.budget_bytes:
            self.folder.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.folder / digest(key)[:32]

    def get(self, key: str, size: int) -> bytes | None:
        """The blob of ``key`` if it is here whole (``size`` bytes), else None."""
        if not self.budget_bytes:
            return None
        try:
            with open(self._path(key), "rb") as f:
                data = f.read(size + 1)
        except OSError:
            return None
        return data if len(data) == size else None

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        fd = os.open(self.folder / _LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # releases the lock

    def usage(self) -> int:
        try:
            return int((self.folder / _USAGE).read_text() or 0)
        except (OSError, ValueError):
            return self._count()

    def _count(self) -> int:
        return sum(p.stat().st_size for p in self._blobs())

    def _blobs(self) -> list[Path]:
        return [p for p in self.folder.iterdir() if len(p.name) == 32 and p.is_file()]

    def put(self, key: str, data: bytes) -> None:
        if not self.budget_bytes or len(data) > self.budget_bytes // 2:
            return
        path = self._path(key)
        with self._locked():
            if path.exists():
                return
            used = self.usage()
            if used + len(data) > self.budget_bytes:
                used = self._evict(self.budget_bytes * 9 // 10 - len(data))
            write_file(path, data)
            (self.folder / _USAGE).write_text(str(used + len(data)))

    def _evict(self, keep_bytes: int) -> int:
        """Remove the oldest blobs until at most ``keep_bytes`` are left; the bytes left."""
        blobs = []
        for p in self._blobs():
            with contextlib.suppress(OSError):
                st = p.stat()
                blobs.append((st.st_mtime_ns, st.st_size, p))
        blobs.sort()
        left = sum(s for _, s, _ in blobs)
        for _, size, p in blobs:
            if left <= keep_bytes:
                break
            p.unlink(missing_ok=True)
            left -= size
        return left
