"""Layout version 2: the image store read through public HDF5 calls, the typed sequence.json,
pairs.parquet's columns, the migration of a root written by the first release, the names."""

from __future__ import annotations

import json
import multiprocessing as mp
import shutil
import warnings
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

import zjhvo
from zjhvo import Root
from zjhvo.errors import LayoutError, SchemaVersionError
from zjhvo.layout.documents import SequenceInfo
from zjhvo.layout.images import ImageReader, ImageWriter
from zjhvo.migration import migrate
from zjhvo.validation import validate

V1 = Path(__file__).parent / "data" / "v1_root"


@pytest.fixture
def v1_root(tmp_path):
    root = tmp_path / "v1"
    shutil.copytree(V1, root)
    return root


def _v1_images(seq: Path) -> dict[str, list[bytes]]:
    with h5py.File(seq / "images.h5", "r") as f:
        cams = json.loads(f.attrs["cameras"])
        return {c: [x.tobytes() for x in f[c]["jpeg"][:]] for c in cams}


def _random_images(n: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, int(rng.integers(0, 3000)), np.uint8).tobytes() for _ in range(n)]


# ------------------------------------------------------------------------------- image store
@pytest.mark.parametrize("chunk", [64, 1000, 1 << 20, None])
def test_store_reads_every_image_back_through_public_calls(tmp_path, chunk):
    """Images of 0..3000 bytes in chunks of 64 B (most images span many chunks), 1000 B and 1 MiB:
    the direct reads equal the bytes written and h5py's own slices."""
    imgs = {c: _random_images(150, k) for k, c in enumerate(("a", "b"))}
    p = tmp_path / "images.h5"
    w = ImageWriter(p, ("a", "b"), batch=7, chunk_bytes=chunk)
    for k in range(150):
        w.append({c: imgs[c][k] for c in imgs}, {c: 1000 + k for c in imgs})
    w.close()
    r = ImageReader(p)
    for c in imgs:
        assert r.camera(c).direct  # the verified direct path is in use
        for k in range(150):
            assert r.read(c, k).tobytes() == imgs[c][k]
        assert np.array_equal(r.t_ns(c), 1000 + np.arange(150))
    with h5py.File(p, "r") as f:
        off = f["a/offsets"][:]
        assert off[0] == 0 and off[-1] == f["a/bytes"].shape[0] and off.size == 151
        assert f["a/bytes"][off[5] : off[6]].tobytes() == imgs["a"][5]
    with pytest.raises(IndexError):
        r.read("a", 150)
    r.close()


def _other_writer(p: Path, imgs: list[bytes], **kw) -> None:
    """An images.h5 laid out as schema 2 says, by another writer (filters, contiguous...)."""
    data = np.frombuffer(b"".join(imgs), np.uint8)
    off = np.concatenate([[0], np.cumsum([len(x) for x in imgs])]).astype(np.int64)
    with h5py.File(p, "w") as f:
        f.attrs["schema_version"] = 2
        f.attrs["cameras"] = json.dumps(["a"])
        g = f.create_group("a")
        g.attrs["codec"] = "jpeg"
        g.create_dataset("bytes", data=data, **kw)
        g.create_dataset("offsets", data=off)
        g.create_dataset("t_ns", data=np.arange(len(imgs), dtype=np.int64))


@pytest.mark.parametrize(
    "kw, direct",
    [({}, True), ({"chunks": (100,), "compression": "gzip"}, None), ({"chunks": (333,)}, True)],
    ids=["contiguous", "gzip", "chunked"],
)
def test_store_written_by_another_writer_reads_right(tmp_path, kw, direct):
    """Contiguous or chunked, it reads right; filtered (schema 2 says no filters), it is
    refused before its first read (test_untrusted_h5 has the crafted ones)."""
    imgs = _random_images(40, 3)
    p = tmp_path / "images.h5"
    _other_writer(p, imgs, **kw)
    r = ImageReader(p)
    if direct is None:
        with pytest.raises(LayoutError, match="stored through HDF5 filters"):
            r.read("a", 0)
        return
    assert r.camera("a").direct is direct
    assert [r.read("a", k).tobytes() for k in range(40)] == imgs
    r.close()


def test_a_misread_chunk_position_is_caught_and_h5py_reads_instead(tmp_path, monkeypatch):
    """The direct path is checked against h5py once per camera: were a chunk position wrong
    (another HDF5 release, another writer), the reads stay right, through h5py."""
    from zjhvo.layout import images

    imgs = _random_images(30, 5)
    p = tmp_path / "images.h5"
    w = ImageWriter(p, ("a",), chunk_bytes=4096)
    for k, x in enumerate(imgs):
        w.append({"a": x}, {"a": k})
    w.close()
    real = images._Camera._chunk_pos
    monkeypatch.setattr(images._Camera, "_chunk_pos", lambda self, c: real(self, c) + 1)
    r = ImageReader(p)
    assert [r.read("a", k).tobytes() for k in range(30)] == imgs
    assert not r.camera("a").direct
    r.close()


def test_store_offsets_that_do_not_fit_are_refused(tmp_path):
    imgs = _random_images(5, 1)
    p = tmp_path / "images.h5"
    _other_writer(p, imgs)
    with h5py.File(p, "a") as f:
        f["a/offsets"][3] = 10**9
    with pytest.raises(LayoutError, match="offsets do not describe"):
        ImageReader(p).read("a", 0)


def _read_in_child(args):
    path, cam, k = args
    seq = zjhvo.layout.Sequence(path)
    return seq.encoded(cam, k).tobytes()


def test_reads_after_fork_use_their_own_handles(tmp_path, make_recording):
    from zjhvo.conversion.convert import ConvertOptions, convert

    truth = make_recording("mcap-ros2", duration_s=1.0)
    root = tmp_path / "out"
    convert([truth.path], root, ConvertOptions(progress=False))
    seq = Root(root)[Root(root).names[0]]
    want = [seq.encoded("cam_left", k).tobytes() for k in range(len(seq))]  # parent opened it
    with mp.get_context("fork").Pool(2) as pool:
        got = pool.map(_read_in_child, [(seq.dir, "cam_left", k) for k in range(len(seq))])
    assert got == want == truth.jpegs["cam_left"]
    assert seq._reader is not None and seq._pid is not None
    state = seq.__getstate__()
    assert state["_reader"] is None  # never pickled into a worker


# ------------------------------------------------------------------------------- documents
def test_sequence_info_round_trips_and_is_validated(v1_root, tmp_path):
    doc = json.loads((v1_root / "rec_a" / "sequence.json").read_text())
    info = SequenceInfo.from_dict(doc, versions=(1,))
    assert info.to_dict() == doc
    assert info.counts.frames == 16 and info.counts.frames_without_pose == 5
    assert info.cameras == ("cam_front_left", "cam_front_right", "cam_left", "cam_right")
    assert info.time_span.duration_s == doc["time_span"]["duration_s"]
    with pytest.raises(SchemaVersionError, match="zjhvo migrate"):
        SequenceInfo.from_dict(doc)  # version 1 without asking for it
    bad = {**doc, "schema_version": 2, "counts": "many"}
    with pytest.raises(LayoutError, match="'counts' should be object"):
        SequenceInfo.from_dict(bad)
    missing = {k: v for k, v in doc.items() if k != "cameras"} | {"schema_version": 2}
    with pytest.raises(LayoutError, match="missing key 'cameras'"):
        SequenceInfo.from_dict(missing)
    with pytest.raises(AttributeError):
        info.name = "x"  # type: ignore[misc]


def test_the_manifest_is_typed(v1_root):
    from zjhvo.layout.manifest import read_manifest

    m = read_manifest(v1_root, versions=(1,))
    assert m.schema_version == 1 and m.sequences == ("rec_a", "rec_b")
    assert m.to_dict() == json.loads((v1_root / "zjhvo.json").read_text())


# ------------------------------------------------------------------------------- migration
def test_the_new_reader_refuses_version_1_naming_the_command(v1_root):
    with pytest.raises(SchemaVersionError) as e:
        Root(v1_root)
    assert f"zjhvo migrate {v1_root}" in str(e.value)
    with pytest.raises(SchemaVersionError, match="zjhvo migrate"):
        zjhvo.layout.Sequence(v1_root / "rec_a")
    assert validate(v1_root) == []  # validate reads version 1


def test_dry_run_writes_nothing(v1_root):
    before = {p: p.stat().st_mtime_ns for p in v1_root.rglob("*")}
    res = migrate(v1_root, dry_run=True)
    assert [(r.sequence, r.status) for r in res] == [
        ("rec_a", "would-migrate"),
        ("rec_b", "would-migrate"),
    ]
    assert res[0].images == 64 and res[0].pairs == 110
    assert {p: p.stat().st_mtime_ns for p in v1_root.rglob("*")} == before


def test_migrate_keeps_every_byte_and_table(v1_root):
    old = {n: _v1_images(v1_root / n) for n in ("rec_a", "rec_b")}
    tables = {
        (n, t): pq.read_table(v1_root / n / t)
        for n in ("rec_a", "rec_b")
        for t in ("frames.parquet", "poses.parquet", "pairs.parquet")
    }
    res = migrate(v1_root)
    assert [r.status for r in res] == ["migrated", "migrated"]
    for n in ("rec_a", "rec_b"):  # small images get small chunks: no whole 1 MiB chunk each
        assert (v1_root / n / "images.h5").stat().st_size <= (V1 / n / "images.h5").stat().st_size
    assert json.loads((v1_root / "zjhvo.json").read_text())["schema_version"] == 2
    assert validate(v1_root, decode=True, jobs=1) == []
    root = Root(v1_root)
    for n in ("rec_a", "rec_b"):
        seq = root[n]
        assert seq.info.schema_version == 2
        for cam, imgs in old[n].items():
            assert [seq.jpeg(cam, k) for k in range(len(seq))] == imgs
        for t in ("frames.parquet", "poses.parquet"):  # copied as they were (NaN rows too)
            assert (seq.dir / t).read_bytes() == (V1 / n / t).read_bytes()
            assert pq.read_table(seq.dir / t).schema.equals(tables[(n, t)].schema)
        a, b = tables[(n, "pairs.parquet")], pq.read_table(seq.dir / "pairs.parquet")
        for c in ("i", "j", "tx", "ty", "dyaw"):
            assert b.column(c).equals(a.column(c))
        for c in ("dt_s", "dist_m", "yaw_deg"):
            assert str(b.schema.field(c).type) == "float"
            assert np.array_equal(b.column(c).to_numpy(), a.column(c).to_numpy().astype(np.float32))
        assert str(b.schema.field("kind").type).startswith("dictionary<values=string, indices=int8")
        assert b.column("kind").cast("string").equals(a.column("kind"))
    # a second run is a no-op that writes nothing
    before = {p: p.stat().st_mtime_ns for p in v1_root.rglob("*")}
    assert [r.status for r in migrate(v1_root)] == ["current", "current"]
    assert {p: p.stat().st_mtime_ns for p in v1_root.rglob("*")} == before


def test_migrated_root_serves_the_same_pairs(v1_root):
    from zjhvo.pairs.index import load_pair_index

    migrate(v1_root)
    idx = load_pair_index(Root(v1_root)["rec_a"])
    t = pq.read_table(V1 / "rec_a" / "pairs.parquet").to_pydict()
    want = sorted(zip(t["i"], t["j"], t["kind"], strict=True))
    got = sorted(
        (f, int(j), k) for k in ("standard", "high") for f in range(16) for j in idx.partners(f, k)
    )
    assert got == want


def test_a_damaged_sequence_is_not_migrated(v1_root):
    p = v1_root / "rec_b" / "frames.parquet"
    p.write_bytes(p.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(LayoutError, match="does not match checksums") as e:
        migrate(v1_root)
    assert "frames.parquet" in str(e.value)
    # rec_a was migrated before rec_b failed; the root stays at version 1 and says why
    assert json.loads((v1_root / "zjhvo.json").read_text())["schema_version"] == 1
    assert SequenceInfo.load(v1_root / "rec_a" / "sequence.json").schema_version == 2


def test_convert_into_a_version_1_root_is_refused(v1_root, make_recording):
    from zjhvo.conversion.convert import ConvertOptions, convert

    truth = make_recording("mcap-ros2", duration_s=1.0)
    with pytest.raises(SchemaVersionError, match="zjhvo migrate"):
        convert([truth.path], v1_root, ConvertOptions(progress=False))


def test_migrate_cli(v1_root):
    from click.testing import CliRunner

    from zjhvo.cli import main

    r = CliRunner().invoke(main, ["migrate", str(v1_root), "--dry-run"])
    assert r.exit_code == 0 and "2 of 2 sequences would be migrated" in r.output
    r = CliRunner().invoke(main, ["migrate", str(v1_root), "--json"])
    assert r.exit_code == 0, r.output
    assert [s["status"] for s in json.loads(r.output)["sequences"]] == ["migrated", "migrated"]
    r = CliRunner().invoke(main, ["migrate", str(v1_root)])
    assert r.exit_code == 0 and "nothing to do" in r.output


# ------------------------------------------------------------------------------- names
def test_root_is_the_reader_and_dataset_a_deprecated_alias():
    assert zjhvo.Root is zjhvo.layout.Root
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert zjhvo.Dataset is zjhvo.Root
    assert any(issubclass(x.category, DeprecationWarning) for x in w)
    pkg = Path(zjhvo.__file__).parent
    assert not (pkg / "dataset.py").exists() and not (pkg / "schema.py").exists()


def test_a_failure_in_the_pairs_writer_thread_leaves_the_old_file(tmp_path):
    from zjhvo.layout.pairs_table import PairsWriter

    path = tmp_path / "pairs.parquet"
    path.write_bytes(b"the old file")

    def prepare(k):
        if k == 2:
            raise OSError(28, "No space left on device")
        n = 5
        return {
            "i": np.full(n, k, np.int32), "j": np.arange(n, dtype=np.int32),
            **{c: np.zeros(n) for c in ("dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw")},
            "high": np.zeros(n, bool),
        }  # fmt: skip

    w = PairsWriter(path, prepare=prepare)
    with pytest.raises(OSError, match="No space left"):
        try:
            for k in range(5):
                w.write(k)
            w.drain()
        except BaseException:
            w.abort()
            raise
    assert path.read_bytes() == b"the old file"
    assert [p.name for p in tmp_path.iterdir()] == ["pairs.parquet"]  # no temporary file left
