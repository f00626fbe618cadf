"""Evaluation speed: every zjhvo metric on a 10,000-pose trajectory vs evo's APE (SE3) + RPE
(10 m) on the same input.

    python benchmarks/bench_eval.py [--poses 10000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from zjhvo.evaluation import Trajectory
from zjhvo.evaluation.run import EvalOptions, evaluate_pair
from zjhvo.geometry import planar_T, pose3_of, se3_inverse
from zjhvo.synth import make_trajectory


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=10_000)
    a = ap.parse_args()
    tr = make_trajectory(a.poses / 10 + 1, seed=0, radius_m=60, quantum_s=0)
    t = tr.t0_ns + np.arange(a.poses, dtype=np.int64) * 100_000_000
    gt = Trajectory(t, tr.T_map_ego(t))
    p3 = pose3_of(se3_inverse(gt.T[:-1]) @ gt.T[1:])
    p3[:, :2] *= 1.02
    p3[:, 2] += np.random.default_rng(0).normal(0, 0.002, len(p3))
    T = [gt.T[0]]
    for k in range(len(p3)):
        T.append(T[-1] @ planar_T(*p3[k]))
    est = Trajectory(t, np.stack(T))
    t0 = time.perf_counter()
    res = evaluate_pair(gt, est, EvalOptions())
    ours = time.perf_counter() - t0
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    t0 = time.perf_counter()
    r = PoseTrajectory3D(poses_se3=list(gt.T), timestamps=t / 1e9)
    e = PoseTrajectory3D(poses_se3=list(est.T), timestamps=t / 1e9)
    e.align(r)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    rpe = metrics.RPE(
        metrics.PoseRelation.translation_part, 10.0, metrics.Unit.meters, pairs_from_reference=True
    )
    rpe.process_data((r, e))
    theirs = time.perf_counter() - t0
    print(
        f"{a.poses} poses, {res.metrics['path_length_m']:.0f} m: RTE {res.metrics['rte_pct']:.2f} %, "
        f"ATE SE3 {res.metrics['ate_se3_m']:.2f} m (evo {ape.get_statistic(metrics.StatisticsType.rmse):.2f} m)"
    )
    print(f"zjhvo, all metrics (KITTI 8 lengths, ATE x3, DR x6 horizons, drift): {ours:.2f} s")
    print(f"evo APE + RPE only:                                             {theirs:.2f} s")
    print(f"ratio zjhvo / evo: {ours / theirs:.2f}")


if __name__ == "__main__":
    main()
