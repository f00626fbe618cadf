"""Every number of an eval report against an independent computation.

The trajectories are built here in closed form (numpy), written as TUM files by a writer of this
file and read back by a reader of this file; the expected figures come from the definitions
(the KITTI devkit's segments, evo's consecutive RPE pairs, the lateral dead-reckoning error,
log2 of the distance ratio), either derived by hand for a trajectory whose errors are known, or
computed by a plain loop. The figures are read from ``evaluate_pair`` (in memory), ``evaluate``
(files) and ``zjhvo eval --json`` / its table.

Tolerances: 1e-9 relative where the arithmetic is float64 on both sides (the only differences
are the order of float64 operations and a quaternion round trip, ~1e-15); 1e-6 relative where
zjhvo keeps the devkit's float32 per-segment errors (``--kitti-arithmetic devkit``, the
default), whose rounding is 6e-8 relative per segment.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from zjhvo.cli import main
from zjhvo.evaluation import EvalOptions, Trajectory, evaluate, evaluate_pair

T0_NS = 1_700_000_000 * 10**9
SHORT = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)  # the short preset (README)
STEP_M = 0.125  # exact in binary: path lengths of a straight run are exact multiples
REL = 1e-9
F64 = EvalOptions(preset="short", frame="ego", kitti_arithmetic="float64")


# --- trajectories, files ------------------------------------------------------------------


def planar(x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` poses in the plane (z up)."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, float) for a in (x, y, yaw)))
    T = np.tile(np.eye(4), (x.size, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = x, y
    return T


def stamps(n: int, hz: float = 10.0) -> np.ndarray:
    return T0_NS + np.round(np.arange(n) * 1e9 / hz).astype(np.int64)


def chained(step_m: np.ndarray, yaw_step: np.ndarray) -> np.ndarray:
    """Poses of a path that moves ``step_m[k]`` along its heading, then turns ``yaw_step[k]``
    (the first pose the identity): heading_k = sum of the turns before k."""
    heading = np.concatenate([[0.0], np.cumsum(yaw_step)])
    dx = np.concatenate([[0.0], np.cumsum(step_m * np.cos(heading[:-1]))])
    dy = np.concatenate([[0.0], np.cumsum(step_m * np.sin(heading[:-1]))])
    return planar(dx, dy, heading)


def straight(n: int, scale: float = 1.0, bias: float = 0.0) -> np.ndarray:
    """A straight run along x in steps of ``STEP_M`` (``scale=1, bias=0``: the ground truth), or
    its estimate with every step ``scale`` times too long and turned by ``bias`` rad."""
    return chained(np.full(n - 1, STEP_M * scale), np.full(n - 1, bias))


def write_tum(path: Path, t_ns: np.ndarray, T: np.ndarray) -> Path:
    """Planar poses as TUM lines, every float at full precision (``repr``)."""
    R = T[:, :3, :3]
    assert np.allclose(R[:, 2], [0, 0, 1]) and np.allclose(R[:, :, 2], [0, 0, 1])
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    lines = []
    for t, M, a in zip(t_ns, T, yaw, strict=True):
        sec, ns = divmod(int(t), 10**9)
        vals = (*M[:3, 3], 0.0, 0.0, np.sin(a / 2), np.cos(a / 2))
        lines.append(f"{sec}.{ns:09d} " + " ".join(repr(float(v)) for v in vals) + "\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(lines))
    return path


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(t_ns, T)`` of a TUM file, with this file's own quaternion formula."""
    t, T = [], []
    for ln in path.read_text().splitlines():
        f = ln.split()
        sec, frac = f[0].split(".")
        t.append(int(sec) * 10**9 + int(frac.ljust(9, "0")))
        x, y, z, qx, qy, qz, qw = (float(v) for v in f[1:])
        n = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        M = np.eye(4)
        M[:3, :3] = [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
        M[:3, 3] = x, y, z
        T.append(M)
    return np.array(t, np.int64), np.array(T)


# --- the definitions, written out ------------------------------------------------------------


def devkit_segments(Q: np.ndarray, P: np.ndarray, lengths=SHORT, step: int = 10):
    """The KITTI devkit's calcSequenceErrors in float64: ``(t_err, r_err)`` per segment, start
    frames every ``step``, then lengths in order; the end frame is the first whose path length
    exceeds the start's by more than L."""
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1))])
    t_err, r_err = [], []
    for first in range(0, len(Q), step):
        for L in lengths:
            beyond = np.flatnonzero(dist > dist[first] + L)
            if beyond.size == 0:
                continue
            last = int(beyond[0])
            E = np.linalg.inv(np.linalg.inv(P[first]) @ P[last]) @ (
                np.linalg.inv(Q[first]) @ Q[last]
            )
            t_err.append(np.linalg.norm(E[:3, 3]) / L)
            r_err.append(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)) / L)
    return np.array(t_err), np.array(r_err)


def kitti_figures(t_err: np.ndarray, r_err: np.ndarray) -> dict[str, float]:
    """The report's four KITTI figures of per-segment errors."""
    return {
        "rte_pct": 100 * np.mean(t_err),
        "rre_deg_per_100m": 100 * np.degrees(np.mean(r_err)),
        "rte_rmse_pct": 100 * np.sqrt(np.mean(t_err**2)),
        "rre_rmse_deg_per_100m": 100 * np.degrees(np.sqrt(np.mean(r_err**2))),
    }


def lateral_errors(Q: np.ndarray, P: np.ndarray, n_steps: int) -> np.ndarray:
    """Per start frame s (every one that has frame s + n_steps): the estimated motion s -> e
    chained from the true pose at s, its position error at e across the true heading at e."""
    out = []
    for s in range(len(Q) - n_steps):
        e = s + n_steps
        end = Q[s] @ np.linalg.inv(P[s]) @ P[e]
        d = end[:3, 3] - Q[e][:3, 3]
        h = Q[e][:3, 0]
        left = np.array([-h[1], h[0], 0.0]) / np.hypot(h[0], h[1])
        out.append(abs(d @ left))
    return np.array(out)


def evo_rpe(Q: np.ndarray, P: np.ndarray, delta_m: float = 1.0):
    """evo's RPE with consecutive pairs on the estimate's path (its default): ``(trans_m,
    rot_deg)``; rotations are about z here, so the angle is exact from atan2."""
    ids = [0]
    acc = 0.0
    for k in range(1, len(P)):
        acc += float(np.linalg.norm(P[k, :3, 3] - P[k - 1, :3, 3]))
        if acc >= delta_m:
            ids.append(k)
            acc = 0.0
    tr, rot = [], []
    for i, j in zip(ids, ids[1:], strict=False):
        E = np.linalg.inv(np.linalg.inv(Q[i]) @ Q[j]) @ (np.linalg.inv(P[i]) @ P[j])
        assert np.allclose(E[:3, 2], [0, 0, 1])
        tr.append(np.linalg.norm(E[:3, 3]))
        rot.append(abs(np.degrees(np.arctan2(E[1, 0], E[0, 0]))))
    return np.array(tr), np.array(rot)


def drift_windows(Q: np.ndarray, P: np.ndarray, window_m: float = 10.0) -> np.ndarray:
    """log2(estimated / true distance) over each window from frame a to the first frame at least
    ``window_m`` of true path further."""
    dq = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1))])
    dp = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))])
    out = []
    for a in range(len(Q)):
        b = np.flatnonzero(dq >= dq[a] + window_m)
        if b.size:
            out.append(np.log2((dp[b[0]] - dp[a]) / (dq[b[0]] - dq[a])))
    return np.array(out)


def cli_json(*args: str) -> dict:
    r = CliRunner().invoke(main, ["eval", *args, "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def table_row(text: str, name: str) -> dict[str, str]:
    """The cells of row ``name`` of the summary table printed by ``zjhvo eval``, by header."""
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if cells[0] == name:
            return dict(zip(head, cells, strict=True))
    raise AssertionError(f"no row {name!r} in\n{text}")


# --- a noisy drift, three sequences of different lengths ----------------------------------


def curvy(n: int, seed: int) -> np.ndarray:
    """A ground truth of 0.1503 m steps (~1.5 m/s at 10 Hz) with a slowly swinging yaw rate. No
    segment length is within 0.07 steps of a whole number of steps (10 m / 0.1503 = 66.53, ...):
    a length of exactly k steps would leave the end frame to the rounding of the path length."""
    k = np.arange(n - 1)
    return chained(np.full(n - 1, 0.1503), 0.03 * np.sin(k / (25.0 + 5 * seed)))


def noisy(Q: np.ndarray, scale: float, bias: float, noise: float, seed: int) -> np.ndarray:
    """The true steps of ``Q`` (planar) re-chained with a scale error, a yaw bias per step and
    seeded noise on both."""
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(Q[:-1]) @ Q[1:]
    step = np.hypot(rel[:, 0, 3], rel[:, 1, 3]) * scale * (1 + rng.normal(0, noise, len(rel)))
    turn = np.arctan2(rel[:, 1, 0], rel[:, 0, 0]) + bias + rng.normal(0, noise / 10, len(rel))
    return chained(step, turn)


NOISY = {  # name: (frames, scale, yaw bias per step, noise) -- every DR start is used (< 500)
    "a": (590, 1.03, 4e-4, 0.05),
    "b": (420, 0.96, -1e-3, 0.02),
    "c": (500, 1.01, 2e-4, 0.10),
}


@pytest.fixture(scope="module")
def noisy_files(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    d = tmp_path_factory.mktemp("noisy")
    out = {}
    for k, (name, (n, scale, bias, noise)) in enumerate(NOISY.items()):
        Q = curvy(n, k)
        P = noisy(Q, scale, bias, noise, seed=100 + k)
        t = stamps(n)
        out[name] = (
            write_tum(d / "gt" / f"{name}.tum", t, Q),
            write_tum(d / "pred" / f"{name}.tum", t, P),
        )
    return out


def independent(files: dict[str, tuple[Path, Path]]) -> dict[str, dict]:
    """Per sequence, from the files as this file reads them: per-segment errors, lateral errors
    at 10 s (100 frames at 10 Hz), RPE per pair, drift per window."""
    out = {}
    for name, (g, p) in files.items():
        (tq, Q), (tp, P) = read_tum(g), read_tum(p)
        assert np.array_equal(tq, tp)
        t_err, r_err = devkit_segments(Q, P)
        tr, rot = evo_rpe(Q, P)
        out[name] = {
            "t_err": t_err,
            "r_err": r_err,
            "lat": lateral_errors(Q, P, 100),
            "rpe_trans": tr,
            "rpe_rot": rot,
            "drift": drift_windows(Q, P),
        }
    return out


# --- (a) the RMSE variants of RTE / RRE -------------------------------------------------------


def closed_form_segments(n_frames: int, scale: float, bias: float):
    """Per segment ``(t_err, r_err)`` of ``straight(n, scale, bias)`` against ``straight(n)``,
    derived by hand: the segment of length L from frame a ends at a + m, m = L / 0.125 + 1 (the
    first frame *beyond* L; path lengths are exact); the estimate's motion over m steps turns by
    m b and moves 0.125 s sum_{j<m} (cos jb, sin jb) = 0.125 s e^{i(m-1)b/2} sin(mb/2)/sin(b/2);
    the truth moves 0.125 m along x. So r_err = m b / L and t_err = |truth - estimate| / L
    (the error pose's translation is the estimate's rotation of that difference)."""
    t_err, r_err = [], []
    for a in range(0, n_frames, 10):
        for L in SHORT:
            m = round(L / STEP_M) + 1
            if a + m >= n_frames:
                continue
            if bias == 0:
                est = complex(STEP_M * scale * m, 0)
            else:
                est = (
                    STEP_M
                    * scale
                    * np.exp(1j * (m - 1) * bias / 2)
                    * np.sin(m * bias / 2)
                    / np.sin(bias / 2)
                )
            t_err.append(abs(STEP_M * m - est) / L)
            r_err.append(m * abs(bias) / L)
    return np.array(t_err), np.array(r_err)


@pytest.mark.parametrize(("scale", "bias"), [(1.1, 0.0), (1.0, 2e-3), (0.93, -1.5e-3)])
def test_rmse_of_a_known_scale_and_heading_bias_is_the_closed_form(scale, bias):
    n = 1000
    gt = Trajectory(stamps(n), straight(n), "gt")
    est = Trajectory(stamps(n), straight(n, scale, bias), "est")
    t_err, r_err = closed_form_segments(n, scale, bias)
    want = kitti_figures(t_err, r_err)
    m = evaluate_pair(gt, est, F64).metrics
    assert m["segments"] == t_err.size == 92 + 84 + 76 + 68 + 60 + 52 + 44 + 36
    for key, v in want.items():
        assert m[key] == pytest.approx(v, rel=REL, abs=1e-12), key
    # the RMSE is not the mean (the shorter segments' relative error is larger: 0.125 / L), by
    # far more than the tolerance
    assert m["rte_rmse_pct"] > m["rte_pct"] * (1 + 1e-6)
    if bias:
        assert m["rre_rmse_deg_per_100m"] > m["rre_deg_per_100m"] * (1 + 1e-6)
    if bias == 0:  # by hand: each t_err = |1 - s| (L + 0.125) / L
        e = abs(scale - 1) * (1 + STEP_M / np.array(SHORT))
        c = np.array([92, 84, 76, 68, 60, 52, 44, 36])
        assert m["rte_rmse_pct"] == pytest.approx(100 * np.sqrt(c @ e**2 / c.sum()), rel=REL)
    # the devkit's float32 steps (the default): the same segments (path lengths exact in float32
    # too); the RMSE is taken in float64 of the float32 errors (6e-8 each), the mean is the
    # devkit's float32 running sum (~1e-6 after a few hundred segments)
    dev = evaluate_pair(gt, est, EvalOptions(preset="short", frame="ego")).metrics
    assert dev["segments"] == m["segments"]
    for key, v in want.items():
        assert dev[key] == pytest.approx(v, rel=1e-6 if "rmse" in key else 1e-5, abs=1e-9), key


def test_rmse_mean_and_pooled_in_the_report_the_cli_and_its_table(noisy_files):
    ind = independent(noisy_files)
    pairs = list(noisy_files.values())
    args = [str(x) for pair in pairs for x in pair]
    rep = evaluate(pairs, F64)
    js = cli_json(*args, "--preset", "short", "--frame", "ego", "--kitti-arithmetic", "float64")
    dev = cli_json(*args, "--preset", "short", "--frame", "ego")  # devkit float32 steps
    keys = ("rte_pct", "rre_deg_per_100m", "rte_rmse_pct", "rre_rmse_deg_per_100m")
    per_seq = {}
    for name, x in ind.items():
        per_seq[name] = want = kitti_figures(x["t_err"], x["r_err"])
        for r in (rep, js):
            m = r["sequences"][name]
            assert m["segments"] == x["t_err"].size
            for key in keys:
                assert m[key] == pytest.approx(want[key], rel=REL), (name, key)
        assert want["rte_rmse_pct"] > 1.01 * want["rte_pct"]  # the noise makes them differ
        assert want["rre_rmse_deg_per_100m"] > 1.01 * want["rre_deg_per_100m"]
        assert dev["sequences"][name]["segments"] == x["t_err"].size
        for key in ("rte_rmse_pct", "rre_rmse_deg_per_100m"):
            assert dev["sequences"][name][key] == pytest.approx(want[key], rel=1e-6), (name, key)
    # mean: the average of the sequences' figures; pooled: every segment together
    t_all = np.concatenate([x["t_err"] for x in ind.values()])
    r_all = np.concatenate([x["r_err"] for x in ind.values()])
    pooled = kitti_figures(t_all, r_all)
    for r in (rep, js):
        assert r["pooled"]["segments"] == t_all.size
        for key in keys:
            mean = np.mean([per_seq[n][key] for n in ind])
            assert r["mean"][key] == pytest.approx(mean, rel=REL), key
            assert r["pooled"][key] == pytest.approx(pooled[key], rel=REL), key
            assert abs(mean - pooled[key]) > 1e-3 * pooled[key]  # the two are told apart
    for key in ("rte_rmse_pct", "rre_rmse_deg_per_100m"):
        assert dev["pooled"][key] == pytest.approx(pooled[key], rel=1e-6), key
    # the printed table carries the same RMSE figures (3 decimals)
    r = CliRunner().invoke(
        main,
        ["eval", *args, "--preset", "short", "--frame", "ego", "--kitti-arithmetic", "float64"],
    )
    assert r.exit_code == 0, r.output
    for name, want in [*per_seq.items(), ("**pooled**", pooled)]:
        row = table_row(r.stdout, name)
        assert float(row["RTE rmse %"]) == pytest.approx(want["rte_rmse_pct"], abs=5.1e-4)
        assert float(row["RRE rmse deg/100m"]) == pytest.approx(
            want["rre_rmse_deg_per_100m"], abs=5.1e-4
        )
        assert float(row["RTE %"]) == pytest.approx(want["rte_pct"], abs=5.1e-4)


# --- (b) the sign of the scale drift --------------------------------------------------------


def test_a_prediction_ten_percent_too_long_drifts_up_by_log2_of_1_1(tmp_path):
    """``scale_drift_log2_*`` is log2(estimated / true distance) (metrics.scale_drift, the plot's
    axis): +log2(1.1) = +0.1375 for an estimate 10 % too long, log2(0.9) < 0 for one too short.
    On a straight run of 0.125 m steps each 10 m window spans exactly 80 steps, so n - 80
    windows."""
    n = {"long": 400, "short": 250}
    scale = {"long": 1.1, "short": 0.9}
    pairs = []
    for name in n:
        t = stamps(n[name])
        gt = Trajectory(t, straight(n[name]), name)
        est = Trajectory(t, straight(n[name], scale[name]), "est")
        m = evaluate_pair(gt, est, F64).metrics
        assert m["scale_drift_log2_mean"] == pytest.approx(np.log2(scale[name]), rel=REL)
        assert m["scale_drift_log2_abs_max"] == pytest.approx(abs(np.log2(scale[name])), rel=REL)
        pairs += [
            write_tum(tmp_path / "gt" / f"{name}.tum", t, gt.T),
            write_tum(tmp_path / "pred" / f"{name}.tum", t, est.T),
        ]
        np.testing.assert_allclose(drift_windows(gt.T, est.T), np.log2(scale[name]), rtol=REL)
    js = cli_json(*map(str, pairs), "--preset", "short", "--frame", "ego")
    assert js["sequences"]["long"]["scale_drift_log2_mean"] == pytest.approx(
        0.1375035237499, rel=REL
    )
    assert js["sequences"]["long"]["scale_drift_log2_mean"] > 0
    assert js["sequences"]["short"]["scale_drift_log2_mean"] < 0
    w = {k: n[k] - 80 for k in n}
    pooled = (w["long"] * np.log2(1.1) + w["short"] * np.log2(0.9)) / (w["long"] + w["short"])
    assert js["pooled"]["scale_drift_log2_mean"] == pytest.approx(pooled, rel=REL)
    assert js["mean"]["scale_drift_log2_mean"] == pytest.approx(
        (np.log2(1.1) + np.log2(0.9)) / 2, rel=REL
    )


def test_scale_drift_of_a_noisy_prediction_equals_the_windows(noisy_files):
    ind = independent(noisy_files)
    rep = evaluate(list(noisy_files.values()), F64)
    for name, x in ind.items():
        m = rep["sequences"][name]
        assert m["scale_drift_log2_mean"] == pytest.approx(np.mean(x["drift"]), rel=REL)
        assert m["scale_drift_log2_abs_max"] == pytest.approx(np.max(np.abs(x["drift"])), rel=REL)
        assert np.sign(m["scale_drift_log2_mean"]) == np.sign(np.log2(NOISY[name][1]))
    alld = np.concatenate([x["drift"] for x in ind.values()])
    assert rep["pooled"]["scale_drift_log2_mean"] == pytest.approx(np.mean(alld), rel=REL)


# --- (c) the dead-reckoning horizon ---------------------------------------------------------


def lateral_closed_form(steps: int, scale: float, bias: float) -> float:
    """The estimate of ``straight(n, scale, bias)`` chained over ``steps`` steps from the true
    pose: across the true heading (x) it is off by 0.125 s sum_{j<steps} sin(j b)."""
    return abs(
        STEP_M
        * scale
        * np.sin(steps * bias / 2)
        * np.sin((steps - 1) * bias / 2)
        / np.sin(bias / 2)
    )


@pytest.mark.parametrize("hz", [10.0, 20.0])
def test_the_lateral_error_is_at_ten_seconds_of_stamps_and_each_horizon(hz):
    """``dr_lateral_median_m`` is the median lateral error after 10 s (DESIGN: "(10 s)";
    ``EvalOptions.dr_horizon_s``), counted in stamps, not frames: 100 steps at 10 Hz, 200 at
    20 Hz; ``dr_by_horizon`` holds 5..30 s."""
    n, scale, bias = 900, 1.05, 1e-3
    gt = Trajectory(stamps(n, hz), straight(n), "gt")
    est = Trajectory(stamps(n, hz), straight(n, scale, bias), "est")
    m = evaluate_pair(gt, est, F64).metrics
    ten = lateral_closed_form(round(10 * hz), scale, bias)
    assert m["dr_lateral_median_m"] == pytest.approx(ten, rel=REL)
    if hz == 20:  # 100 frames would be another figure: the test tells seconds from frames
        assert abs(lateral_closed_form(100, scale, bias) - ten) > 0.5 * ten
    assert set(m["dr_by_horizon"]) == {"5", "10", "15", "20", "25", "30"}
    for h, d in m["dr_by_horizon"].items():
        steps = round(float(h) * hz)
        want = lateral_closed_form(steps, scale, bias)
        assert d["median_m"] == pytest.approx(want, rel=REL), h
        np.testing.assert_allclose(lateral_errors(gt.T, est.T, steps), want, rtol=1e-9)
        for c, share in d["availability"].items():
            assert share == float(want < float(c)), (h, c)
        # starts: every frame with a stamp h seconds later, at most 500 (EvalOptions.dr_starts)
        assert d["starts"] == min(500, n - steps), h
    assert m["dr_availability"] == m["dr_by_horizon"]["10"]["availability"]
    assert m["dr_starts"] == m["dr_by_horizon"]["10"]["starts"] == min(500, n - round(10 * hz))


# --- (d) the pooled median -----------------------------------------------------------------


def test_the_pooled_lateral_median_is_over_every_start_not_a_median_of_medians(tmp_path):
    """Three straight runs whose estimates turn by constant biases: every start of a run has the
    same lateral error at 10 s (closed form), so the pooled median is the value of the run that
    holds the middle start: run a (300 starts of 450). The median of the runs' medians would be
    run b's, their mean another figure still."""
    runs = {"a": (400, 2e-4), "b": (150, 1e-3), "c": (200, 2.5e-3)}  # frames, bias; starts n - 100
    pairs, lat = [], {}
    for name, (n, bias) in runs.items():
        t = stamps(n)
        pairs.append(
            (
                write_tum(tmp_path / "gt" / f"{name}.tum", t, straight(n)),
                write_tum(tmp_path / "pred" / f"{name}.tum", t, straight(n, 1.0, bias)),
            )
        )
        lat[name] = lateral_closed_form(100, 1.0, bias)
    assert lat["a"] < lat["b"] < lat["c"]
    for rep in (
        evaluate(pairs, F64),
        cli_json(*[str(x) for p in pairs for x in p], "--preset", "short", "--frame", "ego"),
    ):
        for name in runs:
            m = rep["sequences"][name]
            assert m["dr_lateral_median_m"] == pytest.approx(lat[name], rel=REL)
        assert rep["pooled"]["dr_lateral_median_m"] == pytest.approx(lat["a"], rel=REL)
        assert rep["mean"]["dr_lateral_median_m"] == pytest.approx(
            np.mean(list(lat.values())), rel=REL
        )
        share = {
            c: (300 * (lat["a"] < c) + 50 * (lat["b"] < c) + 100 * (lat["c"] < c)) / 450
            for c in (3.66, 1.83, 0.5, 0.25)
        }
        for c, v in share.items():
            assert rep["pooled"]["dr_availability"][f"{c:g}"] == pytest.approx(v, rel=REL)


def test_pooled_medians_of_rpe_and_lateral_error_over_noisy_sequences(noisy_files):
    ind = independent(noisy_files)
    reps = (
        evaluate(list(noisy_files.values()), F64),
        cli_json(
            *[str(x) for p in noisy_files.values() for x in p],
            "--preset",
            "short",
            "--frame",
            "ego",
        ),
    )
    for rep in reps:
        for name, x in ind.items():
            m = rep["sequences"][name]
            assert m["dr_lateral_median_m"] == pytest.approx(np.median(x["lat"]), rel=REL)
            assert m["rpe_pairs"] == x["rpe_trans"].size
            for key, e in (("rpe_trans", "m"), ("rpe_rot", "deg")):
                v = x[key]
                assert m[f"{key}_median_{e}"] == pytest.approx(np.median(v), rel=REL), (name, key)
                assert m[f"{key}_mean_{e}"] == pytest.approx(np.mean(v), rel=REL), (name, key)
                assert m[f"{key}_rmse_{e}"] == pytest.approx(np.sqrt(np.mean(v**2)), rel=REL)
        p = rep["pooled"]
        for key, e in (("rpe_trans", "m"), ("rpe_rot", "deg"), ("lat", "")):
            allv = np.concatenate([x[key] for x in ind.values()])
            med_of_med = np.median([np.median(x[key]) for x in ind.values()])
            got = p["dr_lateral_median_m"] if key == "lat" else p[f"{key}_median_{e}"]
            assert got == pytest.approx(np.median(allv), rel=REL), key
            assert abs(np.median(allv) - med_of_med) > 1e-3 * np.median(allv), key  # told apart
            if key != "lat":
                assert p[f"{key}_rmse_{e}"] == pytest.approx(np.sqrt(np.mean(allv**2)), rel=REL)
        lat_all = np.concatenate([x["lat"] for x in ind.values()])
        for c, share in p["dr_availability"].items():
            assert share == pytest.approx(np.mean(lat_all < float(c)), rel=REL), c
