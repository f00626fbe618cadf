"""Sequences an older zjhvo converted with a reading of their source since found wrong.

Each is recognised from its own ``sequence.json`` (and the ``source`` line of its
``calibration.yaml``); ``Sequence.calibration`` refuses the part that is wrong with an
``OutdatedSequenceError`` and ``zjhvo validate`` reports it as a finding, both naming the
command that re-converts it. What does not depend on the wrong part (frames, poses, images,
pairs, eval) stays readable.

- **Oxford RobotCar camera extrinsics.** The SDK's ``extrinsics/<camera>.txt`` is vehicle to
  camera (``G_camera_vehicle`` in ``project_laser_into_camera.py``; robotcar-dataset-sdk#22);
  zjhvo before ``source.frames.camera_extrinsics`` (``OXFORD_CAMERA_EXTRINSICS``) read it as the
  camera's pose, storing ``T_ego_cam = F @ E @ G`` instead of ``F @ inv(E) @ G`` (mono_left
  1.6 m to the right of the car, looking right). Not migrated: ``E`` and ``G_camera_image``
  cannot be told apart in their product without the SDK's files, so the sequence is
  re-converted. Calibrations that did not come from the SDK's files (``--calibration FILE``)
  are the user's and are kept.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import OutdatedSequenceError
from .documents import SequenceInfo

#: ``source.frames`` key naming how an Oxford conversion read the SDK's camera extrinsics files
OXFORD_CAMERA_EXTRINSICS_KEY = "camera_extrinsics"
#: its value: ``extrinsics/<camera>.txt`` is ``G_camera_vehicle`` (p_camera = T p_vehicle)
OXFORD_CAMERA_EXTRINSICS = "vehicle_to_camera"
#: how the ``source`` line of a calibration.yaml made from the SDK's files begins
OXFORD_SDK_CALIBRATION = "RobotCar SDK"


def _is_oxford(info: SequenceInfo) -> bool:
    return "oxford" in (info.source.get("kind"), info.profile.get("kind"))


def _source_frames(info: SequenceInfo) -> Mapping[str, Any]:
    frames = info.source.get("frames")
    return frames if isinstance(frames, Mapping) else {}


def reconvert_hint(info: SequenceInfo, seq_dir: Path) -> str:
    """What to run to convert ``info``'s source again into the root of ``seq_dir``."""
    src = info.source.get("path") or "<run folder>"
    hint = f"re-convert it: zjhvo convert {src} -o {seq_dir.parent} --overwrite"
    profile = info.profile.get("name")
    if profile and profile != info.source.get("kind"):
        hint += f", with --profile for the profile {profile!r} it was converted with"
    return hint


def outdated_calibration(info: SequenceInfo, calibration_source: str) -> str | None:
    """Why the camera extrinsics stored for ``info``'s sequence are known to be wrong (the
    problem, without the fix), or None. ``calibration_source``: its calibration.yaml's
    ``source``."""
    if not _is_oxford(info) or OXFORD_CAMERA_EXTRINSICS_KEY in _source_frames(info):
        return None
    if not calibration_source.startswith(OXFORD_SDK_CALIBRATION):
        return None  # the user's own calibration file, not the SDK's extrinsics
    return (
        f"sequence {info.name} was converted by a zjhvo that read the RobotCar SDK's camera "
        "extrinsics as the cameras' poses in the vehicle frame; they are vehicle to camera "
        "(G_camera_vehicle, as the SDK's project_laser_into_camera.py reads them), so its "
        "T_ego_cam places and points the cameras wrongly (read so, mono_left sits 1.6 m to the "
        "right of the car, looking right)"
    )


def check_calibration(info: SequenceInfo, calibration_source: str, seq_dir: Path) -> None:
    """Raise ``OutdatedSequenceError`` when the stored camera extrinsics are known wrong."""
    problem = outdated_calibration(info, calibration_source)
    if problem is not None:
        raise OutdatedSequenceError(
            problem,
            path=seq_dir,
            hint=f"{reconvert_hint(info, seq_dir)} (frames, poses, images and pairs do not "
            "depend on the camera extrinsics and stay readable)",
        )
