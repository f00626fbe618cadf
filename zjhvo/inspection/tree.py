"""Inspecting trees of camera image folders: trajectories, camera folders, the pose file and
the calibration file, and the release-kind profile that converts them."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..calibration import release_camera_entry, release_camera_names
from ..errors import CalibrationError, SourceError
from ..profiles import CalibrationSource, CameraSource, LocalisationSource, Profile
from ..read.codecs import image_size
from ..read.release import IMAGE_SUFFIXES, MAX_POSE_FILE_BYTES, image_bytes, text_lines
from .model import Inspection, TopicInfo


def find_image_trees(root: Path) -> list[Path]:
    """Trajectory folders under ``root``: a pose file (``*.txt`` of 8 columns) beside folders of
    stamped images."""
    found = []
    for d in [root, *sorted(x for x in root.rglob("*") if x.is_dir())]:
        if _camera_dirs(d) and _pose_file(d) is not None:
            found.append(d)
    return found


def _camera_dirs(d: Path) -> list[Path]:
    out = []
    for c in sorted(x for x in d.iterdir() if x.is_dir() and not x.name.startswith(".")):
        if any(_stamped_image(f) for f in _first(c.iterdir(), 20)):
            out.append(c)
    return out


def _first(it: Iterator[Path], n: int) -> list[Path]:
    out = []
    for x in it:
        out.append(x)
        if len(out) >= n:
            break
    return out


def _stamped_image(f: Path) -> bool:
    return (
        f.suffix.lower() in IMAGE_SUFFIXES and re.fullmatch(r"\d+(\.\d{1,9})?", f.stem) is not None
    )


def _pose_file(d: Path) -> Path | None:
    """The TUM pose file of a trajectory folder: a known name (whatever it is: conversion says
    what is wrong with a FIFO or folder of that name), else the one ``*.txt`` whose first data
    line has eight numbers (read as conversion reads it: regular files, bounded lines)."""
    for name in ("tum_gt.txt", "poses.txt"):
        if os.path.lexists(d / name):
            return d / name
    for f in sorted(d.glob("*.txt")):
        if f.name.startswith("calibration"):
            continue
        try:
            for k, line in text_lines(f, MAX_POSE_FILE_BYTES, "pose file"):
                s = line.strip()
                if s and not s.startswith("#"):
                    parts = s.replace(",", " ").split()
                    if len(parts) == 8 and all(_float(p) for p in parts):
                        return f
                    break
                if k >= 50:
                    break
        except SourceError:
            continue
    return None


def _float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def inspect_tree(traj: Path, root: Path) -> Inspection:
    from ..read.release import CALIBRATION_FILES, find_calibration

    cams = _camera_dirs(traj)
    infos = []
    profile_cams = []
    calib = find_calibration(traj, root, CALIBRATION_FILES)
    try:
        entries = release_camera_names(calib) if calib else []
    except CalibrationError:  # unreadable: the conversion will say why
        entries = []
    notes = []
    for c in cams:
        files = sorted(f for f in c.iterdir() if _stamped_image(f))
        stamps = sorted(tree_stamp(f) for f in files)
        codec = IMAGE_SUFFIXES[files[0].suffix.lower()]
        sample: dict[str, Any] = {"kind": "image", "codec": codec}
        try:
            size = image_size(image_bytes(files[0], codec), codec)
        except SourceError as err:
            size = str(err)
            notes.append(f"conversion would fail: {err}")
        if not isinstance(size, str):
            sample.update(width=size[0], height=size[1])
        infos.append(
            TopicInfo(
                c.name + "/", f"images/{codec}", len(files), "file", stamps[0], stamps[-1], sample
            )
        )
        entry = release_camera_entry(calib, c.name) if calib and entries else None
        name = entry or re.sub(r"[^A-Za-z0-9_]", "_", c.name)
        profile_cams.append(CameraSource(name, image_dir=c.name))
    unmatched = [c.image_dir for c in profile_cams if entries and c.name not in entries]
    if unmatched:
        notes.append(
            f"camera folders {unmatched} match no camera of the calibration file ({entries}): "
            "set each camera's name to its calibration entry in the profile (cameras: NAME: "
            "{image_dir: FOLDER})"
        )
    pose = _pose_file(traj)
    if pose is None:  # find_image_trees found it by its pose file
        raise RuntimeError(f"{traj}: a trajectory folder without its pose file")
    cal_name = None
    if calib is None:
        others = sorted(f.name for d in (traj, root) for f in d.glob("*calib*") if f.is_file())
        if others:
            cal_name = others[0]
            notes.append(f"calibration: using {cal_name} (not a standard name)")
        else:
            notes.append("no calibration file found: pass --calibration FILE")
    else:
        cal_name = calib.name
    try:
        poses = sum(1 for _ in text_lines(pose, MAX_POSE_FILE_BYTES, "pose file"))
    except SourceError as err:
        poses = 0
        notes.append(f"conversion would fail: {err}")
    infos.append(TopicInfo(pose.name, "tum", poses, "file"))
    prof = Profile(
        f"inspected-{re.sub(r'[^A-Za-z0-9_.-]', '_', traj.name)}",
        "release",
        tuple(profile_cams),
        LocalisationSource(topic=None, file=pose.name),
        CalibrationSource("file", file=cal_name),
    )
    nbytes = sum(f.stat().st_size for f in traj.rglob("*") if f.is_file())
    span = (
        min(i.first_ns for i in infos if i.first_ns),
        max(i.last_ns for i in infos if i.last_ns),
    )
    return Inspection(str(traj), "tree", nbytes, span, tuple(infos), (), (), (), prof, tuple(notes))


def tree_stamp(f: Path) -> int:
    from ..read.release import parse_stamp_ns

    return parse_stamp_ns(f.stem)
