"""PyTorch datasets: items against independent computations, workers, ranks, the draw, decode."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, DistributedSampler

from zjhvo import FrameDataset, PairDataset, Root
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.datasets import PhotometricAugment, collate, decode_resized, reduced_factor
from zjhvo.errors import LayoutError, PairsError
from zjhvo.flow import BevGrid, flow_numpy
from zjhvo.geometry import make_T, se3_inverse
from zjhvo.pairs import PairSampler, build_pairs


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from zjhvo.synth import RigOptions, synthesize

    d = tmp_path_factory.mktemp("ds")
    for k in range(2):
        synthesize(
            d / f"s{k}.mcap",
            "mcap-ros2",
            RigOptions(duration_s=25.0, width=192, height=120, seed=k),
        )
    convert([d / "s0.mcap", d / "s1.mcap"], d / "out", ConvertOptions(progress=False))
    build_pairs(d / "out", progress=False, plots=False)
    return d / "out"


GRID = BevGrid(32, 0.25)


def make(root, **kw):
    args = dict(
        split=None, cameras=("cam_front_left", "cam_left"), size=(60, 96), grid=GRID, region="front"
    )
    args.update(kw)
    return PairDataset(root, **args)


def design_flow(T, grid, region):
    """DESIGN's flow formula, cell by cell over the region (independent of zjhvo.flow)."""
    reg = grid.region(region)
    r, ox, oy = grid.resolution_m, grid.o_x, grid.o_y
    out = np.zeros((2, reg.height, reg.width))
    for b in range(reg.height):
        for a in range(reg.width):
            u, v = reg.u0 + a, reg.v0 + b
            q = T @ np.array([(oy - v) * r, (u - ox) * r, 0.0, 1.0])
            out[:, b, a] = (ox + q[1] / r - u, oy - q[0] / r - v)
    return out


def test_items_match_independent_values(root):
    ds = make(root)
    assert len(ds) > 20
    raw = Root(root)
    for idx in (0, 7, len(ds) - 1):
        it = ds[idx]
        seq = raw[it["sequence"]]
        f = seq.frames
        T = [
            make_T(
                [f["x"][k], f["y"][k], f["z"][k]], [f["qx"][k], f["qy"][k], f["qz"][k], f["qw"][k]]
            )
            for k in (it["i"], it["j"])
        ]
        T_rel = np.linalg.inv(T[1]) @ T[0]
        np.testing.assert_allclose(it["T_rel"].numpy(), T_rel, atol=1e-5)
        np.testing.assert_allclose(
            it["pose3"].numpy(),
            [T_rel[0, 3], T_rel[1, 3], np.arctan2(T_rel[1, 0], T_rel[0, 0])],
            atol=1e-5,
        )
        np.testing.assert_allclose(it["flow"].numpy(), design_flow(T_rel, GRID, "front"), atol=1e-4)
        assert it["images"].shape == (2, 2, 3, 60, 96) and it["images"].dtype == torch.uint8
        assert it["flow_valid"].shape == (16, 16)
        for c, name in enumerate(("cam_front_left", "cam_left")):
            src = seq.calibration[name]
            sx, sy = 96 / src.width, 60 / src.height  # pixel centres: c' = (c + 0.5) s - 0.5
            fx, fy, cx, cy = src.K[0, 0], src.K[1, 1], src.K[0, 2], src.K[1, 2]
            K = [
                [fx * sx, 0, (cx + 0.5) * sx - 0.5],
                [0, fy * sy, (cy + 0.5) * sy - 0.5],
                [0, 0, 1],
            ]
            np.testing.assert_allclose(it["K"][c].numpy(), K, atol=1e-4)
            np.testing.assert_allclose(it["T_ego_cam"][c].numpy(), src.T_ego_cam, atol=1e-6)
        ref = cv2.resize(
            seq.image("cam_front_left", it["i"]), (96, 60), interpolation=cv2.INTER_AREA
        )
        assert np.abs(it["images"][0, 0].permute(1, 2, 0).numpy().astype(int) - ref).mean() < 3
        kind = it["kind"]
        assert it["j"] in load_partners(ds, it["sequence"], it["i"], kind)


def load_partners(ds, name, i, kind):
    return ds._index[name].partners(i, kind).tolist()


def _ids(loader):
    return [
        (s, int(i), int(j))
        for b in loader
        for s, i, j in zip(b["sequence"], b["i"], b["j"], strict=True)
    ]


def test_same_items_with_0_and_2_workers(root):
    ds = make(root)
    ds.root["s0"].jpeg("cam_left", 0)  # the parent has the HDF5 file open before the fork
    a = _ids(DataLoader(ds, batch_size=5, collate_fn=collate, num_workers=0))
    b = _ids(DataLoader(ds, batch_size=5, collate_fn=collate, num_workers=2))
    assert a == b and len(a) == len(ds)
    sampler = PairSampler(len(ds), shuffle=True, seed=3)
    sampler.set_epoch(2)
    c = _ids(
        DataLoader(
            ds,
            batch_size=4,
            sampler=sampler,
            collate_fn=collate,
            num_workers=2,
            persistent_workers=True,
        )
    )
    d = _ids(DataLoader(ds, batch_size=4, sampler=sampler, collate_fn=collate, num_workers=0))
    assert c == d


def test_distributed_sampler_and_epochs(root):
    ds = make(root)
    shards = []
    for rank in range(2):
        s = DistributedSampler(ds, num_replicas=2, rank=rank, shuffle=True, seed=5)
        s.set_epoch(1)
        ds.set_epoch(1)
        shards += _ids(DataLoader(ds, batch_size=3, sampler=s, collate_fn=collate))
    ds.set_epoch(1)
    whole = {(ds.names[int(k)], int(i)) for k, i in ds._anchors}
    assert {(s, i) for s, i, _ in shards} == whole
    ds.set_epoch(1)
    e1 = [ds.partner(k) for k in range(len(ds))]
    ds.set_epoch(2)
    e2 = [ds.partner(k) for k in range(len(ds))]
    assert e1 != e2
    assert [ds.partner(k, epoch=1) for k in range(len(ds))] == e1


def test_partner_draw_is_70_30(root):
    ds = make(root)
    both = np.nonzero((ds._n_high > 0) & (ds._n_std > 0))[0]
    kinds = [ds.partner(int(k), epoch=e)[3] for e in range(300) for k in both]
    assert abs(np.mean([k == "high" for k in kinds]) - 0.7) < 0.01


def test_reverse_augmentation_is_consistent(root):
    fwd = make(root, reverse_prob=0.0)
    rev = make(root, reverse_prob=1.0)
    a, b = fwd[3], rev[3]
    assert b["reversed"] and (a["i"], a["j"]) == (b["j"], b["i"])
    np.testing.assert_allclose(
        b["T_rel"].numpy(), se3_inverse(a["T_rel"].numpy().astype(float)), atol=1e-5
    )
    np.testing.assert_allclose(
        b["flow"].numpy(), flow_numpy(b["T_rel"].numpy().astype(float), GRID, "front"), atol=1e-3
    )
    assert torch.equal(a["images"][0], b["images"][1]) and torch.equal(a["K"], b["K"])


def test_frame_dataset_modes(root):
    fr = FrameDataset(root, sequences=["s1"], cameras=("cam_right",), size=(60, 96))
    assert len(fr) == len(Root(root)["s1"])
    it = fr[5]
    assert it["images"].shape == (1, 3, 60, 96) and it["frame"] == 5 and it["has_pose"]
    cons = FrameDataset(root, sequences=["s1"], mode="consecutive", stride=8, image_dtype="float32")
    it = cons[2]
    assert (
        it["images"].shape[0] == 2
        and it["images"].dtype == torch.float32
        and it["j"] - it["i"] == 8
    )
    seq = Root(root)["s1"]
    np.testing.assert_allclose(
        it["T_rel"].numpy(), se3_inverse(seq.T_map_ego[it["j"]]) @ seq.T_map_ego[it["i"]], atol=1e-5
    )


def test_wrong_stride_and_split_are_clear_errors(root):
    with pytest.raises(PairsError, match="stride 8, not 4"):
        make(root, stride=4)
    with pytest.raises(LayoutError, match="no sequence .* is in split 'train'"):
        PairDataset(root, split="train")


@pytest.mark.parametrize(
    ("src", "dst", "factor"),
    [
        ((1152, 720), (360, 576), 2),
        ((1152, 720), (224, 384), 2),
        ((1152, 720), (90, 144), 8),
        ((1151, 720), (360, 575), 1),
    ],
)
def test_reduced_decode_keeps_intrinsics_exact(src, dst, factor):
    """A blob at a known sub-pixel spot lands where the resized K says."""
    from zjhvo.calibration import CameraCalibration

    w, h = src
    cx, cy = 401.3, 257.8
    yy, xx = np.mgrid[0:h, 0:w]
    img = (255 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 12.0**2))).astype(np.uint8)
    ok, jpg = cv2.imencode(".jpg", np.dstack([img] * 3), [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert reduced_factor(src, dst) == factor
    out = decode_resized(jpg.tobytes(), src, dst)[..., 0].astype(float)
    assert out.shape == dst
    out[out < 20] = 0
    yy, xx = np.mgrid[0 : dst[0], 0 : dst[1]]
    got = (np.sum(xx * out) / out.sum(), np.sum(yy * out) / out.sum())
    cam = CameraCalibration(
        "c", w, h, [[500, 0, cx], [0, 500, cy], [0, 0, 1]], [0] * 5, "plumb_bob", np.eye(4)
    )
    k = cam.resized(dst[1], dst[0]).K
    assert abs(got[0] - k[0, 2]) < 0.05 and abs(got[1] - k[1, 2]) < 0.05


def test_photometric_augment_keeps_geometry(root):
    ds = make(root)
    b = collate([ds[0], ds[1]])
    aug = PhotometricAugment(p=1.0)
    out = aug(b["images"])
    assert out.shape == b["images"].shape and out.dtype == torch.float32
    assert float(out.min()) >= 0 and float(out.max()) <= 1
    assert not torch.allclose(out, b["images"].float() / 255)
    # float images in [0, 1] are jittered as they are, not divided by 255 again: the same draw
    # gives the same output as from the uint8 images
    torch.manual_seed(3)
    from_uint8 = aug(b["images"])
    torch.manual_seed(3)
    from_float = aug(b["images"].float() / 255)
    torch.testing.assert_close(from_float, from_uint8)
    assert abs(float(from_float.mean()) - float(b["images"].float().mean() / 255)) < 0.1


def test_item_flow_equals_the_batched_renderer(root):
    from zjhvo.flow.render import flow_and_mask

    ds = make(root, flow_camera="cam_front_left")
    cam = Root(root)["s0"].calibration["cam_front_left"]
    for idx in range(0, len(ds), 9):
        it = ds[idx]
        f, v = flow_and_mask(
            it["T_rel"].double()[None],
            GRID,
            "front",
            cam
            if it["sequence"] == "s0"
            else Root(root)[it["sequence"]].calibration["cam_front_left"],
        )
        np.testing.assert_allclose(it["flow"].numpy(), f[0].numpy(), atol=1e-4)
        assert torch.equal(it["flow_valid"], v[0])


@pytest.mark.parametrize("image_dtype", ["uint8", "float32"])
def test_batched_fetch_equals_collated_items(root, image_dtype):
    ds = make(root, image_dtype=image_dtype, flow_camera="cam_left", reverse_prob=0.5)
    keys = [(k, 3) for k in (0, 5, 9, 2)]
    a = collate([ds[k] for k in keys])
    b = collate(ds.__getitems__(keys))
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
        else:
            assert a[k] == b[k], k
    from torch.utils.data import default_collate

    c = default_collate(list(ds.__getitems__(keys)))  # any collate function still works
    assert torch.equal(c["images"], b["images"]) and c["sequence"] == b["sequence"]
    raw = Root(root)  # and the batch against the tables and the stored JPEGs themselves
    for n, (s, i, j) in enumerate(
        zip(b["sequence"], b["i"].tolist(), b["j"].tolist(), strict=True)
    ):
        seq = raw[s]
        T_rel = np.linalg.inv(seq.T_map_ego[j]) @ seq.T_map_ego[i]
        np.testing.assert_allclose(b["T_rel"][n].numpy(), T_rel, atol=1e-5)
        for f, frame in enumerate((i, j)):
            ref = cv2.resize(seq.image("cam_left", frame), (96, 60), interpolation=cv2.INTER_AREA)
            got = b["images"][n, f, 1].permute(1, 2, 0).numpy()
            got = got if got.dtype == np.uint8 else np.round(got * 255).astype(np.uint8)
            assert np.abs(got.astype(int) - ref).mean() < 3


def _epoch_items(ds, epochs, **loader_kw):
    """``{epoch: sorted (sequence, i, j)}`` with ``set_epoch`` called before each epoch."""
    sampler = loader_kw.pop("sampler", None)
    loader = DataLoader(ds, batch_size=4, collate_fn=collate, sampler=sampler, **loader_kw)
    out = {}
    for e in epochs:
        ds.set_epoch(e)
        out[e] = sorted(_ids(loader))
    return out


@pytest.mark.parametrize(
    "workers,persistent,use_sampler",
    [(2, True, False), (2, False, False), (2, True, True), (4, True, False)],
)
def test_set_epoch_reaches_persistent_workers(root, workers, persistent, use_sampler):
    epochs = (0, 1, 2, 5)
    ref = _epoch_items(make(root), epochs, num_workers=0)
    assert len({tuple(v) for v in ref.values()}) == len(epochs)  # the draw changes with the epoch
    ds = make(root)
    kw = dict(num_workers=workers, persistent_workers=persistent)
    if use_sampler:
        kw["sampler"] = PairSampler(ds, shuffle=True, seed=9)
    got = _epoch_items(ds, epochs, **kw)
    assert got == ref


def test_pair_sampler_shares_the_dataset_epoch(root):
    ds = make(root)
    s = PairSampler(ds, shuffle=False)
    s.set_epoch(3)
    assert ds.epoch == 3 and {e for _, e in s} == {3}
    ds.set_epoch(4)
    assert s.epoch == 4
    with pytest.raises(ValueError, match="epoch"):
        ds.set_epoch(-1)


def test_a_sampler_with_its_own_epoch_is_reported(root, caplog):
    ds = make(root)
    s = PairSampler(len(ds), shuffle=False)  # not given the dataset: its own epoch
    ds.set_epoch(3)
    with caplog.at_level("WARNING"):
        ds.__getitems__([next(iter(s))])
    assert "PairSampler(dataset)" in caplog.text
