"""KITTI odometry, NCLT and Oxford Radar RobotCar in the layout: small trees in each published
format (``published_formats``, written from the datasets' documentation with known truth) are
converted and checked against that truth: ego-frame relative motions (1 mm, 0.01 degree),
REP-103 axes, intrinsics as published, stamps as recorded, stored images equal (or >= 40 dB
PSNR) to the source images; then pairs and a PairDataset item on each."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from published_formats import (
    EXT_INS,
    FLIP,
    Truth,
    hom,
    inv,
    rx,
    ry,
    rz,
    write_kitti,
    write_nclt,
    write_oxford,
)

from zjhvo import PairDataset, Root
from zjhvo.calibration import RigCalibration
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import CalibrationError, SourceError
from zjhvo.flow.grid import BevGrid
from zjhvo.pairs import PairOptions, build_pairs
from zjhvo.validation import validate


def _convert(src: Path, out: Path, **kw) -> list:
    res = convert([src], out, ConvertOptions(progress=False, **kw))
    assert all(r.status == "converted" for r in res), [r.error for r in res]
    assert [str(f) for f in validate(out, decode=True)] == []
    return res


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    m = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if m == 0 else 10 * np.log10(255.0**2 / m)


def _check_motion(seq, truth: Truth) -> None:
    """Every consecutive relative motion in the ego frame equals the truth's."""
    T = seq.T_map_ego
    assert seq.has_pose.all()
    for i in range(len(T) - 1):
        got = inv(T[i + 1]) @ T[i]
        want = inv(truth.T_map_ego[i + 1]) @ truth.T_map_ego[i]
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 1e-3
        c = np.clip((np.trace(got[:3, :3].T @ want[:3, :3]) - 1) / 2, -1, 1)
        assert np.degrees(np.arccos(c)) < 0.01
    # REP-103: the drive goes forward along ego x and the map's z is up
    steps = np.array([(inv(T[i]) @ T[i + 1])[:3, 3] for i in range(len(T) - 1)])
    assert (steps[:, 0] > 0.1).all() and (np.abs(steps[:, 1]) < 0.2 * steps[:, 0]).all()
    assert (T[:, 2, 2] > 0.99).all()


def _check_ground_truth_mapping(seq, gt_motions: list[np.ndarray]) -> None:
    """The dataset's own relative motions, mapped through ``source.frames.T_ego_gt`` of
    sequence.json, are the stored ones."""
    E = np.array(seq.info.source["frames"]["T_ego_gt"])
    T = seq.T_map_ego
    for i, rel in enumerate(gt_motions):
        got = inv(T[i + 1]) @ T[i]
        np.testing.assert_allclose(got, E @ rel @ inv(E), atol=1e-5)


def _check_calibration(seq_dir: Path, truth: Truth) -> RigCalibration:
    rig = RigCalibration.load(seq_dir / "calibration.yaml")
    for cam, ct in truth.cameras.items():
        c = rig[cam]
        assert (c.width, c.height) == (ct.width, ct.height)
        np.testing.assert_allclose(c.K, ct.K, atol=1e-9)
        np.testing.assert_allclose(c.T_ego_cam, ct.T_ego_cam, atol=1e-6)
    return rig


def _pairs_and_item(root: Path, name: str, cam: str) -> None:
    build_pairs(root, options=PairOptions(stride=1), progress=False, plots=False)
    ds = PairDataset(
        root,
        split=None,
        sequences=[name],
        cameras=(cam,),
        size=(32, 48),
        stride=1,
        grid=BevGrid(32, 0.5),
    )
    assert len(ds) > 0
    item = ds[0]
    assert item["images"].shape == (2, 1, 3, 32, 48)
    assert np.isfinite(np.asarray(item["T_rel"])).all()
    assert item["flow"].shape[0] == 2


# ------------------------------------------------------------------------------------- KITTI
def test_kitti_sequence_with_and_without_ground_truth(tmp_path: Path) -> None:
    truth = write_kitti(tmp_path / "src", "00")
    write_kitti(tmp_path / "src", "11", with_poses=False)
    prof = tmp_path / "kitti2.yaml"
    prof.write_text(
        yaml.safe_dump(
            {
                "name": "kitti-two",
                "kind": "kitti",
                "cameras": {"image_2": {"codec": "png"}, "image_0": {"codec": "png"}},
            }
        )
    )
    out = tmp_path / "out"
    res = _convert(tmp_path / "src", out, profile=str(prof))
    assert [r.name for r in res] == ["kitti_00", "kitti_11"]
    root = Root(out)
    seq = root["kitti_00"]
    _check_motion(seq, truth)
    from zjhvo.sources.kitti import read_matrices  # the file as published, cam0 in cam0(0)

    P = read_matrices(truth.root / "poses" / "00.txt")
    _check_ground_truth_mapping(seq, [inv(P[i + 1]) @ P[i] for i in range(len(P) - 1)])
    _check_calibration(seq.dir, truth)
    # stamps as recorded in times.txt; images: the PNG files themselves
    np.testing.assert_array_equal(seq.t_ns, truth.t_ns)
    for cam, ct in truth.cameras.items():
        assert seq.codec(cam) == "png"
        assert seq.image_attrs(cam)["encoded_by"] == "source"
        for k in (0, len(ct.source_bytes) - 1):
            assert bytes(seq.encoded(cam, k)) == ct.source_bytes[k]
    assert (seq.image("image_0", 3)[..., 0] == truth.cameras["image_0"].images[3]).all()
    test_seq = root["kitti_11"]
    assert not test_seq.has_pose.any() and test_seq.info.counts.frames == 30
    assert any("11" in w and "has_pose = false" in w for w in test_seq.info.warnings)


def test_kitti_jpeg_on_request_and_pairs(tmp_path: Path) -> None:
    truth = write_kitti(tmp_path / "src", "04")
    out = tmp_path / "out"
    _convert(tmp_path / "src", out, overrides=(("image_2.codec", "jpeg"),))
    seq = Root(out)["kitti_04"]
    attrs = seq.image_attrs("image_2")
    assert (seq.codec("image_2"), attrs["encoded_by"], int(attrs["quality"])) == (
        "jpeg",
        "zjhvo",
        95,
    )
    ct = truth.cameras["image_2"]
    assert min(_psnr(seq.image("image_2", k)[..., ::-1], ct.images[k]) for k in range(5)) > 40
    _pairs_and_item(out, "kitti_04", "image_2")


def test_kitti_frames_that_do_not_match_times_txt_are_an_error(tmp_path: Path) -> None:
    truth = write_kitti(tmp_path / "src", "02", n=12)
    (truth.root / "sequences" / "02" / "image_2" / "000005.png").unlink()
    res = convert([tmp_path / "src"], tmp_path / "out", ConvertOptions(progress=False))
    assert res[0].status == "failed"
    assert isinstance(res[0].exception, SourceError)
    assert "image_2" in res[0].error and "times.txt" in res[0].error


# -------------------------------------------------------------------------------------- NCLT
@pytest.mark.parametrize(
    ("raw", "missing_last"),
    [(False, 0), (True, 0), (False, 4)],
    ids=["lb3_u_s_384", "lb3_raw", "camera-stops-early"],
)
def test_nclt_session(tmp_path: Path, raw: bool, missing_last: int) -> None:
    """``camera-stops-early``: the ground truth goes on 4 frames after the last image."""
    truth = write_nclt(tmp_path / "src", raw=raw, missing_last=missing_last)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out, profile="nclt-lb3" if raw else "nclt")
    seq = Root(out)[truth.name]
    _check_motion(seq, truth)
    _check_calibration(seq.dir, truth)
    np.testing.assert_allclose(seq.info.source["frames"]["T_ego_gt"], FLIP)
    np.testing.assert_array_equal(seq.t_ns, truth.t_ns)
    # the rows without a solution (the first, NaN throughout, and those with a utime) skipped
    # and counted, the others all read
    assert truth.no_solution_rows > 2
    assert seq.info.counts.other["poses_rejected"] == {"nan": truth.no_solution_rows}
    ct = truth.cameras["Cam5"]
    h, w = ct.height, ct.width
    assert seq.image("Cam5", 0).shape == (h, w, 3)  # upright: taller than wide
    for k in (0, 7):
        got = seq.image("Cam5", k)[..., ::-1]
        if raw:  # undistorted: compare where the recorded image covers the view
            assert _psnr(got[4:-4, 4:-4], ct.images[k][4:-4, 4:-4]) > 40
        else:  # the source JPEG, turned upright
            src = cv2.imdecode(np.frombuffer(ct.source_bytes[k], np.uint8), cv2.IMREAD_COLOR)
            assert _psnr(got, cv2.rotate(src, cv2.ROTATE_90_CLOCKWISE)) > 40
    assert seq.image_attrs("Cam5")["encoded_by"] == "zjhvo"
    _pairs_and_item(out, truth.name, "Cam5")


def test_nclt_cropped_images_need_their_calibration(tmp_path: Path) -> None:
    truth = write_nclt(tmp_path / "src", n=6)
    folder = truth.root / truth.sequence / "lb3_u_s_384" / "Cam5"
    for p in folder.iterdir():
        img = cv2.imread(str(p))
        cv2.imwrite(str(p), img[:, 10:])
    res = convert([tmp_path / "src"], tmp_path / "out", ConvertOptions(progress=False))
    assert isinstance(res[0].exception, CalibrationError)
    assert "--calibration" in res[0].error


# ------------------------------------------------------------------------------------ Oxford
def _oxford_profile(tmp_path: Path, cam: str, folder: str) -> str:
    """A profile file for one Oxford camera ``cam`` read from ``folder``."""
    prof = tmp_path / f"{cam}.yaml"
    prof.write_text(
        yaml.safe_dump(
            {
                "name": f"oxford-{cam}",
                "kind": "oxford",
                "cameras": {cam: {"image_dir": folder, "codec": "png"}},
                "localisation": {"max_gap_s": 0.1},
            }
        )
    )
    return str(prof)


@pytest.mark.parametrize(
    ("rect", "stereo"),
    [(False, False), (True, False), (False, True)],
    ids=["bayer", "rect", "stereo"],
)
def test_oxford_run(tmp_path: Path, rect: bool, stereo: bool) -> None:
    truth = write_oxford(tmp_path / "src", rect=rect, stereo=stereo)
    cam = "stereo_centre" if stereo else "mono_rear"
    kw = {}
    if rect or stereo:
        folder = ("stereo/centre" if stereo else "mono_rear") + ("_rect" if rect else "")
        kw["profile"] = _oxford_profile(tmp_path, cam, folder)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out, **kw)
    seq = Root(out)[truth.name]
    _check_motion(seq, truth)
    _check_calibration(seq.dir, truth)
    e = EXT_INS
    T_v_ins = hom(rz(e[5]) @ ry(e[4]) @ rx(e[3]), e[:3])
    np.testing.assert_allclose(seq.info.source["frames"]["T_ego_gt"], FLIP @ T_v_ins)
    # frames at the image stamps (between INS samples: interpolated with the true fraction)
    np.testing.assert_array_equal(seq.t_ns, truth.t_ns)
    assert (seq.t_ns % 20_000_000 != 0).all()
    # rows not INS_SOLUTION_GOOD read like the others (the motion above holds through them),
    # counted by status, and said
    assert len(truth.statuses) == 3
    assert seq.info.counts.other["ins_status"] == dict(sorted(truth.statuses.items()))
    other = sum(n for s, n in truth.statuses.items() if s != "INS_SOLUTION_GOOD")
    assert any(f"{other} of " in w and "INS_BAD_GPS_AGREEMENT" in w for w in seq.info.warnings)
    ct = truth.cameras[cam]
    for k in (0, 9):
        got = seq.image(cam, k)[..., ::-1]
        if rect:
            assert bytes(seq.encoded(cam, k)) == ct.source_bytes[k]
        else:  # demosaiced (a wrong Bayer pattern swaps red and blue: ~20 dB) and undistorted
            assert _psnr(got[3:-3, 3:-3], ct.images[k][3:-3, 3:-3]) > 40
    _pairs_and_item(out, truth.name, cam)


def test_oxford_without_the_sdk_models_says_where_to_put_them(tmp_path: Path) -> None:
    truth = write_oxford(tmp_path / "src", n=6)
    (truth.root / "models" / "mono_rear_distortion_lut.bin").unlink()
    res = convert([tmp_path / "src"], tmp_path / "out", ConvertOptions(progress=False))
    assert isinstance(res[0].exception, CalibrationError)
    assert "mono_rear_distortion_lut.bin" in res[0].error and "models/" in res[0].error


def test_oxford_images_missing_from_the_timestamps_list_are_counted(tmp_path: Path) -> None:
    truth = write_oxford(tmp_path / "src", n=10)
    folder = truth.root / truth.sequence / "mono_rear"
    sorted(folder.iterdir())[4].unlink()
    out = tmp_path / "out"
    _convert(tmp_path / "src", out)
    seq = Root(out)[truth.name]
    assert seq.info.counts.frames == 9
    assert any("not in the camera folders" in w for w in seq.info.warnings)


def test_converting_twice_skips_and_a_changed_pose_file_is_noticed(tmp_path: Path) -> None:
    truth = write_kitti(tmp_path / "src", "00", n=10)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out)
    again = convert([tmp_path / "src"], out, ConvertOptions(progress=False))
    assert again[0].status == "skipped"
    pose = truth.root / "poses" / "00.txt"  # outside the sequence folder, still fingerprinted
    pose.write_text(pose.read_text().replace("e+00", "e+00 ", 1))
    changed = convert([tmp_path / "src"], out, ConvertOptions(progress=False))
    assert changed[0].status == "failed" and "--overwrite" in changed[0].error


def test_inspect_names_the_dataset_and_the_profile_to_convert_with(tmp_path: Path) -> None:
    from zjhvo.inspection import inspect

    write_kitti(tmp_path / "k", "00", n=5)
    write_kitti(tmp_path / "k", "13", n=5, with_poses=False)
    found = inspect([tmp_path / "k"])
    assert [(i.kind, i.profile.name, Path(i.path).name) for i in found] == [
        ("kitti", "kitti", "00"),
        ("kitti", "kitti", "13"),
    ]
    assert found[0].topics[0].count == 5 and found[0].topics[0].sample["width"] == 96
    assert any("none (frames get has_pose = false)" in n for n in found[1].notes)
    nclt = write_nclt(tmp_path / "n", raw=True, n=4)
    (ins,) = inspect([tmp_path / "n"])
    assert ins.profile.name == "nclt-lb3" and "--profile nclt-lb3" in ins.notes[0]
    ox = write_oxford(tmp_path / "o", n=4)
    (ox.root / "extrinsics" / "mono_rear.txt").unlink()
    (ins,) = inspect([tmp_path / "o"])
    assert any("conversion would fail" in n and "mono_rear.txt" in n for n in ins.notes)
    assert nclt.name == "nclt_2012-02-02"


@pytest.mark.parametrize("dataset", ["kitti", "nclt", "oxford"])
def test_cameras_look_where_the_vehicles_cameras_look(tmp_path: Path, dataset: str) -> None:
    """With the datasets' own published extrinsics, the stored cameras point as mounted: KITTI's
    image_2 and NCLT's Cam5 forward, Oxford's mono_rear backward, image down = ego down (the
    stored images upright), image right = ego right (-y) for the forward ones."""
    write = {"kitti": write_kitti, "nclt": write_nclt, "oxford": write_oxford}[dataset]
    truth = write(tmp_path / "src", n=6)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out)
    cam = {"kitti": "image_2", "nclt": "Cam5", "oxford": "mono_rear"}[dataset]
    R = RigCalibration.load(out / truth.name / "calibration.yaml")[cam].T_ego_cam[:3, :3]
    forward = -1.0 if dataset == "oxford" else 1.0
    # within 20 degrees (Oxford's rear camera looks 14 degrees down)
    assert np.allclose(R[:, 2], [forward, 0, 0], atol=0.35)  # optical axis
    assert np.allclose(R[:, 1], [0, 0, -1], atol=0.35)  # image down
    assert np.allclose(R[:, 0], [0, -forward, 0], atol=0.35)  # image right


# The SDK's mono cameras as mounted (the car's sensor drawing; the published extrinsics files
# read as vehicle -> camera and inverted by hand): where each sits in the ego frame (REP-103:
# x forward, y left, z up; metres from the vehicle origin, the stereo camera on the roof), which
# ego axis its optical axis and its image's right point along. Read as poses instead, mono_left
# sits 1.64 m to the right looking right, mono_right the mirror image, mono_rear 0.21 m lower
# and turned 1.7 degrees.
MONO_MOUNTS = {
    "mono_left": ((-1.538, 0.600, -0.207), (0, 1, 0), (1, 0, 0)),
    "mono_right": ((-1.560, -0.723, -0.205), (0, -1, 0), (-1, 0, 0)),
    "mono_rear": ((-2.086, -0.060, -0.154), (-1, 0, 0), (0, 1, 0)),
}


@pytest.fixture(scope="module", params=sorted(MONO_MOUNTS))
def oxford_mono(request, tmp_path_factory) -> tuple[Truth, Path, str]:
    """One small run of each mono camera, converted: (truth, root, camera)."""
    cam = request.param
    tmp = tmp_path_factory.mktemp(cam)
    truth = write_oxford(tmp / "src", n=4, camera=cam)
    _convert(tmp / "src", tmp / "out", profile=_oxford_profile(tmp, cam, cam))
    return truth, tmp / "out", cam


def test_oxford_mono_cameras_sit_and_look_where_the_car_carries_them(oxford_mono) -> None:
    """Each mono camera on its side of the car (ego y > 0 is left), behind the front, at the
    SDK's numbers to 3 cm, looking out of its side (left: +y, right: -y, rear: -x), image down =
    ego down and image right along the car (forward for the left camera, backward for the right
    one)."""
    truth, out, cam = oxford_mono
    c = Root(out)[truth.name].calibration[cam]
    where, axis, right = MONO_MOUNTS[cam]
    t, R = c.T_ego_cam[:3, 3], c.T_ego_cam[:3, :3]
    np.testing.assert_allclose(t, where, atol=0.03)
    assert t[0] < -1.0  # behind the front
    side = {"mono_left": t[1] > 0.3, "mono_right": t[1] < -0.3, "mono_rear": abs(t[1]) < 0.2}
    assert side[cam], t
    # within 30 degrees: the side cameras look 19 degrees forward and are rolled 16
    cos30 = np.cos(np.radians(30))
    assert R[:, 2] @ axis > cos30, R[:, 2]  # optical axis
    assert R[:, 1] @ (0, 0, -1) > cos30, R[:, 1]  # image down
    assert R[:, 0] @ right > cos30, R[:, 0]  # image right


def _sdk_pixels(sdk: Path, cam: str, p_vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The SDK's own chain (``project_laser_into_camera.py``, ``CameraModel.project``) from the
    files as written: ``G_camera_vehicle = build_se3_transform(extrinsics/<cam>.txt)``, then
    ``inv(G_camera_image)``, then ``K``. ``(uv (N, 2), depth (N,))``."""
    ext = np.loadtxt(sdk / "extrinsics" / f"{cam}.txt")
    model = np.loadtxt(sdk / "models" / f"{cam}.txt", max_rows=1)
    G_camera_image = np.loadtxt(sdk / "models" / f"{cam}.txt", skiprows=1)
    G_camera_vehicle = hom(rz(ext[5]) @ ry(ext[4]) @ rx(ext[3]), ext[:3])
    p_h = np.c_[p_vehicle, np.ones(len(p_vehicle))].T
    xyzw = np.linalg.solve(G_camera_image, G_camera_vehicle @ p_h)
    fx, fy, cx, cy = model
    uv = np.stack([fx * xyzw[0] / xyzw[2] + cx, fy * xyzw[1] / xyzw[2] + cy], 1)
    return uv, xyzw[2]


def test_oxford_stored_calibration_projects_as_the_sdk_does(oxford_mono) -> None:
    """Points all around the car (vehicle frame), projected by the SDK's chain and by the stored
    calibration.yaml (``K @ inv(T_ego_cam) @ p_ego``, ``p_ego = F @ p_vehicle``): the same points
    in front, on the same pixels."""
    truth, out, cam = oxford_mono
    c = RigCalibration.load(out / truth.name / "calibration.yaml")[cam]
    a = np.radians(np.arange(0, 360, 10.0))
    p_vehicle = np.concatenate(
        [np.c_[8 * np.cos(a), 8 * np.sin(a), np.full_like(a, z)] for z in (-1, 0.5, 2)]
    )
    uv_sdk, depth_sdk = _sdk_pixels(truth.root, cam, p_vehicle)
    p_cam = (inv(c.T_ego_cam) @ FLIP @ np.c_[p_vehicle, np.ones(len(p_vehicle))].T)[:3]
    uv = (c.K @ p_cam)[:2] / p_cam[2]
    seen = (depth_sdk > 0) & ((uv_sdk >= 0) & (uv_sdk < (c.width, c.height))).all(1)
    assert seen.sum() >= 4, seen.sum()  # in the image
    np.testing.assert_array_equal(p_cam[2] > 0, depth_sdk > 0)
    np.testing.assert_allclose(uv.T[seen], uv_sdk[seen], atol=1e-6)


def _as_converted_before_the_camera_fix(seq_dir: Path) -> None:
    """Make a sequence look as zjhvo wrote Oxford runs before the cameras' extrinsics were read as
    vehicle -> camera: no ``source.frames.camera_extrinsics`` and the old text (written as
    conversion writes sequence.json, with its checksum)."""
    from zjhvo.layout import SEQUENCE_JSON, SequenceInfo, update_checksums

    doc = SequenceInfo.load(seq_dir / SEQUENCE_JSON).to_dict()
    frames = doc["source"]["frames"]
    del frames["camera_extrinsics"]
    frames["extrinsics"] = "the sensor's pose in the vehicle frame (p_vehicle = T p_sensor)"
    SequenceInfo.from_dict(doc).save(seq_dir / SEQUENCE_JSON)
    update_checksums(seq_dir, [SEQUENCE_JSON])


def test_oxford_roots_converted_with_the_cameras_read_as_poses_are_refused(
    tmp_path: Path,
) -> None:
    """Their camera extrinsics are refused (calibration, PairDataset, validate) with the command
    that re-converts; frames, poses, images, pairs and eval's reading of the poses still work;
    re-converting with --overwrite makes the sequence whole."""
    from click.testing import CliRunner

    from zjhvo.cli import main
    from zjhvo.errors import LayoutError, OutdatedSequenceError
    from zjhvo.evaluation import read_trajectory

    truth = write_oxford(tmp_path / "src", n=8)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out)
    _as_converted_before_the_camera_fix(out / truth.name)
    seq = Root(out)[truth.name]
    with pytest.raises(OutdatedSequenceError) as err:
        _ = seq.calibration
    assert isinstance(err.value, LayoutError)
    msg = str(err.value)
    assert truth.name in msg and "vehicle to camera" in msg
    run = truth.root / truth.sequence
    assert f"zjhvo convert {run} -o {out} --overwrite" in msg
    # what does not depend on the camera extrinsics
    _check_motion(seq, truth)
    assert seq.image("mono_rear", 2).shape == (32, 48, 3)
    build_pairs(out, options=PairOptions(stride=1), progress=False, plots=False)
    assert len(read_trajectory(f"{out}::{truth.name}").t_ns) == 8
    with pytest.raises(OutdatedSequenceError):
        ds = PairDataset(out, split=None, sequences=[truth.name], size=(32, 48), stride=1)
        ds[0]
    findings = validate(out)
    assert [(f.sequence, f.file) for f in findings] == [(truth.name, "calibration.yaml")]
    assert "--overwrite" in findings[0].problem
    res = CliRunner().invoke(main, ["validate", str(out)])
    assert res.exit_code == 1 and "re-convert it" in res.output, res.output
    # converted again: whole
    _convert(tmp_path / "src", out, overwrite=True)
    np.testing.assert_allclose(
        Root(out)[truth.name].calibration["mono_rear"].T_ego_cam,
        truth.cameras["mono_rear"].T_ego_cam,
        atol=1e-6,
    )


def test_oxford_roots_with_their_own_calibration_file_are_kept(tmp_path: Path) -> None:
    """An old root whose calibration came from the user's file (``--calibration``), not from the
    SDK's extrinsics, is not refused: its extrinsics were never read from the SDK."""
    from zjhvo.layout import CALIBRATION, update_checksums

    truth = write_oxford(tmp_path / "src", n=4)
    out = tmp_path / "out"
    _convert(tmp_path / "src", out)
    seq_dir = out / truth.name
    rig = RigCalibration.load(seq_dir / CALIBRATION)
    RigCalibration(rig.cameras, source=str(tmp_path / "mine.yaml")).save(seq_dir / CALIBRATION)
    update_checksums(seq_dir, [CALIBRATION])
    _as_converted_before_the_camera_fix(seq_dir)
    assert Root(out)[truth.name].calibration.names == ("mono_rear",)
    assert validate(out) == []


def test_pose_stream_extend_is_add_for_many() -> None:
    from zjhvo.poses import PoseStream

    rng = np.random.default_rng(0)
    n = 200
    t = rng.integers(0, 10**9, n)
    xyz = rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    xyz[3, 1] = np.nan
    q[7] = 0.0
    q[9] *= 1.1
    one, many = PoseStream("a"), PoseStream("b")
    for k in range(n):
        one.add(int(t[k]), tuple(xyz[k]), tuple(q[k]))
    many.extend(t[:50], xyz[:50], q[:50])
    many.extend(t[50:], xyz[50:], q[50:])
    assert one.rejected == many.rejected and one.out_of_order == many.out_of_order
    a, b = one.finish(), many.finish()
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_session_the_default_profile_cannot_read_names_the_profile_that_can(
    tmp_path: Path,
) -> None:
    write_nclt(tmp_path / "src", raw=True, n=3)
    with pytest.raises(SourceError) as err:
        convert([tmp_path / "src"], tmp_path / "out", ConvertOptions(progress=False))
    assert err.value.hint == "pass --profile nclt-lb3"
    assert not (tmp_path / "out").exists()
