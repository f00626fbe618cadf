"""What a source hands conversion once its images are streamed: one frozen ``SourceResult``.

Below ``conversion`` (which writes it) and beside the sources (which build it): the
localisation samples, the rig calibration, the typed ``topics`` and ``recovery`` documents of
``sequence.json``, the counts and warnings, and the provenance (files digested while reading,
the calibration file, a published dataset's frame mapping).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from ..calibration import RigCalibration
from ..layout.documents import Recovery, Topics
from ..poses import PoseStream


def _empty() -> Mapping[str, Any]:
    return MappingProxyType({})


@dataclass(frozen=True, slots=True)
class Provenance:
    """Where a sequence came from, beyond its files. ``file_digests``: relative path -> sha256
    of the files the source hashed while reading them (``None``: it hashed none, and conversion
    hashes every file beside the stream); ``calibration_file``: the file the calibration was
    read from, if one was; ``frames``: how a published dataset's frames map into REP-103
    (``T_ego_gt``, ...; ``sequence.json`` ``source.frames``)."""

    file_digests: Mapping[str, str] | None = None
    calibration_file: Path | None = None
    frames: Mapping[str, Any] | None = None


@dataclass(frozen=True, slots=True)
class SourceResult:
    """What one source gave, after ``images`` was read to its end. ``kind``: the source's kind
    as ``sequence.json`` names it (``mcap``, ``ros1-bag``, ``release``, ``kitti``, ...);
    ``poses``: the localisation samples (``T_map_ego``), not yet cleaned; ``calibration``: the
    rig; ``counts``: the source's own counts (``camera_messages``, ...), merged into
    ``sequence.json``'s; ``warnings`` in the order met."""

    kind: str
    poses: PoseStream
    calibration: RigCalibration
    topics: Topics
    counts: Mapping[str, int] = field(default_factory=_empty)
    warnings: tuple[str, ...] = ()
    recovery: Recovery | None = None
    provenance: Provenance = field(default_factory=Provenance)
