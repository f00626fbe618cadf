"""The image store's integrity and what migrate and heal make of a killed run's leftovers, each
checked against a computation written here (h5py's raw datasets, hashlib, pyarrow's row counts),
never against zjhvo's own helper for the same rule (issue 33).

- Offsets (DESIGN: image k is ``bytes[offsets[k]:offsets[k + 1]]``, ``offsets`` ``(N + 1,)``,
  starting at 0 and ending at the length of ``bytes``, one image a frame): offsets that end
  short of the bytes or past them, that do not start at 0, that go back, or that count fewer
  images than the sequence has frames are refused, naming ``images.h5``, by every public reader
  (``Sequence``, ``FrameDataset``, ``PairDataset``, ``validate``, ``zjhvo validate``/``info``);
  offsets that do describe the bytes (empty images, one image holding all) are read exactly.
- Storage outside the file (HDF5 external storage, a virtual dataset, an external link, a soft
  link) for every dataset a reader opens (``bytes``, ``offsets``, ``t_ns``; the camera group;
  schema 1's ``jpeg`` and ``t_ns`` for ``migrate``): refused naming the dataset, the data being
  the very data the store had (a reader that skips the check would read right and not fail).
- A property: what the reader returns for every image of a store zjhvo's writer made, joined,
  is the whole ``bytes`` dataset read raw, each image the slice its offsets give, nothing left.
- A version-2 root with what a killed convert or migrate leaves (drafts of dead processes, half
  written or whole, copies moved aside with the sequence in place or missing, a partial
  manifest, a stale lock, a manifest still at version 1): ``migrate`` (Python and CLI) and
  ``heal_root`` leave the sequences byte for byte as they were, no leftover of this host's, the
  manifest and checksums true to the files; a second run changes nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from conftest import converted_recording, copy_of
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zjhvo.cli import main
from zjhvo.errors import LayoutError, ZjhvoError
from zjhvo.layout.draft import heal_root
from zjhvo.layout.images import ImageReader, ImageWriter
from zjhvo.layout.names import host_id
from zjhvo.layout.root import Root
from zjhvo.migration import migrate
from zjhvo.validation import validate

SEQ = "rec"
CAM = "cam_left"
IMG = "images.h5"
V1 = Path(__file__).parent / "data" / "v1_root"
V1_SEQ = "rec_a"


# ------------------------------------------------------------------------------ independent
def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _hashes(root: Path) -> dict[str, str]:
    """Every regular file under ``root`` (hidden ones included, not the lock) and its sha256."""
    return {
        str(p.relative_to(root)): _sha256(p)
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.is_symlink() and p.name != ".zjhvo.lock"
    }


def _reseal(seq: Path) -> None:
    """``checksums.sha256`` made true again for what the test changed (hashlib, the file's
    documented format): only the store's own checks can then find what is wrong."""
    lines = [
        f"{_sha256(p)}  {p.name}"
        for p in sorted(seq.iterdir())
        if p.is_file() and p.name != "checksums.sha256" and not p.name.startswith(".")
    ]
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


def _raw(seq: Path, cam: str = CAM) -> tuple[bytes, list[int]]:
    """``bytes`` and ``offsets`` of ``cam`` read with plain h5py (whatever they hold)."""
    with h5py.File(seq / IMG, "r") as h:
        return h[cam]["bytes"][:].tobytes(), [int(x) for x in h[cam]["offsets"][:]]


def _describes(off: list[int], n_bytes: int, n_frames: int | None = None) -> bool:
    """The layout's rule, brute force: starts at 0, never goes back, ends at the last byte (and
    one image a frame)."""
    if not off or off[0] != 0 or off[-1] != n_bytes:
        return False
    if any(off[k] > off[k + 1] for k in range(len(off) - 1)):
        return False
    return n_frames is None or len(off) == n_frames + 1


def _slices(data: bytes, off: list[int]) -> list[bytes]:
    return [data[off[k] : off[k + 1]] for k in range(len(off) - 1)]


@contextlib.contextmanager
def _on_values(what: str) -> Iterator[None]:
    """Run a reader or writer under test: a zjhvo error or a failed check passes through, any
    other exception (an ``IndexError``, an ``OSError`` of HDF5) is a failure of the test on the
    value (zjhvo answers a store with a zjhvo error or the right bytes, nothing else)."""
    try:
        yield
    except (AssertionError, ZjhvoError, pytest.fail.Exception):
        raise
    except Exception as err:
        pytest.fail(f"{what}: {type(err).__name__}: {err}")


def _refusal(what: str, call: Callable[[], object]) -> LayoutError:
    """The ``LayoutError`` that ``call`` raises; reading on, or any other exception, fails."""
    try:
        call()
    except LayoutError as err:
        return err
    except Exception as err:
        pytest.fail(f"{what}: {type(err).__name__}: {err}, not a LayoutError")
    pytest.fail(f"{what}: read a store that breaks the layout's rule, no LayoutError")


# ----------------------------------------------------------------------------------- roots
@pytest.fixture(scope="module")
def v2_template(tmp_path_factory) -> Path:
    """A version-2 root of one 2 s sequence (30 frames, four 96x64 cameras) with its pairs."""
    base = tmp_path_factory.mktemp("v2")
    return converted_recording(
        base / f"{SEQ}.mcap", base / "root", pairs=True, duration_s=2.0, width=96, height=64
    )


def _frames(seq: Path) -> int:
    return pq.ParquetFile(seq / "frames.parquet").metadata.num_rows


# The public readers of a store, each as a loader would use it: every image of the camera
def _via_sequence(root: Path) -> list[bytes]:
    s = Root(root)[SEQ]
    return [s.encoded(CAM, k).tobytes() for k in range(len(s))]


def _via_frames(root: Path) -> list[object]:
    from zjhvo import FrameDataset

    return list(FrameDataset(root, cameras=(CAM,)))  # iterated: a short store must not end it


def _via_pairs(root: Path) -> list[object]:
    from zjhvo import PairDataset

    ds = PairDataset(root, split=None, cameras=(CAM,), size=(32, 48), p_high=0.0)
    return [ds[k] for k in range(len(ds))]


READERS: dict[str, Callable[[Path], object]] = {
    "sequence": _via_sequence,
    "frames": _via_frames,
    "pairs": _via_pairs,
}


def _refused_by_every_reader(root: Path, words: tuple[str, ...]) -> None:
    """Each reader refuses with a ``LayoutError`` naming ``images.h5`` and ``words``;
    ``validate`` has one finding, for ``images.h5``, naming them; the CLI exits 1 (validate)
    and 2 (info), never 3."""
    seq = root / SEQ
    for name, read in READERS.items():
        err = _refusal(name, lambda read=read: read(root))
        assert err.path == str(seq / IMG), (name, err)
        for w in words:
            assert w in str(err), (name, w, str(err))
    found = validate(root)
    assert [f.file for f in found] == [IMG], found
    for w in words:
        assert w in found[0].problem, (w, found)
    res = CliRunner().invoke(main, ["validate", str(root)])
    assert res.exit_code == 1 and IMG in res.output, res.output
    res = CliRunner().invoke(main, ["info", str(root)])
    assert res.exit_code == 2 and IMG in res.output, res.output
    if importlib.util.find_spec("rerun") is not None:  # the viewer's extra
        rrd = root.parent / "view.rrd"
        res = CliRunner().invoke(main, ["view", str(root), SEQ, "--save", str(rrd)])
        assert res.exit_code == 2 and IMG in res.output, res.output


def test_the_untouched_store_reads_through_every_reader(v2_template, tmp_path):
    """The reference for the refusals below: as converted, every reader reads (each image the
    slice of the raw datasets its offsets give), ``validate`` finds nothing."""
    root = copy_of(v2_template, tmp_path)
    seq = root / SEQ
    _reseal(seq)
    data, off = _raw(seq)
    assert _describes(off, len(data), _frames(seq))
    with _on_values("reading the store as converted"):
        assert _via_sequence(root) == _slices(data, off)
    assert len(_via_frames(root)) == _frames(seq) == 30
    assert len(_via_pairs(root)) >= 2
    assert validate(root) == []
    assert CliRunner().invoke(main, ["info", str(root)]).exit_code == 0
    if importlib.util.find_spec("rerun") is not None:
        rrd = tmp_path / "view.rrd"
        res = CliRunner().invoke(main, ["view", str(root), SEQ, "--save", str(rrd)])
        assert res.exit_code == 0 and rrd.stat().st_size > 0, res.output


# ---------------------------------------------------------------- 1a: offsets and their bytes
def _shift_end(delta: int) -> Callable[[h5py.File], None]:
    def plant(h: h5py.File) -> None:
        h[CAM]["offsets"][-1] = h[CAM]["offsets"][-1] + delta

    return plant


def _trailing_bytes(h: h5py.File) -> None:
    """100 bytes after the last image that no offset accounts for (written, not unallocated)."""
    ds = h[CAM]["bytes"]
    n = ds.shape[0]
    ds.resize((n + 100,))
    ds[n:] = np.arange(100, dtype=np.uint8)


def _set(k: int, value: Callable[[np.ndarray], int]) -> Callable[[h5py.File], None]:
    def plant(h: h5py.File) -> None:
        off = h[CAM]["offsets"]
        off[k] = value(off[:])

    return plant


def _swap_two(h: h5py.File) -> None:
    off = h[CAM]["offsets"]
    a, b = int(off[4]), int(off[5])
    off[4], off[5] = b, a  # image 3 ends after image 4 starts: offsets go back


def _fewer_images(h: h5py.File) -> None:
    """The camera's last 3 images gone, its offsets, bytes and stamps consistent among
    themselves: the store counts 27 images for the sequence's 30 frames."""
    g = h[CAM]
    off = g["offsets"][:]
    g["offsets"].resize((off.size - 3,))
    g["bytes"].resize((int(off[-4]),))
    g["t_ns"].resize((off.size - 4,))


OFFSET_CASES: dict[str, tuple[Callable[[h5py.File], None], tuple[str, ...]]] = {
    # the last image's end offset short of the bytes: its last 7 bytes silently unaccounted
    "end-short-of-the-bytes": (_shift_end(-7), (CAM, "offsets")),
    "bytes-after-the-last-image": (_trailing_bytes, (CAM, "offsets")),
    # the last image reading 7 bytes beyond the stored buffer
    "end-past-the-bytes": (_shift_end(+7), (CAM, "offsets")),
    "one-offset-far-past-the-bytes": (_set(6, lambda o: int(o[-1]) + 10**6), (CAM, "offsets")),
    "offsets-go-back": (_swap_two, (CAM, "offsets")),
    "first-offset-not-0": (_set(0, lambda o: 5), (CAM, "offsets")),
    "first-offset-negative": (_set(0, lambda o: -5), (CAM, "offsets")),
    "fewer-images-than-frames": (_fewer_images, (CAM, "images")),
}


@pytest.mark.parametrize("case", list(OFFSET_CASES))
def test_offsets_that_do_not_describe_the_bytes_are_refused_by_every_reader(
    v2_template, tmp_path, case
):
    plant, words = OFFSET_CASES[case]
    root = copy_of(v2_template, tmp_path)
    seq = root / SEQ
    with h5py.File(seq / IMG, "a") as h:
        plant(h)
    _reseal(seq)
    data, off = _raw(seq)
    assert not _describes(off, len(data), _frames(seq))  # the planted store breaks the rule
    _refused_by_every_reader(root, words)


def _resplit(h: h5py.File) -> None:
    """Every inner offset moved 3 bytes on (still non-decreasing, from 0 to the end)."""
    off = h[CAM]["offsets"]
    o = off[:]
    o[1:-1] = np.minimum(o[1:-1] + 3, o[-1])
    off[:] = o


def _all_in_the_last(h: h5py.File) -> None:
    """Every image but the last empty, the last holding all the bytes."""
    off = h[CAM]["offsets"]
    o = off[:]
    o[1:-1] = 0
    off[:] = o


def _empty_in_the_middle(h: h5py.File) -> None:
    """Images 10 and 11 empty: image 9 takes their bytes."""
    off = h[CAM]["offsets"]
    o = off[:]
    o[10:12] = o[12]
    off[:] = o


@pytest.mark.parametrize("plant", [_resplit, _all_in_the_last, _empty_in_the_middle])
def test_offsets_that_describe_the_bytes_read_exactly_the_slices_they_give(
    v2_template, tmp_path, plant
):
    """The contract is to read: each image exactly ``bytes[off[k]:off[k + 1]]`` of the raw
    datasets, their concatenation the whole buffer, no finding of the store's structure."""
    root = copy_of(v2_template, tmp_path)
    seq = root / SEQ
    with h5py.File(seq / IMG, "a") as h:
        plant(h)
    _reseal(seq)
    data, off = _raw(seq)
    assert _describes(off, len(data), _frames(seq))
    with _on_values("reading offsets that describe the bytes"):
        got = _via_sequence(root)
    assert got == _slices(data, off)
    assert b"".join(got) == data
    assert [f for f in validate(root) if "offsets" in f.problem] == []


# ------------------------------------------------------------- 1b: storage outside the file
def _outside(h: h5py.File) -> Path:
    p = Path(h.filename).parent.parent.parent / "outside"
    p.mkdir(exist_ok=True)
    return p


def _external(h: h5py.File, name: str) -> None:
    """``name`` re-made with HDF5 external storage: its data, unchanged, in a raw file (for
    schema 1's variable-length images, the references to them)."""
    data, dtype = h[name][:], h[name].dtype
    raw = _outside(h) / (name.replace("/", "_") + ".raw")
    raw.write_bytes(b"")
    del h[name]
    ds = h.create_dataset(
        name, shape=data.shape, dtype=dtype, external=[(str(raw), 0, h5py.h5f.UNLIMITED)]
    )
    ds[...] = data


def _virtual(h: h5py.File, name: str) -> None:
    """``name`` re-made as a virtual dataset mapping all of a dataset in another file."""
    data, dtype = h[name][:], h[name].dtype
    src = _outside(h) / (name.replace("/", "_") + ".h5")
    with h5py.File(src, "w") as o:
        o.create_dataset("data", data=data, dtype=dtype)
    del h[name]
    lay = h5py.VirtualLayout(shape=data.shape, dtype=dtype)
    lay[:] = h5py.VirtualSource(str(src), "data", shape=data.shape)
    h.create_virtual_dataset(name, lay)


def _external_link(h: h5py.File, name: str) -> None:
    """``name`` an external link to a copy of it in another file."""
    src = _outside(h) / (name.replace("/", "_") + ".h5")
    with h5py.File(src, "w") as o:
        h.copy(h[name], o, "data")
    del h[name]
    h[name] = h5py.ExternalLink(str(src), "/data")


def _soft_link(h: h5py.File, name: str) -> None:
    """``name`` a soft link to a copy of it elsewhere in the same file."""
    h.copy(h[name], h.require_group("elsewhere"), name.replace("/", "_"))
    del h[name]
    h[name] = h5py.SoftLink(f"/elsewhere/{name.replace('/', '_')}")


KINDS = {
    "external": _external,
    "virtual": _virtual,
    "external-link": _external_link,
    "soft-link": _soft_link,
}
#: every dataset a reader of a version-2 store opens (the camera group: links only)
V2_TARGETS = [
    *((ds, kind) for ds in ("bytes", "offsets", "t_ns") for kind in KINDS),
    ("", "external-link"),
    ("", "soft-link"),
]


@pytest.mark.parametrize(
    "target, kind", V2_TARGETS, ids=[f"{t or 'group'}-{k}" for t, k in V2_TARGETS]
)
def test_storage_outside_the_file_is_refused_for_every_dataset_a_reader_opens(
    v2_template, tmp_path, target, kind
):
    root = copy_of(v2_template, tmp_path)
    seq = root / SEQ
    name = f"{CAM}/{target}" if target else CAM
    before = _raw(seq)
    with h5py.File(seq / IMG, "a") as h:
        KINDS[kind](h, name)
    _reseal(seq)
    with h5py.File(seq / IMG, "r") as h:  # the data read through it is what it was
        assert h[CAM]["bytes"][:].tobytes() == before[0]
        assert [int(x) for x in h[CAM]["offsets"][:]] == before[1]
    _refused_by_every_reader(root, (f"/{name}",))
    found = validate(root)[0].problem
    assert "outside" in found or "link" in found.lower(), found


V1_TARGETS = [(ds, kind) for ds in ("jpeg", "t_ns") for kind in KINDS]


@pytest.mark.parametrize("target, kind", V1_TARGETS, ids=[f"{t}-{k}" for t, k in V1_TARGETS])
def test_migrate_refuses_a_schema_1_store_kept_outside_the_file(tmp_path, target, kind):
    """``migrate`` reads schema 1's ``jpeg`` and ``t_ns``: kept elsewhere, it refuses naming
    the dataset before anything of the root is written."""
    root = Path(shutil.copytree(V1, tmp_path / "v1"))
    seq = root / V1_SEQ
    name = f"{CAM}/{target}"
    with h5py.File(seq / IMG, "a") as h:
        KINDS[kind](h, name)
    _reseal(seq)
    before = _hashes(root)
    err = _refusal("migrate", lambda: migrate(root))
    assert err.path == str(seq / IMG) and f"/{name}" in str(err), err
    res = CliRunner().invoke(main, ["migrate", str(root)])
    assert res.exit_code in (1, 2) and IMG in res.output, res.output
    assert _hashes(root) == before
    assert sorted(p.name for p in root.iterdir() if p.name != ".zjhvo.lock") == [
        "rec_a",
        "rec_b",
        "zjhvo.json",
    ]


# ------------------------------------------------------------------ 2: every byte, property
@settings(
    max_examples=50,
    deadline=None,
    report_multiple_bugs=False,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    sizes=st.lists(st.one_of(st.just(0), st.integers(1, 2500)), max_size=24),
    chunk=st.sampled_from([None, 64, 1000, 4096, 1 << 14]),
    batch=st.integers(1, 6),
)
def test_the_readers_images_take_every_byte_of_the_store(sizes, chunk, batch):
    rng = np.random.default_rng(len(sizes) * 7919 + sum(sizes))
    images = [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in sizes]
    other = [bytes([k % 251]) * (k % 3) for k in range(len(sizes))]  # a second camera
    stamps = [1_000 + 37 * k for k in range(len(sizes))]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / IMG
        with _on_values("writing a store"):
            w = ImageWriter(p, ("a", "b"), batch=batch, chunk_bytes=chunk)
            for k, im in enumerate(images):
                w.append({"a": im, "b": other[k]}, {"a": stamps[k], "b": stamps[k]})
            w.close()
        with h5py.File(p, "r") as h:
            data = h["a/bytes"][:].tobytes()
            off = [int(x) for x in h["a/offsets"][:]]
            t = [int(x) for x in h["a/t_ns"][:]]
        with _on_values("reading a store zjhvo wrote"):
            r = ImageReader(p)
            try:
                got = [r.read("a", k).tobytes() for k in range(r.count("a"))]
                got_b = [r.read("b", k).tobytes() for k in range(r.count("b"))]
                t_read = r.t_ns("a").tolist()
            finally:
                r.close()
    ends = [0]
    for n in sizes:
        ends.append(ends[-1] + n)
    assert off == ends  # the offsets are the running sum of the sizes written
    assert data == b"".join(images)  # the bytes dataset holds them in order, nothing more
    assert got == _slices(data, off) == images
    assert b"".join(got) == data and sum(map(len, got)) == len(data)  # nothing left over
    assert got_b == other and t == t_read == stamps


def _other_store(p: Path, data: bytes, off: list[int], chunked: bool) -> None:
    """A store laid out by hand (another writer): contiguous or in small chunks."""
    kw = {"chunks": (16,), "maxshape": (None,)} if chunked else {}
    with h5py.File(p, "w") as f:
        f.attrs["schema_version"] = 2
        f.attrs["cameras"] = json.dumps(["a"])
        g = f.create_group("a")
        g.attrs["codec"] = "jpeg"
        g.create_dataset("bytes", data=np.frombuffer(data, np.uint8), **kw)
        g.create_dataset("offsets", data=np.asarray(off, np.int64).reshape(-1))
        g.create_dataset("t_ns", data=np.arange(max(len(off) - 1, 0), dtype=np.int64))


@settings(
    max_examples=80,
    deadline=None,
    report_multiple_bugs=False,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    n_bytes=st.integers(0, 60),
    cuts=st.lists(st.integers(-3, 66), max_size=8),
    how=st.sampled_from(["sorted", "raw", "closed"]),
    chunked=st.booleans(),
)
def test_any_offsets_are_read_exactly_or_refused_naming_the_file(n_bytes, cuts, how, chunked):
    """Offsets of any values: where the rule (brute force) says they describe the bytes, each
    image is the slice they give and the images take every byte; else a ``LayoutError`` naming
    the file before any image is returned."""
    data = bytes((7 * k + 3) % 256 for k in range(n_bytes))
    if how == "closed":  # 0, the cuts in order within the bytes, the end: always a layout
        off = [0, *sorted(min(max(c, 0), n_bytes) for c in cuts), n_bytes]
    elif how == "sorted":
        off = sorted(cuts)
    else:
        off = list(cuts)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / IMG
        _other_store(p, data, off, chunked)
        r = ImageReader(p)
        try:
            if _describes(off, n_bytes):
                with _on_values(f"reading offsets {off} of {n_bytes} bytes"):
                    got = [r.read("a", k).tobytes() for k in range(r.count("a"))]
                assert got == _slices(data, off)
                assert b"".join(got) == data
            else:  # opening the camera refuses: before any image is read
                err = _refusal(f"offsets {off} of {n_bytes} bytes", lambda: r.count("a"))
                assert err.path == str(p) and "offsets" in err.problem
        finally:
            r.close()


# ---------------------------------------------- 3: migrate and heal after a killed run (v2)
NAMES = ("rec-a-1", "rec_b")  # a name with dashes: drafts and moved-aside copies are parsed


@pytest.fixture(scope="module")
def two_sequences(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("two")
    root = base / "root"
    for k, n in enumerate(NAMES):
        converted_recording(base / f"{n}.mcap", root, duration_s=1.0, width=96, height=64, seed=k)
    doc = json.loads((root / "zjhvo.json").read_text())
    doc["updated"] = "2020-01-01T00:00:00+00:00"  # a rewrite shows, whatever the clock says
    (root / "zjhvo.json").write_text(json.dumps(doc, indent=2) + "\n")
    return root


def _dead_pid() -> int:
    """The id of a process of this host that has ended (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _half_draft(root: Path) -> None:
    """A convert killed while writing rec_b anew: a draft without sequence.json, one file whole
    and images.h5 cut mid-write under its temporary name."""
    d = root / f".tmp-rec_b-{host_id()}-{_dead_pid()}-a1b2c3"
    d.mkdir()
    shutil.copy2(root / "rec_b" / "frames.parquet", d / "frames.parquet")
    whole = (root / "rec_b" / IMG).read_bytes()
    (d / f".{IMG}.0badc0de.tmp").write_bytes(whole[: len(whole) // 3])


def _whole_draft(root: Path) -> None:
    """A convert --overwrite of rec-a-1 killed after its draft was complete, before the swap:
    a whole sequence (rec_b's files) under the draft's name; never to be published by a heal."""
    shutil.copytree(root / "rec_b", root / f".tmp-rec-a-1-{host_id()}-{_dead_pid()}-d4e5f6")


def _aside_with_sequence(root: Path) -> None:
    """Killed after the swap, before the old copy was removed: the old copy (other files)
    beside the sequence in place."""
    shutil.copytree(root / "rec_b", root / ".old-rec-a-1-0a1b2c")


def _aside_without_sequence(root: Path) -> None:
    """Killed between the two renames of a swap: rec-a-1 moved aside, nothing in its place."""
    os.rename(root / "rec-a-1", root / ".old-rec-a-1-0a1b2c")


def _partial_manifest(root: Path) -> None:
    text = (root / "zjhvo.json").read_text()
    (root / ".zjhvo.json.5eed1234.tmp").write_text(text[: len(text) // 2])
    _half_draft(root)  # a root the writer had started on


def _stale_lock(root: Path) -> None:
    """The lock file of a writer that died holding it (a flock dies with its process), with
    whatever it had written into it."""
    (root / ".zjhvo.lock").write_bytes(b"pid 4242\n")
    _aside_without_sequence(root)


def _manifest_at_version_1(root: Path) -> None:
    """A migrate killed after its last sequence and before the manifest said version 2."""
    doc = json.loads((root / "zjhvo.json").read_text())
    doc["schema_version"] = 1
    (root / "zjhvo.json").write_text(json.dumps(doc, indent=2) + "\n")


def _everything(root: Path) -> None:
    for plant in (_half_draft, _whole_draft, _aside_without_sequence, _partial_manifest):
        plant(root)
    (root / ".zjhvo.lock").write_bytes(b"stale\n")


LEFTOVERS: dict[str, Callable[[Path], None]] = {
    "half-written-draft": _half_draft,
    "whole-draft": _whole_draft,
    "moved-aside-beside-the-sequence": _aside_with_sequence,
    "moved-aside-sequence-missing": _aside_without_sequence,
    "partial-manifest": _partial_manifest,
    "stale-lock": _stale_lock,
    "manifest-at-version-1": _manifest_at_version_1,
    "everything": _everything,
}


def _run_migrate(root: Path) -> None:
    res = migrate(root)
    assert sorted((m.sequence, m.status) for m in res) == [(n, "current") for n in NAMES], res


def _run_cli(root: Path) -> None:
    res = CliRunner().invoke(main, ["migrate", "--json", str(root)])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)["sequences"]
    assert sorted((m["sequence"], m["status"]) for m in got) == [(n, "current") for n in NAMES]


RUNNERS: dict[str, Callable[[Path], None]] = {
    "migrate": _run_migrate,
    "migrate-cli": _run_cli,
    "heal": heal_root,
}


def _check_sequences_true_to_their_files(root: Path) -> None:
    """Each sequence's checksums.sha256 lists exactly its files with their sha256 (hashlib);
    sequence.json's counts are the tables' rows and the store's images (h5py)."""
    for n in NAMES:
        seq = root / n
        listed = {}
        for line in (seq / "checksums.sha256").read_text().splitlines():
            digest, _, name = line.partition("  ")
            listed[name] = digest
        files = {
            p.name: _sha256(p)
            for p in seq.iterdir()
            if p.is_file() and p.name != "checksums.sha256" and not p.name.startswith(".")
        }
        assert listed == files, n
        info = json.loads((seq / "sequence.json").read_text())
        frames = _frames(seq)
        assert info["counts"]["frames"] == frames > 0
        assert info["counts"]["poses"] == pq.ParquetFile(seq / "poses.parquet").metadata.num_rows
        with h5py.File(seq / IMG, "r") as h:
            for c in info["cameras"]:
                assert h[c]["offsets"].shape == (frames + 1,) and h[c]["t_ns"].shape == (frames,)
        assert info["schema_version"] == 2


@pytest.mark.parametrize(
    ("leftover", "runner"),
    # heal_root does not write the manifest (migrate does): a version-1 one is migrate's
    [(k, r) for k in LEFTOVERS for r in RUNNERS if (r, k) != ("heal", "manifest-at-version-1")],
)
def test_migrate_and_heal_clear_a_killed_runs_leftovers_and_keep_every_byte(
    two_sequences, tmp_path, leftover, runner
):
    root = copy_of(two_sequences, tmp_path)
    before = _hashes(root)  # the root as the last complete run left it
    manifest_before = json.loads((root / "zjhvo.json").read_text())
    LEFTOVERS[leftover](root)
    with _on_values(runner):
        RUNNERS[runner](root)
    # no leftover: the root holds its manifest, its lock and its sequences, nothing else
    assert sorted(p.name for p in root.iterdir()) == sorted([".zjhvo.lock", "zjhvo.json", *NAMES])
    after = _hashes(root)
    want = {k: v for k, v in before.items() if k != "zjhvo.json"}
    assert {k: v for k, v in after.items() if k != "zjhvo.json"} == want  # every byte kept
    doc = json.loads((root / "zjhvo.json").read_text())
    assert doc["format"] == "zjhvo" and doc["sequences"] == sorted(NAMES)
    assert doc["schema_version"] == 2
    if leftover != "manifest-at-version-1":
        assert doc == manifest_before  # a version-2 manifest is not rewritten
    assert (root / ".zjhvo.lock").is_file()
    _check_sequences_true_to_their_files(root)
    assert validate(root) == []
    # a second run of either changes nothing at all
    settled = {**_hashes(root), "lock": _sha256(root / ".zjhvo.lock")}
    with _on_values("the second run"):
        _run_migrate(root)
        heal_root(root)
        _run_cli(root)
    assert {**_hashes(root), "lock": _sha256(root / ".zjhvo.lock")} == settled


def test_what_another_host_or_a_live_process_drafts_is_left_and_the_rest_healed(
    two_sequences, tmp_path
):
    """Drafts of another host (its processes are not seen from here) and of a live process
    stay byte for byte, on every run; what this host's dead run left goes; the manifest is
    not rewritten for drafts that stay."""
    root = copy_of(two_sequences, tmp_path)
    before = _hashes(root)
    far = root / ".tmp-rec_b-farhost-4242-abcdef"
    live = root / f".tmp-rec-a-1-{host_id()}-{os.getppid()}-fedcba"  # our parent: alive
    for d in (far, live):
        shutil.copytree(root / "rec_b", d)
        (d / "sequence.json").unlink()
    _half_draft(root)
    _aside_without_sequence(root)
    kept = {k: v for k, v in _hashes(root).items() if k.startswith((far.name, live.name))}
    assert len(kept) == 2 * (len(list((root / "rec_b").iterdir())) - 1)
    for _ in range(2):
        with _on_values("migrate"):
            _run_migrate(root)
        assert sorted(p.name for p in root.iterdir()) == sorted(
            [".zjhvo.lock", "zjhvo.json", *NAMES, far.name, live.name]
        )
        assert _hashes(root) == {**before, **kept}  # zjhvo.json as it was, too
        with _on_values("heal"):
            heal_root(root)
        assert _hashes(root) == {**before, **kept}


def test_migrate_dry_run_on_a_root_with_leftovers_writes_nothing(two_sequences, tmp_path):
    root = copy_of(two_sequences, tmp_path)
    _everything(root)
    before = {**_hashes(root), "lock": _sha256(root / ".zjhvo.lock")}
    names = sorted(p.name for p in root.iterdir())
    plan = migrate(root, dry_run=True)
    assert sorted((m.sequence, m.status) for m in plan) == [("rec_b", "current")]
    res = CliRunner().invoke(main, ["migrate", "--dry-run", "--json", str(root)])
    assert res.exit_code == 0, res.output
    assert {**_hashes(root), "lock": _sha256(root / ".zjhvo.lock")} == before
    assert sorted(p.name for p in root.iterdir()) == names


def test_keys_a_manifest_holds_beyond_the_known_ones_survive_a_convert(tmp_path, make_recording):
    """``zjhvo.json`` keys this version does not know (a newer zjhvo's, a user's) are kept
    when convert rewrites the manifest; an older manifest's are not carried into version 2."""
    from zjhvo.conversion.convert import ConvertOptions, convert

    rec = make_recording("mcap-ros2", stem="first")
    root = tmp_path / "root"
    convert([rec.path], root, ConvertOptions(progress=False))
    doc = json.loads((root / "zjhvo.json").read_text())
    doc["lab"] = {"owner": "someone", "tags": ["garage", 3]}
    (root / "zjhvo.json").write_text(json.dumps(doc))
    second = make_recording("ros1", stem="second")
    convert([second.path], root, ConvertOptions(progress=False))
    after = json.loads((root / "zjhvo.json").read_text())
    assert after.get("lab") == {"owner": "someone", "tags": ["garage", 3]}
    assert sorted(after["sequences"]) == sorted(p.name for p in root.iterdir() if p.is_dir())
    assert len(after["sequences"]) == 2


@pytest.mark.parametrize("column", ["i", "j"])
@pytest.mark.parametrize("value", [-1, 0, 9, 10, 11])
def test_a_pair_names_frames_of_the_sequence_and_no_other(tmp_path, column, value):
    """``i`` and ``j`` are frames 0..n_frames - 1: one past the last (``n_frames``) is refused
    with the pair's number, like any other frame that is not the sequence's."""
    from zjhvo.errors import PairsError
    from zjhvo.layout.pairs_table import PairsWriter, read_pairs

    n_frames, rows = 10, 6
    cols = {c: np.zeros(rows) for c in ("dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw")}
    cols |= {"i": np.arange(rows, dtype=np.int64), "j": np.arange(rows, dtype=np.int64) + 1}
    cols["high"] = np.zeros(rows, bool)
    cols[column] = cols[column].copy()
    cols[column][4] = value
    w = PairsWriter(tmp_path / "pairs.parquet")
    w.write(cols)
    w.finish({})
    inside = 0 <= value < n_frames  # the brute-force rule
    if inside:
        got = read_pairs(tmp_path / "pairs.parquet", n_frames=n_frames)
        assert got[column].tolist() == cols[column].tolist()
    else:
        with pytest.raises(PairsError, match=r"pairs\.parquet.*pair 4"):
            read_pairs(tmp_path / "pairs.parquet", n_frames=n_frames)


@pytest.mark.parametrize(
    ("name", "dtype", "chunk"),
    [
        ("offsets", np.int64, 131072),  # 1 MiB exactly
        ("offsets", np.int64, 131073),
        ("t_ns", np.int64, 262144),
        ("bytes", np.uint8, 1 << 20),
        ("bytes", np.uint8, (1 << 20) + 1),
    ],
)
def test_the_chunk_limit_is_in_bytes_whatever_the_element(tmp_path, name, dtype, chunk):
    """A chunk of at most 1 MiB (``MAX_CHUNK_BYTES``) in BYTES: 131,072 eight-byte offsets
    pass, one more is refused; for the one-byte image bytes the element count is the bytes."""
    from zjhvo.errors import LayoutError
    from zjhvo.layout.images import check_storage

    path = tmp_path / "images.h5"
    with h5py.File(path, "w") as h:
        data = np.arange(2 * chunk, dtype=np.int64).astype(dtype)
        h.create_dataset(f"cam/{name}", data=data, chunks=(chunk,), maxshape=(None,))
    too_big = chunk * np.dtype(dtype).itemsize > (1 << 20)  # the rule, brute force
    with h5py.File(path, "r") as h:
        if too_big:
            with pytest.raises(LayoutError, match=rf"{name} is chunked by {chunk} elements"):
                check_storage(h[f"cam/{name}"], path)
        else:
            check_storage(h[f"cam/{name}"], path)
