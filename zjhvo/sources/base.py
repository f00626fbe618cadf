"""What a source is: anything that can be probed, listed, streamed and calibrated.

A ``Source`` is one recording or one trajectory tree, opened as a context manager. Conversion
streams its camera images (``CameraImage``, in roughly stamp order), then calls ``finish`` once
for what the stream carried: a ``SourceResult`` (``sources.result``) with the localisation,
the calibration, the topics, counts, warnings, recovery and provenance.

A ``SourceKind`` says how to find sources of one kind under a path and how to open one; the
registry (``zjhvo.sources.KINDS``) is tried in order. A new format is one module with one
``SourceKind`` and one line in the registry.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, TypeVar

from ..profiles import Profile
from .result import SourceResult

_S = TypeVar("_S", bound="ClosingSource")


@dataclass(frozen=True, slots=True)
class CameraImage:
    """One encoded camera image: ``codec`` is ``jpeg`` or ``png``; ``encoded_by`` is ``source``
    (the recording's own bytes) or ``zjhvo`` (raw pixels encoded on conversion). ``size`` is
    ``(width, height)`` when the source knows it (raw pixels), else ``None`` (read from the bytes)."""

    cam: str
    stamp_ns: int
    log_ns: int
    data: bytes
    codec: str = "jpeg"
    encoded_by: str = "source"
    size: tuple[int, int] | None = None
    extra: tuple[tuple[str, Any], ...] = ()  # attributes of the camera's group (quality, ...)


class Source(Protocol):
    """One recording or trajectory tree, opened for conversion with a profile."""

    path: Path
    kind: str
    #: whether it hashes its files as ``images`` reads them (``finish`` then gives their
    #: digests, ``Provenance.file_digests``), so that conversion does not read them twice
    hashes_files: bool

    def files(self) -> list[Path]:
        """The files it consists of (for size, fingerprint and sha256)."""

    def progress_total(self) -> int | None:
        """How many messages or files ``images`` will read, when known (for progress bars)."""

    def log_start_ns(self) -> int | None:
        """The first log time of a recording, from its index or summary, before reading
        (``None``: not known, or not a recording; a time window then counts from the first
        image's log time)."""

    def images(self) -> Iterator[CameraImage]:
        """Every camera image of the profile's cameras, streamed with bounded memory; poses,
        camera models and transforms met on the way are kept for ``finish``."""

    def finish(self, sizes: Mapping[str, tuple[int, int]]) -> SourceResult:
        """After ``images``: what the stream carried (``sizes``: each camera's image size as
        seen, for calibration files that give none)."""

    def __enter__(self) -> Source: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class ClosingSource:
    """The context-manager half of ``Source``: ``with`` closes it (``close`` does nothing unless
    a source holds something open), and a source that is no recording knows no log start;
    it hashes no files unless it says so."""

    hashes_files: bool = False

    def __enter__(self: _S) -> _S:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        pass

    def log_start_ns(self) -> int | None:
        return None


@dataclass(frozen=True, slots=True)
class SourceKind:
    """A kind of source.

    ``find(path)``: the sources of this kind at ``path`` (the path itself, or those inside a folder
    of this kind), ``[]`` when ``path`` is not of this kind. ``profile_kind``: the kind of profile
    it reads (``bag`` for message recordings, ``release`` for trees) and ``default_profile`` the
    profile used when none is given. ``open(path, profile, options)`` opens one source;
    ``name_of(path)``, when given, names its sequence (``kitti_00``; default: the file's stem, or
    for trees the folders below the given root);
    ``options`` carries ``calibration`` (a file overriding the profile's) and ``max_chunk_bytes``.
    """

    name: str
    profile_kind: str
    default_profile: str
    find: Callable[[Path, Profile], list[Path]]
    open: Callable[[Path, Profile, OpenOptions], Source]
    describe: str = ""
    name_of: Callable[[Path], str] | None = None  # the sequence name of a found source


@dataclass(frozen=True, slots=True)
class OpenOptions:
    """What every source's ``open`` may use besides the profile."""

    calibration: str | None = None  # a calibration file that overrides the profile's
    max_chunk_bytes: int = 256 << 20
    tree_root: Path | None = None  # the folder a tree source was found under (for calibration)
    #: topics of a recording that are neither listed nor read (``--exclude-topic``)
    exclude_topics: frozenset[str] = frozenset()


def check_source_path(path: Path) -> None:
    """A ``SourceError`` unless ``path`` is a file or folder that may hold sources (a FIFO, a
    device or a socket named as a source would block or mean nothing)."""
    import os
    import stat

    from ..errors import SourceError
    from ..inputs import kind_of

    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise SourceError("no such file or folder", path=path) from None
    except OSError as err:
        raise SourceError(f"cannot read: {err.strerror}", path=path) from err
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise SourceError(
            f"is {kind_of(mode)}, not a recording or a folder",
            path=path,
            hint="give the recording file itself (.bag, .db3, .mcap) or its folder",
        )
