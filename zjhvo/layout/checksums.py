"""``checksums.sha256`` of a sequence: every file's sha256, updated with each artifact."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from ..errors import LayoutError
from ..inputs import open_regular, read_text
from .files import atomic_write_text
from .names import CHECKSUMS


def sha256_file(path: Path, bufsize: int = 1 << 22) -> str:
    """The SHA-256 of the regular file ``path`` (``UnreadableInput``, an ``OSError``, for a FIFO,
    device or folder: never blocks on one)."""
    h = hashlib.sha256()
    with open_regular(path, sys.maxsize) as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()


def write_checksums(seq_dir: Path) -> None:
    lines = []
    for p in sorted(seq_dir.iterdir()):
        if p.is_file() and p.name != CHECKSUMS and not p.name.startswith("."):
            lines.append(f"{sha256_file(p)}  {p.name}")
    atomic_write_text(seq_dir / CHECKSUMS, "\n".join(lines) + "\n")


def update_checksums(seq_dir: Path, names: list[str], known: dict[str, str] | None = None) -> None:
    """Re-hash only ``names`` in ``checksums.sha256`` (the other entries are kept as they are);
    names whose file is gone are dropped; ``known``: digests computed while writing (not read
    again). Without a checksums file, every file is hashed."""
    try:
        sums = read_checksums(seq_dir)
    except LayoutError:
        write_checksums(seq_dir)
        return
    for n in names:
        p = seq_dir / n
        if p.is_file():
            sums[n] = (known or {}).get(n) or sha256_file(p)
        else:
            sums.pop(n, None)
    atomic_write_text(seq_dir / CHECKSUMS, "".join(f"{d}  {n}\n" for n, d in sorted(sums.items())))


def checksums_match(seq_dir: Path, names: list[str]) -> bool:
    """Whether every one of ``names`` exists and is listed in ``checksums.sha256`` with its digest."""
    try:
        sums = read_checksums(seq_dir)
    except LayoutError:
        return False
    return all((seq_dir / n).is_file() and sums.get(n) == sha256_file(seq_dir / n) for n in names)


def is_plain_name(name: str) -> bool:
    """A file name the folder itself could hold and checksums list: no separator, not ``.`` or
    ``..`` (or hidden), no control characters."""
    return (
        bool(name)
        and "/" not in name
        and "\\" not in name
        and not name.startswith(".")
        and all(ord(c) >= 32 and c != "\x7f" for c in name)
    )


def read_checksums(seq_dir: Path) -> dict[str, str]:
    """``{file name: sha256}`` of ``seq_dir/checksums.sha256``; a ``LayoutError`` naming the
    line for anything but a 64-digit hex digest and a plain file name of the folder (a name
    with a path would make the checker open files elsewhere)."""
    path = seq_dir / CHECKSUMS
    try:
        text = read_text(path, 16 << 20, follow=False)  # a FIFO, device, folder or link: refused
    except FileNotFoundError:
        raise LayoutError("no checksums.sha256", path=seq_dir) from None
    except (OSError, UnicodeDecodeError) as err:
        raise LayoutError(f"cannot read checksums.sha256: {err}", path=path) from err
    out = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        digest, _, name = line.partition("  ")
        if len(digest) != 64 or not name or any(c not in "0123456789abcdef" for c in digest):
            raise LayoutError(f"malformed line {n}", path=path)
        if not is_plain_name(name):
            raise LayoutError(
                f"line {n} names {name!r}, not a file of this folder (plain file names only)",
                path=path,
            )
        out[name] = digest
    return out
