"""The one exception hierarchy of zjhvo.

Every error carries structured fields (the file, the record, what to do) and builds its own
message from them, so a user always learns *where* the problem is and *what to try*; a caller
reads the fields (``err.path``, ``err.topic``; ``MissingTopicsError.missing``,
``SchemaVersionError.found``) instead of parsing the text. The message is one line, every
control character in it escaped (``zjhvo.text.escape``): a file name's ESC[2J or newline is
shown, never obeyed, by a terminal; the fields keep what they were given.

    ZjhvoError
    ├── SourceError        a recording or release folder that cannot be read
    │   └── TopicError     a topic that is missing or has an unexpected message type
    │       └── MissingTopicsError  cameras whose image topics a recording lacks
    ├── CalibrationError   calibration that is missing, malformed or physically implausible
    ├── LayoutError        a converted dataset that is damaged, incomplete or of another version
    │   ├── NotARootError  a path that is no dataset root at all (no zjhvo.json, or another's)
    │   ├── SchemaVersionError
    │   └── OutdatedSequenceError  converted with a reading since found wrong: re-convert it
    ├── OutputError        an output location that cannot be written
    ├── StorageError       a root on object storage that cannot be reached, read or written
    ├── ProfileError       a converter profile or option that is not valid (also a ValueError)
    ├── PairsError         a pair index that is missing, stale or built with other parameters
    └── ShapeError         an array of the wrong shape (also a ValueError)
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .text import escape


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
        """Pickle with every field, a subclass's own included (errors cross process boundaries
        in ``convert --jobs``), without calling ``__init__`` again."""
        return (_restore, (type(self), dict(self.__dict__), self.args))

    def with_context(
        self, *, path: str | Path | None = None, problem: str | None = None
    ) -> ZjhvoError:
        """A copy of this error (same class, same typed fields) naming ``path`` and/or saying
        ``problem`` instead (for a caller that knows the file or the item an error below it
        concerns)."""
        new = copy.copy(self)
        if path is not None:
            new.path = str(path)
        if problem is not None:
            new.problem = problem
        new.args = (new._message(),)
        return new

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
        # names from files (a path, a topic) and what they hold: one line, no control character
        return escape(msg)


def _restore(cls: type[ZjhvoError], fields: dict[str, Any], args: tuple) -> ZjhvoError:
    err = cls.__new__(cls)
    err.__dict__.update(fields)
    err.args = args
    return err


class SourceError(ZjhvoError):
    """A recording or release folder that cannot be read as asked."""


class TopicError(SourceError):
    """A topic is missing from a recording or carries an unexpected message type."""


class MissingTopicsError(TopicError):
    """Cameras whose image topics a recording lacks. ``missing``: ``(topic, camera)`` of each;
    ``available``: the recording's topics; ``damaged``: why the recording may have lost them
    (its corrupt records), if it is damaged."""

    def __init__(
        self,
        missing: Sequence[tuple[str, str]],
        available: Sequence[str],
        *,
        path: str | Path | None = None,
        damaged: str | None = None,
    ) -> None:
        self.missing = tuple((str(t), str(c)) for t, c in missing)
        self.available = tuple(available)
        self.damaged = damaged
        cams = ", ".join(f"{cam} ({t})" for t, cam in self.missing)
        fix = " ".join(f"--topic {cam}.image_topic=/your/topic" for _, cam in self.missing)
        problem = (
            f"{len(self.missing)} camera image topic(s) missing: {cams}; topics here: "
            f"{list(self.available)}"
        )
        if damaged:
            problem += f"; the recording is damaged: {damaged}"
        super().__init__(
            problem,
            path=path,
            where="topics",
            hint=f"override them: {fix}; `zjhvo inspect FILE` proposes a profile",
        )


class CalibrationError(ZjhvoError):
    """Calibration that is missing, malformed or physically implausible."""


class LayoutError(ZjhvoError):
    """A converted dataset (or one of its files) is damaged or incomplete."""


class NotARootError(LayoutError):
    """A path that is no zjhvo dataset root at all: missing, a file, a folder without
    ``zjhvo.json``, or one whose ``zjhvo.json`` is another program's (an error, never a finding
    of ``validate``)."""


class SchemaVersionError(LayoutError):
    """A dataset or document written with a schema version this zjhvo cannot read. ``found``:
    the version it says; ``supported``: the one this zjhvo reads; ``migrate_root``: the root
    ``zjhvo migrate`` brings to ``supported`` (``None``: newer than this zjhvo, or no migration
    from ``found`` exists). The message and hint follow from these."""

    def __init__(
        self,
        found: int,
        supported: int,
        *,
        path: str | Path | None = None,
        migrate_root: str | Path | None = None,
        problem: str | None = None,
        hint: str | None = None,
    ) -> None:
        self.found, self.supported = found, supported
        self.migrate_root = None if migrate_root is None else str(migrate_root)
        if found > supported:
            text = f"written with schema version {found}, this zjhvo reads up to {supported}"
            fix = "upgrade zjhvo (pip install -U zjhvo) to read this dataset"
        elif self.migrate_root is not None:
            text = f"written with old schema version {found}"
            fix = f"run `zjhvo migrate {self.migrate_root}` to bring it to version {supported}"
        else:
            text = f"written with old schema version {found}"
            fix = f"no migration from version {found} exists; re-convert the source with this zjhvo"
        super().__init__(problem or text, path=path, hint=hint or fix)


class OutdatedSequenceError(LayoutError):
    """A sequence an older zjhvo converted with a reading of its source since found wrong (the
    part it affects is refused; the hint names the command that re-converts it)."""


class OutputError(ZjhvoError):
    """An output location that cannot be written."""


class StorageError(ZjhvoError):
    """A root on object storage (``s3://``, ``gs://``, ``https://``, ...) that cannot be reached,
    read or written: an unreachable endpoint, a missing bucket, a denied key, an object cut short
    or changed while it was read."""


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
