"""Evaluation metrics: an independent KITTI loop, injected drift, evo cross-check, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.evaluation import (
    Trajectory,
    align,
    associate,
    evaluate,
    kitti_segment_errors,
    rpe_by_distance,
)
from zjhvo.evaluation.metrics import rotation_angle
from zjhvo.evaluation.trajectory import chain_relative, read_trajectory
from zjhvo.evaluation.writer import RelativePredictionWriter
from zjhvo.geometry import planar_T, pose3_of, se3_inverse
from zjhvo.synth import make_trajectory


def gt_traj(seconds=1500.0, hz=10.0, seed=0) -> Trajectory:
    tr = make_trajectory(seconds + 1, seed=seed, radius_m=60.0, quantum_s=0)
    t = tr.t0_ns + np.round(np.arange(int(seconds * hz)) * 1e9 / hz).astype(np.int64)
    return Trajectory(t, tr.T_map_ego(t), "gt")


def drifted(gt: Trajectory, scale=1.0, yaw_deg_per_m=0.0, noise=0.0, seed=1) -> Trajectory:
    """Re-chain the true relative motions with a scale error and a yaw bias per metre."""
    rng = np.random.default_rng(seed)
    rel = se3_inverse(gt.T[:-1]) @ gt.T[1:]
    p3 = pose3_of(rel)
    step = np.hypot(p3[:, 0], p3[:, 1])
    p3[:, :2] *= scale
    p3[:, 2] += np.radians(yaw_deg_per_m) * step + rng.normal(0, noise, len(step))
    T = [gt.T[0]]
    for k in range(len(p3)):
        T.append(T[-1] @ planar_T(*p3[k]))
    return Trajectory(gt.t_ns, np.stack(T), "est")


def kitti_reference(ref, est, lengths, step=10):
    """The KITTI devkit's loops, transcribed."""
    dist = [0.0]
    for k in range(1, len(ref)):
        dist.append(dist[-1] + np.linalg.norm(ref.T[k][:3, 3] - ref.T[k - 1][:3, 3]))
    t_err, r_err = [], []
    for first in range(0, len(ref), step):
        for L in lengths:
            last = next((i for i in range(first, len(ref)) if dist[i] > dist[first] + L), -1)
            if last == -1:
                continue
            dq = np.linalg.inv(ref.T[first]) @ ref.T[last]
            dp = np.linalg.inv(est.T[first]) @ est.T[last]
            E = np.linalg.inv(dp) @ dq
            t_err.append(np.linalg.norm(E[:3, 3]) / L)
            r_err.append(np.arccos(max(min((np.trace(E[:3, :3]) - 1) / 2, 1.0), -1.0)) / L)
    return np.mean(t_err) * 100, np.degrees(np.mean(r_err)) * 100


def test_kitti_errors_match_the_devkit_loop():
    gt = gt_traj(900.0)
    est = drifted(gt, scale=1.03, yaw_deg_per_m=0.02, noise=0.002)
    lengths = (100.0, 200.0, 300.0)
    seg = kitti_segment_errors(gt, est, lengths, arithmetic="float64")
    rte, rre = kitti_reference(gt, est, lengths)
    assert seg.summary()["rte_pct"] == pytest.approx(rte, rel=1e-9)
    assert seg.summary()["rre_deg_per_100m"] == pytest.approx(rre, rel=1e-9)


def test_injected_scale_and_yaw_drift_are_recovered():
    gt = gt_traj(1500.0)
    assert gt.path_lengths()[-1] > 400
    t = np.arange(3000, dtype=np.int64) * 100_000_000
    straight = Trajectory(
        t, planar_T(0.4 * t / 1e9, 0.0, 0.3)
    )  # on a straight run, scale error = RTE
    s = kitti_segment_errors(straight, drifted(straight, scale=1.05), (100.0, 200.0)).summary()
    assert s["rte_pct"] == pytest.approx(5.0, abs=0.05) and s["rre_deg_per_100m"] < 1e-4
    s = kitti_segment_errors(gt, drifted(gt, yaw_deg_per_m=0.02), (100.0,)).summary()
    assert s["rre_deg_per_100m"] == pytest.approx(2.0, abs=0.05)
    long = kitti_segment_errors(gt, gt, (100.0, 5000.0))
    assert long.skipped_lengths_m == [5000.0] and long.summary()["rte_pct"] < 1e-9


def test_ate_and_rpe_agree_with_evo():
    evo_traj = pytest.importorskip("evo.core.trajectory")
    from evo.core import metrics

    gt = gt_traj(600.0)
    est = drifted(gt, scale=1.02, yaw_deg_per_m=0.05, noise=0.01)
    # move the estimate into another frame so that alignment matters
    est = est.transformed(planar_T(3.0, -2.0, 0.7), 1.3)
    for method, scale in (("se3", False), ("sim3", True)):
        al, _, _ = align(gt, est, method)
        ours = float(np.sqrt(np.mean(np.sum((gt.positions - al.positions) ** 2, 1))))
        r = evo_traj.PoseTrajectory3D(poses_se3=list(gt.T), timestamps=gt.t_ns / 1e9)
        e = evo_traj.PoseTrajectory3D(poses_se3=list(est.T), timestamps=est.t_ns / 1e9)
        e.align(r, correct_scale=scale)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((r, e))
        assert ours == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    r = evo_traj.PoseTrajectory3D(poses_se3=list(gt.T), timestamps=gt.t_ns / 1e9)
    e = evo_traj.PoseTrajectory3D(poses_se3=list(est.T), timestamps=est.t_ns / 1e9)
    for rel, key in (
        (metrics.PoseRelation.translation_part, "trans_m"),
        (metrics.PoseRelation.rotation_angle_deg, "rot_deg"),
    ):
        # evo's default pairs on the estimate's path; --pairs_from_reference on the reference's
        for from_ref, pairs_from in ((False, "estimate"), (True, "reference")):
            rpe = metrics.RPE(
                rel,
                delta=10.0,
                delta_unit=metrics.Unit.meters,
                pairs_from_reference=from_ref,
            )
            rpe.process_data((r, e))
            ours = rpe_by_distance(gt, est, 10.0, pairs_from)[key]
            np.testing.assert_allclose(ours, rpe.error, rtol=1e-6, atol=1e-9)
    # the default is evo's default
    assert (
        rpe_by_distance(gt, est, 10.0)["trans_m"].size
        != rpe_by_distance(gt, est, 10.0, "reference")["trans_m"].size
    )


def test_association_needs_enough_matches():
    gt = gt_traj(60.0)
    shifted = Trajectory(gt.t_ns + 537_000_000, gt.T)  # a clock offset: nothing within 10 ms
    with pytest.raises(ZjhvoError, match="match a ground-truth pose within 10 ms"):
        associate(gt, shifted)
    with pytest.raises(
        ZjhvoError, match="the prediction holds 2 poses: the metrics need at least 10"
    ):
        associate(gt, gt.subset(np.arange(2)))
    a, b = associate(gt, Trajectory(gt.t_ns[::3] + 2_000_000, gt.T[::3]))
    assert len(a) == len(b) == len(gt.t_ns[::3])


def test_relative_predictions_chain_and_rotation_angle():
    gt = gt_traj(30.0)
    rel = se3_inverse(gt.T[1:]) @ gt.T[:-1]  # DESIGN's T_rel of (k, k+1)
    tr = chain_relative(gt.t_ns[:-1], gt.t_ns[1:], pose3_of(rel), start=gt.T[0])
    np.testing.assert_allclose(tr.T, gt.T, atol=1e-9)
    assert rotation_angle(planar_T(0, 0, 0.3)[:3, :3]) == pytest.approx(0.3)


def test_cli_eval_with_sequence_gt_and_relative_predictions(tmp_path, make_recording):
    from zjhvo.conversion.convert import ConvertOptions, convert
    from zjhvo.layout.root import Root

    truth = make_recording("ros1", duration_s=90.0, width=32, height=20)
    convert([truth.path], tmp_path / "out", ConvertOptions(progress=False))
    seq = Root(tmp_path / "out")["rec_ros1"]
    T = seq.T_map_ego
    k = np.arange(0, len(seq) - 1)
    rel = se3_inverse(T[k + 1]) @ T[k]
    p3 = pose3_of(rel)
    p3[:, :2] *= 1.1  # 10 % scale error
    with RelativePredictionWriter(tmp_path / "pred.txt") as w:
        w.add(np.stack([seq.t_ns[k], seq.t_ns[k + 1]], 1), p3)
    r = CliRunner().invoke(
        main,
        [
            "eval",
            "rec_ros1",
            str(tmp_path / "pred.txt"),
            "--root",
            str(tmp_path / "out"),
            "--preset",
            "short",
            "-o",
            str(tmp_path / "rep.json"),
            "--plots",
            str(tmp_path / "plots"),
        ],
    )
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "rep.json").read_text())
    m = rep["sequences"]["rec_ros1"]
    for key in (
        "rte_pct",
        "rre_deg_per_100m",
        "rte_rmse_pct",
        "rre_rmse_deg_per_100m",
        "ate_se3_m",
        "ate_sim3_m",
        "dr_lateral_median_m",
        "dr_availability",
    ):
        assert key in m and key in rep["mean"]
    assert m["path_length_m"] > 20 and m["segments"] > 10  # the check below always runs
    # translations scaled by 1.1 with the true rotations: each segment's error is 0.1 x its chord,
    # so RTE = 10 % x mean(chord / L) over the devkit's segments (a plain loop here)
    P = T[:, :3, 3]
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    ratios = []
    for first in range(0, len(P), 10):
        for L in (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0):
            last = next((i for i in range(first, len(P)) if dist[i] > dist[first] + L), None)
            if last is not None:
                ratios.append(np.linalg.norm(P[last] - P[first]) / L)
    assert m["segments"] == len(ratios)
    assert m["rte_pct"] == pytest.approx(10.0 * np.mean(ratios), rel=1e-4)
    assert m["sim3_scale"] == pytest.approx(1 / 1.1, rel=0.02)
    assert set(m["dr_availability"]) == {"3.66", "1.83", "0.5", "0.25"}
    assert list((tmp_path / "plots").glob("*.png"))
    rep2 = evaluate([(f"{tmp_path / 'out'}::rec_ros1", tmp_path / "pred.txt")], names=["x"])
    assert rep2["sequences"]["x"]["ate_se3_m"] == pytest.approx(m["ate_se3_m"])
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    r = CliRunner().invoke(main, ["eval", "rec_ros1", str(bad), "--root", str(tmp_path / "out")])
    assert r.exit_code == 2 and "bad.txt" in r.output and "3 columns" in r.output
    assert read_trajectory(f"{tmp_path / 'out'}::rec_ros1").name == "rec_ros1"
