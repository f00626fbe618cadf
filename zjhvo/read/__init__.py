"""Reading recordings: one small interface (``RecordingReader``), one module per source kind.

The readers load on first use (``mcap`` and ``rosbags`` are not imported by ``zjhvo.read``
itself, so commands that only need ``zjhvo.read.codecs`` start fast)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

from .._lazy import lazy_getattr
from ..errors import SourceError
from .base import RawMessage, RecordingReader
from .bounded import DEFAULT_MAX_CHUNK_BYTES

if TYPE_CHECKING:
    from .chain import ChainReader
    from .mcap_reader import McapFileReader
    from .ros1_scan import Ros1ScanReader
    from .rosbags_reader import RosbagsReader

_READERS = {
    "ChainReader": ".chain",
    "McapFileReader": ".mcap_reader",
    "Ros1ScanReader": ".ros1_scan",
    "RosbagsReader": ".rosbags_reader",
}


__getattr__ = lazy_getattr(__name__, _READERS, globals())


_SPLIT = re.compile(r"^(?P<base>.+)_(?P<k>\d+)\.(?P<ext>db3|mcap)$")


def split_parts(folder: Path) -> list[Path] | None:
    """The files of a ROS2 bag split into ``<base>_0.db3, <base>_1.db3, ...`` whose folder has no
    ``metadata.yaml`` (every recording file of the folder in one numbered run), in order; else
    ``None``."""
    if (folder / "metadata.yaml").is_file():
        return None
    files = [x for x in folder.iterdir() if x.is_file() and x.suffix in (".db3", ".mcap")]
    ms = [_SPLIT.match(x.name) for x in files]
    if len(files) < 2 or not all(ms):
        return None
    if len({(m["base"], m["ext"]) for m in ms if m}) != 1:
        return None
    order = sorted(zip((int(m["k"]) for m in ms if m), files, strict=True))
    if [k for k, _ in order] != list(range(order[0][0], order[0][0] + len(order))):
        return None
    return [f for _, f in order]


def _index_problem(err: SourceError, path: Path) -> bool:
    """Whether rosbags refused a ROS1 bag for its index (cut off, never written, or damaged in a
    way rosbags' parser trips on: a record past the end, a name that is not UTF-8)."""
    import struct

    from rosbags.rosbag1 import ReaderError

    from .ros1_scan import MAGIC

    cause = err.__cause__
    if isinstance(cause, (struct.error, AssertionError, UnicodeDecodeError, IndexError, KeyError)):
        with path.open("rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    if not isinstance(cause, ReaderError):
        return False
    m = str(cause).lower()
    return "magic" not in m and "empty" not in m and "version" not in m


def _regular_files_only(folder: Path) -> None:
    """A ``SourceError`` naming the first entry of a ROS2 bag folder that is neither a regular
    file nor a folder: rosbags would open a FIFO storage file and wait on it forever."""
    import os
    import stat

    from ..inputs import kind_of

    for p in sorted(folder.iterdir()):
        mode = os.stat(p).st_mode if p.exists() else os.lstat(p).st_mode
        if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
            what = "a broken symbolic link" if stat.S_ISLNK(mode) else kind_of(mode)
            raise SourceError(
                f"is {what}, not a regular file",
                path=p,
                hint="a bag folder holds its metadata.yaml and storage files themselves",
            )


def _no_links_out(folder: Path) -> None:
    """A ``SourceError`` naming the first entry of a bag folder that is a symbolic link to a
    place outside the folder: rosbags would read its target (a file anywhere) as part of the
    bag. Checked with ``lstat`` and ``readlink`` only: the target is never opened."""
    import os
    import stat

    inside = os.path.realpath(folder)
    for p in sorted(folder.iterdir()):
        if not stat.S_ISLNK(os.lstat(p).st_mode):
            continue
        if os.path.commonpath([inside, os.path.realpath(p)]) != inside:
            raise SourceError(
                "is a symbolic link out of the bag folder",
                path=p,
                hint="a bag folder holds its own files: copy the file into the folder in the "
                "link's place (cp -L), if you trust it",
            )


def open_recording(
    path: str | Path, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES
) -> RecordingReader:
    """Pick the reader for a recording path (``.bag``, ``.db3``, ``.mcap`` or a ROS2 bag folder).

    ``max_chunk_bytes`` bounds the memory of one record or decompressed chunk (see ``bounded``)."""
    from .chain import ChainReader
    from .mcap_reader import McapFileReader
    from .ros1_scan import Ros1ScanReader
    from .rosbags_reader import RosbagsReader

    path = Path(path)
    if not path.exists():
        raise SourceError("no such file or folder", path=path)
    if path.is_dir():
        _no_links_out(path)
    if path.is_file() and path.suffix == ".mcap":
        return McapFileReader(path, max_chunk_bytes)
    if path.is_file() and path.suffix == ".bag":
        try:
            return RosbagsReader(path, max_chunk_bytes)
        except SourceError as err:
            if not _index_problem(err, path):
                raise
            try:  # rosbags needs the index: scan the chunks instead, as rosbag reindex does
                return Ros1ScanReader(path, max_chunk_bytes, reason=err.problem)
            except SourceError:
                raise err from None
    if path.is_file() and path.suffix == ".db3":
        return RosbagsReader(path, max_chunk_bytes)
    if path.is_dir() and (path / "metadata.yaml").is_file():
        _regular_files_only(path)
        return RosbagsReader(path, max_chunk_bytes)
    parts = split_parts(path) if path.is_dir() else None
    if parts:
        return ChainReader(path, [open_recording(p, max_chunk_bytes) for p in parts])
    raise SourceError(
        "not a recording this zjhvo can read",
        path=path,
        hint="give a ROS1 .bag, a ROS2 .db3 or .mcap file, a ROS2 bag folder (with metadata.yaml), "
        "or a release folder (with tum_gt.txt and camera folders)",
    )


__all__ = [
    "split_parts",
    "ChainReader",
    "RawMessage",
    "RecordingReader",
    "open_recording",
    "McapFileReader",
    "Ros1ScanReader",
    "RosbagsReader",
]
