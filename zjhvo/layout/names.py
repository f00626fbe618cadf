"""Names in a root: the files of a sequence, safe sequence names, who wrote a file."""

from __future__ import annotations

import re
from pathlib import Path

from .._version import __version__
from ..errors import LayoutError

MANIFEST = "zjhvo.json"
SEQUENCE_JSON = "sequence.json"
CALIBRATION = "calibration.yaml"
FRAMES = "frames.parquet"
POSES = "poses.parquet"
IMAGES = "images.h5"
PAIRS = "pairs.parquet"
PAIRS_STATS = "pairs_stats.png"
CHECKSUMS = "checksums.sha256"
TMP_PREFIX = ".tmp-"
OLD_PREFIX = ".old-"


RESERVED = frozenset({MANIFEST.lower()})  # names of the root itself, never a sequence


def sanitise_name(name: str) -> str:
    """A safe folder name: letters, digits, ``_ . -``; no leading dot; never empty; never one of
    the root's own names (``zjhvo.json`` becomes ``zjhvo.json_seq``)."""
    s = _safe(name)
    if not s:
        raise LayoutError(f"cannot derive a sequence name from {name!r}")
    if s.lower() in RESERVED:
        s = f"{s}_seq"
    return s


def check_sequence_name(root: Path, name: object, where: Path) -> str:
    """``name`` as read from a file, if it is a name ``sanitise_name`` could have made and it
    resolves to a folder directly inside ``root`` (not through a link elsewhere)."""
    if not isinstance(name, str) or not name or name != _safe(name) or name.lower() in RESERVED:
        raise LayoutError(
            f"{name!r} is not a valid sequence name",
            path=where,
            hint="sequence names are letters, digits and _ . - (no paths); fix or remove the entry",
        )
    p = root / name
    if p.is_symlink() or (p.exists() and p.resolve().parent != root.resolve()):
        raise LayoutError(
            f"sequence {name!r} is a link out of the root",
            path=p,
            hint="sequences must be real folders inside the root",
        )
    return name


#: Camera names become HDF5 groups, viewer entity paths and file names: letters, digits and
#: ``_ . -``, starting with a letter, digit or ``_``, at most 64 of them.
_CAMERA_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
CAMERA_NAME_RULE = "letters, digits and _ . - (at most 64, not starting with . or -)"


def is_camera_name(name: object) -> bool:
    """Whether ``name`` is a camera name a root may hold (see ``CAMERA_NAME_RULE``)."""
    return isinstance(name, str) and _CAMERA_NAME.fullmatch(name) is not None


def shown(name: object, limit: int = 60) -> str:
    """``repr(name)`` for a message, cut to about ``limit`` characters (names from files can be
    megabytes long; control characters show as escapes, never reach the terminal)."""
    text = repr(name)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(str(name))} characters)"


def is_relative_inside(path: object) -> bool:
    """Whether ``path`` (a folder or file name from a profile) stays inside the folder it is
    taken relative to: relative, no ``..`` or empty parts, no control characters."""
    if not isinstance(path, str) or not path or path.startswith(("/", "\\")):
        return False
    parts = path.replace("\\", "/").split("/")
    return all(p not in ("", ".", "..") for p in parts) and all(
        ord(c) >= 32 and c != "\x7f" for c in path
    )


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._-")[:120]


def host_id() -> str:
    """This host's name as it appears in draft names (no ``-``)."""
    import socket

    return re.sub(r"[^A-Za-z0-9_.]+", "_", socket.gethostname()) or "host"


def writer_id() -> str:
    return f"zjhvo {__version__}"
