"""``zjhvo inspect`` of the published datasets' folders (KITTI odometry, NCLT, Oxford RobotCar).

Each shipped profile of a dataset kind (``kitti``, ``nclt``, ``nclt-lb3``, ``oxford``) is tried
on the path (``sources.find_published``); the first whose source finds something names the
profile to convert with. The
source is opened as conversion would open it (its image lists, pose and calibration files), so
what would fail there is reported here as a note, before any work.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .. import sources
from ..errors import ZjhvoError
from ..profiles import Profile
from ..read.codecs import image_size
from ..read.release import image_bytes
from ..sources.base import OpenOptions
from ..sources.published import SOURCE_CODECS, PublishedSource, relpath
from .model import Inspection, TopicInfo


def inspect_published(profile: Profile, path: Path, root: Path) -> Inspection:
    kind = sources.kind_named(profile.kind)
    notes = [f"convert with: zjhvo convert {path} -o ROOT --profile {profile.name}"]
    topics: list[TopicInfo] = []
    span = None
    size = 0
    try:
        src = kind.open(path, profile, OpenOptions(tree_root=root))
    except ZjhvoError as err:
        notes.append(f"conversion would fail: {err}")
        return Inspection(str(path), profile.kind, 0, None, (), (), (), (), profile, tuple(notes))
    if not isinstance(src, PublishedSource):  # every published kind opens one
        raise TypeError(f"{profile.kind} opened a {type(src).__name__}, not a PublishedSource")
    with src:
        files = src.files()
        size = sum(f.stat().st_size for f in files)
        sizes: dict[str, tuple[int, int]] = {}
        for cam, items in src.lists.items():
            first = items[0].path
            codec = SOURCE_CODECS.get(first.suffix.lower(), first.suffix)
            sample: dict[str, Any] = {"kind": "image", "codec": codec}
            wh = _file_size(first, codec)
            if wh is not None:
                sample.update(width=wh[0], height=wh[1])
                sizes[cam] = (wh[1], wh[0]) if src.plans[cam].turn_cw else wh
            if src.plans[cam].applied:
                sample["processing"] = ", ".join(src.plans[cam].applied)
            topics.append(
                TopicInfo(
                    relpath(first.parent, path) + "/",
                    f"images/{codec}",
                    len(items),
                    "file",
                    items[0].stamp_ns,
                    items[-1].stamp_ns,
                    sample,
                )
            )
            lo, hi = items[0].stamp_ns, items[-1].stamp_ns
            span = (min(lo, span[0]), max(hi, span[1])) if span else (lo, hi)
        for key, val in src.topics.items():
            if isinstance(val, dict) and val.get("file"):
                notes.append(f"{key}: {val['file']} ({val.get('type', '')})")
            elif isinstance(val, dict) and "file" in val:
                notes.append(f"{key}: none (frames get has_pose = false)")
        notes += src.warnings
        try:
            rig = src.calibration(sizes)
            notes.append(f"calibration: {rig.source or profile.kind} for {list(rig.names)}")
        except ZjhvoError as err:
            notes.append(f"conversion would fail: calibration: {err}")
    return Inspection(
        str(path), profile.kind, size, span, tuple(topics), (), (), (), profile, tuple(notes)
    )


def _file_size(path: Path, codec: str) -> tuple[int, int] | None:
    """``(width, height)`` of an image file: from the header for PNG and JPEG, else decoded."""
    data = image_bytes(path, codec)
    if codec in ("png", "jpeg"):
        wh = image_size(data, codec)
        return wh if isinstance(wh, tuple) else None
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return None if img is None else (img.shape[1], img.shape[0])
