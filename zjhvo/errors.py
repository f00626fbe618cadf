"""The one exception hierarchy of zjhvo.

Every error carries structured fields (the file, the record, what to do) and builds its own
message from them, so a user always learns *where* the problem is and *what to try*.

    ZjhvoError
    ├── SourceError        a recording or release folder that cannot be read
    │   └── TopicError     a topic that is missing or has an unexpected message type
    ├── CalibrationError   calibration that is missing, malformed or physically implausible
    ├── LayoutError        a converted dataset that is damaged, incomplete or of another version
    │   ├── NotARootError  a path that is no dataset root at all (no zjhvo.json, or another's)
    │   ├── SchemaVersionError
    │   └── OutdatedSequenceError  converted with a reading since found wrong: re-convert it
    ├── OutputError        an output location that cannot be written
    ├── ProfileError       a converter profile or option that is not valid (also a ValueError)
    ├── PairsError         a pair index that is missing, stale or built with other parameters
    └── ShapeError         an array of the wrong shape (also a ValueError)
"""

from __future__ import annotations

from pathlib import Path


class ZjhvoError(Exception):
    """Root of every error zjhvo raises on purpose."""

    def __init__(
        self,
        problem: str,
        *,
        path: str | Path | None = None,
        where: str | None = None,
        hint: str | None = None,
        topic: str | None = None,
    ) -> None:
        self.problem = problem
        self.path = None if path is None else str(path)
        self.topic = topic  # the recording's topic it concerns, if any (``where`` says it)
        self.where = f"topic {topic}" if where is None and topic is not None else where
        self.hint = hint
        super().__init__(self._message())

    def __reduce__(self) -> tuple:
        """Pickle with every field (errors cross process boundaries in ``convert --jobs``)."""
        return (
            _rebuild,
            (type(self), self.problem, self.path, self.where, self.hint, self.topic),
        )

    def _message(self) -> str:
        parts = []
        if self.path is not None:
            parts.append(f"{self.path}")
        if self.where is not None:
            parts.append(f"[{self.where}]")
        head = " ".join(parts)
        msg = f"{head}: {self.problem}" if head else self.problem
        if self.hint:
            msg += f" -> {self.hint}"
        return msg


def _rebuild(
    cls: type[ZjhvoError],
    problem: str,
    path: str | None,
    where: str | None,
    hint: str | None,
    topic: str | None = None,
) -> ZjhvoError:
    return cls(problem, path=path, where=where, hint=hint, topic=topic)


class SourceError(ZjhvoError):
    """A recording or release folder that cannot be read as asked."""


class TopicError(SourceError):
    """A topic is missing from a recording or carries an unexpected message type."""


class CalibrationError(ZjhvoError):
    """Calibration that is missing, malformed or physically implausible."""


class LayoutError(ZjhvoError):
    """A converted dataset (or one of its files) is damaged or incomplete."""


class NotARootError(LayoutError):
    """A path that is no zjhvo dataset root at all: missing, a file, a folder without
    ``zjhvo.json``, or one whose ``zjhvo.json`` is another program's (an error, never a finding
    of ``validate``)."""


class SchemaVersionError(LayoutError):
    """A dataset or document written with a schema version this zjhvo cannot read."""


class OutdatedSequenceError(LayoutError):
    """A sequence an older zjhvo converted with a reading of its source since found wrong (the
    part it affects is refused; the hint names the command that re-converts it)."""


class OutputError(ZjhvoError):
    """An output location that cannot be written."""


class ProfileError(ZjhvoError, ValueError):
    """A converter profile, split file or option that is not valid."""


class PairsError(ZjhvoError):
    """A pair index that is missing, stale, or built with other parameters."""


class ShapeError(ZjhvoError, ValueError):
    """An array argument with the wrong shape or dtype."""


def check_shape(name: str, shape: tuple[int, ...], expected: tuple[int | None, ...]) -> None:
    """Raise ``ShapeError`` unless ``shape`` matches ``expected`` (``None`` = any size).

    A leading ``...`` is not supported; callers pass the full expected rank.
    """
    if len(shape) != len(expected) or any(
        e is not None and s != e for s, e in zip(shape, expected, strict=False)
    ):
        exp = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ShapeError(f"{name} has shape {tuple(shape)}, expected {exp}")
