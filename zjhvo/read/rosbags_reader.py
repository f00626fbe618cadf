"""ROS1 ``.bag`` and ROS2 bags (``.db3`` file, or a bag folder with sqlite3 or mcap storage) via
``rosbags``. Compression (ROS1 bz2/lz4 chunks, ROS2 zstd file/message mode) is handled by rosbags.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import ReaderError as ReaderError1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.rosbag2 import ReaderError as ReaderError2

from ..errors import SourceError
from .base import RawMessage


class RosbagsReader:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.kind = "ros1-bag" if self.path.suffix == ".bag" else "ros2-bag"
        self._is1 = self.path.suffix == ".bag"
        self._reader: Any = None
        self._open()

    def _open(self) -> None:
        try:
            self._reader = Reader1(self.path) if self._is1 else Reader2(self.path)
            self._reader.open()
        except (ReaderError1, ReaderError2) as err:
            hint = (
                "the bag may be truncated or unindexed: `rosbag reindex` it (ROS1) or re-record; "
                "if it was still being written, wait until the recorder has closed it"
            )
            raise SourceError(f"rosbags cannot open it: {err}", path=self.path, hint=hint) from err
        except Exception as err:  # sqlite3 / yaml / zstd errors surface here for damaged bags
            raise SourceError(
                f"cannot open the bag ({type(err).__name__}: {err})",
                path=self.path,
                hint="check that the file is a complete ROS bag",
            ) from err

    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self._reader.connections}

    def messages(self, topics: set[str]) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if c.topic in topics]
        if not conns:
            return
        enc = "ros1" if self._is1 else "cdr"
        try:
            for conn, log_ns, data in self._reader.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, int(log_ns), data, enc)
        except (ReaderError1, ReaderError2) as err:
            raise SourceError(f"reading messages failed: {err}", path=self.path,
                              hint="the bag is damaged; re-copy it or reindex it") from err
        except Exception as err:
            if isinstance(err, SourceError):
                raise
            raise SourceError(f"reading messages failed ({type(err).__name__}: {err})", path=self.path,
                              hint="the bag is damaged; re-copy it") from err

    def source_files(self) -> list[Path]:
        if self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        return [self.path]

    @property
    def recovery(self) -> dict[str, Any] | None:
        return None

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
