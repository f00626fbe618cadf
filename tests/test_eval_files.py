"""Two trajectory files as evo's own TUM examples are (``test/data`` of evo: the TUM RGB-D
``freiburg1_xyz`` ground truth with ``rgbdslam`` and ``ORB_kf_mono`` estimates), evaluated with
no flag, as evo evaluates them:

- a hand-held camera in a motion-capture world: it moves along no single axis, so neither the
  ego nor the camera convention can be told, and none is needed: both files are one body in one
  world frame, scored as read; only what needs the ego axes (SE(2) ATE, the lateral error) is
  left out;
- the ground truth at 100 Hz runs before and after the estimate (mocap runs before and after the
  camera); the estimate runs at a rate of its own (30 Hz: a stride of 3.3 ground-truth poses),
  or is key frames at no rate at all;
- the files as TUM RGB-D writes them: ``#`` comment lines, space-separated rows of 8 columns.

ATE SE(3) and Sim(3) are checked against evo's ``ape`` on the same files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from zjhvo.cli import main
from zjhvo.evaluation import EvalOptions, evaluate

T0 = 1305031102.175304  # freiburg1_xyz's first ground-truth stamp


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices ``(N, 3, 3)`` (Shepperd's method)."""
    out = np.zeros((len(R), 4))
    for k, m in enumerate(R):
        t = np.trace(m)
        if t > 0:
            s = 2 * np.sqrt(1 + t)
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        else:
            i = int(np.argmax(np.diag(m)))
            j, n = (i + 1) % 3, (i + 2) % 3
            s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[n, n])
            q = [0.0, 0.0, 0.0, (m[n, j] - m[j, n]) / s]
            q[i] = s / 4
            q[j] = (m[j, i] + m[i, j]) / s
            q[n] = (m[n, i] + m[i, n]) / s
        out[k] = q
    return out


def _rot(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)`` about unit ``axis`` by ``angle (N,)`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.asarray(angle)[:, None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def hand_held(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(N, 3)`` and rotations ``(N, 3, 3)`` of a camera waved in all directions in a
    mocap world (z up), looking roughly along the world's -y, at times ``t`` (s)."""
    s = t - T0
    p = np.stack(
        [
            1.3 + 0.35 * np.sin(0.9 * s),
            0.6 + 0.25 * np.sin(0.7 * s + 1.0),
            1.5 + 0.2 * np.sin(1.1 * s + 2.0),
        ],
        1,
    )
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # optical z along world -y
    wobble = _rot(np.array([0.6, 0.0, 0.8]), 0.3 * np.sin(0.5 * s))
    return p, wobble @ base


def write_tum(path: Path, t: np.ndarray, p: np.ndarray, R: np.ndarray, comment: str) -> Path:
    q = _quat_xyzw(R)
    lines = [
        f"# {comment}",
        "# file: 'rgbd_dataset_freiburg1_xyz.bag'",
        "# timestamp tx ty tz qx qy qz qw",
    ]
    lines += [
        f"{tk:.4f} {x:.4f} {y:.4f} {z:.4f} {a:.4f} {b:.4f} {c:.4f} {d:.4f}"
        for tk, (x, y, z), (a, b, c, d) in zip(t, p, q, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def _estimate(t: np.ndarray, scale: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The camera's path seen from the estimate's own world (its first pose at the origin),
    ``scale`` times as long (a monocular estimate), with a slow drift."""
    rng = np.random.default_rng(seed)
    p, R = hand_held(t)
    W = R[0].T  # the estimate's world: the first camera pose
    rel_p = (p - p[0]) @ W.T
    drift = np.cumsum(rng.normal(0, 0.0015, (len(t), 3)), axis=0)
    return scale * (rel_p + drift), W @ R


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("tum_rgbd")
    t_gt = T0 + np.arange(0, 30.0, 0.01)  # 100 Hz for 30 s
    p, R = hand_held(t_gt)
    out = {"gt": write_tum(d / "groundtruth.txt", t_gt, p, R, "ground truth trajectory")}
    # rgbdslam: about 30 Hz, from 1.4 s after the ground truth's start to 2.6 s before its end
    t_est = T0 + 1.4 + np.arange(0, 26.0, 0.0336)
    out["rgbdslam"] = write_tum(d / "rgbdslam.txt", t_est, *_estimate(t_est, 1.0, 1), "rgbdslam")
    # ORB key frames: 32 poses at irregular times, at another scale
    rng = np.random.default_rng(2)
    t_kf = np.sort(rng.choice(t_gt[200:-200], 32, replace=False)) + 0.0003
    out["kf"] = write_tum(d / "kf_mono.txt", t_kf, *_estimate(t_kf, 0.4, 3), "ORB key frames")
    # the ground truth with a hole of 6 s under the estimate (mocap lost the body)
    hole = (t_gt > T0 + 10) & (t_gt < T0 + 16)
    out["gt_hole"] = write_tum(d / "gt_hole.txt", t_gt[~hole], p[~hole], R[~hole], "with a gap")
    return out


def _evo_ate(gt: Path, est: Path, sim3: bool) -> float:
    evo_io = pytest.importorskip("evo.tools.file_interface")
    from evo.core import metrics, sync
    from evo.main_ape import ape

    r = evo_io.read_tum_trajectory_file(str(gt))
    e = evo_io.read_tum_trajectory_file(str(est))
    r, e = sync.associate_trajectories(r, e)
    res = ape(r, e, metrics.PoseRelation.translation_part, align=True, correct_scale=sim3)
    return float(res.stats["rmse"])


@pytest.mark.parametrize("est", ["rgbdslam", "kf"])
def test_evos_tum_examples_evaluate_with_no_flag_as_evo_does(files, est: str) -> None:
    rep = evaluate([(files["gt"], files[est])], EvalOptions(preset="short"))
    assert rep["failed"] == {}
    m = rep["sequences"]["groundtruth"]
    assert m["status"] == "ok" and m["frame"] == "as read"
    assert "scored as read" in m["placement"]["how"]
    # what needs the ego axes is left out, and said why; the rest is there
    assert m["ate_se2_m"] is None and m["dr_lateral_median_m"] is None
    assert "--frame" in m["placement"]["how"]
    assert m["ate_se3_m"] == pytest.approx(_evo_ate(files["gt"], files[est], False), rel=1e-6)
    assert m["ate_sim3_m"] == pytest.approx(_evo_ate(files["gt"], files[est], True), rel=1e-6)
    assert m["rpe_trans_rmse_m"] is not None
    # every estimated pose found its ground truth; the ground truth runs longer: a warning
    assert m["coverage"] == 1.0 and m["expected_poses"] == m["pred_poses"]
    assert m["gt_span_coverage"] < 0.95
    assert any("ground truth's span" in w for w in m["warnings"])


def test_the_stride_of_two_files_is_the_ratio_of_their_rates(files) -> None:
    rep = evaluate([(files["gt"], files["rgbdslam"])], EvalOptions(preset="short"))
    m = rep["sequences"]["groundtruth"]
    assert m["stride"] == pytest.approx(3.36, rel=2e-3)
    n_est = m["pred_poses"]
    # the estimate's own rate over the ground truth's 30 s: 30 / 0.0336 + 1 poses expected
    assert m["gt_span_coverage"] == pytest.approx(n_est / (np.floor(29.99 / 0.0336) + 1), rel=2e-3)


def test_the_ground_truths_span_fails_only_when_asked(files) -> None:
    args = ["eval", str(files["gt"]), str(files["rgbdslam"]), "--preset", "short"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    n = sum(not ln.startswith("#") for ln in files["rgbdslam"].read_text().splitlines())
    assert f"of the estimate's {n} poses (100.0 % coverage" in r.output  # not the ground truth's
    r = CliRunner().invoke(main, [*args, "--min-coverage", "0.95"])
    assert r.exit_code == 1, r.output
    assert "of the ground truth's span" in r.output
    r = CliRunner().invoke(main, [*args, "--min-coverage", "0.8"])
    assert r.exit_code == 0, r.output  # 85 % of the span, at its rate


def test_a_gap_in_the_ground_truth_under_the_estimate_fails(files) -> None:
    rep = evaluate([(files["gt_hole"], files["rgbdslam"])], EvalOptions(preset="short"))
    m = rep["sequences"]["gt_hole"]
    assert m["status"] == "failed", m
    assert "match a ground-truth pose" in m["failure"]
    assert m["coverage"] == pytest.approx(1 - 6.0 / 26.0, abs=0.01)


def test_the_frame_is_still_needed_for_the_ego_figures(files) -> None:
    """Asked for SE(2), the files are scored with the axes given; without them the table's ATE
    would be missing, so ``--align se2`` without ``--frame`` leaves it out, saying so."""
    rep = evaluate([(files["gt"], files["rgbdslam"])], EvalOptions(preset="short", align="se2"))
    m = rep["sequences"]["groundtruth"]
    assert m["ate_m"] is None and m["ate_se3_m"] is not None
    rep = evaluate(
        [(files["gt"], files["rgbdslam"])],
        EvalOptions(preset="short", align="se2", frame="camera"),
    )
    m = rep["sequences"]["groundtruth"]
    assert m["frame"] == "camera" and m["ate_m"] is not None and m["ate_se2_m"] is not None


def test_tum_rows_separated_by_commas_read_as_by_spaces(files, tmp_path: Path) -> None:
    """TUM files as some tools write them: the same 8 columns separated by commas (and a
    ``#`` comment among the rows); the figures are those of the space-separated file."""
    lines = files["rgbdslam"].read_text().splitlines()
    rows = [ln for ln in lines if not ln.startswith("#")]
    commas = [ln.replace(" ", ",") for ln in rows]
    text = "\n".join([lines[0], *commas[:100], "# a comment between the rows", *commas[100:]])
    (tmp_path / "commas.txt").write_text(text + "\n")
    opt = EvalOptions(preset="short")
    a = evaluate([(files["gt"], files["rgbdslam"])], opt)["sequences"]["groundtruth"]
    b = evaluate([(files["gt"], tmp_path / "commas.txt")], opt)["sequences"]["groundtruth"]
    assert b["pred_poses"] == a["pred_poses"] == len(rows)
    for key in ("ate_se3_m", "ate_sim3_m", "rpe_trans_rmse_m", "coverage", "gt_span_coverage"):
        assert b[key] == pytest.approx(a[key], rel=1e-12), key
