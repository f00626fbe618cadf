"""Converter profiles: which topic (or folder) is which camera, where poses and calibration come
from, and how frames are synchronised. Profiles are YAML files in ``converters/``."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from .errors import ProfileError
from .inputs import read_text
from .layout.names import CAMERA_NAME_RULE, is_camera_name, is_relative_inside, shown
from .resources import data_dir
from .yamlio import safe_load

LOCALISATION_TYPES = (
    "auto",
    "PoseStamped",
    "PoseWithCovarianceStamped",
    "Odometry",
    "TransformStamped",
    "tf",
    "fields",
)
POSE_FIELD_KEYS = ("position", "orientation", "x", "y", "z", "yaw", "stamp")
CODECS = ("jpeg", "png")
#: ``bag``: message recordings; ``release``: trajectory trees; the published datasets' folders.
PROFILE_KINDS = ("bag", "release", "kitti", "nclt", "oxford")


def _take(d: Mapping[str, Any], allowed: set[str], where: str, path: str | None) -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ProfileError(f"{where} must be a mapping, got {type(d).__name__}", path=path)
    unknown = set(d) - allowed
    if unknown:
        raise ProfileError(
            f"unknown keys {sorted(unknown)} in {where}",
            path=path,
            hint=f"allowed: {sorted(allowed)}",
        )
    return dict(d)


@dataclass(frozen=True, slots=True)
class CameraSource:
    """One camera. ``image_topic``/``info_topic`` for recordings, ``image_dir`` (the folder name,
    default the camera's name) for trees. Raw ``sensor_msgs/Image`` pixels are encoded once as
    ``codec`` (``jpeg`` at ``quality``, or lossless ``png``); compressed images are kept as recorded."""

    name: str
    image_topic: str | None = None
    info_topic: str | None = None
    image_dir: str | None = None
    codec: str = "jpeg"
    quality: int = 95

    def __post_init__(self) -> None:
        if not is_camera_name(self.name):
            raise ProfileError(
                f"camera name {shown(self.name)} is not allowed",
                hint=f"camera names are {CAMERA_NAME_RULE}; rename the camera in the profile "
                "(its folder or topic is set by image_dir or image_topic)",
            )
        if self.image_dir is not None and not is_relative_inside(self.image_dir):
            raise ProfileError(
                f"camera {self.name}: image_dir {shown(self.image_dir)} leaves the tree",
                hint="name a folder inside the tree (relative, without ..), e.g. image_2",
            )
        if self.codec not in CODECS:
            raise ProfileError(f"camera {self.name}: codec {self.codec!r} is not one of {CODECS}")
        if not 1 <= int(self.quality) <= 100:
            raise ProfileError(f"camera {self.name}: quality must be 1..100, got {self.quality}")


@dataclass(frozen=True, slots=True)
class LocalisationSource:
    """Where poses come from. Recordings: ``topic`` with a pose ``type`` (``auto`` finds it from
    the message type), ``tf`` between ``tf_parent`` and ``tf_child`` on ``tf_topic`` (a chain of
    any length), or any message through field paths (``fields``: ``{x: x, y: y, yaw: theta,
    stamp: header.stamp}`` or ``{position: pose.position, orientation: pose.orientation}``).
    Trees: the TUM pose ``file`` of each trajectory."""

    topic: str | None = "/localization"
    type: str = "auto"
    tf_parent: str = "map"
    tf_child: str = "base_link"
    tf_topic: str = "/tf"
    stamp: str = "header"
    file: str | None = None
    fields: dict[str, str] | None = None
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        if self.type not in LOCALISATION_TYPES:
            raise ProfileError(
                f"localisation type {self.type!r} is not one of {LOCALISATION_TYPES}"
            )
        if self.fields is not None:
            if not isinstance(self.fields, Mapping) or not all(
                isinstance(v, str) for v in self.fields.values()
            ):
                raise ProfileError("localisation fields must map names to field paths")
            bad = set(self.fields) - set(POSE_FIELD_KEYS)
            if bad:
                raise ProfileError(
                    f"unknown localisation fields {sorted(bad)}",
                    hint=f"allowed: {list(POSE_FIELD_KEYS)}",
                )
        if self.fields:
            from .errors import SourceError
            from .read.decode import PoseFields

            try:
                PoseFields(**self.fields)
            except SourceError as err:
                raise ProfileError(f"localisation.fields: {err.problem}", hint=err.hint) from err
        if self.fields and self.type not in ("auto", "fields"):
            raise ProfileError(
                f"localisation fields are read only with type 'fields', not {self.type!r}",
                hint="drop localisation.fields, or set localisation.type: fields",
            )
        if self.type == "fields" and not self.fields:
            raise ProfileError(
                "localisation type 'fields' needs localisation.fields",
                hint="e.g. fields: {x: x, y: y, yaw: theta, stamp: header.stamp}",
            )
        if self.stamp not in ("header", "log"):
            raise ProfileError(f"localisation stamp must be 'header' or 'log', got {self.stamp!r}")
        if self.file is not None and not is_relative_inside(self.file):
            raise ProfileError(
                f"localisation file {shown(self.file)} leaves the trajectory folder",
                hint="name a file inside it (relative, without ..), e.g. tum_gt.txt",
            )
        if not self.max_gap_s > 0:
            raise ProfileError(f"max_gap_s must be positive, got {self.max_gap_s}")


@dataclass(frozen=True, slots=True)
class CalibrationSource:
    source: str = "camera_info"
    tf_static_topic: str = "/tf_static"
    ego_frame: str = "base_link"
    file: str | None = None

    def __post_init__(self) -> None:
        if self.source not in ("camera_info", "file"):
            raise ProfileError(
                f"calibration source must be camera_info or file, got {self.source!r}"
            )


@dataclass(frozen=True, slots=True)
class SyncOptions:
    stamp: str = "header"
    tolerance_ms: float = 10.0
    reorder_window_s: float = 2.0

    def __post_init__(self) -> None:
        if self.stamp not in ("header", "log"):
            raise ProfileError(f"sync stamp must be 'header' or 'log', got {self.stamp!r}")
        if not self.tolerance_ms >= 0 or not self.reorder_window_s > 0:
            raise ProfileError("sync tolerance_ms must be >= 0 and reorder_window_s > 0")

    @property
    def tolerance_ns(self) -> int:
        return round(self.tolerance_ms * 1e6)

    @property
    def reorder_window_ns(self) -> int:
        return round(self.reorder_window_s * 1e9)


@dataclass(frozen=True, slots=True)
class Profile:
    """A converter profile (see ``converters/*.yaml``)."""

    name: str
    kind: str  # one of PROFILE_KINDS
    cameras: tuple[CameraSource, ...]
    localisation: LocalisationSource = field(default_factory=LocalisationSource)
    calibration: CalibrationSource = field(default_factory=CalibrationSource)
    sync: SyncOptions = field(default_factory=SyncOptions)

    def __post_init__(self) -> None:
        if self.kind not in PROFILE_KINDS:
            raise ProfileError(f"profile kind must be one of {PROFILE_KINDS}, got {self.kind!r}")
        if not self.cameras:
            raise ProfileError(f"profile {self.name!r} names no cameras")

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], path: str | None = None) -> Profile:
        d = _take(
            d, {"name", "kind", "cameras", "localisation", "calibration", "sync"}, "profile", path
        )
        try:
            cams = tuple(
                CameraSource(
                    name=str(n),
                    **_take(
                        c or {},
                        set(CameraSource.__slots__) - {"name"},
                        f"camera {n}",
                        path,
                    ),
                )
                for n, c in (d.get("cameras") or {}).items()
            )
            loc = LocalisationSource(
                **_take(
                    d.get("localisation", {}),
                    set(LocalisationSource.__slots__),
                    "localisation",
                    path,
                )
            )
            cal = CalibrationSource(
                **_take(
                    d.get("calibration", {}), set(CalibrationSource.__slots__), "calibration", path
                )
            )
            syn = SyncOptions(**_take(d.get("sync", {}), set(SyncOptions.__slots__), "sync", path))
            return cls(str(d.get("name", "custom")), str(d.get("kind", "bag")), cams, loc, cal, syn)
        except ProfileError as err:
            raise ProfileError(err.problem, path=path, hint=err.hint) from err
        except TypeError as err:
            raise ProfileError(f"malformed profile: {err}", path=path) from err

    def to_dict(self) -> dict[str, Any]:
        def strip(obj: Any) -> dict[str, Any]:
            return {k: getattr(obj, k) for k in obj.__slots__ if getattr(obj, k) is not None}

        return {
            "name": self.name,
            "kind": self.kind,
            "cameras": {
                c.name: {k: v for k, v in strip(c).items() if k != "name"} for c in self.cameras
            },
            "localisation": strip(self.localisation),
            "calibration": strip(self.calibration),
            "sync": strip(self.sync),
        }

    def with_overrides(self, overrides: Mapping[str, str]) -> Profile:
        """Apply command-line overrides like ``{"cam_left.image_topic": "/x", "localisation.topic": "/y"}``.

        Every key and value is checked before use: an unknown section or key, or a value of the
        wrong type, is a ``ProfileError`` that names the override and lists what is allowed.
        """
        prof = self
        for key, value in overrides.items():
            section, _, attr = key.partition(".")
            shown = f"--topic {key}={value}"
            if not attr or not section:
                raise ProfileError(
                    f"{shown}: an override must look like SECTION.KEY=VALUE",
                    hint="e.g. --topic cam_left.image_topic=/left/compressed",
                )
            try:
                if section in self.camera_names:
                    keys = [k for k in CameraSource.__slots__ if k != "name"]
                    if attr not in keys:
                        raise ProfileError(
                            f"{shown}: cameras have no key {attr!r}", hint=f"camera keys: {keys}"
                        )
                    new: dict[str, Any] = {attr: value or None}
                    cams = tuple(
                        replace(c, **new) if c.name == section else c for c in prof.cameras
                    )
                    prof = replace(prof, cameras=cams)
                elif section in ("localisation", "calibration", "sync"):
                    sub = getattr(prof, section)
                    if attr not in sub.__slots__:
                        raise ProfileError(
                            f"{shown}: {section} has no key {attr!r}",
                            hint=f"{section} keys: {list(sub.__slots__)}",
                        )
                    prof = replace(
                        prof,
                        **{
                            section: replace(
                                sub, **{attr: _typed(getattr(sub, attr), value, shown)}
                            )
                        },
                    )
                else:
                    raise ProfileError(
                        f"{shown}: unknown section {section!r}",
                        hint=f"use a camera name {list(self.camera_names)} or localisation, "
                        "calibration, sync",
                    )
            except ProfileError as err:
                if err.problem.startswith(shown):
                    raise
                raise ProfileError(f"{shown}: {err.problem}", hint=err.hint) from err
        return prof


def _typed(current: Any, value: str, shown: str) -> Any:
    """``value`` as the type of the key's current value (numbers must parse and be finite)."""
    if isinstance(current, bool):
        if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise ProfileError(f"{shown}: expected true or false, got {value!r}")
        return value.lower() in ("true", "1", "yes")
    if isinstance(current, (int, float)):
        try:
            v = float(value)
        except ValueError:
            raise ProfileError(
                f"{shown}: expected a number, got {value!r}", hint="e.g. 10 or 2.5"
            ) from None
        if v != v or v in (float("inf"), float("-inf")):
            raise ProfileError(f"{shown}: expected a finite number, got {value!r}")
        return v if isinstance(current, float) else int(v)
    return value or None


def available_profiles() -> list[str]:
    return sorted(p.stem for p in data_dir("converters").glob("*.yaml"))


def load_profile(name_or_path: str | Path) -> Profile:
    """A shipped profile by name (``zjhvo-robot``) or a YAML file by path."""
    p = Path(name_or_path)
    if not p.is_file():
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", str(name_or_path)):
            raise ProfileError(f"no profile file {str(name_or_path)!r}")
        p = data_dir("converters") / f"{name_or_path}.yaml"
        if not p.is_file():
            raise ProfileError(
                f"unknown profile {str(name_or_path)!r}",
                hint=f"shipped profiles: {available_profiles()}, or give a YAML path",
            )
    try:
        doc = safe_load(read_text(p))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ProfileError(f"invalid YAML: {err}", path=p) from err
    return Profile.from_dict(doc or {}, path=str(p))
