"""Conversion on a real Ray cluster and a root as Ray Datasets.

One cluster for the module (``raycluster.RayCluster``: a head and a worker node of one CPU
each, inside a network namespace that holds only 127.0.0.1; its tests run on one xdist worker).
Checked against independent computations: the root converted with ``--ray`` equals, table by
table and document by document, the root ``--jobs`` writes on one machine; a worker node
stopped midway leaves a root that validates, and the same command finishes it; the frames and
pairs a Ray Dataset gives are the bytes and poses ``Root`` reads and the pairs ``PairDataset``
draws.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conversion_snapshot import snapshot
from raycluster import RayCluster, can_run

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import ProfileError
from zjhvo.synth import RigOptions, synthesize
from zjhvo.validation import validate

pytestmark = pytest.mark.xdist_group("ray")
WHY_NOT = can_run()


@pytest.fixture(scope="module")
def cluster():
    if WHY_NOT:
        pytest.skip(WHY_NOT)
    with RayCluster(workers=1) as c:
        yield c


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> tuple[Path, list[Path]]:
    base = tmp_path_factory.mktemp("ray")
    src = base / "src"
    src.mkdir()
    fmts = [("ros1", ".bag"), ("mcap-ros2", ".mcap"), ("mcap-ros1", ".mcap"), ("ros1", ".bag")]
    recs = [
        synthesize(
            src / f"r{k}{ext}", fmt, RigOptions(duration_s=3.0, width=96, height=64, seed=k)
        ).path
        for k, (fmt, ext) in enumerate(fmts)
    ]
    return base, recs


@pytest.fixture(scope="module")
def jobs_root(recordings) -> Path:
    """The recordings converted on this machine with ``--jobs 2`` (the reference), with pairs."""
    from zjhvo.pairs import build_pairs

    base, recs = recordings
    res = convert(recs, base / "jobs", ConvertOptions(progress=False, jobs=2))
    assert [r.status for r in res] == ["converted"] * len(recs), [r.error for r in res]
    build_pairs(base / "jobs", progress=False, plots=False)
    return base / "jobs"


def _convert_on(cluster: RayCluster, recs: list[Path], root: Path, *more: str):
    return cluster.run(
        [
            sys.executable,
            "-m",
            "zjhvo",
            "convert",
            *map(str, recs),
            "-o",
            str(root),
            "--no-progress",
        ]
        + ["--ray", cluster.address, *more]
    )


def test_a_root_converted_on_the_cluster_equals_the_one_jobs_writes(cluster, recordings, jobs_root):
    from zjhvo.pairs import build_pairs

    base, recs = recordings
    run = _convert_on(cluster, recs, base / "on_ray")
    assert run.returncode == 0, run.stderr[-3000:]
    build_pairs(base / "on_ray", progress=False, plots=False)
    a, b = snapshot(base / "on_ray", base), snapshot(jobs_root, base)
    assert sorted(a) == sorted(b) and len(a) == len(recs) + 1
    for key in a:
        assert a[key] == b[key], key
    assert validate(base / "on_ray") == []
    again = _convert_on(cluster, recs, base / "on_ray")  # calling it twice works: all skipped
    assert again.returncode == 0 and again.stdout.count("skipped") == len(recs), again.stdout


def test_a_failure_on_the_cluster_names_its_node_and_spares_the_others(cluster, recordings):
    base, recs = recordings
    bad = base / "src" / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    run = _convert_on(cluster, [recs[0], bad], base / "with_bad", "--json")
    assert run.returncode == 1, run.stderr[-3000:]
    out = json.loads(run.stdout)
    by = {s["name"]: s for s in out["sequences"]}
    assert by["r0"]["status"] == "converted" and by["broken"]["status"] == "failed"
    assert "on node 127.0.0.1 (" in by["broken"]["error"] and "broken.bag" in by["broken"]["error"]
    assert validate(base / "with_bad") == []


def _published(root: Path) -> list[str]:
    try:
        return json.loads((root / "zjhvo.json").read_text())["sequences"]
    except (OSError, ValueError, KeyError):
        return []


def test_a_node_stopped_midway_leaves_a_root_that_validates_and_a_rerun_finishes(
    cluster, recordings, tmp_path
):
    base, recs = recordings
    big = [
        synthesize(
            tmp_path / f"big{k}.bag",
            "ros1",
            RigOptions(duration_s=12.0, width=320, height=200, seed=k),
        ).path
        for k in range(4)
    ]
    root = tmp_path / "root"
    proc = cluster.popen(
        [sys.executable, "-m", "zjhvo", "convert", *map(str, big), "-o", str(root)]
        + ["--no-progress", "--ray", cluster.address]
    )
    deadline = time.monotonic() + 240
    while not _published(root) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the manifest: the first sequence published
    assert _published(root), proc.communicate()[1][-3000:]
    cluster.stop_node(1)
    try:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode in (0, 1), err[-3000:]
        assert validate(root) == []  # what was published is whole; drafts are not sequences
        cluster.add_worker()
        rerun = cluster.run(
            [sys.executable, "-m", "zjhvo", "convert", *map(str, big), "-o", str(root)]
            + ["--no-progress", "--ray", cluster.address]
        )
        assert rerun.returncode == 0, rerun.stderr[-3000:]
    finally:
        if cluster.alive() < 2:
            cluster.add_worker()
    assert sorted(_published(root)) == sorted(p.stem for p in big)
    assert not list(root.glob(".tmp-*")) and validate(root) == []
    ref = tmp_path / "ref"
    convert(big, ref, ConvertOptions(progress=False))
    a, b = snapshot(root, tmp_path), snapshot(ref, tmp_path)
    for key in a:
        if key != "manifest":
            assert a[key] == b[key], key


FRAMES = """
import hashlib, json, sys
import zjhvo.ray as zr
ds = zr.read_frames(sys.argv[1], chunk_frames=7)
out = {}
for r in ds.iter_rows():
    key = f"{r['sequence']}/{int(r['frame'])}"
    out[key] = {
        "t_ns": int(r["t_ns"]),
        "pose": [float(r[c]) for c in ("x", "y", "z", "qx", "qy", "qz", "qw", "yaw")],
        "has_pose": bool(r["has_pose"]),
        "images": {c[6:]: hashlib.sha256(r[c]).hexdigest() for c in r if c.startswith("image_")},
    }
print(json.dumps({"rows": out}))
"""


def test_read_frames_gives_what_root_reads(cluster, jobs_root):
    from zjhvo import Root

    root = jobs_root
    run = cluster.python(FRAMES, str(root))
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])["rows"]
    r = Root(root)
    want = {}
    for name in r.names:
        seq = r[name]
        f = seq.frames
        for k in range(len(seq)):
            want[f"{name}/{k}"] = {
                "t_ns": int(f["t_ns"][k]),
                "pose": [float(f[c][k]) for c in ("x", "y", "z", "qx", "qy", "qz", "qw", "yaw")],
                "has_pose": bool(f["has_pose"][k]),
                "images": {
                    c: hashlib.sha256(seq.encoded(c, k).tobytes()).hexdigest() for c in seq.cameras
                },
            }
    assert got.keys() == want.keys() and got == want


PAIRS = """
import json, sys
import zjhvo.ray as zr
ds = zr.read_pairs(sys.argv[1], split=None, cameras=("cam_front_left", "cam_left"), seed=3,
                   epoch=int(sys.argv[2]), reverse_prob=0.3, chunk_frames=5)
print(json.dumps([
    {"sequence": r["sequence"], "i": int(r["i"]), "j": int(r["j"]), "kind": r["kind"],
     "reversed": bool(r["reversed"]), "T_rel": r["T_rel"].tolist(), "pose3": r["pose3"].tolist(),
     "bytes": [len(r["image_i_cam_front_left"]), len(r["image_j_cam_left"])]}
    for r in ds.iter_rows()
]))
"""


@pytest.mark.parametrize("epoch", [0, 5])
def test_read_pairs_draws_what_pair_dataset_draws(cluster, jobs_root, epoch):
    from zjhvo import PairDataset, Root
    from zjhvo.geometry import pose3_of, relative_pose

    root = jobs_root
    run = cluster.python(PAIRS, str(root), str(epoch))
    assert run.returncode == 0, run.stderr[-3000:]
    rows = json.loads(run.stdout.strip().splitlines()[-1])
    ds = PairDataset(
        root, split=None, cameras="cam_front_left", size=None, seed=3, reverse_prob=0.3
    )
    assert len(rows) == len(ds) > 0
    got = {(r["sequence"], r["i"], r["j"], r["kind"], r["reversed"]) for r in rows}
    want = {ds._resolve((k, epoch)) for k in range(len(ds))}
    assert got == want
    r = Root(root)
    for row in rows:
        seq = r[row["sequence"]]
        T = relative_pose(seq.T_map_ego[row["i"]], seq.T_map_ego[row["j"]])
        np.testing.assert_allclose(row["T_rel"], T, rtol=0, atol=1e-12)
        np.testing.assert_allclose(row["pose3"], pose3_of(T), rtol=0, atol=1e-12)
        assert row["bytes"] == [
            len(seq.encoded("cam_front_left", row["i"])),
            len(seq.encoded("cam_left", row["j"])),
        ]


def test_ray_options_are_checked_before_any_work(tmp_path, recordings, monkeypatch):
    from click.testing import CliRunner

    from zjhvo.cli import main

    _, recs = recordings
    with pytest.raises(ProfileError, match="jobs=2 is for one machine"):
        ConvertOptions(ray="auto", jobs=2)
    for args in ([str(recs[0])], [str(recs[0]), str(recs[1])]):
        res = CliRunner().invoke(main, ["convert", "--ray", *args, "-o", str(tmp_path / "o")])
        assert res.exit_code == 2 and "--ray took" in res.output, res.output
    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    with pytest.raises(ProfileError, match=r'pip install "zjhvo\[ray\]"'):
        convert(recs[:1], tmp_path / "o", ConvertOptions(progress=False, ray="auto"))
    assert not (tmp_path / "o").exists()


def test_the_readme_training_snippet_runs_on_the_cluster(cluster, jobs_root):
    root = jobs_root
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    part = readme[readme.index("## On a cluster: Ray") :]
    code = part[part.index("```python\n") + 10 :]
    code = code[: code.index("```")]
    code = (
        code.replace("HEAD:6379", cluster.address)
        .replace("/shared/roots/zjhvo", str(root))
        .replace('split="train"', "split=None")  # the test's sequences are in no split
        .replace("range(10)", "range(2)")
    )
    code += "\nprint('shapes', tuple(batch['image_i_cam_front_left'].shape), tuple(batch['pose3'].shape))\n"
    run = cluster.python(code)
    assert run.returncode == 0, run.stderr[-3000:]
    shapes = run.stdout.strip().splitlines()[-1]
    assert re.fullmatch(r"shapes \(\d+, 64, 96, 3\) \(\d+, 3\)", shapes), shapes


RENDER = """
import json, sys
from zjhvo.flow.export import render_flow
res = render_flow(sys.argv[1], sys.argv[2], progress=False, ray=sys.argv[3], shard_pairs=7)
print(json.dumps({k: res[k] for k in ("pairs", "parts", "bytes")}))
"""


def test_render_flow_on_the_cluster_reads_as_the_one_machine_export(cluster, jobs_root, tmp_path):
    import h5py

    from zjhvo.errors import LayoutError
    from zjhvo.flow.export import open_flow_export, render_flow

    one = tmp_path / "one.h5"
    render_flow(jobs_root, one, progress=False)
    out = tmp_path / "on_ray" / "flow.h5"
    run = cluster.python(RENDER, str(jobs_root), str(out), cluster.address)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads(run.stdout.strip().splitlines()[-1])
    assert res["parts"] == -(-res["pairs"] // 7) > 1
    with open_flow_export(one) as a, open_flow_export(out) as b:
        assert len(a) == len(b) == res["pairs"]
        assert np.array_equal(a.flow[:], b.flow[:], equal_nan=True)
        assert np.array_equal(a.valid[:], b.valid[:]) and a.valid[:].any()
        assert a.sequence == b.sequence and np.array_equal(a.i, b.i) and np.array_equal(a.j, b.j)
        assert {k: str(v) for k, v in a.attrs.items()} == {k: str(v) for k, v in b.attrs.items()}
        f, v, s, i, j = b[3]
        assert np.array_equal(f, a.flow[3], equal_nan=True) and (s, i, j) == a[3][2:]
    with h5py.File(out) as h:  # any HDF5 reader sees one dataset
        assert h["flow"].is_virtual and h["flow"].shape[0] == res["pairs"]
    (part,) = [p for p in out.parent.glob(".flow.h5.parts-*/part-00001.h5")]
    part.unlink()
    with pytest.raises(LayoutError, match="part .*part-00001.h5 of the export is missing"):
        open_flow_export(out)
    render_flow(jobs_root, out, progress=False)  # on one machine again: the old parts go
    assert not list(out.parent.glob(".flow.h5.parts-*"))
    with open_flow_export(out) as c, open_flow_export(one) as a:
        assert np.array_equal(c.flow[:], a.flow[:], equal_nan=True)
