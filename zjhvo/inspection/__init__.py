"""``zjhvo inspect``: what a recording or tree holds, and a profile that converts it.

Like ``rosbag info`` and ``mcap info``: topics, types and where their definitions come from,
counts, rates and time ranges (from the index or summary where the format has one), plus what
one sample of each topic shows: image sizes and encodings, camera frames, the static tf tree, the
dynamic tf edges and the fields of every message that could be a pose. From that it proposes a
profile (``propose``): cameras by message type, named after their topics; localisation by type
(a standard pose type), by field names (``x``/``y``/``theta|yaw|heading``, ``pose.position``) or
by a tf chain; calibration from ``CameraInfo`` and ``/tf_static`` when they reach every camera.

Only the first messages of each topic are read (one walk that stops when every topic has been
sampled), so inspecting an indexed recording of any size reads its index and a few chunks.
"""

from __future__ import annotations

from pathlib import Path

from ..conversion.paths import Sources, source_paths
from ..errors import SourceError
from ..profiles import Profile
from ..sources import find_published
from ..sources import recording as recording_source
from ..sources.base import check_source_path
from .model import Inspection, TopicInfo
from .propose import ANY_BAG, propose
from .published import inspect_published
from .recording import inspect_recording
from .report import format_text, write_profile
from .tree import find_image_trees, inspect_tree


def inspect(paths: Sources, max_chunk_mb: int = 256) -> list[Inspection]:
    """Inspect every source under ``paths`` (recordings, bag folders, trees, folders of them);
    one path (``str`` or ``Path``) is one source."""
    out = []
    for src in source_paths(paths):
        p = Path(src).expanduser()
        check_source_path(p)
        found = _sources(p)
        if not found:
            raise SourceError(
                "holds no recordings and no trajectory folders",
                path=p,
                hint="give .bag/.db3/.mcap files, ROS2 bag folders or a folder of camera folders",
            )
        for kind, f in found:
            if kind == "tree":
                out.append(inspect_tree(f, p))
            elif isinstance(kind, Profile):
                out.append(inspect_published(kind, f, p))
            else:
                out.append(inspect_recording(f, max_chunk_mb << 20))
    return out


def _sources(p: Path) -> list[tuple[str | Profile, Path]]:
    """Recordings (by the registry's rule), the published datasets' folders (by their shipped
    profiles) and trees (any folder of camera image folders)."""
    published: list[tuple[str | Profile, Path]] = list(find_published(p))
    if published:
        return published
    rec = recording_source.find(p, ANY_BAG)
    if rec:
        return [("recording", r) for r in rec]
    if p.is_dir():
        trees = find_image_trees(p)
        if trees:
            return [("tree", t) for t in trees]
        out: list[tuple[str | Profile, Path]] = []
        for child in sorted(p.iterdir()):
            if not child.name.startswith("."):
                out += [("recording", r) for r in recording_source.find(child, ANY_BAG)]
        return out
    return []


__all__ = ["Inspection", "TopicInfo", "inspect", "propose", "format_text", "write_profile"]
