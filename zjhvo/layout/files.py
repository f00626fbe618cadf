"""Writing files into a root: atomically, never through a link, with the umask's modes."""

from __future__ import annotations

import contextlib
import os
import secrets
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import OutputError
from .names import MANIFEST, SEQUENCE_JSON


def _create_exclusive(folder: Path, stem: str) -> tuple[int, Path]:
    """A new file ``folder/.<stem>.<random>.tmp`` opened for writing: created exclusively, never
    through a link, with the mode the umask gives (``0o666 & ~umask``, unlike ``mkstemp``'s 0600)."""
    flags = (
        os.O_WRONLY
        | os.O_CREAT
        | os.O_EXCL
        | getattr(os, "O_NOFOLLOW", 0)
        | getattr(os, "O_CLOEXEC", 0)
    )
    for _ in range(100):
        tmp = folder / f".{stem}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise OutputError("cannot create a temporary file", path=folder)  # pragma: no cover


def create_temporary(path: Path) -> tuple[int, Path]:
    """``(fd, temporary path)`` beside ``path``, opened for writing (see ``_create_exclusive``)."""
    try:
        return _create_exclusive(path.parent, path.name)
    except OSError as err:
        raise OutputError(
            f"cannot write here: {err.strerror}", path=path, hint="choose a folder you can write"
        ) from err


def _make_folder(folder: Path, what: str, hint: str) -> None:
    """``mkdir -p folder``, or an ``OutputError`` that says why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {what}: {err.strerror}", path=folder, hint=hint) from err


def ensure_parent(path: Path) -> None:
    """Create the folder that will hold ``path`` (an ``OutputError`` that says why if it cannot)."""
    parent = Path(path).parent
    if parent.is_dir():
        return
    if parent.exists():
        raise OutputError(
            "is not a folder", path=parent, hint=f"choose another place for {Path(path).name}"
        )
    _make_folder(parent, "the folder", "choose a place you can write")


@contextlib.contextmanager
def atomic_output(path: str | Path, mkdir: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; on success it replaces ``path`` in one
    step (so readers never see half a file, and a link planted at ``path`` is replaced, never
    written through). On any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    if mkdir:
        ensure_parent(path)
    fd, tmp = create_temporary(path)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes, mkdir: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (see ``atomic_output``), synced to disk."""
    with atomic_output(path, mkdir) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def save_figure(fig: Any, path: str | Path, dpi: int = 80) -> None:
    """Save a matplotlib figure atomically (see ``atomic_output``) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_output(path, mkdir=True) as tmp:
            fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png", dpi=dpi)
    finally:
        plt.close(fig)


def atomic_write_text(path: str | Path, text: str, mkdir: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically, with the umask's file mode."""
    atomic_write_bytes(path, text.encode(), mkdir)


def check_writable_root(root: Path) -> None:
    """Create ``root`` if needed; raise ``OutputError`` if it cannot hold a dataset."""
    if root.exists() and not root.is_dir():
        raise OutputError(
            "output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)"
        )
    _make_folder(root, "the output folder", "choose a folder you can write (-o DIR)")
    if not root.is_dir():
        raise OutputError(
            "output path exists and is not a folder", path=root, hint="choose a folder (-o DIR)"
        )
    manifest = root / MANIFEST
    foreign = [
        p
        for p in root.iterdir()
        if not p.name.startswith(".") and not (p / SEQUENCE_JSON).is_file()
    ]
    if not manifest.exists() and foreign:
        # a non-empty folder that is not a zjhvo root (sequences alone are a root whose first
        # convert was killed before it wrote zjhvo.json): refuse rather than mix
        raise OutputError(
            "output folder is not empty and is not a zjhvo dataset",
            path=root,
            hint="give an empty folder or an existing zjhvo root",
        )
    try:
        fd, tmp = tempfile.mkstemp(dir=root, prefix=".probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise OutputError(
            f"output folder is not writable: {err.strerror}",
            path=root,
            hint="fix its permissions or choose another folder (-o DIR)",
        ) from err


def is_partial_file(p: Path) -> bool:
    """Whether ``p`` is a temporary file of ``atomic_output`` (``.NAME.<random>.tmp``)."""
    return p.name.startswith(".") and p.name.endswith(".tmp") and p.name.count(".") >= 3


def remove_partial_files(folder: Path, names: list[str]) -> None:
    """Temporary files of ``atomic_output`` for ``names`` left by a killed run (``.NAME.*.tmp``)."""
    for n in names:
        for p in folder.glob(f".{n}.*.tmp"):
            if p.is_file() and not p.is_symlink():
                p.unlink(missing_ok=True)
