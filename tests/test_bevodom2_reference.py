"""zjhvo.evaluation.bevodom2 against an independent transcription of its definitions.

The reference side below is written from the definitions only: plain Python loops over frames
and segments, float64 numpy per 4x4 matrix, nothing from zjhvo.evaluation.metrics or
zjhvo.evaluation.trajectory. It is checked further against a compiled double-precision build
of the KITTI devkit's evaluate_odometry (RTE/RRE) and against evo's APE (ATE).

The data is chosen so that each of these slips changes a figure by far more than the
tolerance (test_data_tells_the_slips_apart checks that on the reference side): mean and RMSE
swapped in ATE; segments started every frame instead of every 10th; 3-D instead of planar
per-frame translation; the chain's origin (the identity) among the ATE positions;
``dist_j - dist_f >= L`` instead of ``>``; the per-frame error ``inv(pred) @ gt`` instead of
``gt @ inv(pred)``.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import textwrap

import numpy as np
import pytest

KITTI = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
SHORT = (10.0, 20.0, 40.0)
KEYS = (
    "rte",
    "rre",
    "t_err_avg",
    "R_err_avg",
    "ate_se3",
    "ate_sim3",
    "ate_scaled_se3",
    "ate_se3_rmse",
    "ate_sim3_rmse",
    "ate_scaled_se3_rmse",
)


def _api():
    return pytest.importorskip("zjhvo.evaluation.bevodom2")


def approx(v):
    return pytest.approx(v, rel=1e-9, abs=1e-12, nan_ok=True)


# --------------------------------------------------------------------------------------------
# the reference: from the definitions, one 4x4 matrix at a time
# --------------------------------------------------------------------------------------------


def ref_rigid_inv(T):
    """[[R^T, -R^T t], [0, 1]] in float64."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -(T[:3, :3].T @ T[:3, 3])
    return out


def ref_relative(T):
    return np.array([np.linalg.inv(T[k]) @ T[k + 1] for k in range(len(T) - 1)])


def ref_chain(rel):
    out, C = [], np.eye(4)
    for k in range(len(rel)):
        C = C @ rel[k]
        out.append(C.copy())
    return np.array(out)


def ref_angle(R):
    """arccos(clip((trace - 1) / 2, -1, 1)), radians."""
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


def ref_segments(Q, P, lengths, step, ge=False):
    """[(t, r)] per (first, length) pair in the definition's order; ``ge``: the >= slip."""
    M = len(Q)
    dist = [0.0]
    for k in range(1, M):
        dist.append(dist[k - 1] + float(np.linalg.norm(Q[k][:3, 3] - Q[k - 1][:3, 3])))
    out = []
    for f in range(0, M, step):
        for L in lengths:
            last = None
            for j in range(f, M):
                d = dist[j] - dist[f]
                if d >= L if ge else d > L:
                    last = j
                    break
            if last is None:
                continue
            E = np.linalg.inv(np.linalg.inv(P[f]) @ P[last]) @ (np.linalg.inv(Q[f]) @ Q[last])
            out.append((float(np.linalg.norm(E[:3, 3])) / L, ref_angle(E) / L))
    return out


def ref_per_frame(gt_rel, pred_rel, arithmetic="float64", planar=True, swapped=False):
    """Mean planar translation (m) and mean angle (deg) of gt_rel[k] @ inv(pred_rel[k])."""
    ts, rs = [], []
    for k in range(len(gt_rel)):
        inv = ref_rigid_inv(pred_rel[k])
        if arithmetic == "released":
            inv = inv.astype(np.float32)  # the 4x4 stored as float32 ...
        E = inv @ gt_rel[k] if swapped else gt_rel[k] @ inv  # ... and promoted to float64
        assert E.dtype == np.float64
        n = 3 if not planar else 2
        ts.append(math.sqrt(sum(float(E[i, 3]) ** 2 for i in range(n))))
        rs.append(math.degrees(ref_angle(E)))
    return sum(ts) / len(ts), sum(rs) / len(rs)


def ref_umeyama_errors(x, y, with_scale):
    """Per-point distances after aligning x onto y (Umeyama), as the definition writes it."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n = len(x)
    mx, my = x.sum(axis=0) / n, y.sum(axis=0) / n
    C = np.zeros((3, 3))
    var = 0.0
    for k in range(n):
        xc, yc = x[k] - mx, y[k] - my
        C += np.outer(yc, xc)
        var += float(xc @ xc)
    C /= n
    var /= n
    U, D, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.sum(D * np.diag(S))) / var if with_scale else 1.0
    t = my - s * (R @ mx)
    return np.array([float(np.linalg.norm(s * (R @ x[k]) + t - y[k])) for k in range(n)])


def ref_path(points):
    """Cumulative path over [0, p_0, p_1, ...] (the chain's origin first): len(points) + 1."""
    out, prev = [0.0], np.zeros(3)
    for p in points:
        out.append(out[-1] + float(np.linalg.norm(p - prev)))
        prev = p
    return out


def ref_scaled_factor(x, y, scale_first_m):
    M = len(x)
    gp, pp = ref_path(y), ref_path(x)
    k = next((i for i in range(M + 1) if gp[i] >= scale_first_m), M)
    k = min(max(k, 1), M)
    return 1.0 if pp[k] == 0 else gp[k] / pp[k]


def ref_metrics(
    gt_rel,
    pred_rel,
    lengths_m=KITTI,
    step=10,
    arithmetic="float64",
    scale_first_m=10.0,
    slip=None,
):
    """The definitions; ``slip`` (b..f) computes one of the wrong variants instead."""
    Q, P = ref_chain(gt_rel), ref_chain(pred_rel)
    M = len(Q)
    seg = ref_segments(Q, P, lengths_m, 1 if slip == "b" else step, ge=slip == "e")
    nan = float("nan")
    rte = sum(t for t, _ in seg) / len(seg) * 100 if seg else nan
    rre = sum(r for _, r in seg) / len(seg) * 18000 / math.pi if seg else nan
    t_avg, R_avg = ref_per_frame(
        gt_rel, pred_rel, arithmetic, planar=slip != "c", swapped=slip == "f"
    )
    x = [P[k][:3, 3] for k in range(M)]
    y = [Q[k][:3, 3] for k in range(M)]
    c = ref_scaled_factor(x, y, scale_first_m)
    if slip == "d":
        x, y = [np.zeros(3)] + x, [np.zeros(3)] + y
    out = {
        "rte": rte,
        "rre": rre,
        "t_err_avg": t_avg,
        "R_err_avg": R_avg,
        "segments": len(seg),
        "relative_poses": M,
    }
    for key, xs, sim in (
        ("ate_se3", x, False),
        ("ate_sim3", x, True),
        ("ate_scaled_se3", [c * p for p in x], False),
    ):
        e = ref_umeyama_errors(xs, y, sim)
        out[key] = float(np.mean(e))
        out[key + "_rmse"] = float(np.sqrt(np.mean(e**2)))
    return out


# --------------------------------------------------------------------------------------------
# trajectory pairs
# --------------------------------------------------------------------------------------------


def rot(yaw, pitch=0.0, roll=0.0):
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def absolute(yaw_rate, pitch, roll, speed, T0):
    """N absolute poses: heading integrates yaw_rate (rad/frame), body x moves by speed."""
    N = len(speed)
    yaw, p, T = 0.3, np.zeros(3), []
    for k in range(N):
        R = rot(yaw, pitch[k], roll[k])
        T.append(T0 @ pose(R, p))
        p = p + R @ np.array([speed[k], 0.0, 0.0])
        yaw += yaw_rate[k]
    return np.array(T)


def noisy(gt_rel, rng, sig_t=0.01, sig_r_deg=(0.01, 0.5), scale=None):
    """gt steps (scaled by ``scale`` if given) times a random rigid motion: cm in x, y, z;
    a per-frame rotation sigma drawn log-uniformly in sig_r_deg on roll, pitch and yaw."""
    out = []
    lo, hi = np.log(sig_r_deg[0]), np.log(sig_r_deg[1])
    for k in range(len(gt_rel)):
        rel = gt_rel[k].copy()
        if scale is not None:
            rel[:3, 3] *= scale[k]
        sr = np.radians(np.exp(rng.uniform(lo, hi)))
        out.append(rel @ pose(rot(*rng.normal(0, sr, 3)), rng.normal(0, sig_t, 3)))
    return np.array(out)


def _T0(rng):
    return pose(rot(*rng.uniform(-1, 1, 3)), rng.uniform(-50, 50, 3))


def make_straight(seed):
    rng = np.random.default_rng(seed)
    N = 700
    k = np.arange(N)
    yaw = np.radians(0.04) * np.sin(2 * np.pi * k / 350)  # a gentle meander: not collinear
    z = np.zeros(N)
    gt = ref_relative(absolute(yaw, z, z, 1.0 + 0.05 * np.sin(k / 40), _T0(rng)))
    return gt, noisy(gt, rng)


def make_turning(seed):
    rng = np.random.default_rng(seed)
    N = 1300
    k = np.arange(N)
    yaw = np.radians(0.3 + 1.5 * np.sin(2 * np.pi * k / 400) + 0.5 * np.sin(k / 23))
    z = np.zeros(N)
    gt = ref_relative(absolute(yaw, z, z, 0.9 + 0.1 * np.cos(k / 70), _T0(rng)))
    return gt, noisy(gt, rng)


def _hilly(N, speed, rng):
    k = np.arange(N)
    yaw = np.radians(0.8 * np.sin(2 * np.pi * k / 500) + 0.4 * np.sin(k / 31))
    pitch = np.radians(6.0 * np.sin(2 * np.pi * k / 300))  # climbs and falls
    roll = np.radians(2.0 * np.sin(2 * np.pi * k / 170))
    return absolute(yaw, pitch, roll, np.full(N, speed) + 0.05 * np.sin(k / 17), _T0(rng))


def make_height(seed):
    rng = np.random.default_rng(seed)
    gt = ref_relative(_hilly(1000, 0.8, rng))
    return gt, noisy(gt, rng, sig_t=0.02)


def make_scale_drift(seed):
    rng = np.random.default_rng(seed)
    N = 1000
    k = np.arange(N - 1)
    gt = ref_relative(_hilly(N, 1.0, rng))
    scale = 1.02 + 0.05 * np.sin(2 * np.pi * k / N)
    return gt, noisy(gt, rng, scale=scale)


def make_gaps(seed):
    """Absolute trajectories with the same frames removed from both: some relative poses span
    several frames."""
    rng = np.random.default_rng(seed)
    T = _hilly(1500, 0.7, rng)
    gt_full = ref_relative(T)
    P = [T[0]]
    for rel in noisy(gt_full, rng):
        P.append(P[-1] @ rel)
    P = np.array(P)
    keep = np.ones(len(T), bool)
    for start in rng.choice(len(T) - 10, 60, replace=False):
        keep[start + 1 : start + 1 + rng.integers(1, 6)] = False
    return ref_relative(T[keep]), ref_relative(P[keep])


def make_short(seed):
    rng = np.random.default_rng(seed)
    gt = ref_relative(_hilly(400, 0.3, rng))
    return gt, noisy(gt, rng, sig_t=0.005)


R90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def make_grid(seed, M, step_m, left_every, right_every):
    """Exact steps of ``step_m`` (a power of two) with exact 90 degree turns: every position,
    every step length and every path length is exact, so ``dist_j - dist_f == L`` happens."""
    rng = np.random.default_rng(seed)
    gt = []
    for k in range(M):
        R = np.eye(3)
        if k % left_every == left_every // 2:
            R = R90
        elif k % right_every == right_every // 2:
            R = R90.T
        gt.append(pose(R, [step_m, 0.0, 0.0]))
    gt = np.array(gt)
    return gt, noisy(gt, rng, sig_t=0.01 * step_m, sig_r_deg=(0.05, 0.5))


def make_tiny(seed):
    """16 steps of 0.5 m: no segment of 100 m, and the path never reaches scale_first_m."""
    rng = np.random.default_rng(seed)
    gt = ref_relative(_hilly(17, 0.5, rng))
    return gt, noisy(gt, rng, sig_t=0.02)


CASES = {
    "straight": (lambda: make_straight(1), {}),
    "turning": (lambda: make_turning(2), {}),
    "height": (lambda: make_height(3), {}),
    "scale_drift": (lambda: make_scale_drift(4), {}),
    "gaps": (lambda: make_gaps(5), {}),
    "short": (lambda: make_short(6), {"lengths_m": SHORT, "step": 10}),
    "grid": (lambda: make_grid(7, 901, 1.0, 97, 131), {}),
    "grid_short": (
        lambda: make_grid(8, 301, 0.5, 30, 47),
        {"lengths_m": SHORT, "step": 10, "scale_first_m": 10.0},
    ),
    "tiny": (lambda: make_tiny(9), {}),
}


@pytest.fixture(scope="module")
def pairs():
    return {name: (make(), kw) for name, (make, kw) in CASES.items()}


@pytest.fixture(scope="module")
def refs(pairs):
    out = {}
    for name, ((gt, pred), kw) in pairs.items():
        out[name, "float64"] = f64 = ref_metrics(gt, pred, **kw)
        # the float32 inverse is in the per-frame figures only: everything else is float64's
        t, R = ref_per_frame(gt, pred, "released")
        out[name, "released"] = {**f64, "t_err_avg": t, "R_err_avg": R}
    return out


@pytest.fixture(scope="module")
def module_results(pairs):
    api = _api()
    out = {}
    for name, ((gt, pred), kw) in pairs.items():
        for arith in ("float64", "released"):
            out[name, arith] = api.bevodom2_metrics(gt.copy(), pred.copy(), arithmetic=arith, **kw)
    return out


# --------------------------------------------------------------------------------------------
# the data itself
# --------------------------------------------------------------------------------------------


def test_the_generated_pairs_are_what_they_claim(pairs):
    (gt, _), _ = pairs["height"]
    Q = ref_chain(gt)
    assert np.ptp(Q[:, 2, 3]) > 5  # z climbs and falls
    assert max(abs(math.asin(max(-1.0, min(1.0, -T[2, 0])))) for T in gt) < 0.2
    assert sum(abs(T[2, 0]) > 1e-3 for T in gt) > 100  # pitch in the relative rotations
    (gt, _), _ = pairs["gaps"]
    steps = np.linalg.norm(gt[:, :3, 3], axis=1)
    assert len(gt) < 1400 and (steps > 1.2).sum() > 30  # relative poses spanning frames
    (gt, pred), _ = pairs["scale_drift"]
    ratio = np.linalg.norm(pred[:, :3, 3], axis=1) / np.linalg.norm(gt[:, :3, 3], axis=1)
    assert ratio.min() < 0.99 and ratio.max() > 1.05
    for name in ("grid", "grid_short"):
        (gt, _), _ = pairs[name]
        Q = ref_chain(gt)
        d = np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1)
        assert np.all(d == gt[0, 0, 3])  # exact step lengths


def test_data_tells_the_slips_apart(pairs, refs):
    """Each slip the tests must catch moves a figure by far more than the tolerance, on the
    reference side already (so a module that passes cannot have it)."""

    def moved(a, b):
        return abs(a - b) > 1e-6 * max(abs(a), abs(b), 1e-3)

    for name, ((gt, pred), _) in pairs.items():
        good = refs[name, "float64"]
        # (a) mean and RMSE of the ATE errors
        for key in ("ate_se3", "ate_sim3", "ate_scaled_se3"):
            assert moved(good[key], good[key + "_rmse"]), (name, key)
        # (c) 3-D instead of planar, (f) inv(pred) @ gt instead of gt @ inv(pred)
        for slip in ("c", "f"):
            t, r = ref_per_frame(gt, pred, planar=slip != "c", swapped=slip == "f")
            assert moved(good["t_err_avg"], t), (name, slip, good["t_err_avg"], t)
            assert r == approx(good["R_err_avg"])  # the angle is the same either way
        # (d) the origin among the ATE positions
        x = [np.zeros(3)] + [T[:3, 3] for T in ref_chain(pred)]
        y = [np.zeros(3)] + [T[:3, 3] for T in ref_chain(gt)]
        for key, sim in (("ate_se3", False), ("ate_sim3", True)):
            e = ref_umeyama_errors(x, y, sim)
            assert moved(good[key], float(np.mean(e))), (name, key)
            assert moved(good[key + "_rmse"], float(np.sqrt(np.mean(e**2)))), (name, key)
        # (b) every frame a first frame: more segments wherever there is one
        assert name == "tiny" or good["segments"] > 0
    for name in ("short", "grid_short"):
        (gt, pred), kw = pairs[name]
        seg = ref_segments(ref_chain(gt), ref_chain(pred), kw["lengths_m"], 1)
        assert len(seg) > refs[name, "float64"]["segments"] + 100
    for name in ("grid", "grid_short"):  # (e) exact path lengths: >= picks another frame
        (gt, pred), kw = pairs[name]
        good = refs[name, "float64"]
        bad = ref_metrics(gt, pred, slip="e", **kw)
        assert bad["segments"] > good["segments"]
        assert moved(good["rte"], bad["rte"]) and moved(good["rre"], bad["rre"])


# --------------------------------------------------------------------------------------------
# the module against the reference
# --------------------------------------------------------------------------------------------


def test_relative_poses_and_chain_follow_their_definitions(pairs):
    api = _api()
    rng = np.random.default_rng(11)
    T = _hilly(300, 0.9, rng)
    rel = api.relative_poses(T.copy())
    assert rel.shape == (299, 4, 4)
    for k in range(299):
        assert rel[k] == pytest.approx(np.linalg.inv(T[k]) @ T[k + 1], rel=1e-9, abs=1e-9)
    C = api.chain(rel)
    assert C.shape == (299, 4, 4)
    T0inv = np.linalg.inv(T[0])
    for k in range(1, 300):  # chain(relative_poses(T)) = inv(T_0) @ T_k, k = 1..N-1
        assert C[k - 1] == pytest.approx(T0inv @ T[k], rel=1e-9, abs=1e-9), k
    for name in ("gaps", "height"):
        (gt, pred), _ = pairs[name]
        for rels in (gt, pred):
            mine = ref_chain(rels)
            theirs = api.chain(rels.copy())
            for k in range(len(mine)):
                assert theirs[k] == pytest.approx(mine[k], rel=1e-9, abs=1e-9), (name, k)


@pytest.mark.parametrize("arith", ["float64", "released"])
@pytest.mark.parametrize("name", list(CASES))
def test_every_key_equals_the_reference(name, arith, refs, module_results):
    want, got = refs[name, arith], module_results[name, arith]
    assert got["segments"] == want["segments"], (name, arith)
    assert got["relative_poses"] == want["relative_poses"], (name, arith)
    bad = {
        key: (got[key], want[key]) for key in KEYS if got[key] != approx(want[key])
    }  # (module, reference)
    assert not bad, (name, arith, bad)


def test_counts_by_hand_on_exact_paths(pairs, module_results):
    """On the exact grids dist_k = k * step: the last frame of (f, L) is f + L / step + 1."""
    for name in ("grid", "grid_short"):
        (gt, _), kw = pairs[name]
        M, h = len(gt), gt[0, 0, 3]
        lengths, step = kw.get("lengths_m", KITTI), kw.get("step", 10)
        n = sum(1 for f in range(0, M, step) for L in lengths if f + round(L / h) + 1 <= M - 1)
        assert module_results[name, "float64"]["segments"] == n, name
    assert module_results["tiny", "float64"]["segments"] == 0
    assert math.isnan(module_results["tiny", "float64"]["rte"])
    assert math.isnan(module_results["tiny", "float64"]["rre"])
    assert module_results["tiny", "float64"]["relative_poses"] == 16


def test_scale_drift_is_what_the_scaled_ate_takes_out(refs):
    r = refs["scale_drift", "float64"]
    assert r["ate_sim3"] < r["ate_se3"] and r["ate_scaled_se3"] != approx(r["ate_se3"])


# --------------------------------------------------------------------------------------------
# the KITTI devkit in double precision
# --------------------------------------------------------------------------------------------

DEVKIT_DOUBLE = r"""
#include <cmath>
#include <cstdio>
#include <utility>
#include <vector>
// evaluate_odometry.cpp of the KITTI odometry devkit, its float variables made double.
struct M4 { double a[4][4]; };
static M4 mul(const M4& x, const M4& y) {
  M4 r;
  for (int i = 0; i < 4; i++)
    for (int j = 0; j < 4; j++) {
      double s = 0;
      for (int k = 0; k < 4; k++) s += x.a[i][k] * y.a[k][j];
      r.a[i][j] = s;
    }
  return r;
}
static M4 inv(M4 m) {  // Gauss-Jordan with partial pivoting (the devkit's Matrix::inv)
  M4 r;
  for (int i = 0; i < 4; i++) for (int j = 0; j < 4; j++) r.a[i][j] = i == j;
  for (int c = 0; c < 4; c++) {
    int p = c;
    for (int i = c + 1; i < 4; i++) if (std::fabs(m.a[i][c]) > std::fabs(m.a[p][c])) p = i;
    for (int j = 0; j < 4; j++) { std::swap(m.a[c][j], m.a[p][j]); std::swap(r.a[c][j], r.a[p][j]); }
    double d = m.a[c][c];
    for (int j = 0; j < 4; j++) { m.a[c][j] /= d; r.a[c][j] /= d; }
    for (int i = 0; i < 4; i++) if (i != c) {
      double f = m.a[i][c];
      for (int j = 0; j < 4; j++) { m.a[i][j] -= f * m.a[c][j]; r.a[i][j] -= f * r.a[c][j]; }
    }
  }
  return r;
}
static std::vector<M4> load(FILE* f, int n) {
  std::vector<M4> out(n);
  for (int k = 0; k < n; k++) {
    for (int i = 0; i < 3; i++) for (int j = 0; j < 4; j++) std::fscanf(f, "%lf", &out[k].a[i][j]);
    out[k].a[3][0] = out[k].a[3][1] = out[k].a[3][2] = 0; out[k].a[3][3] = 1;
  }
  return out;
}
static std::vector<double> trajectoryDistances(const std::vector<M4>& poses) {
  std::vector<double> dist;
  dist.push_back(0);
  for (size_t i = 1; i < poses.size(); i++) {
    const M4 &P1 = poses[i - 1], &P2 = poses[i];
    double dx = P1.a[0][3] - P2.a[0][3], dy = P1.a[1][3] - P2.a[1][3], dz = P1.a[2][3] - P2.a[2][3];
    dist.push_back(dist[i - 1] + std::sqrt(dx * dx + dy * dy + dz * dz));
  }
  return dist;
}
static int lastFrameFromSegmentLength(const std::vector<double>& dist, int first, double len) {
  for (size_t i = first; i < dist.size(); i++)
    if (dist[i] > dist[first] + len) return (int)i;
  return -1;
}
static double rotationError(const M4& e) {
  double a = e.a[0][0], b = e.a[1][1], c = e.a[2][2];
  double d = 0.5 * (a + b + c - 1.0);
  return std::acos(std::fmax(std::fmin(d, 1.0), -1.0));
}
static double translationError(const M4& e) {
  double dx = e.a[0][3], dy = e.a[1][3], dz = e.a[2][3];
  return std::sqrt(dx * dx + dy * dy + dz * dz);
}
int main(int argc, char** argv) {
  FILE* f = std::fopen(argv[1], "r");
  int n; std::fscanf(f, "%d", &n);
  std::vector<M4> gt = load(f, n), res = load(f, n);
  const double lengths[] = {100, 200, 300, 400, 500, 600, 700, 800};
  const int step_size = 10;
  std::vector<double> dist = trajectoryDistances(gt);
  double ts = 0, rs = 0; long num = 0;
  for (int first = 0; first < (int)gt.size(); first += step_size)
    for (int i = 0; i < 8; i++) {
      double len = lengths[i];
      int last = lastFrameFromSegmentLength(dist, first, len);
      if (last == -1) continue;
      M4 pose_delta_gt = mul(inv(gt[first]), gt[last]);
      M4 pose_delta_result = mul(inv(res[first]), res[last]);
      M4 pose_error = mul(inv(pose_delta_result), pose_delta_gt);
      ts += translationError(pose_error) / len; rs += rotationError(pose_error) / len; num++;
    }
  std::printf("%ld %.17g %.17g\n", num, ts / num, rs / num);
}
"""


@pytest.fixture(scope="module")
def devkit(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("needs a C++ compiler")
    d = tmp_path_factory.mktemp("devkit")
    (d / "ev.cpp").write_text(textwrap.dedent(DEVKIT_DOUBLE))
    subprocess.run(["g++", "-O0", "-o", str(d / "ev"), str(d / "ev.cpp")], check=True)
    return d


@pytest.mark.parametrize("name", ["straight", "turning", "height", "scale_drift", "gaps", "grid"])
def test_rte_rre_equal_the_devkit_in_double(name, pairs, devkit, module_results):
    (gt, pred), kw = pairs[name]
    assert not kw  # the devkit's lengths and step
    Q, P = ref_chain(gt), ref_chain(pred)
    lines = [str(len(Q))] + [" ".join(f"{v:.17g}" for v in T[:3].ravel()) for T in (*Q, *P)]
    (devkit / f"{name}.txt").write_text("\n".join(lines) + "\n")
    out = subprocess.run(
        [str(devkit / "ev"), str(devkit / f"{name}.txt")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    n, t, r = int(out[0]), float(out[1]), float(out[2])
    got = module_results[name, "float64"]
    assert got["segments"] == n
    assert got["rte"] == pytest.approx(t * 100, rel=1e-6)
    assert got["rre"] == pytest.approx(np.degrees(r) * 100, rel=1e-6)


# --------------------------------------------------------------------------------------------
# evo
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["turning", "height", "scale_drift", "gaps", "short", "tiny"])
def test_ate_equals_evo_ape(name, pairs, module_results):
    pytest.importorskip("evo")
    from evo.core import metrics
    from evo.core.trajectory import PosePath3D

    (gt, pred), kw = pairs[name]
    Q, P = ref_chain(gt), ref_chain(pred)
    got = module_results[name, "float64"]
    c = ref_scaled_factor(
        [T[:3, 3] for T in P], [T[:3, 3] for T in Q], kw.get("scale_first_m", 10.0)
    )
    for key, sim, pre in (("ate_se3", False, 1.0), ("ate_sim3", True, 1.0)) + (
        ("ate_scaled_se3", False, c),
    ):
        ref = PosePath3D(poses_se3=list(Q))
        est = PosePath3D(poses_se3=list(P))
        if pre != 1.0:
            est.scale(pre)
        est.align(ref, correct_scale=sim)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        mean = ape.get_statistic(metrics.StatisticsType.mean)
        rmse = ape.get_statistic(metrics.StatisticsType.rmse)
        assert got[key] == approx(mean), (name, key, got[key], mean)
        assert got[key + "_rmse"] == approx(rmse), (name, key, got[key + "_rmse"], rmse)


# --------------------------------------------------------------------------------------------
# the released (float32 inverse) arithmetic
# --------------------------------------------------------------------------------------------


def test_released_arithmetic_shows_on_a_near_perfect_prediction():
    api = _api()
    rng = np.random.default_rng(21)
    gt = ref_relative(_hilly(800, 0.8, rng))
    pred = np.array([g @ pose(np.eye(3), rng.normal(0, 1e-6, 3)) for g in gt])
    f64 = api.bevodom2_metrics(gt, pred, arithmetic="float64")
    rel = api.bevodom2_metrics(gt, pred, arithmetic="released")
    want = ref_metrics(gt, pred, arithmetic="released")
    assert f64["R_err_avg"] < 1e-5, f64["R_err_avg"]
    # For near-identity relative rotations the float32 rounding of R^T's diagonal (entries
    # just below 1, spacing 2^-24) moves the trace by s ~ N(0, 2^-25); the angle is then
    # sqrt(-s) where s < 0 and 0 (clipped) where s > 0: a mean of 0.5 * 0.822 * 2^-12.5 rad
    # = 0.0041 deg (0.0040 measured here), not more than 0.005.
    assert 0.003 < rel["R_err_avg"] < 0.006, rel["R_err_avg"]
    for key in KEYS[2:]:  # rre of a perfect prediction is float64 noise (1e-8), not a figure
        assert rel[key] == approx(want[key]), (key, rel[key], want[key])
    for key in KEYS:  # the float32 inverse touches the per-frame figures only
        if key not in ("t_err_avg", "R_err_avg"):
            assert rel[key] == approx(f64[key]), key


def test_released_and_float64_differ_by(module_results):
    """The largest difference between the two arithmetics over the test set, in the keys'
    units (printed; run with -s to see it)."""
    diff = {
        key: max(
            abs(module_results[n, "released"][key] - module_results[n, "float64"][key])
            for n in CASES
        )
        for key in ("t_err_avg", "R_err_avg")
    }
    print(f"\nreleased - float64, max over the test set: {diff}")
    assert diff["R_err_avg"] > 0, diff
    assert diff["t_err_avg"] < 1e-5, diff  # metres: the float32 rounding of the translation
