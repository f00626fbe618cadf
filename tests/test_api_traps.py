"""The Python API as a newcomer types it: one int is a square size, an unknown split part lists
the parts there are, an unmet ``p_high`` warns, objects print what they hold, frames index as in
Python, the package is typed, and the README's snippet runs as pasted on the demo's root."""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import converted_recording

import zjhvo
from zjhvo import FrameDataset, PairDataset, Root
from zjhvo.errors import ProfileError

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def demo_like(tmp_path_factory):
    """A root laid out as `zjhvo demo` leaves it: zjhvo-demo/data with the sequence recording."""
    base = tmp_path_factory.mktemp("demo_like")
    (base / "zjhvo-demo").mkdir()
    converted_recording(
        base / "zjhvo-demo" / "recording.mcap",
        base / "zjhvo-demo" / "data",
        pairs=True,
        duration_s=8.0,
        width=192,
        height=120,
    )
    return base


@pytest.fixture(scope="module")
def root(demo_like):
    return demo_like / "zjhvo-demo" / "data"


def test_one_int_is_a_square_size(root):
    ds = PairDataset(root, split=None, size=96)
    assert ds[0]["images"].shape[-2:] == (96, 96)
    fd = FrameDataset(root, size=64)
    assert fd[0]["images"].shape[-2:] == (64, 64)


@pytest.mark.parametrize("size", [2.5, True, (64, 64, 3), (0, 64), "224"])
def test_a_size_that_is_no_size_is_a_clear_error(root, size):
    with pytest.raises(ProfileError, match=r"size must be \(height, width\)"):
        PairDataset(root, split=None, size=size)


def test_an_unknown_split_part_lists_the_parts_there_are(root):
    with pytest.raises(ProfileError) as err:
        PairDataset(root, split="val")
    text = str(err.value)
    assert "'val' is not a part of the 'paper' split file (its parts: train, test)" in text
    assert "split='train' or 'test'" in text
    assert "paper.yaml" not in text and "site-packages" not in text  # no internal path


def test_a_p_high_the_pairs_cannot_meet_warns(tmp_path, caplog):
    # 2 s on the synthetic circle: under 10 degrees of turn, so no high-rotation pair at all
    short = converted_recording(
        tmp_path / "short.mcap", tmp_path / "out", pairs=True, duration_s=2.0, width=96, height=64
    )
    with caplog.at_level(logging.WARNING, logger="zjhvo.datasets.pairs"):
        ds = PairDataset(short, split=None)
    assert ds.high_share == 0.0
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "p_high=0.70 cannot be met" in msg and "['short']" in msg, msg
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="zjhvo.datasets.pairs"):
        PairDataset(short, split=None, p_high=0.0)  # asked for none: nothing to warn about
    assert not caplog.records


def test_datasets_print_what_they_hold(root):
    ds = PairDataset(root, split=None)
    text = repr(ds)
    assert "object at" not in text
    assert re.search(r"PairDataset\('.*data', sequences=1, items=\d+, ", text), text
    assert "cameras=('cam_front_left',), size=(224, 384)" in text
    assert f"high_share={ds.high_share:.2f} (p_high=0.7)" in text
    fd = FrameDataset(root, mode="consecutive", stride=4, cameras="cam_left")
    assert repr(fd).endswith(
        f"sequences=1, items={len(fd)} consecutive pairs (i, i + 4), cameras=('cam_left',), "
        "size=(120, 192))"
    ), repr(fd)


def test_sequence_info_prints_as_the_document(root):
    seq = Root(root)["recording"]
    assert json.loads(str(seq.info)) == json.loads((seq.dir / "sequence.json").read_text())
    text = repr(seq.info)
    assert "mappingproxy" not in text and len(text) < 300
    assert text.startswith("SequenceInfo(name='recording', frames=")


def test_frames_index_from_the_end_as_in_python(root):
    seq = Root(root)["recording"]
    n = len(seq)
    assert seq.encoded("cam_left", -1).tobytes() == seq.encoded("cam_left", n - 1).tobytes()
    assert (seq.image("cam_left", -n) == seq.image("cam_left", 0)).all()
    with pytest.raises(Exception, match="out of range"):
        seq.encoded("cam_left", -n - 1)


def test_internals_are_private():
    ds_attrs = set(vars(PairDataset).keys()) | set(PairDataset.__init__.__code__.co_names)
    assert "epoch_cell" not in ds_attrs and "cams" not in ds_attrs


def test_the_package_is_typed():
    assert (Path(zjhvo.__file__).parent / "py.typed").is_file()


def test_the_readme_snippet_runs_as_pasted_on_the_demo_root(demo_like):
    text = README.read_text()
    block = re.search(r"```python\n(# after `zjhvo demo`.*?)```", text, re.S)
    assert block, "the README's first Python snippet"
    run = subprocess.run(
        [sys.executable, "-c", block.group(1)],
        cwd=demo_like,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "PairDataset('zjhvo-demo/data', sequences=1" in run.stdout
    assert '"name": "recording"' in run.stdout
