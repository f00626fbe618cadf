"""Issue 34, paper parity: ``--align 4dof`` and the planar ``se2`` against an independent solver,
and ``zjhvo eval --metrics bevodom2`` from the files a user has to the report and its summary,
each figure against a computation written here (the TUM files parsed with numpy; the
definitions' loop implementation of ``test_bevodom2_reference``).

The independent 4-DoF solver: for a yaw ``θ`` the best shift is the difference of the centroids,
so the cost is ``Σ |ŷ - Rz(θ) x̂|²`` of the centred points, a function of ``θ`` alone; it is
minimised by a grid of 3600 angles and then golden-section search (no SVD), and the rotation it
returns is about z by construction (roll and pitch stay as they are).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_bevodom2_reference import KEYS, absolute, noisy, ref_metrics, ref_relative, rot

from zjhvo.cli import main
from zjhvo.evaluation import EvalOptions, Trajectory, align, evaluate
from zjhvo.evaluation.run import evaluate_pair


# ----------------------------------------------------------------------------- the solver
def rz(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def solve_4dof(x: np.ndarray, y: np.ndarray, planar: bool = False) -> tuple[float, np.ndarray]:
    """``(θ, residuals (M, 3))`` of the least-squares rotation about z and shift of ``x`` onto
    ``y`` (``planar``: x and y only, z neither shifted nor counted: SE(2))."""
    if planar:
        x = x.copy()
        y = y.copy()
        x[:, 2] = y[:, 2] = 0.0
    xc, yc = x - x.mean(0), y - y.mean(0)

    def cost(t: float) -> float:
        return float(np.sum((yc - xc @ rz(t).T) ** 2))

    grid = np.linspace(-math.pi, math.pi, 3600, endpoint=False)
    k = int(np.argmin([cost(t) for t in grid]))
    a, b = grid[k] - 2 * math.pi / 3600, grid[k] + 2 * math.pi / 3600
    g = (math.sqrt(5) - 1) / 2
    for _ in range(80):  # golden-section search on [a, b]
        c1, c2 = b - g * (b - a), a + g * (b - a)
        if cost(c1) < cost(c2):
            b = c2
        else:
            a = c1
    theta = (a + b) / 2
    shift = y.mean(0) - x.mean(0) @ rz(theta).T
    return theta, y - (x @ rz(theta).T + shift)


def traj(T: np.ndarray, dt_ns: int = 100_000_000) -> Trajectory:
    return Trajectory(np.arange(len(T), dtype=np.int64) * dt_ns + 10**18, T)


def hilly(seed: int, n: int = 900, pitch_deg: float = 0.0, roll_deg: float = 0.0):
    """A ground robot's path with height (a hill) and per-frame roll and pitch noise, and a
    prediction of it with drift; ``pitch_deg``/``roll_deg`` tilt the prediction as a whole."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    pitch = np.radians(3.0) * np.sin(2 * np.pi * k / 400) + rng.normal(0, 0.004, n)
    roll = rng.normal(0, 0.004, n)
    yaw_rate = np.radians(0.3) * np.sin(2 * np.pi * k / 300)
    T0 = np.eye(4)
    gt = absolute(yaw_rate, pitch, roll, np.full(n, 0.5), T0)
    pred_rel = noisy(ref_relative(gt), rng, sig_t=0.005, sig_r_deg=(0.01, 0.1))
    pred = [gt[0]]
    for r in pred_rel:
        pred.append(pred[-1] @ r)
    P = np.array(pred)
    tilt = np.eye(4)
    tilt[:3, :3] = rot(0.4, np.radians(pitch_deg), np.radians(roll_deg))
    tilt[:3, 3] = (5.0, -3.0, 2.0)
    return gt, tilt @ P


# ----------------------------------------------------------------------------- 4-DoF, SE(2)
@pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)])
def test_4dof_is_the_least_squares_rotation_about_gravity(pitch: float, roll: float) -> None:
    """With height and roll/pitch noise (and the prediction tilted by 2 degrees of pitch or
    roll), the 4-DoF alignment is the independent solver's: the same residuals, a rotation about
    z only (roll and pitch not fitted), the report's ``ate_4dof_m`` their RMSE."""
    G, P = hilly(3, pitch_deg=pitch, roll_deg=roll)
    ref, est = traj(G), traj(P)
    al, S, s = align(ref, est, "4dof")
    theta, res = solve_4dof(P[:, :3, 3], G[:, :3, 3])
    np.testing.assert_allclose(ref.positions - al.positions, res, atol=1e-6)
    assert s == 1.0
    np.testing.assert_allclose(S[:3, :3], rz(theta), atol=1e-7)
    m = evaluate_pair(ref, est, EvalOptions(preset="short", align="4dof")).metrics
    want = math.sqrt(np.mean(np.sum(res**2, 1)))
    assert m["ate_4dof_m"] == pytest.approx(want, rel=1e-7)
    assert m["ate_m"] == pytest.approx(want, rel=1e-7)
    if pitch or roll:  # SE(3) takes the tilt out; 4-DoF cannot, by its definition
        assert m["ate_se3_m"] < 0.85 * m["ate_4dof_m"]
        assert m["ate_4dof_m"] > 0.2


def test_se2_is_planar_and_equals_4dof_on_planar_data() -> None:
    """SE(2): rotation about z and a shift in x, y fitted and measured in the plane (height
    neither shifted nor counted); on planar data it is the 4-DoF figure."""
    G, P = hilly(5)
    ref, est = traj(G), traj(P)
    m = evaluate_pair(ref, est, EvalOptions(preset="short")).metrics
    _, res2 = solve_4dof(P[:, :3, 3], G[:, :3, 3], planar=True)
    _, res4 = solve_4dof(P[:, :3, 3], G[:, :3, 3])
    assert m["ate_se2_m"] == pytest.approx(math.sqrt(np.mean(np.sum(res2**2, 1))), rel=1e-7)
    assert m["ate_4dof_m"] == pytest.approx(math.sqrt(np.mean(np.sum(res4**2, 1))), rel=1e-7)
    assert m["ate_4dof_m"] > m["ate_se2_m"] * 1.05  # height error counts in 4-DoF only
    al2 = align(ref, est, "se2")[0]
    np.testing.assert_allclose(al2.positions[:, 2], P[:, 2, 3], atol=1e-12)  # z not moved
    flat_G, flat_P = G.copy(), P.copy()
    flat_G[:, 2, 3] = 0.0
    flat_P[:, 2, 3] = 0.0
    flat = evaluate_pair(traj(flat_G), traj(flat_P), EvalOptions(preset="short")).metrics
    assert flat["ate_4dof_m"] == pytest.approx(flat["ate_se2_m"], rel=1e-9)


# ----------------------------------------------------------------------------- the journey
def read_tum(path: Path) -> np.ndarray:
    """``(N, 4, 4)`` of a TUM file, parsed here: ``t x y z qx qy qz qw``."""
    a = np.loadtxt(path, comments="#")
    q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
    x, y, z, w = q.T
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, 0, 0] = 1 - 2 * (y * y + z * z)
    T[:, 0, 1] = 2 * (x * y - z * w)
    T[:, 0, 2] = 2 * (x * z + y * w)
    T[:, 1, 0] = 2 * (x * y + z * w)
    T[:, 1, 1] = 1 - 2 * (x * x + z * z)
    T[:, 1, 2] = 2 * (y * z - x * w)
    T[:, 2, 0] = 2 * (x * z - y * w)
    T[:, 2, 1] = 2 * (y * z + x * w)
    T[:, 2, 2] = 1 - 2 * (x * x + y * y)
    T[:, :3, 3] = a[:, 1:4]
    return T


@pytest.fixture(scope="module")
def journey(tmp_path_factory) -> dict:
    """Two sequences as TUM files (one with a gap in its prediction), evaluated by the CLI
    with --metrics bevodom2 --align 4dof."""
    d = tmp_path_factory.mktemp("parity")
    specs = []
    for k, seed in enumerate((11, 12)):
        G, P = hilly(seed, n=700)
        keep = np.ones(len(P), bool)
        if k == 1:
            keep[300:310] = False  # a gap of 10 frames: 1.4 % of the poses
        traj(G).write_tum(d / f"seq{k}.tum")
        traj(P).subset(np.nonzero(keep)[0]).write_tum(d / f"pred{k}.tum")
        specs += [str(d / f"seq{k}.tum"), str(d / f"pred{k}.tum")]
    out = d / "r.json"
    args = ["eval", *specs, "--preset", "short", "--metrics", "bevodom2", "--align", "4dof"]
    res = CliRunner().invoke(main, [*args, "-o", str(out)])
    assert res.exit_code == 0, res.output
    return {"dir": d, "report": json.loads(out.read_text()), "output": res.output}


def test_eval_reports_the_released_figures_of_the_files(journey: dict) -> None:
    """Each sequence's ``bevodom2`` block equals the definitions computed here on the TUM files
    parsed with numpy (the matched poses: the gap's frames left out of both), to 1e-9."""
    rep, d = journey["report"], journey["dir"]
    lengths = tuple(rep["options"]["lengths_m"])
    assert lengths == (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)
    for k in (0, 1):
        G, P = read_tum(d / f"seq{k}.tum"), read_tum(d / f"pred{k}.tum")
        t_g = np.loadtxt(d / f"seq{k}.tum")[:, 0]
        t_p = np.loadtxt(d / f"pred{k}.tum")[:, 0]
        G = G[np.isin(np.round(t_g, 6), np.round(t_p, 6))]
        want = ref_metrics(ref_relative(G), ref_relative(P), lengths, 10)
        got = rep["sequences"][f"seq{k}"]["bevodom2"]
        assert got["relative_poses"] == len(P) - 1 == want["relative_poses"]
        assert got["segments"] == want["segments"] > 0
        for key in KEYS:
            assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), (k, key)
        assert got["ate_se3"] < got["ate_se3_rmse"]  # a mean, not the RMSE
        defs = got["definitions"]
        assert "mean (not RMSE)" in defs["ate_se3"] and "planar" in defs["t_err_avg"]
        assert "every 10 chained frames" in defs["rte"]
        assert "the first frame is not among" in defs["chaining"]
    mean = rep["mean"]["bevodom2"]
    for key in ("rte", "t_err_avg", "ate_se3", "ate_sim3"):
        per = [rep["sequences"][s]["bevodom2"][key] for s in ("seq0", "seq1")]
        assert mean[key] == pytest.approx(np.mean(per), rel=1e-12)
    assert rep["options"]["metrics"] == "bevodom2"


def test_the_summary_prints_the_released_figures(journey: dict) -> None:
    """The printed summary has the BEV-ODOM2 table: the six released keys per sequence and the
    mean, as the report holds them (3 decimals)."""
    out, rep = journey["output"], journey["report"]
    lines = out.splitlines()
    at = next(k for k, line in enumerate(lines) if line.startswith("BEV-ODOM2's released"))
    head = [c.strip() for c in lines[at + 2].strip("|").split("|")]
    assert head[1:7] == [
        "rte %",
        "rre deg/100m",
        "t_err_avg m",
        "R_err_avg deg",
        "ate_se3 m (mean)",
        "ate_sim3 m (mean)",
    ]
    rows = {
        c[0]: c[1:7]
        for line in lines[at + 4 : at + 7]
        if (c := [x.strip() for x in line.strip("|").split("|")])
    }
    keys = ("rte", "rre", "t_err_avg", "R_err_avg", "ate_se3", "ate_sim3")
    for name in ("seq0", "seq1"):
        b = rep["sequences"][name]["bevodom2"]
        assert rows[name] == [f"{b[k]:.3f}" for k in keys]
    assert rows["**mean**"] == [f"{rep['mean']['bevodom2'][k]:.3f}" for k in keys]


def test_4dof_in_the_report_and_the_default_report_unchanged(journey: dict) -> None:
    """``--align 4dof`` makes ``ate_m`` the 4-DoF figure (the solver's); without --metrics the
    report has no bevodom2 block and its figures are the same."""
    rep, d = journey["report"], journey["dir"]
    G, P = read_tum(d / "seq0.tum"), read_tum(d / "pred0.tum")
    _, res = solve_4dof(P[:, :3, 3], G[:, :3, 3])
    m = rep["sequences"]["seq0"]
    assert m["ate_m"] == m["ate_4dof_m"]
    assert m["ate_4dof_m"] == pytest.approx(math.sqrt(np.mean(np.sum(res**2, 1))), rel=1e-7)
    plain = evaluate([(d / "seq0.tum", d / "pred0.tum")], EvalOptions(preset="short"))
    p = plain["sequences"]["seq0"]
    assert "bevodom2" not in p and "bevodom2" not in plain["mean"]
    for key in ("rte_pct", "rre_deg_per_100m", "ate_se3_m", "ate_sim3_m", "ate_4dof_m"):
        assert p[key] == m[key]


def test_released_arithmetic_is_an_option() -> None:
    """``bevodom2_arithmetic="released"`` rounds each predicted relative pose's inverse to
    float32: on a perfect prediction R_err_avg becomes ~0.004 deg instead of ~0 (the released
    code's floor); the other figures do not move."""
    G, _ = hilly(7, n=400)
    ref = traj(G)
    got = {}
    for arith in ("float64", "released"):
        opt = EvalOptions(preset="short", metrics="bevodom2", bevodom2_arithmetic=arith)
        got[arith] = evaluate_pair(ref, ref, opt).metrics["bevodom2"]
    assert got["float64"]["R_err_avg"] < 1e-5
    assert 0.002 < got["released"]["R_err_avg"] < 0.008
    assert got["released"]["arithmetic"] == "released"
    assert "rounded to float32" in got["released"]["definitions"]["R_err_avg"]
    assert got["released"]["ate_se3"] == got["float64"]["ate_se3"]
