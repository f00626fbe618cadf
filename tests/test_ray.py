"""Conversion on a real Ray cluster and a root as Ray Datasets.

One cluster for the module (``raycluster.RayCluster``: nodes of one CPU each, inside a network
namespace that holds only 127.0.0.1; its tests run on one xdist worker), started from a HOME
where an earlier Ray left ``~/.ray/auth_token``: a head node alone, and a worker node joins it
for the one check that needs two nodes (stopping one midway), which runs last. The Ray Data
and ``render-flow`` checks share one driver (one job: its worker processes start once).
Checked against independent computations: the root converted with ``--ray`` equals, table by
table and document by document, the root ``--jobs`` writes on one machine; a worker node
stopped midway leaves a root that validates, and the same command finishes it; the frames and
pairs a Ray Dataset gives are the bytes and poses ``Root`` reads and the pairs ``PairDataset``
draws. A driver without the cluster's token is told which token it lacks, and a ``--ray local``
cluster (in a namespace of its own, under ``strace``) connects to nothing but 127.0.0.1.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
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
def ray_was_here(tmp_path_factory) -> Path:
    """A HOME where an earlier ``ray.init`` left its token (``~/.ray/auth_token``): with it,
    ``ray start --head`` turns token authentication on by itself."""
    home = tmp_path_factory.mktemp("home")
    (home / ".ray").mkdir(mode=0o700)
    (home / ".ray" / "auth_token").write_text("f" * 64)
    return home


@pytest.fixture(scope="module")
def cluster(ray_was_here):
    """A head node (one CPU), started from the HOME ``ray_was_here``."""
    if WHY_NOT:
        pytest.skip(WHY_NOT)
    with RayCluster(workers=0, environ={**os.environ, "HOME": str(ray_was_here)}) as c:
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
    statuses = [(r.status, r.error) for r in res]
    if all(status == "converted" for status, _ in statuses):
        build_pairs(base / "jobs", progress=False, plots=False)
    (base / "jobs_statuses.json").write_text(json.dumps(statuses))
    return base / "jobs"


def reference(jobs_root: Path) -> Path:
    """``jobs_root``, checked in the test's own body: a reference that did not convert is a
    failed check of the test that needs it (a fixture's error would be no check at all)."""
    statuses = json.loads((jobs_root.parent / "jobs_statuses.json").read_text())
    assert [s for s, _ in statuses] == ["converted"] * len(statuses), statuses
    return jobs_root


class Crashed(RuntimeError):
    """A run on the cluster that crashed (a traceback, zjhvo's internal-error exit 3): the test
    could not look at its values, so it errors instead of failing an assertion."""


def checked(run: subprocess.CompletedProcess, expect: tuple[int, ...] = (0,)):
    """``run``, whose exit status must be one of ``expect``: a crash raises ``Crashed``, any
    other status fails the test's assertion (a refusal or failure zjhvo meant)."""
    if run.returncode == 3 or "Traceback (most recent call last)" in run.stderr:
        raise Crashed(f"exit {run.returncode}: {run.stderr[-3000:]}")
    assert run.returncode in expect, run.stderr[-3000:]
    return run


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
    jobs_root = reference(jobs_root)
    checked(_convert_on(cluster, recs, base / "on_ray"))
    build_pairs(base / "on_ray", progress=False, plots=False)
    a, b = snapshot(base / "on_ray", base), snapshot(jobs_root, base)
    assert sorted(a) == sorted(b) and len(a) == len(recs) + 1
    for key in a:
        assert a[key] == b[key], key
    assert validate(base / "on_ray") == []
    again = checked(_convert_on(cluster, recs, base / "on_ray"))  # twice works: all skipped
    assert again.stdout.count("skipped") == len(recs), again.stdout


def test_a_failure_on_the_cluster_names_its_node_and_spares_the_others(cluster, recordings):
    base, recs = recordings
    bad = base / "src" / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    run = checked(_convert_on(cluster, [recs[0], bad], base / "with_bad", "--json"), (1,))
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


DRIVER = """
import contextlib, io, json, sys, traceback
out = {}
for name, code, args in json.loads(sys.argv[1]):  # one after another, in this one job
    sys.argv, said = [name, *args], io.StringIO()
    try:
        with contextlib.redirect_stdout(said):
            exec(compile(code, name, "exec"), {"__name__": "__main__"})
        out[name] = {"stdout": said.getvalue()}
    except BaseException:
        out[name] = {"stdout": said.getvalue(), "error": traceback.format_exc()}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def one_driver(cluster, jobs_root, tmp_path_factory) -> dict[str, dict[str, str]]:
    """The drivers of the Ray Data and ``render-flow`` checks below run as one, each its
    script as it is, in this order: one job, whose worker processes serve every part (a driver
    each would start a job and its workers each time). ``{part: {"stdout": what it printed,
    "error": its traceback, if it failed}}``; ``["render"]["output"]``: its export."""
    out = tmp_path_factory.mktemp("render") / "on_ray" / "flow.h5"
    parts = [
        ("readme", _readme_snippet(cluster, jobs_root), []),  # first: it calls ray.init
        ("frames", FRAMES, [str(jobs_root)]),
        ("pairs0", PAIRS, [str(jobs_root), "0"]),
        ("pairs5", PAIRS, [str(jobs_root), "5"]),
        ("render", RENDER, [str(jobs_root), str(out), cluster.address]),
        ("frames_s3", FRAMES_S3, [str(jobs_root)]),
    ]
    run = cluster.python(DRIVER, json.dumps(parts))
    if run.returncode != 0:  # told by each part's test, not as this fixture's error
        return {name: {"error": run.stderr[-3000:]} for name, _, _ in parts}
    got = json.loads(run.stdout.strip().splitlines()[-1])
    got["render"]["output"] = str(out)
    return got


def _printed(one_driver: dict[str, dict[str, str]], part: str) -> str:
    """The last line part ``part`` of ``one_driver`` printed. A part that zjhvo refused (its
    traceback ends in a zjhvo error: the good root was refused) fails the test; one that
    crashed otherwise raises ``Crashed``: no value was there to check."""
    got = one_driver[part]
    if "error" in got:
        last = (got["error"].strip().splitlines() or [""])[-1]
        if last.startswith("zjhvo."):
            pytest.fail(f"{part}: zjhvo refused the reference root: {last}")
        raise Crashed(f"{part}: {got['error'][-3000:]}")
    return got["stdout"].strip().splitlines()[-1]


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


FRAMES_S3 = FRAMES.replace(
    "ds = zr.read_frames(sys.argv[1], chunk_frames=7)",
    """import os, shutil, tempfile, boto3
from pathlib import Path
from moto.server import ThreadedMotoServer
os.environ["AWS_EC2_METADATA_DISABLED"] = "true"
server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
server.start()
endpoint = "http://%s:%d" % server.get_host_and_port()
c = boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="k", aws_secret_access_key="s",
                 region_name="us-east-1")
c.create_bucket(Bucket="ray-data")
copy = Path(tempfile.mkdtemp()) / "root"
shutil.copytree(sys.argv[1], copy)
for p in sorted(copy.rglob("*")):
    if p.is_file():
        c.upload_file(str(p), "ray-data", "root/" + p.relative_to(copy).as_posix())
shutil.rmtree(copy)  # the root is behind the S3 server only
opts = {"key": "k", "secret": "s", "endpoint_url": endpoint,
        "client_kwargs": {"region_name": "us-east-1"}}
ds = zr.read_frames("s3://ray-data/root", chunk_frames=7, storage_options=opts)""",
)


def _frames_of(root: Path) -> dict:
    """What ``Root`` reads of every frame, as the FRAMES driver prints it."""
    from zjhvo import Root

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
    return want


def test_read_frames_gives_what_root_reads(one_driver, jobs_root):
    root = reference(jobs_root)
    got = json.loads(_printed(one_driver, "frames"))["rows"]
    want = _frames_of(root)
    assert got.keys() == want.keys() and got == want


def test_read_frames_of_a_root_behind_s3_gives_what_root_reads(one_driver, jobs_root):
    """The cluster's tasks read a root that exists only behind an S3 server (moto, started
    by the driver inside the cluster's network namespace)."""
    pytest.importorskip("s3fs")
    pytest.importorskip("moto")
    root = reference(jobs_root)
    got = json.loads(_printed(one_driver, "frames_s3"))["rows"]
    want = _frames_of(root)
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
def test_read_pairs_draws_what_pair_dataset_draws(one_driver, jobs_root, epoch):
    from zjhvo import PairDataset, Root
    from zjhvo.geometry import pose3_of, relative_pose

    root = reference(jobs_root)
    rows = json.loads(_printed(one_driver, f"pairs{epoch}"))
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


def _readme_snippet(cluster: RayCluster, root: Path) -> str:
    """The README's training snippet, on ``cluster`` and ``root``, printing its last batch's
    shapes."""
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
    return code


def test_the_readme_training_snippet_runs_on_the_cluster(one_driver):
    shapes = _printed(one_driver, "readme")
    assert re.fullmatch(r"shapes \(\d+, 64, 96, 3\) \(\d+, 3\)", shapes), shapes


RENDER = """
import json, sys
from zjhvo.flow.export import render_flow
res = render_flow(sys.argv[1], sys.argv[2], progress=False, ray=sys.argv[3], shard_pairs=7)
print(json.dumps({k: res[k] for k in ("pairs", "parts", "bytes")}))
"""


def test_render_flow_on_the_cluster_reads_as_the_one_machine_export(
    one_driver, jobs_root, tmp_path
):
    import h5py

    from zjhvo.errors import LayoutError
    from zjhvo.flow.export import open_flow_export, render_flow

    one = tmp_path / "one.h5"
    render_flow(reference(jobs_root), one, progress=False)
    out = Path(one_driver["render"]["output"])
    res = json.loads(_printed(one_driver, "render"))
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


def test_a_cluster_starts_where_ray_left_a_token_and_a_driver_without_its_token_is_told(
    cluster, ray_was_here, recordings, tmp_path
):
    """The cluster came up although the HOME it was started from holds another token (an
    earlier Ray's; before the cluster had an auth mode and token of its own, ``ray start
    --head`` took that one and no driver could join: "did not reach 1 nodes"); a driver
    without the cluster's token is told which token it lacks, before any work."""
    planted = ray_was_here / ".ray" / "auth_token"
    assert planted.read_text() == "f" * 64  # still there, untouched
    assert cluster.env["HOME"] != str(ray_was_here)
    assert cluster.token.read_text() != planted.read_text()
    _, recs = recordings
    once = {"RAY_NUM_REDIS_GET_RETRIES": "1"}  # Ray tries a refused driver 20 times, 1 s apart
    cases = {
        # no auth mode: Ray sends no token to an address it is given
        "unset": (
            {"RAY_AUTH_MODE": None, "RAY_AUTH_TOKEN_PATH": None, **once},
            "it wants a token, and this driver sent none (RAY_AUTH_MODE is 'disabled'",
        ),
        "missing": (
            {"RAY_AUTH_TOKEN_PATH": str(tmp_path / "no_token")},
            f"there is no token file {tmp_path / 'no_token'}",
        ),
        "wrong": (
            {"RAY_AUTH_TOKEN_PATH": str(planted), **once},
            f"it refused the token read from {planted} (RAY_AUTH_TOKEN_PATH)",
        ),
    }
    for name, (env, said) in cases.items():
        out = tmp_path / name
        run = cluster.run(
            [sys.executable, "-m", "zjhvo", "convert", str(recs[0]), "-o", str(out)]
            + ["--no-progress", "--ray", cluster.address],
            env=env,
        )
        assert run.returncode == 2 and said in run.stderr, (name, run.stderr[-3000:])
        assert "RAY_AUTH_MODE=token" in run.stderr and not out.exists(), name


LOCAL = """
import json, os, sys, time
from pathlib import Path
from zjhvo.cluster import session

with session("local") as ray:
    import ray._private.worker as w

    log = Path(w._global_node.get_session_dir_path()) / "logs" / "dashboard.log"
    deadline = time.monotonic() + 120
    while not (log.exists() and "Usage reporting is" in log.read_text()):
        # its usage-stats module says this right after it has looked for the cloud it runs in
        if time.monotonic() > deadline:
            sys.exit(f"the dashboard never said whether it reports usage: {log}")
        time.sleep(0.05)
    home = ray.get(ray.remote(lambda: os.environ["HOME"]).remote())
print(json.dumps({"worker_home": home, "home": os.environ["HOME"]}))
"""


def _strace_why_not() -> tuple[list[str], str | None]:
    """The ``strace`` command that sees every ``connect`` of a process and all it starts,
    or why there is none here."""
    if shutil.which("strace") is None:
        return [], "strace is not on PATH (apt-get install strace)"
    for cmd in (["strace", "-f", "--seccomp-bpf"], ["strace", "-f"]):
        probe = subprocess.run(
            [*cmd, "-e", "trace=connect", "-o", "/dev/null", "true"], capture_output=True
        )
        if probe.returncode == 0:
            return cmd, None
    return [], f"strace cannot trace here: {probe.stderr.decode(errors='replace').strip()}"


LOOPBACK = re.compile(r'inet_addr\("127\.0\.0\.1"\)|"::1"|"::ffff:127\.0\.0\.1"')


def test_a_local_cluster_connects_to_nothing_but_this_machine(tmp_path):
    """``--ray local`` (``session("local")``) in a namespace of its own, every process it
    starts traced: no ``connect`` leaves 127.0.0.1. Without the cluster's own HOME (its
    ``ray_bootstrap_config.yaml``), Ray's dashboard asks 169.254.169.254:80 (Azure, AWS) and
    the DNS server (``metadata.google.internal``) which cloud it runs in; the trace shows the
    dashboard was traced up to that point. The user's HOME is left as it was: no token."""
    if WHY_NOT:
        pytest.skip(WHY_NOT)
    strace, why = _strace_why_not()
    if why:
        pytest.skip(why)
    home = tmp_path / "home"
    home.mkdir()
    trace, script = tmp_path / "connect.trace", tmp_path / "local.py"
    script.write_text(LOCAL)
    ray_tmp = tempfile.mkdtemp(prefix="zr", dir="/tmp")  # short: Ray's socket paths
    env = {**os.environ, "HOME": str(home), "RAY_TMPDIR": ray_tmp}
    for k in ("RAY_ADDRESS", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        env.pop(k, None)
    try:
        run = subprocess.run(
            ["unshare", "--net", "--fork", "sh", "-c", 'ip link set lo up && exec "$@"', "sh"]
            + [*strace, "-e", "trace=connect,execve", "-s", "200", "-o", str(trace)]
            + [sys.executable, str(script)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert run.returncode == 0, run.stderr[-3000:]
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert seen["home"] == str(home) and seen["worker_home"] != str(home)
    lines = trace.read_text(errors="replace").splitlines()
    assert any("ray/dashboard/dashboard.py" in x and "execve(" in x for x in lines)
    inet = [x for x in lines if "connect(" in x and "sa_family=AF_INET" in x]
    assert any(LOOPBACK.search(x) for x in inet), "no connect traced at all"
    away = [x for x in inet if not LOOPBACK.search(x)]
    assert away == [], away[:5]
    assert list(home.iterdir()) == []  # no ~/.ray/auth_token written for the user


def test_a_node_stopped_midway_leaves_a_root_that_validates_and_a_rerun_finishes(cluster, tmp_path):
    cluster.ensure_workers(1, wait=False)  # the second node starts while the recordings are made
    big = [
        synthesize(
            tmp_path / f"big{k}.bag",
            "ros1",
            RigOptions(duration_s=12.0, width=320, height=200, seed=k),
        ).path
        for k in range(4)
    ]
    root = tmp_path / "root"
    cluster.wait_for_nodes()
    proc = cluster.popen(
        [sys.executable, "-m", "zjhvo", "convert", *map(str, big), "-o", str(root)]
        + ["--no-progress", "--ray", cluster.address]
    )
    deadline = time.monotonic() + 240
    while not _published(root) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the manifest: the first sequence published
    assert _published(root), proc.communicate()[1][-3000:]
    cluster.stop_node(max(k for k, n in enumerate(cluster.nodes) if k and n.poll() is None))
    try:
        _, err = proc.communicate(timeout=300)
        if proc.returncode == 3 or "Traceback (most recent call last)" in err:
            raise Crashed(f"exit {proc.returncode}: {err[-3000:]}")
        assert proc.returncode in (0, 1), err[-3000:]
        assert validate(root) == []  # what was published is whole; drafts are not sequences
        cluster.add_worker()
        checked(
            cluster.run(
                [sys.executable, "-m", "zjhvo", "convert", *map(str, big), "-o", str(root)]
                + ["--no-progress", "--ray", cluster.address]
            )
        )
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
