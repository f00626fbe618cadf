"""Two writers on one root: processes of one machine, or machines sharing a file system. Every step
that changes what the root lists holds the root lock, so no writer takes what another holds in
the middle of a step for debris, and a file system without locks is an error, not a race."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import converted_recording, copy_of

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import OutputError
from zjhvo.layout.draft import SequenceDraft
from zjhvo.layout.manifest import LOCK, root_lock
from zjhvo.layout.root import Root
from zjhvo.synth import RigOptions, synthesize
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(a root holding ``rec`` from 1 s, the same sequence from 2 s, a recording named ``b``)."""
    d = tmp_path_factory.mktemp("shared")
    one = converted_recording(d / "rec.mcap", d / "one", duration_s=1.0, width=96, height=64)
    (d / "long").mkdir()
    two = converted_recording(
        d / "long" / "rec.mcap", d / "two", duration_s=2.0, width=96, height=64
    )
    b = synthesize(d / "b.mcap", "mcap-ros2", RigOptions(duration_s=1.0, width=96, height=64))
    return one, two, b.path


def _waits_for_lock(pid: int, lock: Path) -> bool:
    """Whether process ``pid`` is blocked on a lock of the file ``lock`` (``/proc/locks``)."""
    ino = os.stat(lock).st_ino
    for line in Path("/proc/locks").read_text().splitlines():
        parts = line.split()
        if "->" in parts and str(pid) in parts and any(p.endswith(f":{ino}") for p in parts):
            return True
    return False


@pytest.mark.skipif(not Path("/proc/locks").exists(), reason="needs Linux's /proc/locks")
def test_a_writer_waits_while_another_machine_swaps_a_sequence(made, tmp_path):
    one, two, b = made
    root = copy_of(one, tmp_path)
    # machine "far" replaces rec (--overwrite): its new copy is drafted, and it holds the lock
    # between its two renames, the old copy set aside and the new one not yet in place
    draft = root / ".tmp-rec-far-4242-abc123"
    shutil.copytree(two / "rec", draft)
    with root_lock(root):
        aside = root / ".old-rec-def456"
        os.rename(root / "rec", aside)
        writer = subprocess.Popen(
            [sys.executable, "-m", "zjhvo", "-q", "convert", str(b), "-o", str(root)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        # the second writer must wait for the lock, not heal the root under the first one
        while writer.poll() is None and not _waits_for_lock(writer.pid, root / LOCK):
            time.sleep(0.01)
        assert writer.poll() is None, f"the second writer did not wait: {writer.stdout.read()}"
        os.rename(draft, root / "rec")  # the first writer's second rename
        shutil.rmtree(aside)
    out, _ = writer.communicate(timeout=120)
    assert writer.returncode == 0, out
    r = Root(root)
    assert r.names == ["b", "rec"]
    assert len(r["rec"]) == len(Root(two)["rec"])  # the new copy, not the one set aside
    assert validate(root) == []


def test_what_a_killed_writer_set_aside_is_restored_once_it_is_gone(made, tmp_path):
    one, _, b = made
    root = copy_of(one, tmp_path)
    os.rename(root / "rec", root / ".old-rec-def456")  # killed between its renames
    convert([b], root, OPT)
    assert Root(root).names == ["b", "rec"] and validate(root) == []


def test_two_writers_of_one_name_publish_one_after_the_other(made, tmp_path):
    one, two, _ = made
    root = copy_of(one, tmp_path)
    shutil.rmtree(root / "rec")
    first, second = SequenceDraft(root, "rec"), SequenceDraft(root, "rec")
    for d in (first, second):
        shutil.rmtree(d.dir)
        shutil.copytree(two / "rec", d.dir)
        (d.dir / "checksums.sha256").unlink()
    first.publish(overwrite=False)
    with pytest.raises(OutputError, match="sequence exists already"):
        second.publish(overwrite=False)
    assert second.dir.is_dir()  # left for its writer to discard
    second.publish(overwrite=True)
    assert sorted(p.name for p in root.iterdir() if p.name.startswith(".old-")) == []
    assert not second.dir.exists() and (root / "rec" / "sequence.json").is_file()


def test_a_file_system_without_locks_is_an_error_that_says_so(made, tmp_path, monkeypatch):
    import fcntl

    one, _, b = made
    root = copy_of(one, tmp_path)
    before = sorted(p.name for p in root.rglob("*"))

    def no_locks(fd: int, op: int) -> None:
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.raises(OutputError, match="cannot lock the root") as err:
        convert([b], root, OPT)
    assert "does not support file locks" in err.value.hint
    monkeypatch.undo()
    assert sorted(p.name for p in root.rglob("*")) == before  # nothing written, nothing lost
    assert validate(root) == []


def test_the_lock_is_taken_again_by_the_thread_that_holds_it(tmp_path):
    code = (
        "import sys; from pathlib import Path; from zjhvo.layout.manifest import root_lock\n"
        "root = Path(sys.argv[1])\n"
        "with root_lock(root), root_lock(root):  # migrate publishes under its own hold\n"
        "    pass\n"
        "with root_lock(root):  # and it is free again after\n"
        "    print('free')\n"
    )
    # in a child: a lock that is not re-entrant deadlocks, which the timeout turns into a failure
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert out.stdout == "free\n", out.stderr
