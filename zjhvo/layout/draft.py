"""Write one sequence under a temporary folder; publish it with a single rename when complete."""

from __future__ import annotations

import logging
import os
import shutil
import uuid
from pathlib import Path

from ..errors import OutputError
from .checksums import write_checksums
from .documents import SequenceInfo
from .files import remove_partial_files
from .manifest import root_lock
from .names import MANIFEST, OLD_PREFIX, SEQUENCE_JSON, TMP_PREFIX, host_id

log = logging.getLogger(__name__)


class SequenceDraft:
    """A sequence being written under ``<root>/.tmp-<name>-<id>``; ``publish`` makes it visible."""

    def __init__(self, root: Path, name: str) -> None:
        self.root = root
        self.name = name
        self.dir = root / (f"{TMP_PREFIX}{name}-{host_id()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
        try:
            self.dir.mkdir()
        except OSError as err:
            raise OutputError(f"cannot create a folder: {err.strerror}", path=self.dir) from err

    def write_info(self, info: SequenceInfo) -> None:
        """Write ``sequence.json`` (last: a draft without it is never taken for a sequence)."""
        info.save(self.dir / SEQUENCE_JSON)

    def publish(self, overwrite: bool) -> Path:
        """Checksum everything, then swap the draft into place (old copy removed only after).

        The swap holds the root lock: another writer (here or on another machine) never sees
        the moment between the two renames, when the previous copy is set aside, and so never
        takes it for what a killed run left (``heal_root``); two writers of one name publish
        one after the other (the second fails unless ``overwrite``)."""
        write_checksums(self.dir)
        final = self.root / self.name
        with root_lock(self.root):
            old = None
            if final.exists() or final.is_symlink():
                if not overwrite:
                    raise OutputError(
                        "sequence exists already", path=final, hint="pass --overwrite to replace it"
                    )
                old = self.root / f"{OLD_PREFIX}{self.name}-{uuid.uuid4().hex[:6]}"
                _rename(final, old)
            try:
                _rename(self.dir, final)
            except OutputError:
                if old is not None:
                    os.rename(old, final)  # the previous copy back in place
                raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def discard(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def _rename(src: Path, dst: Path) -> None:
    try:
        os.rename(src, dst)
    except OSError as err:
        raise OutputError(
            f"cannot move {src.name} to {dst.name}: {err.strerror}", path=dst
        ) from err


def heal_root(root: Path) -> None:
    """Undo what killed writers left in ``root``: partial manifests, drafts of dead processes on
    this host (``remove_stale``) and copies moved aside (``restore_or_remove_old``). Under the
    root lock, so what a live writer holds in the middle of a step is never taken for debris."""
    with root_lock(root):
        remove_partial_files(root, [MANIFEST])
        for stale in root.glob(f"{TMP_PREFIX}*"):
            remove_stale(stale)
        for old in root.glob(f"{OLD_PREFIX}*"):
            restore_or_remove_old(root, old)


def restore_or_remove_old(root: Path, old: Path) -> None:
    """A run killed while replacing a sequence (``--overwrite``) leaves its previous copy as
    ``.old-<name>-<id>``: put it back when the sequence is missing, else remove it."""
    name = old.name[len(OLD_PREFIX) :].rsplit("-", 1)[0]
    final = root / name
    if (
        old.is_dir()
        and not old.is_symlink()
        and not final.exists()
        and (old / SEQUENCE_JSON).is_file()
    ):
        try:
            os.rename(old, final)
            log.warning("%s: restored the copy a killed --overwrite run had moved aside", final)
            return
        except OSError:
            pass
    if old.is_dir() and not old.is_symlink():
        shutil.rmtree(old, ignore_errors=True)


def remove_stale(path: Path) -> None:
    """Drafts left by a crashed run on *this* host (its process is gone) are removed; live ones,
    and every draft of another host (whose processes this host cannot see), are left alone.
    Drafts are named ``.tmp-<name>-<host>-<pid>-<id>``."""
    parts = path.name[len(TMP_PREFIX) :].rsplit("-", 3)
    if len(parts) != 4 or parts[1] != host_id() or path.is_symlink():
        return
    try:
        pid = int(parts[2])
    except ValueError:
        return
    try:
        os.kill(pid, 0)
        alive = pid != os.getpid()
    except ProcessLookupError:
        alive = False
    except PermissionError:
        alive = True
    if not alive:
        shutil.rmtree(path, ignore_errors=True)
