"""Reading files that may be hostile (a downloaded root, a source tree, a file named on the
command line): only regular files, never more bytes than such a file may have, JSON without
NaN, infinities, absurd nesting or numbers too long to convert.

A FIFO, a device or a folder where a document should be would block ``open`` or read forever;
they are refused before anything is read (the file is opened non-blocking and checked with
``fstat``, so nothing can swap it in between). The errors are ``OSError``s, so the callers'
existing ``except OSError`` turn them into their own error naming the file.

The files of a converted root are read with ``follow=False``: a symbolic link in a file's place
(to a file outside the root, or anywhere) is refused before anything is opened (``O_NOFOLLOW``,
or ``lstat`` for readers that open the path themselves). Files a user names on the command line
(a prediction, a profile) may be links, and are followed.
"""

from __future__ import annotations

import errno
import io
import json
import math
import os
import stat
from pathlib import Path
from typing import Any

#: The most bytes a document of a root may have (sequence.json, zjhvo.json, calibration.yaml,
#: checksums.sha256, profiles, splits): ours are kilobytes; a manifest of 100,000 sequences is
#: a few MB.
MAX_DOCUMENT_BYTES = 64 << 20

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class UnreadableInput(OSError):
    """A file that is not a regular file, or larger than such a file may be."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.strerror = message

    def __str__(self) -> str:
        return str(self.args[0])


def kind_of(mode: int) -> str:
    """What a file of ``st_mode`` ``mode`` is, in words ("a FIFO (named pipe)", "a folder")."""
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


#: what a file of a root that is a symbolic link is refused as
LINK_REFUSED = (
    "a symbolic link: the files of a root are read only where they lie, never through a link"
)


def require_regular(path: Path, follow: bool = True) -> os.stat_result:
    """``path``'s stat, ``UnreadableInput`` unless it is a regular file (a missing file:
    ``FileNotFoundError``). For readers that open the path themselves (pyarrow, h5py);
    ``follow=False`` (a file of a root): a symbolic link is refused, never followed."""
    st = os.stat(path, follow_symlinks=follow)
    if stat.S_ISLNK(st.st_mode):
        raise UnreadableInput(LINK_REFUSED)
    if not stat.S_ISREG(st.st_mode):
        raise UnreadableInput(f"{kind_of(st.st_mode)}, not a regular file")
    return st


def open_fd(path: Path, follow: bool = True) -> int:
    """A read-only, non-blocking descriptor of ``path`` (``UnreadableInput`` for a link where
    ``follow`` is false: ``O_NOFOLLOW``, so nothing is opened through it); the caller checks
    what it is with ``fstat`` and closes it."""
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    if not follow:
        flags |= getattr(os, "O_NOFOLLOW", 0)
        if not hasattr(os, "O_NOFOLLOW") and os.path.islink(path):  # no O_NOFOLLOW (Windows)
            raise UnreadableInput(LINK_REFUSED)
    try:
        return os.open(path, flags)
    except OSError as err:
        # ELOOP (Linux, macOS) or EMLINK (FreeBSD): the last part of the path is a link
        if not follow and err.errno in (errno.ELOOP, errno.EMLINK) and os.path.islink(path):
            raise UnreadableInput(LINK_REFUSED) from None
        raise


def open_regular(path: Path, max_bytes: int, follow: bool = True) -> io.BufferedReader:
    """The regular file ``path`` opened for reading in binary, ``UnreadableInput`` when it is none
    or holds more than ``max_bytes``. Opened non-blocking and checked with ``fstat``, so a FIFO
    never blocks and nothing can be swapped in between the check and the read; ``follow=False``
    (a file of a root): a symbolic link is refused, never opened."""
    fd = open_fd(path, follow)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UnreadableInput(f"{kind_of(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise UnreadableInput(
                f"{st.st_size} bytes, more than the {max_bytes} such a file may have"
            )
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: Path, max_bytes: int = MAX_DOCUMENT_BYTES, follow: bool = True) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them (``follow``: as
    ``open_regular``)."""
    with open_regular(path, max_bytes, follow) as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:  # grew while read
        raise UnreadableInput(f"more than the {max_bytes} bytes such a file may have")
    return data


def read_text(path: Path, max_bytes: int = MAX_DOCUMENT_BYTES, follow: bool = True) -> str:
    """``read_bytes`` decoded as UTF-8 (``UnicodeDecodeError`` where it is not)."""
    return read_bytes(path, max_bytes, follow).decode("utf-8")


class DocumentError(ValueError):
    """JSON that zjhvo does not read: not JSON, NaN or infinite numbers, too deep, too long. The
    message reads after the file's name ("sequence.json is not valid JSON: ...")."""


def _no_constant(name: str) -> Any:
    raise DocumentError(f"holds {name}, which is not a number zjhvo documents hold")


def _finite(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise DocumentError(f"holds {text}, which overflows to an infinite number")
    return x


def load_json(path: Path, max_bytes: int = MAX_DOCUMENT_BYTES, follow: bool = True) -> Any:
    """A JSON document from the regular file ``path``: ``DocumentError`` for invalid JSON or
    UTF-8, ``NaN``/``Infinity``, nesting past Python's recursion limit and integers of more
    than 4300 digits; ``OSError`` (``UnreadableInput`` among them) where it cannot be read
    (``follow``: as ``open_regular``)."""
    data = read_bytes(path, max_bytes, follow)
    try:
        return json.loads(data.decode("utf-8"), parse_constant=_no_constant, parse_float=_finite)
    except DocumentError:
        raise
    except UnicodeDecodeError as err:
        raise DocumentError(f"is not UTF-8 text ({err.reason} at byte {err.start})") from err
    except json.JSONDecodeError as err:
        raise DocumentError(f"is not valid JSON: {err}") from err
    except RecursionError as err:
        raise DocumentError("is nested too deeply") from err
    except ValueError as err:  # an integer of more digits than int() converts
        raise DocumentError(f"holds a number zjhvo does not read: {err}") from err
