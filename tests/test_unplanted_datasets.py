"""Numbers the datasets, the flow verdict and the viewer hand out, against an independent
computation written here (issue 33: tests that catch what nobody planted).

- Batches that mix sequences whose cameras differ: a KITTI-like (96 x 40 PNG, KITTI's axes) and an
  NCLT-like (77 x 101 JPEG, upright Ladybug3) sequence with one camera of the same name, and two
  synthetic four-camera rigs of different sizes, in one root. Every item's ``K`` and
  ``T_ego_cam`` is its own sequence's, read here from ``calibration.yaml`` with yaml, resized by
  the documented pixel-centre rule (``u -> (u + 0.5) s - 0.5``, written here as the pixel map
  ``S`` applied to ``K``) and cropped (the crop's corner subtracted); through ``__getitems__``,
  ``collate`` of single items, and a torch DataLoader with two workers and the package's
  ``collate``. Which sequence an item came from is checked by its poses (frames.parquet, read
  here with pyarrow), so a ``K`` cannot silently belong to another sequence.
- Intrinsics after a resize that is not uniform (192 x 120 -> 96 x 90: s_x = 0.5, s_y = 0.75),
  and a property test over any mix of sequences, output sizes and crops.
- The flow verdict's coarse case: the resolution it names (message and field) is the first
  resolution of the documented ladder at which the documented pass rule holds, found here.
- The viewer's prediction: a relative 3-DoF prediction chained here from the ground-truth pose
  of its first stamp, aligned here (Umeyama, in numpy) as asked (none, se3, sim3, se2), against
  the path, poses and errors in the .rrd the viewer writes.
"""

from __future__ import annotations

import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from conftest import converted_recording
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from published_formats import write_kitti, write_nclt

from zjhvo import FrameDataset, PairDataset, collate
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.flow import BevGrid
from zjhvo.pairs import PairOptions, build_pairs

KITTI, NCLT, SYN_A, SYN_B = "kitti_00", "nclt_2012-02-02", "syn_a", "syn_b"
FRONT = (KITTI, NCLT)  # one camera each, both named "front"
SYNTH = (SYN_A, SYN_B)  # the synthetic rig at 192 x 120 and at 160 x 100
SYNTH_CAMS = ("cam_left", "cam_front_left")  # not the rig's order: each camera its own K


# --------------------------------------------------------------------------------- the root
@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> Path:
    """One root with four sequences whose cameras differ in intrinsics, size and extrinsics,
    and their pairs at stride 1."""
    base = tmp_path_factory.mktemp("mixed")
    k = write_kitti(base / "k", "00", n=30, cameras=("image_2",))
    # camera 2 with a skew term (K[0, 1], kept by the KITTI reader): it scales with the width
    calib = k.root / "sequences" / "00" / "calib.txt"
    lines = calib.read_text().splitlines()
    (n2,) = [n for n, line in enumerate(lines) if line.startswith("P2:")]
    vals = lines[n2].split()[1:]
    vals[1] = "7.500000e-01"
    lines[n2] = "P2: " + " ".join(vals)
    calib.write_text("\n".join(lines) + "\n")
    write_nclt(base / "n", n=25)
    root = base / "root"
    for src, doc in (
        (k.root, {"kind": "kitti", "cameras": {"front": {"image_dir": "image_2", "codec": "png"}}}),
        (
            base / "n",
            {
                "kind": "nclt",
                "cameras": {"front": {"image_dir": "lb3_u_s_384/Cam5", "codec": "jpeg"}},
                "localisation": {"max_gap_s": 0.5},
            },
        ),
    ):
        prof = base / f"{doc['kind']}-front.yaml"
        prof.write_text(yaml.safe_dump({"name": f"{doc['kind']}-front", **doc}))
        res = convert([src], root, ConvertOptions(progress=False, profile=str(prof)))
        assert [r.status for r in res] == ["converted"], [r.error for r in res]
    converted_recording(base / f"{SYN_A}.mcap", root, duration_s=3.0, width=192, height=120)
    converted_recording(base / f"{SYN_B}.mcap", root, duration_s=3.0, width=160, height=100, seed=3)
    build_pairs(root, options=PairOptions(stride=1), progress=False, plots=False)
    return root


_CALIBRATIONS: dict[tuple[Path, str], dict[str, dict]] = {}


def calibration(root: Path, seq: str) -> dict[str, dict]:
    """``calibration.yaml``'s cameras (DESIGN's layout), read with yaml alone (once a file)."""
    key = (root, seq)
    if key not in _CALIBRATIONS:
        doc = yaml.safe_load((root / seq / "calibration.yaml").read_text())
        _CALIBRATIONS[key] = doc["cameras"]
    return _CALIBRATIONS[key]


_POSES: dict[tuple[Path, str], np.ndarray] = {}


def check_pose(root: Path, batch, k: int, kind: str) -> None:
    """Item ``k``'s pose is its own sequence's: ``T_map_ego`` of its frame, or ``T_rel`` of its
    pair (ego i -> ego j), from ``frames.parquet`` read here."""
    T = frame_poses(root, batch["sequence"][k])
    if kind == "frames":
        np.testing.assert_allclose(
            batch["T_map_ego"][k].numpy(), T[int(batch["frame"][k])], atol=1e-9
        )
    else:
        i, j = int(batch["i"][k]), int(batch["j"][k])
        np.testing.assert_allclose(
            batch["T_rel"][k].double().numpy(), np.linalg.inv(T[j]) @ T[i], atol=1e-4
        )


def frame_poses(root: Path, seq: str) -> np.ndarray:
    """``T_map_ego`` ``(N, 4, 4)`` from frames.parquet's ``x y z qx qy qz qw`` (DESIGN)."""
    key = (root, seq)
    if key not in _POSES:
        import pyarrow.parquet as pq

        f = pq.read_table(root / seq / "frames.parquet").to_pydict()
        assert f["frame"] == list(range(len(f["frame"])))
        T = np.tile(np.eye(4), (len(f["frame"]), 1, 1))
        for k in range(len(T)):
            x, y, z, w = (f[c][k] for c in ("qx", "qy", "qz", "qw"))
            T[k, :3, :3] = [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
            T[k, :3, 3] = f["x"][k], f["y"][k], f["z"][k]
        _POSES[key] = T
    return _POSES[key]


def expected_K(
    c: dict,
    out_hw: tuple[int, int] | None,
    crop: tuple[int, int, int, int] | None = None,
) -> tuple[np.ndarray, tuple[int, int]]:
    """``(K, (H, W))`` of camera entry ``c`` after the resize to ``out_hw`` and the crop
    ``(top, left, h, w)``: the pixel map of the resize (pixel centres: ``u -> (u + 0.5) s - 0.5``,
    per axis) and of the crop (``u -> u - left``) applied to the image side of ``K``."""
    K = np.array(c["K"], float)
    hw = (int(c["height"]), int(c["width"]))
    if out_hw is not None:
        sx, sy = out_hw[1] / c["width"], out_hw[0] / c["height"]
        S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
        K, hw = S @ K, out_hw
    if crop is not None:
        top, left, h, w = crop
        K, hw = np.array([[1.0, 0, -left], [0, 1, -top], [0, 0, 1]]) @ K, (h, w)
    return K, hw


def check_geometry(
    root: Path,
    seq: str,
    cams: tuple[str, ...] | None,
    out_hw: tuple[int, int] | None,
    K: torch.Tensor,
    T_ego_cam: torch.Tensor,
    where: str,
) -> None:
    """One item's ``K`` ``(N_cam, 3, 3)`` and ``T_ego_cam`` ``(N_cam, 4, 4)`` are its sequence's."""
    cal = calibration(root, seq)
    names = cams or tuple(cal)
    assert K.shape == (len(names), 3, 3) and T_ego_cam.shape == (len(names), 4, 4), where
    for n, cam in enumerate(names):
        want, _ = expected_K(cal[cam], out_hw)
        np.testing.assert_allclose(
            K[n].double().numpy(), want, rtol=1e-6, atol=2e-5, err_msg=f"{where} {seq} {cam} K"
        )
        np.testing.assert_allclose(
            T_ego_cam[n].double().numpy(),
            np.array(cal[cam]["T_ego_cam"], float),
            atol=1e-6,
            err_msg=f"{where} {seq} {cam} T_ego_cam",
        )


def check_pair_batch(
    root: Path, batch: dict, cams: tuple[str, ...] | None, out_hw: tuple[int, int], where: str
) -> list[str]:
    """Every item of a collated pair batch: geometry of its sequence, images of the output size,
    ``T_rel`` of that sequence's poses at ``i`` and ``j`` (so the label is right)."""
    seqs = list(batch["sequence"])
    b = len(seqs)
    assert batch["K"].shape[0] == batch["T_ego_cam"].shape[0] == b, where
    for k, seq in enumerate(seqs):
        check_geometry(root, seq, cams, out_hw, batch["K"][k], batch["T_ego_cam"][k], where)
        assert tuple(batch["images"].shape[-2:]) == out_hw
        T = frame_poses(root, seq)
        i, j = int(batch["i"][k]), int(batch["j"][k])
        np.testing.assert_allclose(
            batch["T_rel"][k].double().numpy(),
            np.linalg.inv(T[j]) @ T[i],  # maps ego i into ego j (DESIGN)
            atol=1e-4,
            err_msg=f"{where} {seq} {i}->{j}",
        )
    return seqs


def interleaved(n: int) -> list[int]:
    """0, n-1, 1, n-2, ...: items are grouped by sequence, so this alternates the sequences."""
    out: list[int] = []
    lo, hi = 0, n - 1
    while lo <= hi:
        out += [lo] if lo == hi else [lo, hi]
        lo, hi = lo + 1, hi - 1
    return out


def pair_dataset(root: Path, seqs: tuple[str, ...], size, **kw) -> PairDataset:
    cams = "front" if seqs[0] in FRONT else SYNTH_CAMS
    return PairDataset(
        root,
        split=None,
        sequences=list(seqs),
        cameras=cams,
        size=size,
        stride=1,
        grid=BevGrid(16, 0.5),
        **kw,
    )


def cams_of(seqs: tuple[str, ...]) -> tuple[str, ...]:
    return ("front",) if seqs[0] in FRONT else SYNTH_CAMS


# ---------------------------------------------------------------- 1. batches that mix sequences
@pytest.mark.parametrize("seqs", [FRONT, SYNTH], ids=["kitti+nclt", "two-synthetic-rigs"])
def test_a_mixed_pair_batch_carries_each_items_own_camera(mixed: Path, seqs) -> None:
    out_hw = (48, 64)
    ds = pair_dataset(mixed, seqs, out_hw, reverse_prob=0.5)
    cams = cams_of(seqs)
    order = interleaved(len(ds))
    seen: set[str] = set()
    for a in range(0, len(order), 5):
        keys = order[a : a + 5]
        got = check_pair_batch(mixed, collate(ds.__getitems__(keys)), cams, out_hw, "getitems")
        seen.update(got)
        # the same items one at a time, collated by the package's collate
        one = collate([ds[k] for k in keys])
        assert list(one["sequence"]) == got
        check_pair_batch(mixed, one, cams, out_hw, "items")
    assert seen == set(seqs)


@pytest.mark.parametrize("seqs", [FRONT, SYNTH], ids=["kitti+nclt", "two-synthetic-rigs"])
def test_a_mixed_batch_through_a_dataloader_with_two_workers(mixed: Path, seqs) -> None:
    from torch.utils.data import DataLoader

    out_hw = (40, 56)
    cams = cams_of(seqs)
    ds = pair_dataset(mixed, seqs, out_hw)
    fr = FrameDataset(mixed, sequences=list(seqs), cameras=cams, size=out_hw)
    seen_p: list[str] = []
    loader = DataLoader(
        ds, batch_size=6, sampler=interleaved(len(ds)), collate_fn=collate, num_workers=2
    )
    for batch in loader:
        seen_p += check_pair_batch(mixed, batch, cams, out_hw, "loader")
    assert len(seen_p) == len(ds) and set(seen_p) == set(seqs)
    order = interleaved(len(fr))
    loader = DataLoader(fr, batch_size=6, sampler=order, collate_fn=collate, num_workers=2)
    got = 0
    for batch in loader:
        for k, seq in enumerate(batch["sequence"]):
            check_geometry(mixed, seq, cams, out_hw, batch["K"][k], batch["T_ego_cam"][k], "fr")
            f = int(batch["frame"][k])
            np.testing.assert_allclose(
                batch["T_map_ego"][k].numpy(), frame_poses(mixed, seq)[f], atol=1e-9
            )
            got += 1
    assert got == len(fr)


@pytest.mark.parametrize("mode", ["frames", "consecutive"])
def test_frame_items_of_mixed_sequences_and_their_collate(mixed: Path, mode: str) -> None:
    out_hw = (30, 44)
    for seqs in (FRONT, SYNTH):
        cams = cams_of(seqs)
        ds = FrameDataset(mixed, sequences=list(seqs), cameras=cams, size=out_hw, mode=mode)
        keys = interleaved(len(ds))[:8]
        items = [ds[k] for k in keys]
        batch = collate(items)
        assert {*batch["sequence"]} == set(seqs)
        for k, seq in enumerate(batch["sequence"]):
            check_geometry(mixed, seq, cams, out_hw, batch["K"][k], batch["T_ego_cam"][k], mode)
            check_pose(mixed, batch, k, mode)
            assert tuple(batch["images"].shape[-2:]) == out_hw


def test_an_item_s_camera_is_its_own_not_the_dataset_s(mixed: Path) -> None:
    """Scaling one item's ``K`` in place (as a model does for its feature map) leaves every other
    item's ``K`` as it was: an item does not hand out the dataset's own tensors."""
    for ds in (
        FrameDataset(mixed, sequences=list(FRONT), cameras="front", size=(30, 44)),
        FrameDataset(mixed, sequences=list(FRONT), cameras="front", mode="consecutive"),
        pair_dataset(mixed, FRONT, (30, 44)),
    ):
        first = ds[0]
        first["K"][..., :2, :] /= 4
        first["T_ego_cam"][..., :3, 3] = 0
        hw = None if isinstance(ds, FrameDataset) and ds.mode == "consecutive" else (30, 44)
        for k in (0, 1, len(ds) - 1):
            it = ds[k]
            check_geometry(mixed, it["sequence"], ("front",), hw, it["K"], it["T_ego_cam"], "k")


# ------------------------------------------------------------ 2. a resize not uniform in x, y
def test_intrinsics_after_a_resize_not_uniform_in_x_and_y(mixed: Path) -> None:
    """192 x 120 -> 96 x 90: fx, cx with the width's 0.5, fy, cy with the height's 0.75, pixel
    centres as documented (``c -> (c + 0.5) s - 0.5``); numbers written out."""
    c = calibration(mixed, SYN_A)["cam_front_left"]
    f = 520.0 * 192 / 1152  # the synthetic rig: f = 520 w / 1152, c = (size - 1) / 2
    assert (c["width"], c["height"]) == (192, 120)
    np.testing.assert_allclose(np.array(c["K"]), [[f, 0, 95.5], [0, f, 59.5], [0, 0, 1]])
    want = np.array([[f * 0.5, 0, 47.5], [0, f * 0.75, 44.5], [0, 0, 1]])
    np.testing.assert_allclose(expected_K(c, (90, 96))[0], want, atol=1e-12)
    ds = FrameDataset(mixed, sequences=[SYN_A], size=(90, 96))
    it = ds[3]
    assert it["images"].shape == (4, 3, 90, 96)
    cams = calibration(mixed, SYN_A)
    for n, cam in enumerate(cams):
        np.testing.assert_allclose(it["K"][n].double().numpy(), want, atol=2e-5, err_msg=cam)
    # the other way round: wider and flatter (s_x = 1.25, s_y = 0.4)
    ds = FrameDataset(mixed, sequences=[SYN_A], cameras="cam_left", size=(48, 240))
    it = ds[0]
    want = np.array([[f * 1.25, 0, 96.0 * 1.25 - 0.5], [0, f * 0.4, 60 * 0.4 - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(it["K"][0].double().numpy(), want, atol=2e-5)
    assert it["images"].shape == (1, 3, 48, 240)
    # a pair item of the NCLT-like camera, taller than wide, to a wide output
    ds = pair_dataset(mixed, (NCLT,), (24, 96))
    c = calibration(mixed, NCLT)["front"]
    sx, sy = 96 / 77, 24 / 101
    K = np.array(c["K"])
    want = np.array(
        [
            [K[0, 0] * sx, 0, (K[0, 2] + 0.5) * sx - 0.5],
            [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
            [0, 0, 1],
        ]
    )
    np.testing.assert_allclose(ds[0]["K"][0].double().numpy(), want, atol=2e-5)


def test_a_crop_after_the_resize_moves_the_principal_point_and_keeps_the_pixels(mixed) -> None:
    """``CameraSet`` (the datasets' camera geometry): the crop ``(top, left, h, w)`` of the
    resized image subtracts its corner from ``c_x, c_y``, and its pixels are those of the
    resized image there."""
    from zjhvo.datasets.common import CameraSet
    from zjhvo.layout.root import Root

    seq = Root(mixed)[SYN_A]
    full = CameraSet(seq, SYNTH_CAMS, (90, 96))
    crop = (20, 30, 50, 40)
    cs = CameraSet(seq, SYNTH_CAMS, (90, 96), crop)
    assert cs.out_hw == (50, 40)
    cal = calibration(mixed, SYN_A)
    for n, cam in enumerate(SYNTH_CAMS):
        want, hw = expected_K(cal[cam], (90, 96), crop)
        assert hw == (50, 40)
        np.testing.assert_allclose(cs.K[n].double().numpy(), want, atol=2e-5)
        f = 520.0 * 192 / 1152
        np.testing.assert_allclose(want[:2], [[f / 2, 0, 17.5], [0, f * 0.75, 24.5]], atol=1e-12)
        np.testing.assert_allclose(cs.T_ego_cam[n].numpy(), cal[cam]["T_ego_cam"], atol=1e-6)
    a, b = full.images(seq, 2), cs.images(seq, 2)
    np.testing.assert_array_equal(b, a[:, :, 20:70, 30:70])


# ---------------------------------------------------- 3. property: any mix, any size, any crop
SEQ_SETS = [FRONT, SYNTH, (NCLT, KITTI), (SYN_B, SYN_A), (KITTI,), (NCLT,), (SYN_B,)]


def check_items(mixed: Path, batch: dict, seqs, cams, size, kind: str) -> None:
    """Every item of a collated batch of ``kind``: both sequences there, each item's geometry,
    image size and poses its own sequence's."""
    assert len(set(batch["sequence"])) == len(seqs)
    for k, seq in enumerate(batch["sequence"]):
        assert seq in seqs
        hw = size
        if hw is None:
            c = calibration(mixed, seq)[cams[0]]
            hw = (c["height"], c["width"])
        check_geometry(mixed, seq, cams, size, batch["K"][k], batch["T_ego_cam"][k], kind)
        assert tuple(batch["images"].shape[-2:]) == tuple(hw)
        check_pose(mixed, batch, k, kind)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_property_every_item_s_intrinsics_in_any_mix_and_resize(mixed: Path, data) -> None:
    seqs = data.draw(st.sampled_from(SEQ_SETS), label="sequences")
    kind = data.draw(st.sampled_from(["pairs", "frames", "consecutive"]), label="kind")
    sizes = st.tuples(st.integers(6, 130), st.integers(6, 200))
    size = data.draw(sizes if len(seqs) > 1 else st.none() | sizes, label="size")
    cams = cams_of(seqs)
    if kind == "pairs":
        rev = data.draw(st.sampled_from([0.0, 0.5]), label="reverse_prob")
        ds = pair_dataset(mixed, seqs, size, reverse_prob=rev)
    else:
        ds = FrameDataset(mixed, sequences=list(seqs), cameras=cams, size=size, mode=kind)
    # any items, and the first and the last (of two sequences, one of each), in any order
    keys = data.draw(st.lists(st.integers(0, len(ds) - 1), max_size=4), label="keys")
    keys = data.draw(st.permutations([*keys, 0, len(ds) - 1]), label="order")
    batches = [collate([ds[k] for k in keys])]
    if kind == "pairs":  # and as the DataLoader asks for it
        batches.append(collate(ds.__getitems__(keys)))
    for batch in batches:
        check_items(mixed, batch, seqs, cams, size, kind)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_property_a_crop_of_any_resize_of_any_camera(mixed: Path, data) -> None:
    """Crops that keep the principal point inside (``CameraCalibration`` requires it)."""
    from zjhvo.datasets.common import CameraSet
    from zjhvo.layout.root import Root

    seq_name = data.draw(st.sampled_from([KITTI, NCLT, SYN_A, SYN_B]), label="sequence")
    cal = calibration(mixed, seq_name)
    cam = data.draw(st.sampled_from(sorted(cal)), label="camera")
    size = data.draw(st.tuples(st.integers(4, 130), st.integers(4, 200)), label="size")
    K, (H, W) = expected_K(cal[cam], size)
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx < W and 0 <= cy < H):  # the resize itself keeps it inside: never skipped
        raise AssertionError((cx, cy, W, H))
    top = data.draw(st.integers(0, int(np.floor(cy))), label="top")
    left = data.draw(st.integers(0, int(np.floor(cx))), label="left")
    # c - corner < size, with room for the last bit of rounding
    h = data.draw(st.integers(int(np.floor(cy - top + 1e-6)) + 1, H - top), label="h")
    w = data.draw(st.integers(int(np.floor(cx - left + 1e-6)) + 1, W - left), label="w")
    seq = Root(mixed)[seq_name]
    cs = CameraSet(seq, (cam,), size, (top, left, h, w))
    want, hw = expected_K(cal[cam], size, (top, left, h, w))
    assert cs.out_hw == hw == (h, w)
    np.testing.assert_allclose(cs.K[0].double().numpy(), want, rtol=1e-6, atol=2e-5)
    np.testing.assert_allclose(cs.T_ego_cam[0].numpy(), cal[cam]["T_ego_cam"], atol=1e-6)
    frame = data.draw(st.integers(0, len(seq) - 1), label="frame")
    whole = CameraSet(seq, (cam,), size).images(seq, frame)
    np.testing.assert_array_equal(
        cs.images(seq, frame), whole[:, :, top : top + h, left : left + w]
    )


# --------------------------------------------------------------- 4. the flow verdict, coarse
PASS_RATIO, MIN_CELLS, FINEST_M = 1.2, 30, 0.025  # zjhvo.flow.verdict's documented rule


def _fine_views():
    """The synthetic rig's front camera over a ground of 5 cm blocks (no lines, no blobs), at
    two poses 0.3 m and 4 degrees apart: 0.8 m cells average it flat."""
    from zjhvo.geometry import planar_T, relative_pose
    from zjhvo.synth.rig import default_rig_calibration, render_view

    cam = default_rig_calibration(192, 120)["cam_front_left"]
    half, res, block = 15.0, 0.02, 0.05
    n, m = round(2 * half / res), round(2 * half / block)
    small = np.random.default_rng(0).random((m, m, 3)).astype(np.float32)
    img = (cv2.resize(small, (n, n), interpolation=cv2.INTER_LINEAR) * 235 + 10).astype(np.uint8)
    tex = types.SimpleNamespace(
        image=img, A_map_tex=np.array([[res, 0, -half], [0, -res, half], [0, 0, 1]])
    )
    P_i, P_j = planar_T(0.0, 0.0, 0.0), planar_T(0.3, 0.02, np.radians(4.0))
    views = [render_view(tex, cam, P)[..., ::-1].copy() for P in (P_i, P_j)]
    return views, relative_pose(P_i, P_j), cam


def my_ladder(export_m: float) -> list[float]:
    """The module text's ladder: cells halving from the export grid's down to FINEST_M."""
    out, r = [], export_m / 2
    while r >= FINEST_M * 0.999 and len(out) < 6:
        out.append(r)
        r /= 2
    return out


def my_resolves(check) -> bool:
    """The documented pass rule of one resolution: enough cells, and the ground truth's error
    beaten by zero, inverted and swapped flow each by PASS_RATIO (where they were scored)."""
    if check.cells < MIN_CELLS or not np.isfinite(check.true):
        return False
    for alt in (check.zero, check.inverted, check.swapped):
        if np.isfinite(alt) and alt / max(check.true, 1e-9) < PASS_RATIO:
            return False
    return True


def test_the_coarse_verdict_names_the_first_finer_resolution_that_passes() -> None:
    from zjhvo.flow.ipm import photometric_check
    from zjhvo.flow.verdict import judge_flow

    (img_i, img_j), T, cam = _fine_views()
    export = BevGrid()  # 0.8 m cells
    v, _ = judge_flow(img_i, img_j, T, cam, export)
    ladder = my_ladder(export.resolution_m)
    assert [lv.resolution_m for lv in v.levels] == [0.8, *ladder]
    # the check at each resolution of the ladder, on its own 128-cell grid, judged here
    ok = [my_resolves(photometric_check(img_i, img_j, T, cam, BevGrid(128, r))[0]) for r in ladder]
    assert not my_resolves(photometric_check(img_i, img_j, T, cam, export)[0])
    first = ladder[ok.index(True)]
    # the case is one that tells the rule apart: the first finer grid does not pass, and more
    # than one does
    assert not ok[0] and sum(ok) >= 2, ok
    assert v.status == "coarse" and v.passed, v.message
    assert v.suggested_resolution_m == first
    assert v.message.startswith(f"PASS: the flow agrees with the images at {first:g} m cells")
    assert f"but {export.resolution_m:g} m cells are too coarse" in v.message
    assert f"--resolution-m {first:g} " in v.message


def _crafted(table: dict[float, tuple[float, float, float, int]], real=None):
    """A stand-in for ``photometric_check``: at resolution r, the check with error 10 for the
    ground truth and ``10 * ratio`` for zero, inverted and swapped flow, over ``cells`` cells;
    on the export grid (0.8 m) the preview's tensors from ``real`` (the check itself)."""
    from zjhvo.flow.ipm import PhotometricCheck

    def check(img_i, img_j, T_rel, cam, grid, region="full"):
        r = round(grid.resolution_m, 6)
        z, inv, sw, cells = table[r]
        tensors = real(img_i, img_j, T_rel, cam, grid, region)[1] if real and r == 0.8 else {}
        return PhotometricCheck(10.0, 10 * z, 10 * inv, 10 * sw, cells, 10.0), tensors

    return check


TABLES = {
    # 0.4: inverted too close; 0.2: too few cells; 0.1 passes, and 0.05, 0.025 too
    "third-of-five": (
        {
            0.8: (1.0, 2, 2, 500),
            0.4: (2.0, 1.1, 2.0, 500),
            0.2: (3.0, 3.0, 3.0, MIN_CELLS - 1),
            0.1: (1.3, 1.25, 1.21, 400),
            0.05: (5, 5, 5, 900),
            0.025: (9, 9, 9, 900),
        },
        0.1,
    ),
    # only the finest passes (at the least cells and the ratio itself); swapped fails the others
    "finest": (
        {
            0.8: (1.0, 2, 2, 500),
            0.4: (2, 2, 1.0, 500),
            0.2: (2, 2, 1.19, 500),
            0.1: (2, 2, 1.1, 500),
            0.05: (2, 2, 0.9, 500),
            0.025: (2, 2, 1.2, MIN_CELLS),
        },
        0.025,
    ),
    # the first finer one passes, exactly at the ratio and the cell count
    "first": (
        {
            0.8: (1.1, 2, 2, 500),
            0.4: (1.2, 1.2, 1.2, MIN_CELLS),
            0.2: (5, 5, 5, 500),
            0.1: (5, 5, 5, 500),
            0.05: (5, 5, 5, 500),
            0.025: (5, 5, 5, 500),
        },
        0.4,
    ),
}


def _first_passing(table) -> float:
    """The first resolution of the ladder whose check passes the documented rule (judged here)."""
    check = _crafted(table)
    assert sorted(table) == sorted([0.8, *my_ladder(0.8)])
    return next(r for r in my_ladder(0.8) if my_resolves(check(0, 0, 0, 0, BevGrid(8, r))[0]))


@pytest.mark.parametrize("case", sorted(TABLES))
def test_the_coarse_verdict_names_the_first_level_that_passes_given_the_checks(
    monkeypatch, case: str
) -> None:
    """The checks at each resolution are given (a stand-in for the photometric check), so which
    resolution passes is known; ``judge_flow`` names the first finer one that does."""
    from zjhvo.flow import verdict as verdict_mod

    table, want = TABLES[case]
    assert _first_passing(table) == want
    monkeypatch.setattr(verdict_mod, "photometric_check", _crafted(table))
    monkeypatch.setattr(verdict_mod, "_pose_check", lambda *a: None)
    cam = types.SimpleNamespace(name="cam")
    v, _ = verdict_mod.judge_flow(None, None, np.eye(4), cam, BevGrid(32, 0.8))
    assert [lv.resolution_m for lv in v.levels] == [0.8, *my_ladder(0.8)]
    assert v.status == "coarse" and v.passed, v.message
    assert v.suggested_resolution_m == want
    assert v.message.startswith(f"PASS: the flow agrees with the images at {want:g} m cells")
    assert "but 0.8 m cells are too coarse" in v.message
    assert f"--resolution-m {want:g} " in v.message


def test_the_coarse_verdict_names_its_resolution_in_the_render_flow_record(
    mixed: Path, tmp_path: Path, monkeypatch
) -> None:
    """Through ``render_flow`` (``zjhvo render-flow``'s function), with the checks given: the
    record's ``suggested_resolution_m`` and ``verdict`` name the first finer one that passes."""
    from zjhvo.flow import verdict as verdict_mod
    from zjhvo.flow.export import FlowExportOptions, render_flow

    table, want = TABLES["third-of-five"]
    assert _first_passing(table) == want
    real = verdict_mod.photometric_check
    monkeypatch.setattr(verdict_mod, "photometric_check", _crafted(table, real))
    monkeypatch.setattr(verdict_mod, "_pose_check", lambda *a: None)
    res = render_flow(
        mixed,
        tmp_path / "flow.h5",
        FlowExportOptions(BevGrid(32, 0.8), pairs=2),
        sequences=[SYN_A],
        png=1,
        progress=False,
    )
    (rec,) = res["checks"]
    assert rec["status"] == "coarse" and rec["passed"], rec["verdict"]
    assert rec["suggested_resolution_m"] == want
    assert rec["verdict"].startswith(f"PASS: the flow agrees with the images at {want:g} m cells")
    assert f"--resolution-m {want:g} " in rec["verdict"]


# ------------------------------------------------------------ 5. the viewer's prediction path
def planar(tx: float, ty: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = tx, ty
    return T


def my_umeyama(src: np.ndarray, dst: np.ndarray, scale: bool) -> tuple[np.ndarray, float]:
    """``(R, t, s)`` as ``(4, 4)`` and ``s`` minimising ``sum ||dst - (s R src + t)||^2``
    (Umeyama 1991), any dimension."""
    d = src.shape[1]
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    E = np.eye(d)
    E[-1, -1] = np.sign(np.linalg.det(U @ Vt))
    R = U @ E @ Vt
    s = float(np.sum(D * np.diag(E)) / np.mean(np.sum(a * a, 1))) if scale else 1.0
    S = np.eye(4)
    S[:d, :d] = R
    S[:d, 3] = md - s * R @ ms
    return S, s


def my_alignment(ref: np.ndarray, est: np.ndarray, how: str) -> np.ndarray:
    """``est`` ``(M, 4, 4)`` aligned onto ``ref`` by positions: none, SE(3), Sim(3), SE(2) (a
    rotation about z and a shift in x, y; z not moved) or 4-DoF (the same, z shifted by the mean
    difference)."""
    if how == "none":
        return est.copy()
    p, q = est[:, :3, 3], ref[:, :3, 3]
    if how in ("se2", "4dof"):
        S, s = my_umeyama(p[:, :2], q[:, :2], False)
        S[2, 3] = np.mean(q[:, 2] - p[:, 2]) if how == "4dof" else 0.0
    else:
        S, s = my_umeyama(p, q, how == "sim3")
    out = est.copy()
    out[:, :3, :3] = S[:3, :3] @ est[:, :3, :3]
    out[:, :3, 3] = s * p @ S[:3, :3].T + S[:3, 3]
    return out


def rrd_rows(path: Path) -> dict[str, list[dict]]:
    from rerun.chunk import RrdReader

    out: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream():
        key = ("static:" if ch.is_static else "") + ch.entity_path
        out.setdefault(key, []).extend(ch.to_record_batch().to_pylist())
    return out


def quat_R(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.fixture(scope="module")
def prediction(mixed: Path, tmp_path_factory) -> tuple[Path, np.ndarray, np.ndarray]:
    """A relative 3-DoF prediction of frames 3.. of the synthetic sequence (``t_i t_j tx ty
    yaw``, the motions scaled by 1.15 and turned 0.3 degrees more a step), and the poses it
    means, chained here from the ground-truth pose of its first stamp: ``(file, t_ns, T)``."""
    import pyarrow.parquet as pq

    f = pq.read_table(mixed / SYN_A / "frames.parquet").to_pydict()
    t = np.asarray(f["t_ns"], np.int64)
    T = frame_poses(mixed, SYN_A)
    assert all(f["has_pose"])
    first = 3
    rows, P = [], [T[first]]
    for k in range(first, len(T) - 1):
        rel = np.linalg.inv(T[k + 1]) @ T[k]  # ego k -> ego k+1
        tx, ty = 1.15 * rel[0, 3], rel[1, 3] + 0.002
        yaw = np.arctan2(rel[1, 0], rel[0, 0]) + np.radians(0.3)
        rows.append(f"{t[k]} {t[k + 1]} {tx:.12f} {ty:.12f} {yaw:.12f}\n")
        P.append(P[-1] @ np.linalg.inv(planar(tx, ty, yaw)))  # T_j = T_i inv(T_rel)
    path = tmp_path_factory.mktemp("pred") / "pred.txt"
    path.write_text("# zjhvo-relative\n" + "".join(rows))
    return path, t[first:], np.array(P)


@pytest.mark.parametrize("align", ["none", "se3", "sim3", "se2", "4dof"])
def test_the_viewer_draws_the_prediction_from_the_first_pose_aligned_as_asked(
    mixed: Path, prediction, tmp_path: Path, align: str
) -> None:
    pytest.importorskip("rerun")
    from zjhvo.view import ViewOptions, view

    pred, t_ns, P = prediction
    T = frame_poses(mixed, SYN_A)
    ref = T[3:]
    want = my_alignment(ref, P, align)
    origin = T[0, :3, 3]  # the first frame pose's position (every frame has a pose here)
    out = tmp_path / f"{align}.rrd"
    s = view(mixed, SYN_A, ViewOptions(save=out, pred=pred, pairs=False, align=align))
    assert s.prediction_poses == len(P)
    np.testing.assert_allclose(s.origin, origin, atol=1e-9)
    r = rrd_rows(out)
    (path_row,) = r["static:/map/pred/path"]
    (strip,) = path_row["LineStrips3D:strips"]
    np.testing.assert_allclose(np.array(strip) + origin, want[:, :3, 3], atol=2e-5)
    ego = sorted(r["/map/pred/ego"], key=lambda x: x["stamp"].value)
    assert [x["stamp"].value for x in ego] == t_ns.tolist()  # at the prediction's stamps
    got_t = np.array([x["Transform3D:translation"][0] for x in ego], float) + origin
    np.testing.assert_allclose(got_t, want[:, :3, 3], atol=2e-5)
    for k, x in enumerate(ego):
        np.testing.assert_allclose(
            quat_R(x["Transform3D:quaternion"][0]), want[k, :3, :3], atol=2e-6, err_msg=str(k)
        )
    errs = sorted(r["/errors/position_m"], key=lambda x: x["stamp"].value)
    assert [x["stamp"].value for x in errs] == t_ns.tolist()
    err = np.array([x["Scalars:scalars"][0] for x in errs])
    np.testing.assert_allclose(
        err, np.linalg.norm(ref[:, :3, 3] - want[:, :3, 3], axis=1), atol=2e-5
    )
    # the alignments differ here: what was asked for is what was drawn
    if align == "none":
        np.testing.assert_allclose(want[0], T[3], atol=1e-12)  # starts at its first GT pose
        assert np.linalg.norm(want[-1, :3, 3] - ref[-1, :3, 3]) > 0.1
    rigid = ("se3", "se2", "4dof")
    for other in {"none", "se3", "sim3", "se2", "4dof"} - {align}:
        alt = my_alignment(ref, P, other)
        if not (other in rigid and align in rigid):  # planar: se3 == se2 == 4dof
            assert np.abs(alt[:, :3, 3] - want[:, :3, 3]).max() > 1e-2, other


def test_collating_items_of_different_sizes_says_to_pass_a_size():
    """Items of two sequences at their own sizes (``size=None``) do not stack: a PairsError
    that names the key and the shapes and says what to pass, not torch's stack error."""
    from zjhvo.datasets.pairs import collate
    from zjhvo.errors import PairsError

    items = [{"images": torch.zeros(1, 3, 40, 96)}, {"images": torch.zeros(1, 3, 101, 77)}]
    with pytest.raises(PairsError, match=r"'images' have different shapes .*pass size=\(H, W\)"):
        collate(items)


def test_a_mixed_batchs_flow_valid_is_each_items_own_cameras_footprint(mixed: Path) -> None:
    """``flow_valid`` with ``flow_camera``: the cells that camera of the item's own sequence
    sees in both frames, the same as a dataset of that sequence alone gives for the same motion
    (two sequences whose camera of one name differs: a footprint kept per camera name, not per
    sequence, gives every item the first sequence's)."""
    seqs = FRONT

    def dataset(names: tuple[str, ...]) -> PairDataset:
        kw = {"cameras": "front", "size": (40, 96), "stride": 1, "flow_camera": "front"}
        return PairDataset(mixed, split=None, sequences=list(names), grid=BevGrid(64, 0.5), **kw)

    ds = dataset(seqs)
    alone = {s: dataset((s,)) for s in seqs}
    batch = collate(ds.__getitems__(interleaved(len(ds))[:8]))
    assert {*batch["sequence"]} == set(seqs)
    for k, seq in enumerate(batch["sequence"]):
        T_rel = batch["T_rel"][k].double().numpy()
        _, want = alone[seq]._flow(seq, T_rel)
        assert want.any() and np.array_equal(batch["flow_valid"][k].numpy(), want), (k, seq)
        other = next(s for s in seqs if s != seq)
        _, theirs = alone[other]._flow(other, T_rel)
        assert not np.array_equal(want, theirs)  # the two cameras see different cells


def test_a_relative_prediction_is_scored_from_the_ground_truth_pose_of_its_first_match(
    mixed: Path, prediction, tmp_path: Path
) -> None:
    """A relative prediction whose first stamp has no ground truth (33 ms off a frame): its
    chain is placed so its first matched pose is the ground truth's there, T_gt @ inv(C_1) @ C_k
    (computed here), and the unaligned ATE is of that path."""
    from zjhvo.evaluation import EvalOptions, evaluate

    pred, t_ns, P = prediction
    rows = pred.read_text().splitlines()
    t_i, rest = rows[1].split(" ", 1)
    rows[1] = f"{int(t_i) + 33_000_000} {rest}"  # no frame within 10 ms of it
    shifted = tmp_path / "pred.txt"
    shifted.write_text("\n".join(rows) + "\n")
    T = frame_poses(mixed, SYN_A)
    ref = T[4:]  # the frames the prediction's stamps still match
    want = T[4] @ np.linalg.inv(P[1]) @ P[1:]  # P_k = T[3] C_k: the same chain C
    ate = float(np.sqrt(np.mean(np.sum((ref[:, :3, 3] - want[:, :3, 3]) ** 2, axis=1))))
    rep = evaluate([(f"{mixed}::{SYN_A}", str(shifted))], EvalOptions(align="none"))
    m = rep["sequences"][SYN_A]
    assert m["poses_matched"] == len(ref)
    assert m["ate_m"] == pytest.approx(ate, rel=1e-6, abs=1e-9)
    assert ate > 1e-3  # the prediction's errors show: a displaced start would change them
