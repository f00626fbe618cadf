"""The KITTI protocol against the devkit's own arithmetic, evo on projected rotations, the
report's rows, pooling, strict JSON and the files the field's tools write."""

from __future__ import annotations

import json
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.evaluation import Trajectory, evaluate, kitti_segment_errors, read_trajectory
from zjhvo.evaluation.metrics import rpe
from zjhvo.geometry import planar_T, pose3_of, se3_inverse
from zjhvo.synth import make_trajectory

F = np.float32


def _gt(seconds: float, seed: int) -> Trajectory:
    tr = make_trajectory(seconds + 1, seed=seed, radius_m=60.0, quantum_s=0)
    t = tr.t0_ns + np.round(np.arange(int(seconds * 10)) * 1e8).astype(np.int64)
    return Trajectory(t, tr.T_map_ego(t), "gt")


def _drift(
    gt: Trajectory, scale: float, yaw_deg_per_m: float, noise: float, seed: int
) -> Trajectory:
    rng = np.random.default_rng(seed)
    p3 = pose3_of(se3_inverse(gt.T[:-1]) @ gt.T[1:])
    step = np.hypot(p3[:, 0], p3[:, 1])
    p3[:, :2] *= scale
    p3[:, 2] += np.radians(yaw_deg_per_m) * step + rng.normal(0, noise, len(step))
    T = [gt.T[0]]
    for k in range(len(p3)):
        T.append(T[-1] @ planar_T(*p3[k]))
    return Trajectory(gt.t_ns, np.stack(T), "est")


def _kitti_camera(tr: Trajectory) -> np.ndarray:
    """Poses in KITTI's camera convention (x right, y down, z forward) with a little pitch/roll."""
    C = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])  # FLU -> camera
    rng = np.random.default_rng(5)
    wob = np.tile(np.eye(4), (len(tr), 1, 1))
    a, b = rng.normal(0, 0.01, len(tr)), rng.normal(0, 0.01, len(tr))
    wob[:, 1, 1], wob[:, 1, 2], wob[:, 2, 1], wob[:, 2, 2] = (
        np.cos(a),
        -np.sin(a),
        np.sin(a),
        np.cos(a),
    )
    rb = np.tile(np.eye(4), (len(tr), 1, 1))
    rb[:, 0, 0], rb[:, 0, 2], rb[:, 2, 0], rb[:, 2, 2] = np.cos(b), np.sin(b), -np.sin(b), np.cos(b)
    T = C @ tr.T @ wob @ rb @ C.T
    return np.linalg.inv(T[0]) @ T  # camera 0 at frame 0 is the world


def _write_kitti(path: Path, T: np.ndarray) -> None:
    """7 significant digits, as the KITTI pose files: rotations are then not exactly orthonormal."""
    path.write_text("".join(" ".join(f"{v:.6e}" for v in M[:3].ravel()) + "\n" for M in T))


def _load_raw(path: Path) -> np.ndarray:
    m = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(m), 1, 1))
    T[:, :3] = m
    return T


LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


def devkit_transcription(gt: np.ndarray, res: np.ndarray, lengths=LENGTHS, step=10):
    """The devkit's calcSequenceErrors, scalar by scalar, with its float (np.float32) variables
    and its Gauss-Jordan-free general inverse (numpy's). Returns [(t_err, r_err)] in its order."""
    dist = [F(0)]
    for i in range(1, len(gt)):
        dx, dy, dz = (F(gt[i - 1][k, 3] - gt[i][k, 3]) for k in range(3))
        dist.append(F(dist[i - 1] + np.sqrt(dx * dx + dy * dy + dz * dz)))
    err = []
    for first in range(0, len(gt), step):
        for L in lengths:
            ln = F(L)
            last = next((i for i in range(first, len(dist)) if dist[i] > F(dist[first] + ln)), -1)
            if last == -1:
                continue
            E = np.linalg.inv(np.linalg.inv(res[first]) @ res[last]) @ (
                np.linalg.inv(gt[first]) @ gt[last]
            )
            a, b, c = F(E[0, 0]), F(E[1, 1]), F(E[2, 2])
            d = F(0.5 * (float(F(F(a + b) + c)) - 1.0))
            r = np.arccos(max(min(d, F(1)), F(-1)))
            ex, ey, ez = F(E[0, 3]), F(E[1, 3]), F(E[2, 3])
            t = np.sqrt(F(F(ex * ex + ey * ey) + ez * ez))
            err.append((F(t / ln), F(r / ln)))
    return err


def devkit_mean(err):
    ts, rs = F(0), F(0)
    for t, r in err:
        ts, rs = F(ts + t), F(rs + r)
    n = F(len(err))
    return float(F(ts / n)), float(F(rs / n))


@pytest.fixture(scope="module")
def kitti_files(tmp_path_factory):
    """Three sequences in KITTI's files: ground truth and a drifted estimate, 7 digits each."""
    d = tmp_path_factory.mktemp("kitti")
    out = []
    for k, (secs, scale, yaw) in enumerate(
        ((700.0, 1.02, 0.01), (450.0, 0.97, -0.02), (300.0, 1.05, 0.03))
    ):
        gt = _gt(secs, seed=k)
        est = _drift(gt, scale, yaw, 0.002, seed=10 + k)
        (d / "gt").mkdir(exist_ok=True)
        (d / f"pred{k}").mkdir()
        _write_kitti(d / "gt" / f"{k:02d}.txt", _kitti_camera(gt))
        _write_kitti(d / f"pred{k}" / f"{k:02d}.txt", _kitti_camera(est))
        out.append((d / "gt" / f"{k:02d}.txt", d / f"pred{k}" / f"{k:02d}.txt"))
    return out


def test_seven_digit_rotations_are_not_orthonormal(kitti_files):
    T = _load_raw(kitti_files[0][0])
    dev = np.abs(np.swapaxes(T[:, :3, :3], 1, 2) @ T[:, :3, :3] - np.eye(3)).max()
    assert 1e-8 < dev < 1e-5  # the case the devkit's general inverse and a transpose disagree on
    tr = read_trajectory(kitti_files[0][0])
    np.testing.assert_array_equal(tr.T_raw, T)
    R = tr.T[:, :3, :3]
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() < 1e-14


def test_kitti_protocol_reproduces_the_devkit_per_sequence_and_pooled(kitti_files):
    rep = evaluate([(str(g), str(p)) for g, p in kitti_files], names=["00", "01", "02"])
    assert rep["options"]["preset_used"] == "kitti"
    pooled = []
    for (g, p), name in zip(kitti_files, ["00", "01", "02"], strict=True):
        err = devkit_transcription(_load_raw(g), _load_raw(p))
        pooled += err
        t, r = devkit_mean(err)
        m = rep["sequences"][name]
        assert m["segments"] == len(err)
        assert m["rte_pct"] == pytest.approx(t * 100, rel=1e-6)
        assert m["rre_deg_per_100m"] == pytest.approx(np.degrees(r) * 100, rel=1e-6)
    t, r = devkit_mean(pooled)
    assert rep["pooled"]["segments"] == len(pooled)
    assert rep["pooled"]["rte_pct"] == pytest.approx(t * 100, rel=1e-6)
    assert rep["pooled"]["rre_deg_per_100m"] == pytest.approx(np.degrees(r) * 100, rel=1e-6)
    # the mean of the sequences is another figure, and is reported as such
    seq_mean = np.mean([rep["sequences"][n]["rte_pct"] for n in ("00", "01", "02")])
    assert rep["mean"]["rte_pct"] == pytest.approx(seq_mean, rel=1e-12)
    assert abs(rep["mean"]["rte_pct"] - rep["pooled"]["rte_pct"]) > 1e-3


def test_float64_arithmetic_and_the_transpose_differ_from_the_devkit(kitti_files):
    g, p = kitti_files[1]
    ref, est = read_trajectory(g), read_trajectory(p)
    dev = kitti_segment_errors(ref, est, LENGTHS).summary()
    f64 = kitti_segment_errors(ref, est, LENGTHS, arithmetic="float64").summary()
    t, r = devkit_mean(devkit_transcription(_load_raw(g), _load_raw(p)))
    assert dev["rre_deg_per_100m"] == pytest.approx(np.degrees(r) * 100, rel=1e-6)
    assert f64["rre_deg_per_100m"] == pytest.approx(dev["rre_deg_per_100m"], rel=1e-3)


CPP = r"""
#include <cmath>
#include <cstdio>
#include <vector>
// The devkit's float arithmetic for path length, segment search and errors; E read as doubles.
int main(int argc, char** argv) {
  FILE* f = std::fopen(argv[1], "r");
  int n, m; std::fscanf(f, "%d %d", &n, &m);
  std::vector<double> px(n), py(n), pz(n);
  for (int i = 0; i < n; i++) std::fscanf(f, "%lf %lf %lf", &px[i], &py[i], &pz[i]);
  std::vector<float> dist(1, 0.0f);
  for (int i = 1; i < n; i++) {
    float dx = px[i-1]-px[i], dy = py[i-1]-py[i], dz = pz[i-1]-pz[i];
    dist.push_back(dist[i-1] + std::sqrt(dx*dx + dy*dy + dz*dz));
  }
  float ts = 0, rs = 0; int cnt = 0;
  for (int s = 0; s < m; s++) {
    int first; float len; double e[12];
    std::fscanf(f, "%d %f", &first, &len);
    for (int k = 0; k < 12; k++) std::fscanf(f, "%lf", &e[k]);
    int last = -1;
    for (int i = first; i < n; i++) if (dist[i] > dist[first] + len) { last = i; break; }
    float a = e[0], b = e[5], c = e[10];
    float d = 0.5 * (a + b + c - 1.0);
    float r = std::acos(std::fmax(std::fmin(d, 1.0f), -1.0f));
    float ex = e[3], ey = e[7], ez = e[11];
    float t = std::sqrt(ex*ex + ey*ey + ez*ez);
    ts += t / len; rs += r / len; cnt++;
    std::printf("%d\n", last);
  }
  float num = cnt;
  std::printf("%.9g %.9g\n", ts / num, rs / num);
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs a C++ compiler")
def test_float_steps_match_compiled_cpp(kitti_files, tmp_path):
    """The single-precision steps are C++'s, not an approximation of them."""
    (tmp_path / "k.cpp").write_text(textwrap.dedent(CPP))
    subprocess.run(["g++", "-O2", "-o", str(tmp_path / "k"), str(tmp_path / "k.cpp")], check=True)
    g, p = kitti_files[0]
    ref, est = read_trajectory(g), read_trajectory(p)
    seg = kitti_segment_errors(ref, est, LENGTHS)
    Q, P = ref.T_raw, est.T_raw
    a = seg.start
    b = []
    lines = [f"{len(Q)} {len(a)}"] + [" ".join(repr(float(v)) for v in q[:3, 3]) for q in Q]
    from zjhvo.evaluation.metrics import devkit_path_lengths

    dist = devkit_path_lengths(Q)
    for k, L in zip(a, seg.seg_len, strict=True):
        j = int(np.searchsorted(dist, np.float32(dist[k] + np.float32(L)), side="right"))
        b.append(j)
        E = np.linalg.inv(np.linalg.inv(P[k]) @ P[j]) @ (np.linalg.inv(Q[k]) @ Q[j])
        lines.append(f"{k} {L:g} " + " ".join(repr(float(v)) for v in E[:3].ravel()))
    (tmp_path / "in.txt").write_text("\n".join(lines) + "\n")
    out = subprocess.run(
        [str(tmp_path / "k"), str(tmp_path / "in.txt")], capture_output=True, text=True, check=True
    ).stdout.split("\n")
    assert [int(x) for x in out[: len(a)]] == b
    t, r = (float(x) for x in out[len(a)].split())
    s = seg.summary()
    assert s["rte_pct"] == pytest.approx(t * 100, rel=1e-7)
    assert s["rre_deg_per_100m"] == pytest.approx(np.degrees(r) * 100, rel=1e-7)


def test_rpe_follows_evo_on_seven_digit_files(kitti_files):
    evo_io = pytest.importorskip("evo.tools.file_interface")
    from evo.core import metrics

    g, p = kitti_files[2]
    ref, est = read_trajectory(g), read_trajectory(p)
    r_evo, e_evo = evo_io.read_kitti_poses_file(str(g)), evo_io.read_kitti_poses_file(str(p))
    for rel, key in (
        (metrics.PoseRelation.translation_part, "trans_m"),
        (metrics.PoseRelation.rotation_angle_deg, "rot_deg"),
    ):
        for delta, unit, evo_unit in (
            (1.0, "m", metrics.Unit.meters),
            (10, "frames", metrics.Unit.frames),
        ):
            for from_ref, pairs_from in ((False, "estimate"), (True, "reference")):
                m = metrics.RPE(
                    rel, delta=delta, delta_unit=evo_unit, pairs_from_reference=from_ref
                )
                m.process_data((r_evo, e_evo))
                ours = rpe(ref, est, delta, unit, pairs_from)[key]
                assert ours.size == len(m.error)
                rmse = float(np.sqrt(np.mean(ours**2)))
                want = m.get_statistic(metrics.StatisticsType.rmse)
                assert rmse == pytest.approx(want, rel=1e-6), (key, unit, pairs_from)


def test_camera_frame_ground_truth_is_detected_for_se2_and_lateral(kitti_files, tmp_path):
    g, p = kitti_files[0]
    rep = evaluate([(str(g), str(p))])
    m = next(iter(rep["sequences"].values()))
    assert m["frame"] == "camera"
    assert m["ate_se2_m"] == pytest.approx(m["ate_se3_m"], rel=0.25)  # was 2.6x the SE(3) figure
    wrong = evaluate(
        [(str(g), str(p))], opt=__import__("zjhvo").evaluation.EvalOptions(frame="rep103")
    )
    assert next(iter(wrong["sequences"].values()))["ate_se2_m"] > 1.5 * m["ate_se3_m"]


def test_rows_are_the_ground_truths_and_clashes_are_errors(kitti_files, tmp_path):
    (g0, p0), (g1, p1) = kitti_files[0], kitti_files[1]
    rep = evaluate([(str(g0), str(p0)), (str(g1), str(p1))])
    assert sorted(rep["sequences"]) == ["00", "01"] and rep["mean"]["sequences"] == 2
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        shutil.copy(p0, tmp_path / d / "pred.txt")
    # two methods on one ground truth: one report each, or the mean averages the methods
    with pytest.raises(ZjhvoError, match="given twice") as err:
        evaluate([(str(g0), str(tmp_path / d / "pred.txt")) for d in ("a", "b")])
    assert "zjhvo table" in str(err.value)
    with pytest.raises(ZjhvoError, match="more than one pair"):
        evaluate([(str(g0), str(p0)), (str(g1), str(p1))], names=["x", "x"])
    (tmp_path / "c").mkdir()
    shutil.copy(g0, tmp_path / "c" / "00.txt")  # another ground truth, the same name
    rep = evaluate([(str(g0), str(p0)), (str(tmp_path / "c" / "00.txt"), str(p1))])
    assert len(rep["sequences"]) == 2  # named by their distinct paths


def test_report_is_strict_json_with_provenance(kitti_files, tmp_path):
    g, p = kitti_files[2]
    out = tmp_path / "new" / "deeper" / "report.json"
    r = CliRunner().invoke(main, ["eval", str(g), str(p), "--preset", "kitti", "-o", str(out)])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    rep = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict constant {c}"))
    m = rep["sequences"]["02"]
    assert m["lengths_skipped_m"] and rep["pooled"]["rte_pct"] is not None
    assert (
        rep["zjhvo"] and rep["options"]["preset"] == "kitti" and rep["options"]["rpe_delta"] == 1.0
    )
    import hashlib

    assert rep["inputs"][0]["gt"]["sha256"] == hashlib.sha256(Path(g).read_bytes()).hexdigest()
    assert rep["inputs"][0]["pred"]["sha256"] == hashlib.sha256(Path(p).read_bytes()).hexdigest()
    assert "kitti_protocol" in rep["conventions"]
    js = CliRunner().invoke(main, ["eval", str(g), str(p), "--json"])
    assert (
        js.exit_code == 0 and json.loads(js.stdout)["sequences"]["02"]["segments"] == m["segments"]
    )


def _tum(path: Path, tr: Trajectory, stamps: list[str]) -> None:
    from zjhvo.geometry import rotmat_to_quat

    q = rotmat_to_quat(tr.T[:, :3, :3])
    path.write_text(
        "".join(
            f"{s} " + " ".join(f"{v:.9f}" for v in (*tr.positions[k], *q[k])) + "\n"
            for k, s in enumerate(stamps)
        )
    )


def test_tum_with_repeated_and_integer_nanosecond_stamps(tmp_path, caplog):
    gt = _gt(60.0, seed=3)
    secs = [f"{t // 10**9}.{t % 10**9:09d}" for t in gt.t_ns]
    rep = list(secs)
    rep[5] = rep[4]  # a repeated stamp (line 6): the first pose is kept
    _tum(tmp_path / "dup.txt", gt, rep)
    with caplog.at_level("WARNING"):
        tr = read_trajectory(tmp_path / "dup.txt")
    assert len(tr) == len(gt) - 1 and "lines 6" in tr.warnings[0] and "lines 6" in caplog.text
    np.testing.assert_allclose(tr.positions[4], gt.positions[4], atol=1e-8)
    _tum(tmp_path / "ns.txt", gt, [str(int(t)) for t in gt.t_ns])
    ns = read_trajectory(tmp_path / "ns.txt")
    np.testing.assert_array_equal(ns.t_ns, gt.t_ns)
    # nanoseconds from 0 (fewer than 17 digits, too large for seconds) are nanoseconds too
    rel = gt.t_ns - gt.t_ns[0]
    _tum(tmp_path / "rel.txt", gt, [str(int(t)) for t in rel])
    np.testing.assert_array_equal(read_trajectory(tmp_path / "rel.txt").t_ns, rel)
    # epoch microseconds are neither, and said to be
    _tum(tmp_path / "us.txt", gt, [str(int(t) // 1000) for t in gt.t_ns])
    with pytest.raises(ZjhvoError, match="look like epoch microseconds"):
        read_trajectory(tmp_path / "us.txt")
    r = CliRunner().invoke(
        main, ["eval", str(tmp_path / "ns.txt"), str(tmp_path / "dup.txt"), "--json"]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["inputs"][0]["pred"]["warnings"]


def test_kitti_predictions_with_times_in_the_cli(kitti_files, tmp_path):
    g, p = kitti_files[2]
    n = len(_load_raw(g))
    times = tmp_path / "times.txt"
    times.write_text("".join(f"{k * 0.1:e}\n" for k in range(n)))
    r = CliRunner().invoke(
        main,
        [
            "eval",
            str(g),
            str(p),
            "--times",
            str(times),
            "--json",
            "--rpe-delta",
            "5",
            "--rpe-unit",
            "frames",
        ],
    )
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert (
        rep["sequences"]["02"]["poses_matched"] == n
        and rep["sequences"]["02"]["rpe_pairs"] == (n - 1) // 5
    )
    short = tmp_path / "short.txt"
    short.write_text("0.0\n0.1\n")
    r = CliRunner().invoke(main, ["eval", str(g), str(p), "--times", str(short)])
    assert r.exit_code == 2 and "2 stamps for" in r.output


def test_auto_preset_and_indoor_hint(tmp_path):
    gt = _gt(150.0, seed=4)  # ~60 m
    est = _drift(gt, 1.03, 0.0, 0.0, seed=1)
    gt.write_tum(tmp_path / "gt.txt")
    est.write_tum(tmp_path / "est.txt")
    r = CliRunner().invoke(main, ["eval", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt")])
    assert r.exit_code == 0, r.output
    assert "preset short" in r.output and "--preset short" not in r.output
    r = CliRunner().invoke(
        main, ["eval", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt"), "--preset", "kitti"]
    )
    assert r.exit_code == 0 and "--preset short" in r.output
    out = tmp_path / "nan.json"
    r = CliRunner().invoke(
        main,
        [
            "eval",
            str(tmp_path / "gt.txt"),
            str(tmp_path / "est.txt"),
            "--preset",
            "kitti",
            "-o",
            str(out),
        ],
    )
    rep = json.loads(
        out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict constant {c}")
    )
    assert rep["sequences"]["gt"]["rte_pct"] is None and rep["pooled"]["rte_pct"] is None


def test_kitti_without_times_says_the_horizons_need_them(kitti_files):
    g, p = kitti_files[2]
    rep = evaluate([(str(g), str(p))])
    assert any("times" in w for w in rep["inputs"][0]["gt"]["warnings"])
    assert rep["sequences"]["02"]["dr_lateral_median_m"] is None  # not a silent number


def test_report_rpe_and_ate_equal_evo_run_as_its_commands_do(tmp_path):
    """The TUM files through ``zjhvo eval`` and through evo's own command functions with their
    defaults (``evo_rpe tum gt est --delta 1 --delta_unit m``; ``evo_ape tum gt est -a``): the
    same figures to 1e-6, and the report names the pairing."""
    evo_io = pytest.importorskip("evo.tools.file_interface")
    from evo.core import metrics, sync
    from evo.main_ape import ape
    from evo.main_rpe import rpe as evo_rpe

    gt = _gt(120.0, seed=7)
    est = _drift(gt, 1.02, 0.05, 0.003, seed=8)
    gt.write_tum(tmp_path / "gt.tum")
    est.write_tum(tmp_path / "est.tum")

    def both():
        r = evo_io.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
        e = evo_io.read_tum_trajectory_file(str(tmp_path / "est.tum"))
        return sync.associate_trajectories(r, e)

    from zjhvo.evaluation import EvalOptions

    for pairs_from, from_ref in (("estimate", False), ("reference", True)):
        opt = EvalOptions(preset="short")  # the default: evo's default
        if from_ref:
            opt = EvalOptions(preset="short", rpe_pairs="reference")
        rep = evaluate([(tmp_path / "gt.tum", tmp_path / "est.tum")], opt)
        m = rep["sequences"]["gt"]
        assert pairs_from in m["rpe_pairing"]
        for rel, key in (
            (metrics.PoseRelation.translation_part, "rpe_trans_rmse_m"),
            (metrics.PoseRelation.rotation_angle_deg, "rpe_rot_rmse_deg"),
        ):
            kw = {"pairs_from_reference": True} if from_ref else {}
            res = evo_rpe(*both(), rel, delta=1.0, delta_unit=metrics.Unit.meters, **kw)
            assert m[key] == pytest.approx(res.stats["rmse"], rel=1e-6), (pairs_from, key)
    res = ape(*both(), metrics.PoseRelation.translation_part, align=True)
    assert m["ate_se3_m"] == pytest.approx(res.stats["rmse"], rel=1e-6)
    res = ape(*both(), metrics.PoseRelation.translation_part, align=True, correct_scale=True)
    assert m["ate_sim3_m"] == pytest.approx(res.stats["rmse"], rel=1e-6)
