"""Reading recordings: one small interface (``RecordingReader``), one module per source kind."""

from __future__ import annotations

from pathlib import Path

from ..errors import SourceError
from .base import RawMessage, RecordingReader
from .bounded import DEFAULT_MAX_CHUNK_BYTES
from .mcap_reader import McapFileReader
from .rosbags_reader import RosbagsReader


def open_recording(
    path: str | Path, max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES
) -> RecordingReader:
    """Pick the reader for a recording path (``.bag``, ``.db3``, ``.mcap`` or a ROS2 bag folder).

    ``max_chunk_bytes`` bounds the memory of one record or decompressed chunk (see ``bounded``)."""
    path = Path(path)
    if not path.exists():
        raise SourceError("no such file or folder", path=path)
    if path.is_file() and path.suffix == ".mcap":
        return McapFileReader(path, max_chunk_bytes)
    if path.is_file() and path.suffix in (".bag", ".db3"):
        return RosbagsReader(path, max_chunk_bytes)
    if path.is_dir() and (path / "metadata.yaml").is_file():
        return RosbagsReader(path, max_chunk_bytes)
    raise SourceError(
        "not a recording this zjhvo can read",
        path=path,
        hint="give a ROS1 .bag, a ROS2 .db3 or .mcap file, a ROS2 bag folder (with metadata.yaml), "
        "or a release folder (with tum_gt.txt and camera folders)",
    )


__all__ = ["RawMessage", "RecordingReader", "open_recording", "McapFileReader", "RosbagsReader"]
