"""A root on object storage, read through real servers on 127.0.0.1 (``servers.py``): moto's S3
server (behind a counting proxy that can deny a key or cut a body short) and a plain HTTP
server with range requests. Everything read from the URL is checked against the same root
read from its folder: images byte for byte, tables, poses, calibration, pairs, batches through
a DataLoader with workers, the CLI's output, and validate's findings on a damaged object."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import converted_recording
from servers import Proxy, RangeServer, S3Server

from zjhvo import PairDataset, PairSampler, Root, collate
from zjhvo.cli import main
from zjhvo.errors import NotARootError, StorageError
from zjhvo.layout.remote import merge_ranges
from zjhvo.storage.cache import BlobCache
from zjhvo.validation import validate

pytest.importorskip("s3fs")
pytest.importorskip("moto", reason='the test-s3 extra: pip install -e ".[test-s3]"')
pytestmark = pytest.mark.xdist_group("remote")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A converted root with pairs (two sequences), in a folder."""
    base = tmp_path_factory.mktemp("remote")
    root = base / "root"
    converted_recording(base / "a.mcap", root, pairs=True, duration_s=4.0, width=192, height=120)
    converted_recording(
        base / "b.mcap", root, pairs=True, duration_s=3.0, width=192, height=120, seed=4
    )
    return root


@pytest.fixture(scope="module")
def s3(folder, tmp_path_factory):
    """moto's S3 server with the root uploaded to ``s3://zjhvo-data/root``, and a proxy in
    front of it; each test's cache is its own (``ZJHVO_CACHE``)."""
    server = S3Server()
    server.bucket("zjhvo-data")
    url = server.upload(folder, "zjhvo-data", "root")
    proxy = Proxy(server.endpoint)
    yield {"server": server, "url": url, "proxy": proxy, "options": server.options(proxy.endpoint)}
    proxy.stop()
    server.stop()


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ZJHVO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")


def _same_tables(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), k
        else:
            assert (x == y).all(), k


def _same_root(remote: Root, local: Root, every: int = 1, ahead: bool = True) -> None:
    """Everything ``remote`` reads equals what ``local`` reads; images fetched ahead (one
    ``prefetch`` a camera) or one by one."""
    assert remote.names == local.names
    for name in local.names:
        a, b = remote[name], local[name]
        assert a.info.to_dict() == b.info.to_dict()
        _same_tables(a.frames, b.frames)
        _same_tables(a.poses, b.poses)
        assert np.array_equal(a.T_map_ego, b.T_map_ego, equal_nan=True)
        assert a.calibration.to_dict() == b.calibration.to_dict()
        for cam in b.cameras:
            assert a.codec(cam) == b.codec(cam) and a.image_attrs(cam) == b.image_attrs(cam)
            frames = range(0, len(b), every)
            if ahead:
                a.prefetch([(cam, k) for k in frames])
            for k in frames:
                assert a.jpeg(cam, k) == b.jpeg(cam, k), (name, cam, k)


def test_an_s3_root_reads_as_its_folder_byte_for_byte(s3, folder):
    remote = Root(s3["url"], storage_options=s3["options"])
    assert repr(remote).startswith(f"Root('{s3['url']}'")
    _same_root(remote, Root(folder))
    from zjhvo.pairs.index import load_pair_index

    for name in remote.names:
        a, b = load_pair_index(remote[name]), load_pair_index(Root(folder)[name])
        assert (a.anchors() == b.anchors()).all()
        for kind in ("high", "standard"):
            assert all(
                (a.partners(int(i), kind) == b.partners(int(i), kind)).all() for i in b.anchors()
            )


def test_an_http_root_reads_as_its_folder(folder):
    server = RangeServer(folder)
    try:
        _same_root(Root(server.url), Root(folder), every=5, ahead=False)
    finally:
        server.stop()


def test_a_second_process_reads_the_index_from_the_cache_and_fetches_each_image_once(s3, folder):
    """After the first open, a new ``Root`` (as a DataLoader worker or the next run) reads no
    HDF5 metadata: a batch of images costs at most one GET each (neighbours coalesced), and
    bytes within 1.1x of the images' own; with the image cache, a second read costs none."""
    proxy = s3["proxy"]
    name = Root(folder).names[0]
    local = Root(folder)[name]
    cams = local.cameras[:2]
    frames = [0, 1, 2, 9, 20, 33]
    Root(s3["url"], storage_options=s3["options"], cache_bytes=0)[name].codec(cams[0])
    for cam in cams:
        Root(s3["url"], storage_options=s3["options"], cache_bytes=0)[name].codec(cam)
    seq = Root(s3["url"], storage_options=s3["options"], cache_bytes=1 << 24)[name]
    proxy.reset()
    seq.prefetch([(c, k) for c in cams for k in frames])
    got = {(c, k): seq.jpeg(c, k) for c in cams for k in frames}
    want = {(c, k): local.jpeg(c, k) for c in cams for k in frames}
    assert got == want
    need = sum(len(v) for v in want.values())
    gets = proxy.by_method.get("GET", 0)
    assert 1 <= gets <= len(want) and proxy.requests - gets <= len(cams) + 1  # HEADs: images.h5
    assert need <= proxy.bytes_out <= 1.1 * need
    # contiguous frames of one camera: one GET for all of them
    proxy.reset()
    seq2 = Root(s3["url"], storage_options=s3["options"], cache_bytes=0)[name]
    seq2.prefetch([(cams[0], k) for k in range(40, 48)])
    assert [seq2.jpeg(cams[0], k) for k in range(40, 48)] == [
        local.jpeg(cams[0], k) for k in range(40, 48)
    ]
    regions = _file_regions(folder / name / "images.h5", cams[0], 40, 48)
    assert proxy.by_method.get("GET", 0) == 1 + regions  # and zjhvo.json's
    # the image cache: read again, nothing fetched
    proxy.reset()
    again = Root(s3["url"], storage_options=s3["options"], cache_bytes=1 << 24)[name]
    assert {(c, k): again.jpeg(c, k) for c in cams for k in frames} == want
    assert proxy.by_method.get("GET", 0) == 1  # zjhvo.json's only


def _file_regions(path: Path, cam: str, a: int, b: int) -> int:
    """How many separate runs of file bytes hold images a..b-1 of ``cam`` (chunks that follow
    each other in the file are one run), from h5py's chunk table."""
    import h5py

    with h5py.File(path, "r") as f:
        ds = f[cam]["bytes"]
        off = f[cam]["offsets"][()]
        C = ds.chunks[0]
        chunks = range(int(off[a]) // C, (int(off[b]) - 1) // C + 1)
        pos = [ds.id.get_chunk_info_by_coord((c * C,)).byte_offset for c in chunks]
    return 1 + sum(1 for p, q in zip(pos, pos[1:], strict=False) if q != p + C)


def test_the_image_cache_never_grows_past_its_budget(s3, folder, tmp_path):
    name = Root(folder).names[0]
    local = Root(folder)[name]
    sizes = [len(local.jpeg("cam_left", k)) for k in range(len(local))]
    budget = 5 * max(sizes)
    seq = Root(s3["url"], storage_options=s3["options"], cache_bytes=budget)[name]
    blobs = BlobCache(seq._remote.blobs.folder, budget)
    for k in range(len(local)):
        assert seq.jpeg("cam_left", k) == local.jpeg("cam_left", k)
        on_disk = sum(p.stat().st_size for p in blobs.folder.iterdir() if len(p.name) == 32)
        assert on_disk <= budget and blobs.usage() == on_disk
    assert on_disk >= budget // 2  # it was used


@pytest.mark.parametrize("parent_reads_first", [False, True])
def test_pair_batches_through_dataloader_workers_equal_the_folders(
    s3, folder, parent_reads_first, capfd
):
    """Forked workers read the batches the folder gives; where the parent read an image first
    (obstore's runtime started there, and does not survive fork), the workers read through
    s3fs instead of hanging (the loader's timeout turns a hang into an error)."""
    kw = dict(split=None, cameras=("cam_front_left", "cam_left"), size=(60, 96), seed=1)
    batches = []
    for root, opts in ((s3["url"], s3["options"]), (folder, None)):
        ds = PairDataset(root, storage_options=opts, cache_bytes=0, **kw)
        if parent_reads_first:
            ds[0]
        ds.set_epoch(2)
        loader = torch.utils.data.DataLoader(
            ds,
            batch_size=6,
            sampler=PairSampler(ds, seed=5),
            collate_fn=collate,
            num_workers=2,
            timeout=60,
            persistent_workers=True,
        )
        batches.append(list(loader))
        del loader
    said = capfd.readouterr().err  # the workers' stderr: nothing of the inherited clients
    assert "Task exception" not in said and "Traceback" not in said, said[-2000:]
    assert len(batches[0]) == len(batches[1]) > 2
    for a, b in zip(*batches, strict=True):
        assert a["sequence"] == b["sequence"] and a["kind"] == b["kind"]
        for k in ("images", "T_rel", "flow", "flow_valid", "i", "j", "K"):
            assert torch.equal(a[k], b[k]), k


def _run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(main, list(args))
    return res.exit_code, res.stdout, res.stderr


def _opts(options: dict, prefix: str = "") -> list[str]:
    """``options`` as ``--storage-option`` flags (sections as dotted keys)."""
    out = []
    for k, v in options.items():
        if isinstance(v, dict):
            out += _opts(v, f"{prefix}{k}.")
        else:
            out.append(f"--storage-option={prefix}{k}={v}")
    return out


def test_the_cli_reads_a_url_root_as_its_folder(s3, folder, tmp_path):
    o = _opts(s3["options"])
    code, out, err = _run(*o, "info", "--json", s3["url"])
    assert code == 0, err
    code2, out2, _ = _run("info", "--json", str(folder))
    a, b = json.loads(out), json.loads(out2)
    assert a["root"] == s3["url"] and b["root"] == str(folder)
    for x, y in zip(a["sequences"], b["sequences"], strict=True):
        assert abs(x.pop("size_mb") - y.pop("size_mb")) <= 0.1 and x == y
    assert _run(*o, "validate", s3["url"])[0] == 0
    name = Root(folder).names[0]
    for where, out_file in ((s3["url"], "remote.tum"), (str(folder), "local.tum")):
        code, _, err = _run(*o, "export-tum", where, name, "-o", str(tmp_path / out_file))
        assert code == 0, err
    assert (tmp_path / "remote.tum").read_bytes() == (tmp_path / "local.tum").read_bytes()
    reports = []
    for where in (s3["url"], str(folder)):
        rep = tmp_path / f"rep{len(reports)}.json"
        code, _, err = _run(
            *o, "eval", name, str(tmp_path / "local.tum"), "--root", where, "-o", str(rep)
        )
        assert code == 0, err
        reports.append(json.loads(rep.read_text()))
    a, b = (r["sequences"][name] for r in reports)
    assert a.keys() == b.keys() and abs(a["ate_se3_m"]) < 1e-9  # its own poses: no error
    for k in a:
        if isinstance(a[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k
        elif not isinstance(a[k], dict):
            assert a[k] == b[k], k


def _damaged_copy(folder: Path, dest: Path) -> Path:
    """A copy with one image's bytes changed (a bit flipped inside images.h5's data) and
    sequence b's frames.parquet cut short."""
    copy = Path(shutil.copytree(folder, dest))
    a, b = Root(folder).names
    images = copy / a / "images.h5"
    data = bytearray(images.read_bytes())
    first = Root(folder)[a].jpeg("cam_left", 5)
    at = bytes(data).find(first)
    assert at > 0
    data[at + len(first) // 2] ^= 0xFF
    images.write_bytes(bytes(data))
    frames = copy / b / "frames.parquet"
    frames.write_bytes(frames.read_bytes()[:-40])
    return copy


def test_validate_finds_in_a_damaged_bucket_what_it_finds_in_the_folder(s3, folder, tmp_path):
    damaged = _damaged_copy(folder, tmp_path / "damaged")
    url = s3["server"].upload(damaged, "zjhvo-data", "damaged")
    on_disk = validate(damaged)
    assert on_disk  # the damage is seen at all
    from zjhvo.storage import defaults

    defaults.configure(s3["options"])
    try:
        remote = validate(url)
    finally:
        defaults.configure(None)

    def shown(fs, base: str) -> set[tuple[str, str, str]]:
        return {(f.sequence, f.file, f.problem.replace(base, "ROOT")) for f in fs}

    assert shown(remote, url) == shown(on_disk, str(damaged))
    code, out, _ = _run(*_opts(s3["options"]), "validate", url)
    assert code == 1 and "sha256 does not match" in out


def test_a_changed_root_is_never_served_stale(s3, folder, tmp_path):
    """A rewritten zjhvo.json is another cache folder; an images.h5 rewritten under an open
    reader is a StorageError (If-Match), never another image."""
    other = tmp_path / "other"
    converted_recording(
        tmp_path / "o.mcap", other, pairs=True, duration_s=2.0, width=192, height=120, seed=9
    )
    server = s3["server"]
    url = server.upload(folder, "zjhvo-data", "changing")
    first = Root(url, storage_options=s3["options"])
    name = first.names[0]
    seq = first[name]
    assert seq.jpeg("cam_left", 1) == Root(folder)[name].jpeg("cam_left", 1)
    c = server.client()
    with open(other / Root(other).names[0] / "images.h5", "rb") as f:
        c.put_object(Bucket="zjhvo-data", Key=f"changing/{name}/images.h5", Body=f.read())
    with pytest.raises(StorageError, match="changed while it was read"):
        seq.jpeg("cam_left", 2)
    # a whole new root at the same URL: a new manifest, a new cache folder
    for p in sorted(other.rglob("*")):
        if p.is_file():
            c.upload_file(str(p), "zjhvo-data", f"changing/{p.relative_to(other).as_posix()}")
    again = Root(url, storage_options=s3["options"])
    assert again.remote.folder != first.remote.folder
    new = Root(other)
    seq2 = again[new.names[0]]
    assert seq2.jpeg("cam_left", 1) == new[new.names[0]].jpeg("cam_left", 1)


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_bad_stores_are_clear_errors_with_exit_2(s3, folder):
    base = s3["options"]
    port = _closed_port()
    cases = {
        "unreachable": (
            s3["url"],
            {**base, "endpoint": f"http://127.0.0.1:{port}"},
            "cannot reach",
        ),
        "no bucket": ("s3://no-such-bucket/root", base, "no such bucket"),
        "no root": ("s3://zjhvo-data/nothing-here", base, "no zjhvo.json"),
    }
    for what, (url, opts, said) in cases.items():
        with pytest.raises((StorageError, NotARootError), match=said):
            Root(url, storage_options=opts)
        code, _, err = _run(*_opts(opts), "info", url)
        assert code == 2 and said in err and "Traceback" not in err, (what, err)
    proxy = s3["proxy"]
    proxy.deny_key = base["key"]
    try:
        code, _, err = _run(*_opts(base), "info", s3["url"])
        assert code == 2 and "access denied" in err and "credentials" in err
    finally:
        proxy.deny_key = None


def test_an_object_cut_short_is_an_error_never_a_wrong_image(s3, folder):
    proxy = s3["proxy"]
    name = Root(folder).names[0]
    seq = Root(s3["url"], storage_options=s3["options"], cache_bytes=0)[name]
    seq.codec("cam_left")  # the index is built whole
    proxy.truncate["images.h5"] = 100
    try:
        with pytest.raises(StorageError, match="cut short"):
            seq.jpeg("cam_left", 7)
        code, _, err = _run(
            *_opts(s3["options"]), "--cache-bytes", "0", "export-tum", s3["url"], name
        )
        assert code == 0  # export-tum reads no image
        code, out, err = _run(
            *_opts(s3["options"]), "--cache-bytes", "0", "validate", "--decode", s3["url"]
        )
        assert code in (1, 2) and "Traceback" not in err
    finally:
        proxy.truncate.clear()


def test_merge_ranges_joins_only_neighbours():
    assert merge_ranges([(10, 20), (0, 5), (20, 30), (5000, 5010), (31, 32)], gap=1) == [
        (0, 5),
        (10, 32),
        (5000, 5010),
    ]
    assert merge_ranges([(0, 0), (3, 3)]) == []
    assert merge_ranges([(0, 10), (2, 4)]) == [(0, 10)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> tuple[list[Path], Path]:
    """Two recordings and the root ``convert`` writes of them in a folder."""
    from zjhvo.synth import RigOptions, synthesize

    base = tmp_path_factory.mktemp("write")
    recs = []
    for k, stem in enumerate(("w1", "w2")):
        p = base / f"{stem}.mcap"
        synthesize(p, "mcap-ros2", RigOptions(duration_s=2.0, width=160, height=96, seed=k))
        recs.append(p)
    code, _, err = _run("convert", *map(str, recs), "-o", str(base / "folder"), "--no-progress")
    assert code == 0, err
    return recs, base / "folder"


def test_convert_into_a_bucket_writes_what_it_writes_into_a_folder(s3, recordings):
    recs, folder = recordings
    url = "s3://zjhvo-data/written"
    o = _opts(s3["options"])
    code, _, err = _run(*o, "convert", *map(str, recs), "-o", url, "--no-progress")
    assert code == 0, err
    _same_root(Root(url, storage_options=s3["options"]), Root(folder))
    assert validate_url(url, s3["options"]) == []
    code, out, _ = _run(*o, "convert", *map(str, recs), "-o", url, "--no-progress", "--json")
    assert code == 0 and json.loads(out)["sequences"] == []  # done already: nothing to do


def validate_url(url: str, options: dict) -> list:
    from zjhvo.storage import defaults

    defaults.configure(options)
    try:
        return validate(url)
    finally:
        defaults.configure(None)


def test_a_failed_upload_leaves_a_root_that_validates_and_the_same_command_completes_it(
    s3, recordings
):
    recs, folder = recordings
    url = "s3://zjhvo-data/killed"
    o = _opts(s3["options"])
    first, second = Root(folder).names
    s3["proxy"].fail_put[f"killed/{first}/images.h5"] = 500  # before any manifest
    try:
        code, _, err = _run(*o, "convert", str(recs[0]), "-o", url, "--no-progress")
    finally:
        s3["proxy"].fail_put.clear()
    assert code == 2 and "Traceback" not in err, err
    with pytest.raises(NotARootError):  # objects, no manifest: no root to read yet
        Root(url, storage_options=s3["options"])
    s3["proxy"].fail_put[f"killed/{second}/images.h5"] = 500
    try:
        code, _, err = _run(*o, "convert", *map(str, recs), "-o", url, "--no-progress")
    finally:
        s3["proxy"].fail_put.clear()
    assert code == 2 and "Traceback" not in err, err
    half = Root(url, storage_options=s3["options"])
    assert half.names == [Root(folder).names[0]]  # the sequence whose upload failed is not listed
    assert validate_url(url, s3["options"]) == []
    code, _, err = _run(*o, "convert", *map(str, recs), "-o", url, "--no-progress")
    assert code == 0, err
    _same_root(Root(url, storage_options=s3["options"]), Root(folder))
    assert validate_url(url, s3["options"]) == []


def test_two_writers_never_lose_a_sequence(s3):
    """Many commits from two threads at once, each a conditional PUT of the manifest that
    re-reads and merges when the other came first: every name is in the end."""
    from concurrent.futures import ThreadPoolExecutor

    from zjhvo.layout import MANIFEST
    from zjhvo.layout.publish import commit
    from zjhvo.storage import open_storage

    url = "s3://zjhvo-data/racing"
    stores = [open_storage(url, s3["options"]) for _ in range(2)]
    stale = None
    commit(stores[0], ["first"])
    stale = stores[0].head(MANIFEST).etag
    commit(stores[1], ["second"])
    assert stores[0].put_if(MANIFEST, b"{}", stale) is False  # the old version is refused
    assert stores[0].put_if(MANIFEST, b"{}", None) is False  # so is a "first" manifest
    names = [f"s{k:02d}" for k in range(16)]
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda k: commit(stores[k % 2], [names[k]]), range(len(names))))
    doc = json.loads(stores[0].read(MANIFEST, 1 << 20))
    assert doc["sequences"] == sorted(["first", "second", *names])


def test_build_pairs_on_a_bucket_builds_what_it_builds_in_a_folder(s3, recordings, tmp_path):
    from zjhvo.pairs import build_pairs
    from zjhvo.pairs.index import load_pair_index

    _, folder = recordings
    url = s3["server"].upload(folder, "zjhvo-data", "nopairs")
    o = _opts(s3["options"])
    before = Root(url, storage_options=s3["options"])
    code, _, err = _run(*o, "build-pairs", url, "--no-plots")
    assert code == 0, err
    local = copy_of_root(folder, tmp_path / "local")
    build_pairs(local, progress=False, plots=False)
    after = Root(url, storage_options=s3["options"])
    assert after.remote.folder != before.remote.folder  # a new manifest: a cache of its own
    for name in Root(local).names:
        a, b = load_pair_index(after[name]), load_pair_index(Root(local)[name])
        assert (a.anchors() == b.anchors()).all()
        for kind in ("high", "standard"):
            assert all(
                (a.partners(int(i), kind) == b.partners(int(i), kind)).all() for i in b.anchors()
            )
    assert validate_url(url, s3["options"]) == []
    code, _, err = _run(*o, "migrate", url)
    assert code == 2 and "needs a folder" in err


def copy_of_root(folder: Path, dest: Path) -> Path:
    return Path(shutil.copytree(folder, dest))
