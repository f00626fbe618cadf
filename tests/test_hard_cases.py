"""The hard cases of real files, each checked against an independent computation (plain numpy,
h5py, pyarrow and yaml on the files as written, never zjhvo's own helpers):

1. KITTI ``calib.txt`` whose P2/P3 carry x, y and z offsets in their 4th column, as the
   published files do: each camera sits at ``t = K^-1 P[:, 3]`` from camera 0, and its pose per
   frame follows from the devkit's poses;
2. a camera folder missing its last images (KITTI: refused, naming the folder and both counts;
   Oxford with two cameras: only the frames every camera has, each image at its own stamp;
   NCLT: the frames the camera has);
3. a localisation gap (a pose topic and a tf chain ``map -> odom -> base_link``): the frames in
   it have no pose, those around it are interpolated from the samples that bracket them, and
   the pairs (DESIGN: selected frames have a pose), ``PairDataset`` and ``FrameDataset`` never
   use a frame without one;
4. stray sub-folders (``previews/``, ``.ipynb_checkpoints/``) inside a schema-1 sequence:
   validate and migrate still work, the layout files come out as from a clean copy, and a
   visible folder is carried over whole;
5. a camera recorded both raw (``sensor_msgs/Image``) and compressed (``CompressedImage``):
   ``inspect`` proposes the compressed stream (as ``zjhvo/inspection/propose.py`` documents),
   and conversion stores exactly the one stream the profile names, once per frame.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import stored_images
from published_formats import hom, write_kitti, write_nclt, write_oxford

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import SourceError
from zjhvo.validation import validate

OPT = ConvertOptions(progress=False)


# ------------------------------------------------------------------------ independent helpers
def quat_to_R(q: np.ndarray) -> np.ndarray:
    """``(N, 4)`` unit quaternions ``x y z w`` -> ``(N, 3, 3)`` (the textbook formula)."""
    x, y, z, w = np.asarray(q, np.float64).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def frames_table(seq: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(seq / "frames.parquet")
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


def frame_T(fr: dict[str, np.ndarray]) -> np.ndarray:
    """``T_map_ego`` ``(N, 4, 4)`` of a frames table (NaN rows where it has no pose)."""
    n = fr["t_ns"].size
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = quat_to_R(np.stack([fr[k] for k in ("qx", "qy", "qz", "qw")], 1))
    T[:, :3, 3] = np.stack([fr["x"], fr["y"], fr["z"]], 1)
    return T


def sequence_doc(seq: Path) -> dict:
    return json.loads((seq / "sequence.json").read_text())


def stored_t_ns(seq: Path, cam: str) -> np.ndarray:
    import h5py

    with h5py.File(seq / "images.h5", "r") as h:
        return h[cam]["t_ns"][:]


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    m = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if m == 0 else 10 * np.log10(255.0**2 / m)


def profile_file(tmp_path: Path, doc: dict) -> str:
    p = tmp_path / f"{doc['name']}.yaml"
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def converted(src: Path, out: Path, **kw) -> Path:
    res = convert([src], out, ConvertOptions(progress=False, **kw))
    assert [r.status for r in res] == ["converted"], [r.error for r in res]
    assert [str(f) for f in validate(out, decode=True)] == []
    return out / res[0].name


# ------------------------------------------------------------ 1. KITTI calib.txt with offsets
def read_calib_txt(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        out[key.strip()] = np.array(rest.split(), dtype=np.float64).reshape(3, 4)
    return out


def read_kitti_poses(path: Path) -> np.ndarray:
    rows = np.loadtxt(path, ndmin=2).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3] = rows
    return T


@pytest.mark.parametrize("calib", ["published", "scaled"])
def test_kitti_cameras_sit_at_K_inv_P_col4_in_all_three_axes(tmp_path: Path, calib: str) -> None:
    """P2/P3 with nonzero 4th columns in all three rows: the stored camera is ``t = K^-1 P[:, 3]``
    from camera 0 (x, y and z), projects every point onto the pixel ``P_i`` gives, and its pose
    per frame is the devkit's camera-0 pose moved by ``-t``."""
    n = 3 if calib == "published" else 8  # published: 1226 x 370 images
    cams = ("image_2", "image_3") if calib == "published" else ("image_0", "image_2", "image_3")
    truth = write_kitti(tmp_path / "src", "00", n=n, cameras=cams, calib=calib)
    prof = {
        "name": "kitti-three",
        "kind": "kitti",
        "cameras": {c: {"image_dir": c, "codec": "png"} for c in cams},
    }
    seq = converted(tmp_path / "src", tmp_path / "out", profile=profile_file(tmp_path, prof))
    sdir = truth.root / "sequences" / "00"
    P = read_calib_txt(sdir / "calib.txt")
    for key in ("P2", "P3"):  # the hard case is there: offsets in x, y and z
        assert (np.abs(P[key][:, 3]) > 1e-3).all(), P[key]
    Tr = np.eye(4)
    Tr[:3] = P["Tr"]  # velodyne (ego) -> camera 0; printed to 7 digits, orthonormal to ~1e-9
    stored = yaml.safe_load((seq / "calibration.yaml").read_text())["cameras"]
    fr = frames_table(seq)
    assert fr["has_pose"].all()
    T_map_ego = frame_T(fr)
    poses = read_kitti_poses(truth.root / "poses" / "00.txt")  # camera 0 in camera 0 at frame 0
    rng = np.random.default_rng(0)
    X0 = np.c_[rng.uniform(-8, 8, (50, 2)), rng.uniform(4, 60, 50), np.ones(50)].T  # in cam 0
    X_ego = np.linalg.solve(Tr, X0)
    for cam in cams:
        Pi = P[f"P{cam[-1]}"]
        K = Pi[:, :3]
        t = np.linalg.inv(K) @ Pi[:, 3]  # X_cam_i = X_cam0 + t: camera i sits at -t
        if cam != "image_0":  # y and z offsets well above the tolerances below
            assert abs(t[1]) > 3e-4 and abs(t[2]) > 2e-3, t
        c = stored[cam]
        T_ego_cam = np.array(c["T_ego_cam"])
        np.testing.assert_allclose(np.array(c["K"]), K, rtol=0, atol=1e-9)
        T_cam0_cam = Tr @ T_ego_cam  # camera i in camera 0
        np.testing.assert_allclose(T_cam0_cam[:3, :3], np.eye(3), rtol=0, atol=1e-6)
        np.testing.assert_allclose(T_cam0_cam[:3, 3], -t, rtol=0, atol=1e-6)  # x, y and z
        # the devkit's projection P_i X and the stored K, T_ego_cam agree on every pixel
        uvw = Pi @ X0
        p = np.linalg.solve(T_ego_cam, X_ego)
        np.testing.assert_allclose(p[2], uvw[2], rtol=0, atol=1e-6)  # the depth, too (t_z)
        np.testing.assert_allclose((K @ p[:3])[:2] / p[2], uvw[:2] / uvw[2], rtol=0, atol=1e-4)
        # the camera's pose per frame: camera 0's (the devkit's poses) moved to camera i, in the
        # map (the velodyne frame at frame 0)
        for k in range(n):
            want = np.linalg.solve(Tr, poses[k] @ hom(np.eye(3), -t))
            np.testing.assert_allclose(T_map_ego[k] @ T_ego_cam, want, rtol=0, atol=1e-6)
        assert stored_images(seq, cam) == truth.cameras[cam].source_bytes


# ------------------------------------------------------------ 2. cameras missing last images
def test_kitti_camera_folder_missing_its_last_images_is_refused(tmp_path: Path) -> None:
    """KITTI's frames are times.txt's lines, every camera's ``NNNNNN.png`` of each: image_3
    without its last two files is refused (not cut to the common frames), naming the folder,
    both counts and the last frame it has; nothing is left in the output."""
    write_kitti(
        tmp_path / "src", "00", n=12, cameras=("image_2", "image_3"), missing_last={"image_3": 2}
    )
    prof = {
        "name": "kitti-stereo",
        "kind": "kitti",
        "cameras": {c: {"image_dir": c, "codec": "png"} for c in ("image_2", "image_3")},
    }
    out = tmp_path / "out"
    res = convert(
        [tmp_path / "src"],
        out,
        ConvertOptions(progress=False, profile=profile_file(tmp_path, prof)),
    )
    assert [r.status for r in res] == ["failed"]
    err = res[0].exception
    assert isinstance(err, SourceError)
    assert Path(err.path).name == "image_3"
    assert "holds 10 images" in err.problem and "[0]..[9]" in err.problem
    assert "times.txt 12 stamps" in err.problem
    assert not out.exists() or not any(p.name == "kitti_00" for p in out.iterdir())


@pytest.mark.parametrize("listed", [True, False], ids=["still-listed", "list-ends-too"])
@pytest.mark.parametrize("short", ["mono_right", "mono_left"], ids=["second-short", "first-short"])
def test_oxford_camera_stopping_early_keeps_the_common_frames(
    tmp_path: Path, short: str, listed: bool
) -> None:
    """Two cameras, one without its last 3 images (still in its .timestamps, or not): the frames
    are the 7 both have, stamped by the first camera, each camera's image at its own stamp (the
    source file, byte for byte), the 3 others counted as incomplete for that camera."""
    n, m = 10, 3
    truth = write_oxford(
        tmp_path / "src",
        n=n,
        rect=True,
        camera="mono_left",
        also=("mono_right",),
        missing_last={short: m},
        listed=listed,
    )
    prof = {
        "name": "oxford-two",
        "kind": "oxford",
        "cameras": {
            c: {"image_dir": f"{c}_rect", "codec": "png"} for c in ("mono_left", "mono_right")
        },
        "localisation": {"max_gap_s": 0.1},
        "sync": {"tolerance_ms": 1.0},
    }
    seq = converted(tmp_path / "src", tmp_path / "out", profile=profile_file(tmp_path, prof))
    fr = frames_table(seq)
    left = truth.cameras["mono_left"]
    assert fr["t_ns"].size == n - m
    np.testing.assert_array_equal(fr["t_ns"], left.t_ns[: n - m])
    assert fr["t_ns"][-1] == left.t_ns[n - m - 1]  # the last frame both cameras have
    assert fr["has_pose"].all()
    for cam, ct in truth.cameras.items():
        assert len(ct.source_bytes) == (n - m if cam == short else n)
        np.testing.assert_array_equal(stored_t_ns(seq, cam), ct.t_ns[: n - m])
        assert stored_images(seq, cam) == ct.source_bytes[: n - m]  # none shifted
    doc = sequence_doc(seq)
    counts = doc["counts"]
    assert counts["frames"] == n - m
    assert counts["dropped_frames"] == {"incomplete": m}
    assert counts["missing_by_camera"] == {short: m}
    missing = [w for w in doc["warnings"] if "not in the camera folders" in w]
    if listed:
        assert counts["images_listed_missing"] == m and len(missing) == 1
        assert missing[0].startswith(f"{m} images listed")
    else:
        assert "images_listed_missing" not in counts and not missing


def test_nclt_camera_stopping_before_the_ground_truth(tmp_path: Path) -> None:
    """Cam5 stops 3 frames before the ground truth ends: 7 frames at the images' utimes, each
    the source image of its own stamp, turned upright (not its neighbour's)."""
    n, m = 10, 3
    truth = write_nclt(tmp_path / "src", n=n, missing_last=m)
    seq = converted(tmp_path / "src", tmp_path / "out")
    fr = frames_table(seq)
    ct = truth.cameras["Cam5"]
    assert fr["t_ns"].size == n - m == len(ct.source_bytes)
    np.testing.assert_array_equal(fr["t_ns"], ct.t_ns)
    np.testing.assert_array_equal(fr["t_ns"], truth.t_ns)
    assert fr["has_pose"].all()
    imgs = stored_images(seq, "Cam5")
    src = [
        cv2.rotate(
            cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR), cv2.ROTATE_90_CLOCKWISE
        )
        for b in ct.source_bytes
    ]
    for k, data in enumerate(imgs):
        got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        scores = [psnr(got, s) for s in src]
        assert int(np.argmax(scores)) == k and scores[k] > 40, (k, scores)


# -------------------------------------------------------------------- 3. a localisation gap
GAP = (2.02, 1.2)  # (start, length) s: the samples at 2.05 .. 3.20 s are not written
MAX_GAP_NS = 500_000_000  # the profile's max_gap_s (DESIGN's default 0.5 s)
STRIDE = 2


@pytest.fixture(scope="module", params=["PoseStamped", "tf_odom"])
def gap_seq(request, tmp_path_factory):
    """A 6 s recording whose localisation (a pose topic, or tf map -> odom at 2 Hz and odom ->
    base_link at 20 Hz) stops for 1.2 s; converted, pairs built with stride 2:
    ``(truth, sequence folder, loc_type)``."""
    from zjhvo.pairs import PairOptions, build_pairs
    from zjhvo.synth import Faults, RigOptions, synthesize

    d = tmp_path_factory.mktemp(f"gap_{request.param}")
    truth = synthesize(
        d / "gap.mcap",
        "mcap-ros2",
        RigOptions(duration_s=6.0, width=64, height=40, seed=4),
        Faults(loc_gap_s=GAP, loc_type=request.param),
    )
    res = convert([truth.path], d / "out", OPT)
    assert [r.status for r in res] == ["converted"], [r.error for r in res]
    build_pairs(d / "out", options=PairOptions(stride=STRIDE), progress=False, plots=False)
    return truth, d / "out" / "gap", request.param


def bracketed(samples: np.ndarray, t: int) -> tuple[int, float] | None:
    """``(k, a)``: ``t`` lies at fraction ``a`` from ``samples[k]`` to ``samples[k + 1]`` (or on
    ``samples[k]``, ``a = 0``), with the two at most the max gap apart; ``None``: no pose."""
    k = int(np.searchsorted(samples, t, side="right")) - 1
    if k >= 0 and samples[k] == t:
        return k, 0.0
    if 0 <= k < samples.size - 1 and samples[k + 1] - samples[k] <= MAX_GAP_NS:
        return k, (t - samples[k]) / (samples[k + 1] - samples[k])
    return None


def expected_samples(truth, loc_type: str) -> np.ndarray:
    """The localisation samples a correct conversion keeps: every one written for a pose topic;
    for the tf chain, those of odom -> base_link where map -> odom (its own samples, every 10th
    stamp of the stream) is known: on one of its samples or between two at most the gap apart."""
    t = truth.loc_t_ns
    if loc_type != "tf_odom":
        return t
    m = t[(t // 50_000_000) % 10 == 0]  # the synthetic writer's map -> odom stamps
    return t[[bracketed(m, int(s)) is not None for s in t]]


def expected_frames(truth, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(has (N,), xy_yaw (N, 3))`` at the frame stamps: interpolated linearly (the yaw the
    short way) between the bracketing samples of the synthetic truth, NaN without pose."""
    x, y, yaw = truth.trajectory.planar_at(samples)
    n = truth.frame_t_ns.size
    has, out = np.zeros(n, bool), np.full((n, 3), np.nan)
    for f, t in enumerate(truth.frame_t_ns):
        b = bracketed(samples, int(t))
        if b is None:
            continue
        k, a = b
        k1 = min(k + 1, samples.size - 1)
        has[f] = True
        out[f] = (
            x[k] + a * (x[k1] - x[k]),
            y[k] + a * (y[k1] - y[k]),
            yaw[k] + a * wrap(yaw[k1] - yaw[k]),
        )
    return has, out


def test_frames_in_a_localisation_gap_have_no_pose_and_around_it_are_interpolated(
    gap_seq,
) -> None:
    truth, seq, loc_type = gap_seq
    fr = frames_table(seq)
    np.testing.assert_array_equal(fr["t_ns"], truth.frame_t_ns)
    samples = expected_samples(truth, loc_type)
    np.testing.assert_array_equal(pq.read_table(seq / "poses.parquet").column("t_ns"), samples)
    has, want = expected_frames(truth, samples)
    # the hard case is there: a stretch of frames without pose in the middle, posed on both sides
    idx = np.flatnonzero(~has)
    assert idx.size >= 15 and idx[0] > 10 and idx[-1] < has.size - 10
    assert np.array_equal(idx, np.arange(idx[0], idx[-1] + 1))  # one stretch
    np.testing.assert_array_equal(fr["has_pose"], has)
    assert np.isnan(fr["x"][~has]).all() and np.isnan(fr["yaw"][~has]).all()
    got = np.stack([fr["x"], fr["y"], fr["yaw"]], 1)[has]
    np.testing.assert_allclose(got[:, :2], want[has, :2], rtol=0, atol=1e-9)
    assert np.abs(wrap(got[:, 2] - want[has, 2])).max() < 1e-9
    assert np.abs(fr["z"][has]).max() < 1e-9
    # and the path itself (samples every 50 ms, each within one constant command)
    T = truth.T_map_ego[has]
    assert np.hypot(got[:, 0] - T[:, 0, 3], got[:, 1] - T[:, 1, 3]).max() < 1e-4
    assert np.degrees(np.abs(wrap(got[:, 2] - np.arctan2(T[:, 1, 0], T[:, 0, 0])))).max() < 0.01
    doc = sequence_doc(seq)
    assert doc["counts"]["frames_without_pose"] == idx.size
    assert any(f"{idx.size} of {has.size} frames have no pose" in w for w in doc["warnings"])
    if loc_type == "tf_odom":  # samples the chain could not place were counted, not filled
        unmatched = truth.loc_t_ns.size - samples.size
        assert unmatched > 0 and doc["counts"]["poses_rejected"] == {"chain_unmatched": unmatched}


def design_pairs(fr: dict[str, np.ndarray]) -> dict[tuple[int, int], tuple[str, np.ndarray]]:
    """DESIGN's pairs: frames ``% stride == 0`` with a pose; every other one within 60 s and
    4 m; high for 15 <= |yaw| <= 45 degrees, standard below, none above: (i, j) -> (kind,
    (tx, ty, dyaw))."""
    T = frame_T(fr)
    sel = np.flatnonzero((fr["frame"] % STRIDE == 0) & fr["has_pose"])
    out = {}
    for i in sel:
        for j in sel:
            if i == j or abs(int(fr["t_ns"][j]) - int(fr["t_ns"][i])) > 60e9:
                continue
            if np.linalg.norm(T[i][:3, 3] - T[j][:3, 3]) > 4.0:
                continue
            rel = np.linalg.inv(T[j]) @ T[i]
            yaw = np.arctan2(rel[1, 0], rel[0, 0])
            deg = abs(np.degrees(yaw))
            if deg <= 45:
                out[(int(i), int(j))] = (
                    "high" if deg >= 15 else "standard",
                    np.array([rel[0, 3], rel[1, 3], yaw]),
                )
    return out


def test_pairs_and_datasets_never_use_a_frame_without_pose(gap_seq) -> None:
    """pairs.parquet is DESIGN's set (pairs over the gap between two posed frames included, none
    with a frame in it); PairDataset's anchors, partner lists and draws come from it;
    FrameDataset's consecutive pairs have a pose at both ends, its frames say which have none."""
    from zjhvo import FrameDataset, PairDataset
    from zjhvo.flow.grid import BevGrid

    truth, seq, _ = gap_seq
    fr = frames_table(seq)
    has = fr["has_pose"]
    gap = np.flatnonzero(~has)
    want = design_pairs(fr)
    t = pq.read_table(seq / "pairs.parquet")
    got = {
        (int(i), int(j)): (str(k), np.array([a, b, c]))
        for i, j, k, a, b, c in zip(
            *(t.column(n).to_pylist() for n in ("i", "j", "kind", "tx", "ty", "dyaw")),
            strict=True,
        )
    }
    assert set(got) == set(want)
    across = [(i, j) for i, j in want if i < gap[0] and j > gap[-1]]
    assert len(across) > 10 and {k for k, _ in want.values()} == {"high", "standard"}
    for p, (kind, rel) in want.items():
        assert got[p][0] == kind
        np.testing.assert_allclose(got[p][1], rel, atol=1e-9)
    assert not ({i for i, _ in got} | {j for _, j in got}) & set(gap.tolist())

    ds = PairDataset(
        seq.parent,
        split=None,
        sequences=[seq.name],
        size=(20, 32),
        stride=STRIDE,
        grid=BevGrid(16, 0.5),
    )
    partners = {
        (i, kind): sorted(j for (a, j), (k, _) in want.items() if a == i and k == kind)
        for i in {i for i, _ in want}
        for kind in ("high", "standard")
    }
    assert sorted(ds._anchors[:, 1].tolist()) == sorted({i for i, _ in want})
    for (i, kind), js in partners.items():
        assert sorted(ds._index[seq.name].partners(i, kind).tolist()) == js
    for epoch in range(3):
        for idx in range(len(ds)):
            _, i, j, kind = ds.partner(idx, epoch)
            assert has[i] and has[j] and want[(i, j)][0] == kind
    item = ds[len(ds) // 2]
    i, j = int(item["i"]), int(item["j"])
    np.testing.assert_allclose(item["pose3"].numpy(), want[(i, j)][1], atol=1e-5)

    T = frame_T(fr)
    # stride 1 from frame 0, and a stride that steps from the last frame before the gap to the
    # first after it
    for stride, start in ((1, 0), (gap.size + 1, int(gap[0]) - 1)):
        fd = FrameDataset(
            seq.parent, sequences=[seq.name], cameras=("cam_front_left",), mode="consecutive",
            stride=stride, start=start, size=(20, 32),
        )  # fmt: skip
        f = np.arange(start, has.size - stride, stride)
        f = f[has[f] & has[f + stride]]
        np.testing.assert_array_equal(fd._items[:, 1], f)
        spans = [k for k, a in enumerate(fd._items[:, 1]) if a < gap[0] and a + stride > gap[-1]]
        assert len(spans) == (stride > 1)
        for k in spans:
            it = fd[k]
            a, b = int(it["i"]), int(it["j"])
            assert (a, b) == (gap[0] - 1, gap[-1] + 1)
            rel = np.linalg.inv(T[b]) @ T[a]
            np.testing.assert_allclose(it["T_rel"].numpy(), rel, atol=1e-5)
    frames = FrameDataset(seq.parent, sequences=[seq.name], cameras=("cam_front_left",))
    assert len(frames) == has.size
    it = frames[int(gap[0])]
    assert it["has_pose"] is False and np.isnan(it["T_map_ego"].numpy()).all()
    assert frames[int(gap[0]) - 1]["has_pose"] is True


# ---------------------------------------------- 4. stray sub-folders in a schema-1 sequence
V1 = Path(__file__).parent / "data" / "v1_root"
LAYOUT = {
    "calibration.yaml",
    "checksums.sha256",
    "frames.parquet",
    "images.h5",
    "pairs.parquet",
    "pairs_stats.png",
    "poses.parquet",
    "sequence.json",
}


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture
def v1_with_strays(tmp_path: Path) -> tuple[Path, Path]:
    """Two copies of the schema-1 root of tests/data: ``clean`` as the first release wrote it,
    ``dirty`` with what users leave in a sequence folder: ``rec_a/previews/`` (a PNG and a
    nested folder) and ``rec_a/.ipynb_checkpoints/``."""
    clean, dirty = tmp_path / "clean", tmp_path / "dirty"
    shutil.copytree(V1, clean)
    shutil.copytree(V1, dirty)
    seq = dirty / "rec_a"
    (seq / "previews" / "by_frame").mkdir(parents=True)
    ok, png = cv2.imencode(".png", np.arange(48, dtype=np.uint8).reshape(6, 8))
    assert ok
    (seq / "previews" / "0000.png").write_bytes(png.tobytes())
    (seq / "previews" / "by_frame" / "notes.txt").write_text("frame 3 looks blurred\n")
    (seq / ".ipynb_checkpoints").mkdir()
    (seq / ".ipynb_checkpoints" / "look-checkpoint.ipynb").write_text('{"cells": []}\n')
    return clean, dirty


def test_stray_sub_folders_in_a_schema_1_sequence(v1_with_strays) -> None:
    """They do not break validate (schema 1) or migrate, are not taken for layout files (no
    checksum entries, no findings), the migrated layout files are those of the clean copy's
    migration, and ``previews/`` comes through whole."""
    from zjhvo import Root
    from zjhvo.migration import migrate

    clean, dirty = v1_with_strays
    previews = _tree(dirty / "rec_a" / "previews")
    assert validate(dirty) == validate(clean) == []
    plan = [(m.sequence, m.status, m.images, m.pairs) for m in migrate(dirty, dry_run=True)]
    assert plan == [(m.sequence, m.status, m.images, m.pairs) for m in migrate(clean, dry_run=True)]
    done = [(m.sequence, m.status, m.images, m.pairs) for m in migrate(dirty)]
    assert done == [(m.sequence, m.status, m.images, m.pairs) for m in migrate(clean)]
    assert [s for s, st, _, _ in done if st == "migrated"] == ["rec_a", "rec_b"]
    assert validate(dirty, decode=True) == []
    for name in ("rec_a", "rec_b"):
        a, b = clean / name, dirty / name
        visible = {p.name for p in b.iterdir() if not p.name.startswith(".")}
        assert visible == LAYOUT | ({"previews"} if name == "rec_a" else set())
        sums = dict(
            reversed(line.split("  ", 1))
            for line in (b / "checksums.sha256").read_text().split("\n")
            if line
        )
        assert set(sums) == LAYOUT - {"checksums.sha256"}  # the strays are no layout files
        for f in ("frames.parquet", "poses.parquet", "calibration.yaml", "pairs_stats.png"):
            assert (a / f).read_bytes() == (b / f).read_bytes(), f
        assert json.loads((a / "sequence.json").read_text()) == json.loads(
            (b / "sequence.json").read_text()
        )
        for cam in json.loads((b / "sequence.json").read_text())["cameras"]:
            assert stored_images(a, cam) == stored_images(b, cam)
        assert pq.read_table(a / "pairs.parquet").equals(pq.read_table(b / "pairs.parquet"))
        seq = Root(dirty)[name]
        assert len(seq) == Root(clean)[name].info.counts.frames
    assert _tree(dirty / "rec_a" / "previews") == previews


def test_migrate_keeps_a_hidden_folder_of_the_user(v1_with_strays) -> None:
    """A user's hidden folder (``.ipynb_checkpoints``) moves with the sequence; only zjhvo's own
    temporaries (``.NAME.<random>.tmp`` of a killed writer) stay behind."""
    from zjhvo.migration import migrate

    _, dirty = v1_with_strays
    before = _tree(dirty / "rec_a" / ".ipynb_checkpoints")
    (dirty / "rec_a" / ".frames.parquet.0badf00d.tmp").write_bytes(b"half a table")
    migrate(dirty)
    assert _tree(dirty / "rec_a" / ".ipynb_checkpoints") == before
    assert not (dirty / "rec_a" / ".frames.parquet.0badf00d.tmp").exists()


# ------------------------------------------- 5. one camera recorded raw and compressed at once
@pytest.fixture(scope="module")
def both_streams(tmp_path_factory):
    """An MCAP recording of one camera published twice, as ROS drivers with image_transport do:
    ``/cam/image_raw`` (sensor_msgs/Image rgb8, written first) and
    ``/cam/image_raw/compressed`` (JPEG), one ``/cam/camera_info``; 20 frames at 10 Hz.
    ``truth.raw["cam_raw"]`` holds the raw pixels, ``truth.jpegs["cam"]`` the JPEG bytes."""
    from zjhvo.synth.other_rig import OtherCamera, OtherRig, synthesize_other_rig

    rig = OtherRig(
        cameras=(
            OtherCamera("cam_raw", "/cam/image_raw", "/cam/camera_info", "rgb8", 64, 40),
            OtherCamera("cam", "/cam/image_raw/compressed", "/cam/camera_info", None, 64, 40),
        ),
        localisation="PoseStamped",
        loc_topic="/localization",
        duration_s=2.0,
        source_rig=("cam_front_left",),  # one camera: both streams see the same view
    )
    d = tmp_path_factory.mktemp("both")
    return synthesize_other_rig(d / "both.mcap", "mcap-ros2", rig), d


def test_raw_and_compressed_of_one_camera_inspect_proposes_the_compressed(
    both_streams, tmp_path: Path
) -> None:
    from zjhvo.inspection import inspect, write_profile

    truth, _ = both_streams
    (r,) = inspect([truth.path])
    assert [(c.name, c.image_topic) for c in r.profile.cameras] == [
        ("cam", "/cam/image_raw/compressed")
    ]
    assert any("compressed topics are used" in n for n in r.notes)
    (again,) = inspect([truth.path])
    assert again.profile.to_dict() == r.profile.to_dict()
    prof = write_profile(r, tmp_path / "p.yaml")
    seq = converted(truth.path, tmp_path / "out", profile=str(prof))
    n = truth.n_camera_frames
    assert n == 20 and len(truth.jpegs["cam"]) == n
    fr = frames_table(seq)
    np.testing.assert_array_equal(fr["t_ns"], truth.frame_t_ns)
    assert stored_images(seq, "cam") == truth.jpegs["cam"]  # the recorded JPEGs, once each
    doc = sequence_doc(seq)
    assert doc["topics"]["cameras"] == {"cam": "/cam/image_raw/compressed"}
    assert doc["counts"]["camera_messages"] == n and "raw_images_encoded" not in doc["counts"]
    assert doc["counts"]["message_events"] == {} and doc["counts"]["dropped_frames"] == {}


def test_raw_and_compressed_of_one_camera_the_profile_names_the_stream(
    both_streams, tmp_path: Path
) -> None:
    """A profile naming the raw topic gets the raw pixels (PNG: lossless), never the JPEGs."""
    import h5py

    truth, _ = both_streams
    prof = {
        "name": "raw-cam",
        "kind": "bag",
        "cameras": {
            "cam": {
                "image_topic": "/cam/image_raw",
                "info_topic": "/cam/camera_info",
                "codec": "png",
            }
        },
        "localisation": {"topic": "/localization"},
    }
    seq = converted(truth.path, tmp_path / "out", profile=profile_file(tmp_path, prof))
    n = truth.n_camera_frames
    imgs = stored_images(seq, "cam")
    assert len(imgs) == n
    for k, data in enumerate(imgs):
        got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(got, truth.raw["cam_raw"][k])
        jpeg = cv2.imdecode(np.frombuffer(truth.jpegs["cam"][k], np.uint8), cv2.IMREAD_COLOR)
        assert not np.array_equal(got, jpeg)  # the two streams differ: the test can tell them
    with h5py.File(seq / "images.h5", "r") as h:
        assert (h["cam"].attrs["codec"], h["cam"].attrs["encoded_by"]) == ("png", "zjhvo")
    counts = sequence_doc(seq)["counts"]
    assert counts["camera_messages"] == counts["raw_images_encoded"] == n
    assert counts["message_events"] == {}
