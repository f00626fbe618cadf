"""BEV flow: exact against a direct transcription of DESIGN, masks, regions, the image proof, export."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import ProfileError, ShapeError
from zjhvo.flow import BevGrid, flow_mask, flow_numpy, flow_torch
from zjhvo.flow.export import FlowExportOptions, render_flow
from zjhvo.flow.ipm import photometric_check
from zjhvo.flow.render import flow_and_mask
from zjhvo.geometry import make_T, planar_T, relative_pose
from zjhvo.layout.root import Root
from zjhvo.pairs import build_pairs

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def transcription(T, grid):
    """DESIGN's formula, cell by cell (``paper``; ``top-view``: p_y = (o_x - u) r, u' = o_x - p'_y / r)."""
    n, r, ox, oy = grid.size, grid.resolution_m, grid.o_x, grid.o_y
    top = grid.convention == "top-view"
    out = np.zeros((2, n, n))
    for v in range(n):
        for u in range(n):
            p = np.array([(oy - v) * r, ((ox - u) if top else (u - ox)) * r, 0.0, 1.0])
            q = T @ p
            out[0, v, u] = (ox - q[1] / r if top else ox + q[1] / r) - u
            out[1, v, u] = oy - q[0] / r - v
    return out


def random_T(rng, planar=False):
    if planar:
        return planar_T(*rng.normal(0, 1.5, 2), rng.uniform(-np.pi, np.pi))
    q = rng.normal(size=4)
    return make_T(rng.normal(0, 2, 3), q / np.linalg.norm(q))


@pytest.mark.parametrize("convention", ["paper", "top-view"])
@pytest.mark.parametrize("planar", [True, False])
def test_flow_equals_the_formula(planar, convention):
    rng = np.random.default_rng(1)
    grid = BevGrid(24, 0.3, convention=convention)
    for _ in range(5):
        T = random_T(rng, planar)
        ref = transcription(T, grid)
        assert np.abs(flow_numpy(T, grid) - ref).max() < 1e-4
        assert np.abs(flow_torch(torch.tensor(T)[None], grid)[0].numpy() - ref).max() < 1e-4


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_flow_torch_batched_device_dtype(device, dtype):
    rng = np.random.default_rng(2)
    grid = BevGrid(128, 0.8)
    T = np.stack([random_T(rng) for _ in range(8)])
    f = flow_torch(torch.tensor(T, dtype=dtype, device=device), grid)
    assert f.shape == (8, 2, 128, 128) and f.dtype == dtype and f.device.type == device
    assert np.abs(f.double().cpu().numpy() - flow_numpy(T, grid, dtype=np.float64)).max() < 1e-4


def test_identity_is_zero_flow_and_regions_are_crops():
    grid = BevGrid(64, 0.1)
    assert np.abs(flow_numpy(np.eye(4), grid)).max() < 1e-9
    T = planar_T(0.3, -0.2, 0.1)
    full = flow_numpy(T, grid)
    front = flow_numpy(T, grid, "front")
    rows, cols = grid.region("front").slices
    assert front.shape == (2, 32, 32)
    np.testing.assert_array_equal(front, full[:, rows, cols])
    with pytest.raises(ProfileError, match="unknown BEV region"):
        grid.region("left")
    half = grid.resized(32)
    assert half.extent_m == pytest.approx(grid.extent_m) and half.resolution_m == pytest.approx(0.2)
    with pytest.raises(ShapeError):
        flow_numpy(np.eye(3), grid)


@pytest.mark.parametrize("origin", [None, (16.0, 60.0)])
@pytest.mark.parametrize("convention", ["paper", "top-view"])
def test_a_resized_grid_covers_the_same_ground(origin, convention):
    """Resized from 64 to 16 cells, a grid covers the same ground (DESIGN: x = (o_y - v) r,
    y = sign (u - o_x) r over cells 0..size), whatever its origin: a centred grid stays centred,
    an ego near the bottom edge stays there; small cell (u, v) is the ground point of big cell
    (4u, 4v)."""
    from zjhvo.flow import ground_points

    def box(g: BevGrid) -> np.ndarray:
        ys = sorted(g.sign * (u - g.o_x) * g.resolution_m for u in (0, g.size))
        return np.array([(g.o_y - g.size) * g.resolution_m, g.o_y * g.resolution_m, *ys])

    big = BevGrid(64, 0.25, origin, convention)
    small = big.resized(16)
    assert small.resolution_m == pytest.approx(1.0)
    np.testing.assert_allclose(box(small), box(big))
    pb, ps = ground_points(big).numpy(), ground_points(small).numpy()
    np.testing.assert_allclose(ps, pb[::4, ::4], atol=1e-12)


def test_forward_motion_moves_cells_down():
    # robot drives 1 m forward: a ground point ahead comes 1 m closer, i.e. down the grid
    grid = BevGrid(32, 0.5)
    T_rel = relative_pose(planar_T(0, 0, 0), planar_T(1.0, 0, 0))
    f = flow_numpy(T_rel, grid)
    assert np.allclose(f[1], 2.0) and np.allclose(f[0], 0.0)


def test_mask_marks_targets_inside_the_region():
    grid = BevGrid(16, 1.0)
    T = relative_pose(planar_T(0, 0, 0), planar_T(4.0, 0, 0))  # 4 cells down
    f = torch.as_tensor(flow_numpy(T, grid))[None]
    valid = flow_mask(f, grid)[0]
    assert valid[:12].all() and not valid[12:].any()


def test_camera_footprint_mask():
    from zjhvo.synth import default_rig_calibration

    cam = default_rig_calibration(192, 120)["cam_front_left"]
    grid = BevGrid(40, 0.1)
    T = torch.as_tensor(relative_pose(planar_T(0, 0, 0), planar_T(0.2, 0, 0)))[None]
    _, v_grid = flow_and_mask(T, grid)
    _, v_cam = flow_and_mask(T, grid, camera=cam)
    assert v_cam.sum() < v_grid.sum() and (v_cam <= v_grid).all()
    assert not v_cam[0, 20:].any()  # nothing behind the robot is seen by the front camera
    assert v_cam[0, :20].any()


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    from zjhvo.synth import RigOptions, synthesize

    d = tmp_path_factory.mktemp("flow")
    synthesize(
        d / "r.mcap", "mcap-ros2", RigOptions(duration_s=27.0, width=384, height=240, seed=2)
    )  # turns at 20 s
    convert([d / "r.mcap"], d / "out", ConvertOptions(progress=False))
    build_pairs(d / "out", progress=False, plots=False)
    return d / "out"


@pytest.mark.parametrize("convention", ["paper", "top-view"])
def test_true_flow_explains_the_images(converted, convention):
    seq = next(iter(Root(converted)))
    cam = seq.calibration["cam_front_left"]
    grid = BevGrid(64, 0.05, convention=convention)
    moved, turned = 0, []
    for i, j in [(16, 24), (40, 48), (80, 96), (120, 136), (200, 208)]:
        T = relative_pose(seq.T_map_ego[i], seq.T_map_ego[j])
        if np.hypot(T[0, 3], T[1, 3]) < 0.05 and abs(np.arctan2(T[1, 0], T[0, 0])) < np.radians(2):
            continue  # the robot stood still: every convention agrees
        moved += 1
        chk, _ = photometric_check(
            seq.image(cam.name, i), seq.image(cam.name, j), T, cam, grid, "front"
        )
        assert chk.cells > 100
        r = chk.ratios()
        assert r["zero"] > 2.0 and r["inverted"] > 2.0 and r["swapped"] > 1.5, (i, j, chk)
        assert chk.verdict()[0], chk.verdict()
    assert moved >= 3
    # while turning, the other convention's flow (a mirror image) must lose against the images
    for i in range(0, len(seq) - 3, 3):
        T = relative_pose(seq.T_map_ego[i], seq.T_map_ego[i + 3])
        if abs(np.degrees(np.arctan2(T[1, 0], T[0, 0]))) < 3 or len(turned) >= 3:
            continue
        chk, _ = photometric_check(
            seq.image(cam.name, i), seq.image(cam.name, i + 3), T, cam, grid, "front"
        )
        if chk.cells > 100:
            turned.append(chk.ratios()["mirrored"])
    assert len(turned) >= 2 and min(turned) > 1.3, turned


def test_conventions_are_mirror_images():
    T = planar_T(0.3, 0.2, 0.1)
    a = flow_numpy(T, BevGrid(16, 0.1))
    b = flow_numpy(T, BevGrid(16, 0.1, convention="top-view"))
    # mirroring the grid's columns maps one convention onto the other (u -> 2 o_x - u)
    np.testing.assert_allclose(b[0, :, 1:][:, ::-1], -a[0, :, 1:], atol=1e-5)
    np.testing.assert_allclose(b[1, :, 1:][:, ::-1], a[1, :, 1:], atol=1e-5)
    with pytest.raises(ProfileError, match="convention"):
        BevGrid(16, 0.1, convention="sideways")


def test_verdict_says_when_zero_flow_wins():
    from zjhvo.flow.ipm import PhotometricCheck

    ok, why = PhotometricCheck(true=10.0, zero=6.0, inverted=12.0, swapped=11.0, cells=50).verdict()
    assert not ok and why.startswith("FAIL") and "zero x0.6" in why and "--resolution-m" in why
    ok, why = PhotometricCheck(true=2.0, zero=9.0, inverted=12.0, swapped=11.0, cells=50).verdict()
    assert ok and why.startswith("PASS")
    assert not PhotometricCheck(float("nan"), 1.0, 1.0, 1.0, 0).verdict()[0]


def test_render_flow_picks_its_pairs_by_seed(converted, tmp_path):
    """--pairs N draws N of the sequence's pairs with --seed: the same seed, the same pairs (a
    re-run is reproducible), another seed, another draw; always in sequence/anchor order."""

    def picked(seed: int, name: str) -> list[tuple[int, int]]:
        opt = FlowExportOptions(BevGrid(8, 1.0), pairs=6, seed=seed)
        render_flow(converted, tmp_path / name, opt, png=0, progress=False)
        with h5py.File(tmp_path / name) as h:
            return list(zip(h["i"][:].tolist(), h["j"][:].tolist(), strict=True))

    a, b, c = picked(0, "a.h5"), picked(0, "b.h5"), picked(1, "c.h5")
    assert a == b and a != c
    assert a == sorted(a) and c == sorted(c)


def test_render_flow_export(converted, tmp_path):
    opt = FlowExportOptions(BevGrid(32, 0.2), "front", pairs=40, camera="cam_front_left")
    res = render_flow(converted, tmp_path / "flow.h5", opt, png=1, progress=False)
    assert res["pairs"] == 40 and len(res["previews"]) == 1
    seq = next(iter(Root(converted)))
    with h5py.File(tmp_path / "flow.h5") as h:
        assert (
            h.attrs["schema_version"] == 2
            and h.attrs["region"] == "front"
            and h.attrs["size"] == 32
        )
        assert h["flow"].shape == (40, 2, 16, 16) and h["flow"].dtype == np.float32
        assert h["valid"].shape == (40, 16, 16) and h["valid"].dtype == bool
        for k in (0, 17, 39):
            assert h["sequence"][k].decode() == seq.name
            T = relative_pose(seq.T_map_ego[h["i"][k]], seq.T_map_ego[h["j"][k]])
            np.testing.assert_allclose(h["flow"][k], flow_numpy(T, opt.grid, "front"), atol=1e-4)
        keys = list(zip(h["i"][:], h["j"][:], strict=True))
        assert len(set(keys)) == 40
    assert not list(tmp_path.glob(".*partial"))
