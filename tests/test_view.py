"""``zjhvo view``: .rrd files written headlessly and read back with Rerun's own reader."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import converted_recording

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from zjhvo import Root  # noqa: E402
from zjhvo.cli import main  # noqa: E402
from zjhvo.conversion.convert import ConvertOptions, convert  # noqa: E402
from zjhvo.errors import ZjhvoError  # noqa: E402
from zjhvo.evaluation.trajectory import Trajectory  # noqa: E402
from zjhvo.flow.grid import BevGrid  # noqa: E402
from zjhvo.view import ViewOptions, view  # noqa: E402


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    from zjhvo.synth import Faults

    d = tmp_path_factory.mktemp("view")
    faults = Faults(loc_gap_s=(1.5, 0.8))  # frames without a pose
    return converted_recording(
        d / "rec.mcap", d / "data", faults, pairs=True, duration_s=4.0, width=192, height=120
    )


def rows(path: Path) -> dict[str, list[dict]]:
    """Every temporal row of every entity of an .rrd, by entity path (static rows apart, under
    ``"static:" + path``)."""
    out: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream():
        key = ("static:" if ch.is_static else "") + ch.entity_path
        out.setdefault(key, []).extend(ch.to_record_batch().to_pylist())
    return out


def test_a_sequence_goes_into_an_rrd_as_stored(root: Path, tmp_path: Path) -> None:
    seq = Root(root)["rec"]
    out = tmp_path / "v.rrd"
    s = view(root, "rec", ViewOptions(save=out))
    assert s.frames == len(seq) and out.is_file()
    assert not list(tmp_path.glob(".*tmp*"))  # written under a temporary name, renamed
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask
    r = rows(out)
    for cam in seq.cameras:
        imgs = [x for x in r[f"/map/ego/{cam}/image"] if x.get("EncodedImage:blob")]
        assert len(imgs) == len(seq) == s.images[cam]
        k = len(seq) // 2
        row = next(x for x in imgs if x["frame"] == k)
        assert bytes(row["EncodedImage:blob"][0]) == bytes(seq.encoded(cam, k))
        assert row["EncodedImage:media_type"] == ["image/jpeg"]
        assert int(row["stamp"].value) == int(seq.t_ns[k])
        pin = r[f"static:/map/ego/{cam}/image"][0]
        np.testing.assert_allclose(
            np.array(pin["Pinhole:image_from_camera"][0]).reshape(3, 3).T,
            seq.calibration[cam].K,
            rtol=1e-6,
        )
        mount = r[f"static:/map/ego/{cam}"][0]
        np.testing.assert_allclose(
            mount["Transform3D:translation"][0], seq.calibration[cam].T_ego_cam[:3, 3], atol=1e-6
        )
    # the pose of a frame is the one of frames.parquet (relative to the logged origin)
    f = seq.frames
    posed = np.flatnonzero(f["has_pose"])
    origin = np.array([f["x"][posed[0]], f["y"][posed[0]], f["z"][posed[0]]])
    assert s.origin == origin.tolist()
    ego = {x["frame"]: x for x in r["/map/ego"]}
    assert set(ego) == set(posed.tolist())  # no pose logged where there is none
    k = int(posed[len(posed) // 2])
    np.testing.assert_allclose(
        ego[k]["Transform3D:translation"][0],
        [f["x"][k] - origin[0], f["y"][k] - origin[1], f["z"][k] - origin[2]],
        atol=1e-5,
    )
    q = np.array(ego[k]["Transform3D:quaternion"][0])
    q0 = np.array([f["qx"][k], f["qy"][k], f["qz"][k], f["qw"][k]])
    assert min(np.abs(q - q0).max(), np.abs(q + q0).max()) < 1e-6
    status = {x["frame"]: x["Scalars:scalars"][0] for x in r["/status/has_pose"]}
    assert [k for k, v in status.items() if v == 0] == np.flatnonzero(~f["has_pose"]).tolist()
    assert len(r["/status/log"]) == int((~f["has_pose"]).sum()) > 0
    assert len(r["static:/map/localisation"][0]["Points3D:positions"]) == len(seq.poses["t_ns"])
    # pairs: lines at every anchor, two kinds; the flow of the first pair
    assert s.anchors == len(r["/map/pairs/high"]) == len(r["/map/pairs/standard"]) > 0
    assert s.flow is not None and "static:/bev/flow" in r and "static:/bev/arrows" in r
    assert len(RrdReader(out).blueprints()) == 1  # the first layout travels with the file


def test_frame_range_every_and_cameras(root: Path, tmp_path: Path) -> None:
    out = tmp_path / "part.rrd"
    s = view(root, "rec", ViewOptions(save=out, start=5, stop=40, every=3, cameras=("cam_left",)))
    r = rows(out)
    imgs = [x["frame"] for x in r["/map/ego/cam_left/image"] if x.get("EncodedImage:blob")]
    assert imgs == list(range(5, 40, 3)) and s.frames == len(imgs)
    assert not any("cam_front_left" in k for k in r)
    with pytest.raises(ZjhvoError, match="cameras"):
        view(root, "rec", ViewOptions(save=out, cameras=("cam_nowhere",)))


def test_the_default_flow_pair_is_the_first_anchors_first_high_partner(
    root: Path, tmp_path: Path
) -> None:
    """Without --flow the viewer shows the first anchor shown that has a partner, with its first
    high-rotation partner (else its first standard one), read here from pairs.parquet itself."""
    import pyarrow.parquet as pq

    t = pq.read_table(root / "rec" / "pairs.parquet").to_pylist()
    for start in (0, 20):
        shown = [r for r in t if r["i"] >= start]
        a = min(r["i"] for r in shown)
        high = [r["j"] for r in shown if r["i"] == a and r["kind"] == "high"]
        standard = [r["j"] for r in shown if r["i"] == a and r["kind"] == "standard"]
        want = (a, (high or standard)[0])
        s = view(root, "rec", ViewOptions(save=tmp_path / "f.rrd", start=start))
        assert s.flow is not None and (s.flow["i"], s.flow["j"]) == want, (start, want)
    # the anchors shown first have partners of both kinds: the order high, standard matters
    assert {r["kind"] for r in t if r["i"] == min(r["i"] for r in t)} == {"high", "standard"}


def test_flow_follows_the_chosen_convention(root: Path, tmp_path: Path) -> None:
    seq = Root(root)["rec"]
    pair = (0, 20)
    imgs = {}
    for conv in ("paper", "top-view"):
        out = tmp_path / f"{conv}.rrd"
        view(root, "rec", ViewOptions(save=out, flow=pair, grid=BevGrid(32, 0.1, convention=conv)))
        r = rows(out)
        imgs[conv] = np.array(r["static:/bev/flow"][0]["Image:buffer"][0], np.uint8)
        arrows = r["static:/bev/arrows"][0]
        assert len(arrows["Arrows2D:vectors"]) > 0
    assert not np.array_equal(imgs["paper"], imgs["top-view"])  # mirrored about the x axis
    no_pose = int(np.flatnonzero(~seq.has_pose)[0])
    with pytest.raises(ZjhvoError, match="no pose"):
        view(root, "rec", ViewOptions(save=tmp_path / "x.rrd", flow=(0, no_pose)))


def test_a_prediction_is_aligned_and_its_error_plotted(root: Path, tmp_path: Path) -> None:
    seq = Root(root)["rec"]
    ok = seq.has_pose
    T = seq.T_map_ego[ok].copy()
    T[:, :3, 3] += np.array([5.0, -3.0, 0.0])  # off by a constant: SE(3) alignment removes it
    T[:, 0, 3] += np.linspace(0, 0.2, len(T))  # plus a drift that stays
    pred = tmp_path / "pred.tum"
    Trajectory(np.asarray(seq.t_ns)[ok], T, "pred").write_tum(pred)
    out = tmp_path / "pred.rrd"
    s = view(root, "rec", ViewOptions(save=out, pred=pred, pairs=False))
    r = rows(out)
    err = [x["Scalars:scalars"][0] for x in r["/errors/position_m"]]
    assert len(err) == s.prediction_poses == int(ok.sum())
    assert max(err) < 0.2 and max(err) > 0.01  # the constant is gone, the drift is not
    assert "static:/map/pred/path" in r and len(r["/map/pred/ego"]) == len(err)
    assert "/map/pairs/high" not in r


def test_a_camera_frame_kitti_prediction_is_placed_as_eval_places_it(
    root: Path, tmp_path: Path
) -> None:
    """KITTI's format in camera axes, without stamps (one pose per frame, frames without a pose
    too): placed in the ego frame, paired by index, aligned: a perfect prediction has no error."""
    seq = Root(root)["rec"]
    ok = np.asarray(seq.has_pose)
    posed = np.flatnonzero(ok)
    fill = posed[np.clip(np.searchsorted(posed, np.arange(len(seq))), 0, posed.size - 1)]
    C = np.array([[0, 0, 1.0, 0], [-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])
    T = np.linalg.inv(C) @ seq.T_map_ego[fill] @ C
    T = np.linalg.inv(T[0]) @ T
    pred = tmp_path / "cam.txt"
    pred.write_text("".join(" ".join(f"{v:.9e}" for v in M[:3].ravel()) + "\n" for M in T))
    out = tmp_path / "cam.rrd"
    s = view(root, "rec", ViewOptions(save=out, pred=pred, pairs=False))
    err = [x["Scalars:scalars"][0] for x in rows(out)["/errors/position_m"]]
    assert s.prediction_poses == ok.sum() < len(seq) and max(err) < 1e-4


def test_cli_view_and_demo(root: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli.rrd"
    res = CliRunner().invoke(main, ["view", str(root), "--save", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["target"] == str(out) and doc["frames"] > 0
    res = CliRunner().invoke(main, ["view", str(root), "--save", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and ".rrd" in res.output
    res = CliRunner().invoke(main, ["view", str(root), "--stop", "1000", "--start", "999"])
    assert res.exit_code == 2
    d = tmp_path / "demo"
    res = CliRunner().invoke(main, ["demo", str(d), "--seconds", "5", "--view"])
    assert res.exit_code == 0, res.output
    assert (d / "demo.rrd").is_file() and "rerun " in res.output
    assert any(k.endswith("/image") for k in rows(d / "demo.rrd"))


def test_without_the_extra_view_says_how_to_install_it_and_nothing_else_imports_rerun(
    root: Path, tmp_path: Path
) -> None:
    code = f"""
import sys
sys.modules["rerun"] = None  # as if rerun-sdk were not installed
from zjhvo.cli import main
try:
    main(["view", {str(root)!r}, "--save", {str(tmp_path / "n.rrd")!r}])
except SystemExit as e:
    sys.exit(e.code)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 2 and 'pip install "zjhvo[view]"' in p.stderr
    code = f"""
import sys
import zjhvo, zjhvo.cli, zjhvo.datasets, zjhvo.evaluation.run, zjhvo.view.options
from zjhvo import PairDataset, Root
from zjhvo.validation import validate
validate({str(root)!r})
Root({str(root)!r})["rec"].image("cam_left", 0)
assert "rerun" not in sys.modules, "imported rerun"
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


def test_png_stores_go_through_as_png(tmp_path: Path) -> None:
    from published_formats import write_kitti

    truth = write_kitti(tmp_path / "src", "00", n=8)
    convert([tmp_path / "src"], tmp_path / "data", ConvertOptions(progress=False))
    s = view(tmp_path / "data", "kitti_00", ViewOptions(save=tmp_path / "k.rrd"))
    imgs = [
        x for x in rows(tmp_path / "k.rrd")["/map/ego/image_2/image"] if x.get("EncodedImage:blob")
    ]
    assert s.images["image_2"] == len(imgs) == 8
    assert imgs[3]["EncodedImage:media_type"] == ["image/png"]
    assert bytes(imgs[3]["EncodedImage:blob"][0]) == truth.cameras["image_2"].source_bytes[3]
    assert any("no pairs shown" in n for n in s.notes)  # build-pairs was not run
