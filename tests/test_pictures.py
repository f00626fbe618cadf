"""Pictures that tell the truth: the flow preview's verdict and figure, pairs_stats.png, demo.png.

The verdict is tested on images rendered from the synthetic rig at known poses (the demo's
texture, and a texture too fine for 0.8 m cells); the figures by the matplotlib objects they hold.
"""

from __future__ import annotations

import types
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from zjhvo.flow import BevGrid  # noqa: E402
from zjhvo.flow.export import FlowExportOptions, preview_figure, render_flow  # noqa: E402
from zjhvo.flow.verdict import judge_flow  # noqa: E402
from zjhvo.geometry import planar_T, relative_pose  # noqa: E402
from zjhvo.synth.rig import default_rig_calibration, ground_texture, render_view  # noqa: E402

CAM = default_rig_calibration(192, 120)["cam_front_left"]
POSE_I = planar_T(0.0, 0.0, 0.0)
POSE_J = planar_T(0.3, 0.02, np.radians(4.0))  # 0.3 m forward, 4 deg left
T_TRUE = relative_pose(POSE_I, POSE_J)


def _fine_texture(half: float = 15.0, res: float = 0.02, block: float = 0.05) -> object:
    """A ground texture of 5 cm blocks only (no lines, no large blobs): 0.8 m cells average it
    flat, 0.2 m cells resolve it (what ``render_view`` reads: ``image`` and ``A_map_tex``)."""
    n, m = round(2 * half / res), round(2 * half / block)
    small = np.random.default_rng(0).random((m, m, 3)).astype(np.float32)
    img = (cv2.resize(small, (n, n), interpolation=cv2.INTER_LINEAR) * 235 + 10).astype(np.uint8)
    A = np.array([[res, 0, -half], [0, -res, half], [0, 0, 1]])
    return types.SimpleNamespace(image=img, A_map_tex=A)


def _views(tex: object) -> tuple[np.ndarray, np.ndarray]:
    return tuple(render_view(tex, CAM, P)[..., ::-1].copy() for P in (POSE_I, POSE_J))  # type: ignore[return-value]


@pytest.fixture(scope="module")
def demo_views() -> tuple[np.ndarray, np.ndarray]:
    return _views(ground_texture(27.0, 0.02, 1))  # the demo's texture (radius 12 m + 15, seed 1)


@pytest.fixture(scope="module")
def fine_views() -> tuple[np.ndarray, np.ndarray]:
    return _views(_fine_texture())


def test_a_correct_pair_passes_at_the_default_grid(demo_views):
    """0.8 m cells, exact pose: PASS (before: FAIL, zero x0.6, the horizon and the sky scored)."""
    v, _ = judge_flow(*demo_views, T_TRUE, CAM, BevGrid())
    assert v.status == "pass" and v.passed, v.message
    assert v.message.startswith("PASS") and v.check.ratios()["zero"] >= 1.2
    assert v.nudge is not None and v.nudge.ratio < 1.0  # every nearby pose fits worse


@pytest.mark.parametrize(
    "error",
    [planar_T(0, 0, np.radians(3.0)), planar_T(0, 0, np.radians(-3.0)), planar_T(0.3, 0, 0)],
    ids=["yaw+3deg", "yaw-3deg", "x+0.3m"],
)
@pytest.mark.parametrize("texture", ["demo_views", "fine_views"])
def test_a_wrong_pose_fails_saying_the_flow_disagrees(request, texture, error):
    views = request.getfixturevalue(texture)
    v, _ = judge_flow(*views, error @ T_TRUE, CAM, BevGrid())
    assert v.status == "fail" and not v.passed, v.message
    assert "FAIL: the flow disagrees with the images" in v.message
    assert "check calibration and poses" in v.message and v.suggested_resolution_m is None


def test_a_grid_too_coarse_for_the_texture_says_so_with_the_resolution(fine_views):
    v, _ = judge_flow(*fine_views, T_TRUE, CAM, BevGrid())
    assert v.status == "coarse" and v.passed, v.message  # the flow is right: not a FAIL
    r = v.suggested_resolution_m
    assert r is not None and 0.025 <= r < 0.8
    assert v.message.startswith(f"PASS: the flow agrees with the images at {r:g} m cells")
    assert "too coarse for this scene's texture" in v.message
    assert f"--resolution-m {r:g}" in v.message and "disagrees" not in v.message
    # and the suggestion holds: at that resolution the same pair passes
    v2, _ = judge_flow(*fine_views, T_TRUE, CAM, BevGrid(128, r))
    assert v2.status == "pass", v2.message


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> dict:
    from zjhvo.demo import run_demo

    d = tmp_path_factory.mktemp("demo") / "zjhvo-demo"
    return run_demo(d, seconds=2.0, width=192, height=120, echo=lambda s: None)


def _colorbars(fig) -> list:
    return [a for a in fig.axes if a.get_label() == "<colorbar>"]


def test_preview_figure_draws_metres_the_legend_and_a_residual_colour_bar(demo):
    from zjhvo.layout.root import Root

    ds = Root(demo["root"])
    name = next(iter(ds)).name
    fig, verdict = preview_figure(ds, name, 0, 16, FlowExportOptions())
    try:
        assert verdict.status == "pass", verdict.message
        flow_ax, resid_ax = fig.axes[2], fig.axes[5]
        assert "metres" in flow_ax.get_xlabel() and "metres forward" in flow_ax.get_ylabel()
        assert flow_ax.child_axes and flow_ax.child_axes[0].images  # the colour-wheel inset
        assert "rim" in flow_ax.child_axes[0].get_xlabel()
        (cb,) = _colorbars(fig)
        assert "BEV_i" in cb.get_ylabel() and cb.get_ylim() == (0.0, 60.0)
        assert resid_ax.get_title().startswith("PASS")
        assert verdict.message in fig.texts[0].get_text().replace("\n", " ")
        # the residual panel is zoomed to the scored cells, not the whole 102 m grid
        assert np.ptp(resid_ax.get_xlim()) < 0.5 * BevGrid().extent_m
    finally:
        plt.close(fig)


def test_rerunning_render_flow_replaces_the_earlier_previews(demo, tmp_path):
    out = tmp_path / "flow.h5"
    opt = FlowExportOptions(BevGrid(32, 0.2), pairs=6)
    render_flow(demo["root"], out, opt, png=3, progress=False)
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        f"flow_preview_{k:03d}.png" for k in range(3)
    ]
    (tmp_path / "other_preview_005.png").write_bytes(b"not ours")
    res = render_flow(demo["root"], out, opt, png=1, progress=False)
    assert sorted(p.name for p in tmp_path.glob("flow_preview_*.png")) == ["flow_preview_000.png"]
    assert (tmp_path / "other_preview_005.png").exists()
    assert res["checks"][0]["status"] in ("pass", "coarse", "fail")
    render_flow(demo["root"], out, opt, png=0, progress=False)
    assert not list(tmp_path.glob("flow_preview_*.png"))


def _straight_stats(n: int):
    from zjhvo.pairs.build import _PairStats

    st = _PairStats(n)
    st.hist["standard"][0][:4] = [40, 20, 5, 1]
    st.hist["standard"][1][:20] = np.arange(20)
    return st  # no high-rotation partner anywhere: n_high is all zero


def test_pairs_stats_of_a_straight_path_is_a_square_map_with_titles_and_units():
    from zjhvo.pairs.stats_plot import MAX_TICKS, MIN_SPAN_M, pair_stats_figure

    n = 160
    frames = {
        "x": np.linspace(3.0, 13.0, n),
        "y": np.full(n, -2.0) + 1e-4 * np.sin(np.arange(n)),
        "frame": np.arange(n),
        "has_pose": np.ones(n, bool),
    }
    fig = pair_stats_figure(frames, "straight", _straight_stats(n), stride=8)
    try:
        yaw_ax, dist_ax, map_ax = fig.axes[:3]
        assert yaw_ax.get_title() and dist_ax.get_title()
        assert yaw_ax.get_xlabel() == "|yaw| (deg)" and dist_ax.get_xlabel() == "distance (m)"
        assert yaw_ax.get_ylabel() == "pairs" and dist_ax.get_ylabel() == "pairs"
        assert map_ax.get_aspect() == 1.0
        (x0, x1), (y0, y1) = map_ax.get_xlim(), map_ax.get_ylim()
        assert x1 - x0 == pytest.approx(y1 - y0) and y1 - y0 >= MIN_SPAN_M
        assert x0 <= 3.0 and x1 >= 13.0 and y0 < -2.0 < y1
        for axis, (lo, hi) in ((map_ax.xaxis, (x0, x1)), (map_ax.yaxis, (y0, y1))):
            shown = [t for t in axis.get_majorticklocs() if lo <= t <= hi]
            assert 3 <= len(shown) <= MAX_TICKS + 1
        (cb,) = _colorbars(fig)
        assert cb.get_ylim()[0] == 0.0 and cb.get_ylim()[1] >= 1.0
        assert "partners" in cb.get_ylabel()
        assert "no frame has a high-rotation partner" in map_ax.get_title()
        assert map_ax.get_xlabel() == "x (m)" and map_ax.get_ylabel() == "y (m)"
    finally:
        plt.close(fig)


def test_the_demo_writes_pairs_stats_as_the_layout_says(demo):
    from zjhvo.layout import checksums_match
    from zjhvo.layout.root import Root

    seq = next(iter(Root(demo["root"])))
    png = Path(seq.dir) / "pairs_stats.png"
    assert png.is_file() and png.stat().st_size > 5_000
    assert checksums_match(seq.dir, ["pairs.parquet", "pairs_stats.png"])


def test_the_demo_flow_panel_has_metre_axes_and_the_wheel_legend(demo):
    from zjhvo.demo import demo_figure
    from zjhvo.flow.viz import region_extent_m

    fig = demo_figure(demo["root"], demo)
    try:
        (ax,) = [a for a in fig.axes if a.get_title().startswith("BEV flow")]
        assert ax.axison and "metres" in ax.get_xlabel() and "forward" in ax.get_ylabel()
        ext = region_extent_m(demo["grid"], demo["region"])
        assert ax.get_xlim() == pytest.approx(ext[:2]) and ax.get_ylim() == pytest.approx(ext[2:])
        assert len(ax.get_xticks()) >= 3
        assert ax.child_axes and ax.child_axes[0].images  # the colour wheel
        assert "m" in ax.child_axes[0].get_xlabel()  # its rim in cells and metres
        assert any(ln.get_marker() == "^" for ln in ax.lines)  # the ego marker
    finally:
        plt.close(fig)


def test_previews_show_the_pairs_that_turn_most_first_then_spread():
    from zjhvo.flow.export import preview_pairs

    yaw = np.array([0.0, 0.0, 0.1, 0.4, 0.0, 0.2, 0.3, 0.0, 0.05, 0.0])
    picks = preview_pairs(yaw, 3)
    assert picks[0] == 3  # the largest turn, where the wrong convention's flow shows
    assert len(set(picks)) == 3 and all(yaw[k] > 0 for k in picks)  # the turning half
    assert preview_pairs(yaw, 0) == [] and preview_pairs(np.zeros(0), 2) == []
    assert sorted(preview_pairs(yaw[:2], 2)) == [0, 1]
