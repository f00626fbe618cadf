"""``RangeFile``: a read-only file object over one stored object, for h5py's metadata reads.

HDF5 reads its metadata (superblock, object headers, chunk B-trees) in many small pieces; over a
network each would be a round trip (h5py#2001). ``RangeFile`` reads whole aligned blocks of
``block_bytes`` and keeps the last ``max_blocks`` of them, so the metadata of one camera costs a
handful of requests. Image bytes never go through it (``layout.remote`` fetches them by range).
"""

from __future__ import annotations

import io
from collections import OrderedDict
from typing import Any

from .base import Storage


class RangeFile(io.RawIOBase):
    """The object ``name`` of ``storage`` (``size`` bytes, version ``etag``) as a file."""

    def __init__(
        self,
        storage: Storage,
        name: str,
        size: int,
        etag: str | None,
        block_bytes: int = 128 << 10,
        max_blocks: int = 64,
    ) -> None:
        super().__init__()
        self.storage, self.name, self.size, self.etag = storage, name, int(size), etag
        self.block_bytes, self.max_blocks = int(block_bytes), int(max_blocks)
        self.pos = 0
        self.requests = 0
        self._blocks: OrderedDict[int, bytes] = OrderedDict()

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: self.size}[whence]
        self.pos = max(0, base + int(offset))
        return self.pos

    def _fetch(self, first: int, last: int) -> None:
        """Blocks ``first..last`` into the cache (those missing in one request)."""
        missing = [k for k in range(first, last + 1) if k not in self._blocks]
        if missing:
            a = missing[0] * self.block_bytes
            b = min(self.size, (missing[-1] + 1) * self.block_bytes)
            (data,) = self.storage.read_ranges(self.name, [(a, b)], self.etag)
            self.requests += 1
            for k in missing:
                lo = k * self.block_bytes - a
                self._blocks[k] = data[lo : lo + self.block_bytes]
        for k in range(first, last + 1):
            self._blocks.move_to_end(k)
        while len(self._blocks) > max(self.max_blocks, last - first + 1):
            self._blocks.popitem(last=False)

    def readinto(self, buf: Any) -> int:
        view = memoryview(buf).cast("B")
        n = min(len(view), self.size - self.pos)
        if n <= 0:
            return 0
        B = self.block_bytes
        first, last = self.pos // B, (self.pos + n - 1) // B
        self._fetch(first, last)
        out = 0
        for k in range(first, last + 1):
            block = self._blocks[k]
            lo = self.pos + out - k * B
            piece = block[lo : lo + n - out]
            view[out : out + len(piece)] = piece
            out += len(piece)
        self.pos += out
        return out
