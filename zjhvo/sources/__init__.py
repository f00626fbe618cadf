"""Sources: every kind of input ``zjhvo convert`` reads, behind one protocol (``base.Source``).

``KINDS`` is the registry, tried in order for each path given to ``convert``: the first kind
whose ``find`` returns sources claims the path. A new format is one module with a ``find`` and
an ``open`` and one ``register`` call (or one line below).
"""

from __future__ import annotations

from pathlib import Path

from ..profiles import Profile, available_profiles, load_profile
from . import kitti, nclt, oxford, recording, tree
from .base import CameraImage, OpenOptions, Source, SourceKind
from .result import Provenance, SourceResult

KINDS: list[SourceKind] = [
    SourceKind(
        "tree",
        "release",
        "zjhvo-release",
        tree.find,
        tree.open_source,
        "trajectory folders: camera image folders, a TUM pose file, a calibration file",
    ),
    SourceKind(
        "kitti",
        "kitti",
        "kitti",
        kitti.find,
        kitti.open_source,
        "KITTI odometry: dataset/sequences/NN with calib.txt, times.txt, image_0..3",
        kitti.name_of,
    ),
    SourceKind(
        "nclt",
        "nclt",
        "nclt",
        nclt.find,
        nclt.open_source,
        "NCLT sessions: <date>/ with groundtruth_<date>.csv and Ladybug3 images",
        nclt.name_of,
    ),
    SourceKind(
        "oxford",
        "oxford",
        "oxford",
        oxford.find,
        oxford.open_source,
        "Oxford Radar RobotCar runs: <run>/ with gps/ins.csv and camera folders",
        oxford.name_of,
    ),
    SourceKind(
        "recording",
        "bag",
        "zjhvo-robot",
        recording.find,
        recording.open_source,
        "ROS1 .bag, ROS2 .db3/.mcap and bag folders, single .mcap files",
    ),
]


def register(kind: SourceKind, first: bool = False) -> None:
    """Add a kind of source (``first``: before the built-in kinds); a kind of the same name is
    replaced."""
    KINDS[:] = [k for k in KINDS if k.name != kind.name]
    KINDS.insert(0, kind) if first else KINDS.append(kind)


def find_published(path: Path) -> list[tuple[Profile, Path]]:
    """``(shipped profile, source folder)`` for every folder of a published dataset (a kind
    with its own profile kind, not a recording or a tree) at or under ``path``, trying each
    kind's default profile first (``nclt`` before ``nclt-lb3``)."""
    kinds = {k.profile_kind for k in KINDS} - {"bag", "release"}
    profs = [p for p in map(load_profile, available_profiles()) if p.kind in kinds]
    out: list[tuple[Profile, Path]] = []
    seen: set[Path] = set()
    for prof in sorted(profs, key=lambda p: (p.kind, p.name != p.kind)):
        for f in kind_named(prof.kind).find(path, prof):
            if f not in seen:
                seen.add(f)
                out.append((prof, f))
    return sorted(out, key=lambda x: str(x[1]))


def kind_named(name: str) -> SourceKind:
    for k in KINDS:
        if k.name == name:
            return k
    raise KeyError(name)


__all__ = [
    "KINDS",
    "CameraImage",
    "OpenOptions",
    "Provenance",
    "Source",
    "SourceKind",
    "SourceResult",
    "find_published",
    "kind_named",
    "register",
]
