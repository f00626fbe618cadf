"""``ConvertOptions``: the options of ``convert``, in a module of their own that imports nothing
heavy (the command line reads their defaults before any command runs; ``zjhvo.conversion.convert``
imports it from here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ProfileError


@dataclass(frozen=True, slots=True)
class ConvertOptions:
    """Options of ``convert``. ``profile=None`` picks each source kind's default profile
    (``zjhvo-release`` for trees, ``zjhvo-robot`` for recordings). ``overrides`` are
    ``("SECTION.KEY", "VALUE")`` profile overrides. ``strict``: raise the first failure (its own
    exception) instead of reporting it in the summary and going on. ``ray``: run each source as
    a task on the Ray cluster at this address (``auto``: the one this node belongs to;
    ``local``: a new one on this machine) instead of ``jobs`` processes here; the root must be
    on storage every node sees."""

    profile: str | None = None
    calibration: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()
    overwrite: bool = False
    jobs: int = 1
    progress: bool = True
    max_chunk_mb: int = 256  # memory ceiling of one record / decompressed chunk (untrusted files)
    strict: bool = False
    start_s: float | None = None  # keep images from this many seconds after the recording's start
    end_s: float | None = None  # ... up to this many seconds after it (inclusive)
    exclude_topics: tuple[str, ...] = ()  # topics of a recording never read
    ray: str | None = None  # a Ray cluster's address (zjhvo.conversion.cluster)

    def __post_init__(self) -> None:
        if int(self.jobs) < 1:
            raise ProfileError(f"jobs must be >= 1, got {self.jobs}")
        if int(self.max_chunk_mb) < 1:
            raise ProfileError(f"max_chunk_mb must be >= 1, got {self.max_chunk_mb}")
        for name, v in (("start_s", self.start_s), ("end_s", self.end_s)):
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ProfileError(
                    f"{name} must be a number of seconds >= 0, got {v}",
                    hint="--start and --end count seconds from the recording's start",
                )
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ProfileError(
                f"end_s ({self.end_s:g}) must be after start_s ({self.start_s:g})",
                hint="give --start S --end E with E > S (seconds from the recording's start)",
            )
        if self.ray is not None and int(self.jobs) > 1:
            raise ProfileError(
                f"jobs={self.jobs} is for one machine; with ray the cluster's CPUs set how many "
                "sources convert at once",
                hint="leave out --jobs with --ray",
            )
        if self.ray is not None and (not isinstance(self.ray, str) or not self.ray.strip()):
            raise ProfileError(
                f"ray must be a cluster address (HOST:PORT, auto or local), got {self.ray!r}",
                hint="--ray HEAD:6379, or --ray alone for the cluster this node belongs to",
            )
        if isinstance(self.exclude_topics, str):
            raise ProfileError(
                "exclude_topics must be a tuple of topics, not one string",
                hint=f"exclude_topics=({self.exclude_topics!r},)",
            )

    @property
    def crops(self) -> bool:
        """Whether a time window is set (``start_s`` or ``end_s``)."""
        return self.start_s is not None or self.end_s is not None
