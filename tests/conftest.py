"""Factory fixtures: synthetic recordings written by the real rosbags / mcap writers."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from zjhvo.synth import Faults, RigOptions, synthesize, synthesize_release

SUFFIX = {
    "ros1": ".bag",
    "mcap-ros2": ".mcap",
    "mcap-ros1": ".mcap",
    "ros2-db3": "",
    "ros2-mcap": "",
}
SMALL = {"duration_s": 4.0, "width": 192, "height": 120}


@pytest.fixture(autouse=True)
def _zjhvo_logger_as_it_was():
    """A CLI run in the test process (``CliRunner``) sets the ``zjhvo`` logger's level (``-q``:
    errors only) and handler; each test starts from the logger as it was, so a warning one
    test expects is never hidden by another test's ``-q`` on the same worker."""
    import logging

    logger = logging.getLogger("zjhvo")
    level, handlers = logger.level, list(logger.handlers)
    yield
    logger.setLevel(level)
    logger.handlers[:] = handlers


# Under xdist (``-n``), each module's tests run on one worker (``--dist loadgroup`` in
# pyproject's addopts, and every test without an ``xdist_group`` given its module's in
# ``pytest_collection_modifyitems``), so that a module's shared inputs (its ``scope="module"``
# fixtures: converted roots, crafted cases measured in forked children, the Ray cluster) are
# built once, not once per worker; tests marked ``xdist_group`` keep their group.


# Units that take longest, handed out first (the longest-first rule: the last unit to start is
# a short one, so no worker waits alone on a long one at the end); measured with
# ``--durations=0``, look again when the suite grows.
LONGEST_FIRST = (
    "ray",
    "test_crash_safety",
    "test_pictures",
    "test_untrusted_recordings",
    "test_untrusted_text",
    "test_eval_reference",
    "test_untrusted_output",
    "test_untrusted_bombs",
    "test_flow",
    "test_sources",
    "test_untrusted_trees",
    "test_untrusted_flow_exports",
    "test_untrusted_tables",
    "test_untrusted_h5",
)


def pytest_collection_modifyitems(config, items):
    """On an xdist worker: every test without an ``xdist_group`` gets its module's, and the
    groups in ``LONGEST_FIRST`` go first (every worker sorts the same way, as xdist requires)."""
    if not hasattr(config, "workerinput"):
        return

    def group(item) -> str:
        mark = item.get_closest_marker("xdist_group")
        if mark is None:
            name = item.path.stem
            item.add_marker(pytest.mark.xdist_group(name))
            return name
        return str(mark.args[0] if mark.args else mark.kwargs.get("name"))

    rank = {g: k for k, g in enumerate(LONGEST_FIRST)}
    keyed = [(rank.get(group(it), len(rank)), n, it) for n, it in enumerate(items)]
    items[:] = [it for _, _, it in sorted(keyed, key=lambda x: x[:2])]


def recording_path(base: Path, fmt: str, stem: str = "rec") -> Path:
    return base / f"{stem}_{fmt.replace('-', '_')}{SUFFIX[fmt]}"


@pytest.fixture
def make_recording(tmp_path: Path):
    """``make_recording(fmt, faults=None, stem="rec", **rig_options) -> SyntheticTruth``."""

    def make(fmt: str = "mcap-ros2", faults: Faults | None = None, stem: str = "rec", **kw):
        opts = RigOptions(**{**SMALL, **kw})
        return synthesize(recording_path(tmp_path, fmt, stem), fmt, opts, faults)

    return make


@pytest.fixture
def make_release(tmp_path: Path):
    def make(
        trajectories: dict[str, dict] | None = None,
        faults: Faults | None = None,
        root: str = "ZJH-VO",
    ):
        trajs = {
            k: RigOptions(**{**SMALL, **v})
            for k, v in (trajectories or {"Floor_00/traj_1": {}}).items()
        }
        return synthesize_release(tmp_path / root, trajs, faults)

    return make


def converted_recording(
    mcap: Path, root: Path, faults: Faults | None = None, pairs: bool = False, **rig
) -> Path:
    """A ROS2 MCAP recording of the synthetic rig (``RigOptions(**rig)``) written to ``mcap`` and
    converted into ``root``, with its pairs when ``pairs``; returns ``root``."""
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.pairs import build_pairs

    synthesize(mcap, "mcap-ros2", RigOptions(**rig), faults)
    res = convert([mcap], root, ConvertOptions(progress=False))
    assert all(r.status == "converted" for r in res), [r.error for r in res]
    if pairs:
        build_pairs(root, progress=False, plots=False)
    return root


def copy_of(template: Path, tmp_path: Path, name: str = "out") -> Path:
    """A test's own copy of a root built once per module (tests change the roots they get)."""
    return Path(shutil.copytree(template, tmp_path / name, symlinks=True))


def seq_name(truth_path: Path) -> str:
    return truth_path.stem if truth_path.suffix else truth_path.name


@pytest.fixture
def small_bag(make_recording) -> Path:
    """A 4 s MCAP (ROS2) recording of the synthetic rig."""
    return make_recording("mcap-ros2").path


def stored_images(seq: Path, cam: str) -> list[bytes]:
    """Every stored image of ``cam`` in ``seq/images.h5``, read with plain h5py from the layout
    DESIGN.md gives (schema 2: ``bytes`` sliced by ``offsets``), not through zjhvo's reader."""
    import h5py

    with h5py.File(seq / "images.h5", "r") as h:
        data, off = h[cam]["bytes"][:], h[cam]["offsets"][:]
    return [data[off[k] : off[k + 1]].tobytes() for k in range(off.size - 1)]


def overwrite_image(seq: Path, cam: str, k: int, data: bytes) -> None:
    """Replace image ``k`` of ``cam`` in place by ``data`` cut or padded (with zeros) to the
    image's stored length (the offsets stay as they are)."""
    import h5py
    import numpy as np

    with h5py.File(seq / "images.h5", "a") as h:
        off = h[cam]["offsets"][:]
        n = int(off[k + 1] - off[k])
        h[cam]["bytes"][off[k] : off[k + 1]] = np.frombuffer(data[:n].ljust(n, b"\0"), np.uint8)
