"""The journeys that end in a paper's numbers: a root converted from each dataset's published
format (KITTI odometry, NCLT, Oxford RobotCar, the ZJH-VO release), then every documented kind
of prediction handed to ``zjhvo eval`` against it.

A perfect prediction must score (near) zero whatever file format and frame it comes in: KITTI's
12 numbers in the camera frame (KITTI's own ``poses/NN.txt``) or in the ego frame, with and
without ``--times``, TUM in either frame, ``ROOT::SEQ`` and ``export-tum`` output. Predictions
are written here from the stored poses with this file's own arithmetic (``inv(E) @ T @ E``), so a
wrong frame mapping in eval shows as a large error, not as agreement with itself.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import converted_recording
from published_formats import write_kitti, write_nclt, write_oxford

from zjhvo import Root
from zjhvo.cli import main
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import ZjhvoError
from zjhvo.evaluation import EvalOptions, evaluate
from zjhvo.evaluation.tables import paper_table
from zjhvo.geometry import planar_T, pose3_of, rotmat_to_quat
from zjhvo.synth import RigOptions, synthesize_release

C = np.array([[0, 0, 1.0, 0], [-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])  # camera -> FLU
OPT = EvalOptions(preset="short")


def _inv(T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T)


def _kitti(path: Path, T: np.ndarray) -> Path:
    """KITTI's pose format: 12 numbers per line at 7 significant digits, as its files, in the
    world of the first pose (as KITTI's: 7 digits cannot hold Oxford's UTM coordinates)."""
    T = np.linalg.inv(T[0]) @ T
    path.write_text("".join(" ".join(f"{v:e}" for v in M[:3].ravel()) + "\n" for M in T))
    return path


def _tum(path: Path, t_ns: np.ndarray, T: np.ndarray) -> Path:
    q = rotmat_to_quat(T[:, :3, :3])
    path.write_text(
        "".join(
            f"{t // 10**9}.{t % 10**9:09d} "
            + " ".join(f"{v:.9f}" for v in (*T[k, :3, 3], *q[k]))
            + "\n"
            for k, t in enumerate(int(x) for x in t_ns)
        )
    )
    return path


def _times(path: Path, t_ns: np.ndarray) -> Path:
    path.write_text("".join(f"{t // 10**9}.{t % 10**9:09d}\n" for t in (int(x) for x in t_ns)))
    return path


class Case:
    """A converted root and its sequence, the ego poses, and where the ground truth sits."""

    def __init__(self, name: str, root: Path, seq: str, work: Path, kitti_src: Path | None = None):
        self.name, self.root, self.seq, self.work = name, root, seq, work
        s = Root(root)[seq]
        assert s.has_pose.all()
        self.t_ns, self.T = np.asarray(s.t_ns), s.T_map_ego
        frames = s.info.source.get("frames", {})
        self.E = np.array(frames["T_ego_gt"]) if "T_ego_gt" in frames else None
        self.kitti_src = kitti_src
        work.mkdir(parents=True, exist_ok=True)

    @property
    def gt(self) -> str:
        return f"{self.root}::{self.seq}"

    def in_frame(self, T: np.ndarray, frame: str) -> np.ndarray:
        """Ego poses ``T`` as a file in ``frame`` writes them (world likewise at frame 0's body)."""
        if frame == "ego":
            return T
        B = {"camera": self.E if self.name == "kitti" else C, "gt": self.E}[frame]
        return _inv(B) @ T @ B

    def times(self) -> Path:
        if self.kitti_src is not None:  # KITTI's own times.txt, as published
            return self.kitti_src / "sequences" / "09" / "times.txt"
        return _times(self.work / "times.txt", self.t_ns)


def _convert(src: Path, out: Path) -> None:
    res = convert([src], out, ConvertOptions(progress=False))
    assert all(r.status == "converted" for r in res), [r.error for r in res]


@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> dict[str, Case]:
    base = tmp_path_factory.mktemp("journeys")
    out: dict[str, Case] = {}
    k = write_kitti(base / "kitti_src", "09", n=150)  # 45 m at 10 Hz
    _convert(k.root, base / "kitti")
    out["kitti"] = Case("kitti", base / "kitti", "kitti_09", base / "k", k.root)
    n = write_nclt(base / "nclt_src", n=110)  # 26 m at 5 Hz
    _convert(base / "nclt_src", base / "nclt")
    out["nclt"] = Case("nclt", base / "nclt", n.name, base / "n")
    o = write_oxford(base / "ox_src", n=140)  # 35 m at 16 Hz
    _convert(base / "ox_src", base / "oxford")
    out["oxford"] = Case("oxford", base / "oxford", o.name, base / "o")
    z = synthesize_release(
        base / "ZJH-VO", {"Floor_00/traj_1": RigOptions(duration_s=45.0, width=48, height=30)}
    )
    _convert(base / "ZJH-VO", base / "zjhvo")
    out["zjhvo"] = Case("zjhvo", base / "zjhvo", next(iter(z)), base / "z")
    return out


DATASETS = ("kitti", "nclt", "oxford", "zjhvo")


def _perfect(m: dict) -> None:
    assert m["status"] == "ok" and m["coverage"] == 1.0, m.get("failure")
    assert m["segments"] >= 10
    assert m["rte_pct"] < 1e-3 and m["rre_deg_per_100m"] < 1e-3 and m["ate_m"] < 1e-3, (
        m["rte_pct"],
        m["rre_deg_per_100m"],
        m["ate_m"],
    )


FORMATS = [
    ("kitti", "camera", True),
    ("kitti", "camera", False),
    ("kitti", "ego", True),
    ("kitti", "ego", False),
    ("tum", "camera", True),
    ("tum", "ego", True),
]
# NCLT and Oxford publish their ground truth in a z-down body: files in that frame too
GT_FRAME = [("kitti", "gt", False), ("tum", "gt", True)]
CASES = [(d, *f) for d in DATASETS for f in FORMATS] + [
    (d, *f) for d in ("nclt", "oxford") for f in GT_FRAME
]


@pytest.mark.parametrize(("dataset", "fmt", "frame", "with_times"), CASES)
def test_a_perfect_prediction_scores_zero_in_every_format_and_frame(
    cases, dataset: str, fmt: str, frame: str, with_times: bool
) -> None:
    c = cases[dataset]
    if dataset == "kitti" and fmt == "kitti" and frame == "camera":
        pred = c.kitti_src / "poses" / "09.txt"  # KITTI's own published file
    elif fmt == "kitti":
        pred = _kitti(c.work / f"pred_{frame}.txt", c.in_frame(c.T, frame))
    else:
        pred = _tum(c.work / f"pred_{frame}.tum", c.t_ns, c.in_frame(c.T, frame))
    times = [c.times()] if with_times and fmt == "kitti" else None
    rep = evaluate([(c.gt, pred)], OPT, times=times)
    m = rep["sequences"][c.seq]
    _perfect(m)
    assert m["placement"]["frame"] == frame
    assert m["pairing"]["by"] == ("index" if fmt == "kitti" and not with_times else "stamps")
    if frame != "ego":
        exact = frame == "gt" or dataset == "kitti"  # else a camera at the ego's origin
        assert m["placement"]["mapped_by"] == ("T_ego_gt" if exact else "axes")
        assert "detected from the motion" in m["placement"]["how"]


@pytest.mark.parametrize("dataset", DATASETS)
def test_the_sequence_itself_and_its_export_score_zero(cases, dataset: str) -> None:
    c = cases[dataset]
    tum = c.work / "export.tum"
    r = CliRunner().invoke(main, ["export-tum", str(c.root), c.seq, "-o", str(tum)])
    assert r.exit_code == 0, r.output
    for pred in (c.gt, str(tum)):
        rep = evaluate([(c.gt, pred)], OPT)
        _perfect(rep["sequences"][c.seq])


def test_kitti_published_poses_against_the_converted_sequence_in_the_cli(cases) -> None:
    """The README's paper-table journey: KITTI's own poses/09.txt as the prediction of the
    converted kitti_09 scores zero, with or without --times, and the table says so."""
    c = cases["kitti"]
    poses = c.kitti_src / "poses" / "09.txt"
    for extra in ([], ["--times", str(c.times()), "--score-frame", "gt"]):
        out = c.work / f"rep{len(extra)}.json"
        r = CliRunner().invoke(
            main,
            ["eval", "kitti_09", str(poses), "--root", str(c.root), "--preset", "short"]
            + ["-o", str(out), *extra],
        )
        assert r.exit_code == 0, r.output
        m = json.loads(out.read_text())["sequences"]["kitti_09"]
        _perfect(m)
        assert "prediction in the camera frame (detected from the motion" in r.output
        assert "mapped through T_ego_gt" in r.output and "100.0 % coverage" in r.output
        assert ("by index" in r.output) == (not extra)
        assert "numbered, not stamped" not in r.output  # paired by index: it has stamps


def test_scored_in_the_ground_truths_body_equals_the_devkit_on_the_published_files(cases) -> None:
    """Against kitti_09 with --score-frame gt a prediction scores what the devkit gives it on
    poses/09.txt: RTE and RRE in camera 0, within the 7 digits of the files; the default (the
    ego frame, DESIGN's) differs by the lever arm of camera 0 in the velodyne frame."""
    c = cases["kitti"]
    drift = _drifted(c.T)
    pred = _kitti(c.work / "drift_cam.txt", c.in_frame(drift, "camera"))
    poses = c.kitti_src / "poses" / "09.txt"
    gt_body = EvalOptions(preset="short", score_frame="gt")
    on_root = evaluate([(c.gt, pred)], gt_body)["sequences"]["kitti_09"]
    on_files = evaluate([(poses, pred)], OPT, times=[c.times()])["sequences"]["09"]
    for key in ("rte_pct", "rre_deg_per_100m", "ate_se3_m", "rpe_trans_rmse_m"):
        assert on_root[key] == pytest.approx(on_files[key], rel=1e-4, abs=1e-5), key
    assert on_root["segments"] == on_files["segments"]
    assert on_root["scored_in"].startswith("KITTI's camera 0")
    ego = evaluate([(c.gt, pred)], OPT)
    assert ego["sequences"]["kitti_09"]["scored_in"] == "the ego frame"
    assert ego["sequences"]["kitti_09"]["rte_pct"] != pytest.approx(on_root["rte_pct"], rel=1e-6)


def _drifted(T: np.ndarray, scale: float = 1.03, yaw_per_step: float = 0.002) -> np.ndarray:
    """The true steps re-chained with a scale error and a yaw bias (a planar drift)."""
    p3 = pose3_of(np.linalg.inv(T[:-1]) @ T[1:])
    p3[:, :2] *= scale
    p3[:, 2] += yaw_per_step
    out = [T[0]]
    for k in range(len(p3)):
        out.append(out[-1] @ planar_T(*p3[k]))
    return np.stack(out)


@pytest.mark.parametrize("dataset", DATASETS)
def test_the_same_drift_in_camera_and_ego_frame_scores_the_same(cases, dataset: str) -> None:
    c = cases[dataset]
    d = _drifted(c.T)
    reps = {}
    for frame in ("camera", "ego"):
        pred = _kitti(c.work / f"drift_{frame}.txt", c.in_frame(d, frame))
        reps[frame] = evaluate([(c.gt, pred)], OPT)["sequences"][c.seq]
    a, b = reps["camera"], reps["ego"]
    assert a["rte_pct"] > 0.5  # the drift is seen
    for key in ("rte_pct", "rre_deg_per_100m", "ate_m", "ate_se2_m", "rpe_trans_rmse_m"):
        assert a[key] == pytest.approx(b[key], rel=1e-3, abs=1e-4), key
    assert (a["placement"]["frame"], b["placement"]["frame"]) == ("camera", "ego")


def test_rotations_rounded_off_orthonormal_are_not_rotation_error(cases) -> None:
    """A text file's rotations are not exactly orthonormal (7 digits); against a converted
    sequence, whose poses are rotations, they are taken projected: rounding is no RRE."""
    c = cases["kitti"]
    T = c.in_frame(c.T, "camera").copy()
    rng = np.random.default_rng(0)
    S = rng.uniform(-1, 1, (len(T), 3, 3))
    S = S + S.transpose(0, 2, 1)  # symmetric: no rotation, a stretch of a few ppm per pose
    T[:, :3, :3] = T[:, :3, :3] @ (np.eye(3) + 3e-6 * S)
    pred = _kitti(c.work / "rounded.txt", T)
    _perfect(evaluate([(c.gt, pred)], OPT)["sequences"]["kitti_09"])


@pytest.fixture(scope="module")
def gappy(tmp_path_factory) -> Case:
    """A recording with a localisation gap: frames without a pose."""
    from zjhvo.synth import Faults

    d = tmp_path_factory.mktemp("gappy")
    gap = Faults(loc_gap_s=(10.0, 2.0))
    converted_recording(
        d / "gap.mcap",
        d / "root",
        gap,
        duration_s=30.0,
        width=32,
        height=20,
        keep_images=False,
        seed=2,
    )
    c = Case.__new__(Case)
    s = Root(d / "root")["gap"]
    c.name, c.root, c.seq, c.work, c.kitti_src, c.E = "gap", d / "root", "gap", d, None, None
    c.t_ns, c.T = np.asarray(s.t_ns), s.T_map_ego
    c.has_pose = np.asarray(s.has_pose)
    return c


def test_kitti_files_without_stamps_pair_by_index_with_frames_without_pose(gappy) -> None:
    c = gappy
    ok = c.has_pose
    assert 0 < (~ok).sum() < ok.size
    posed = np.flatnonzero(ok)
    every = posed[np.clip(np.searchsorted(posed, np.arange(ok.size)), 0, posed.size - 1)]
    for name, T, how in (
        ("every.txt", c.T[every], "one per frame of gap"),  # a pose for every frame
        ("posed.txt", c.T[ok], "one per frame of gap with a pose"),
    ):
        rep = evaluate([(c.gt, _kitti(c.work / name, T))], EvalOptions(lengths_m=(2.0, 4.0)))
        m = rep["sequences"]["gap"]
        _perfect(m)
        assert m["pairing"]["by"] == "index" and m["pairing"]["how"].endswith(how)
    with pytest.raises(ZjhvoError, match=rf"for the sequence gap \({ok.sum()} with a pose\)") as e:
        evaluate([(c.gt, _kitti(c.work / "short.txt", c.T[ok][:-3]))], OPT)
    assert f"frames of {ok.size}" in str(e.value) and "--times" in str(e.value)


def test_a_partial_prediction_fails_its_coverage(cases) -> None:
    c = cases["kitti"]
    half = c.T[: len(c.T) // 2]
    pred = _kitti(c.work / "half.txt", c.in_frame(half, "camera"))
    times = c.work / "half_times.txt"
    times.write_text("".join((c.times()).read_text().splitlines(keepends=True)[: len(half)]))
    # without times: the counts do not match, and the error says what to do
    r = CliRunner().invoke(main, ["eval", "kitti_09", str(pred), "--root", str(c.root)])
    assert r.exit_code == 2
    assert "75 poses without stamps" in r.output and "150" in r.output and "--times" in r.output
    out = c.work / "half.json"
    r = CliRunner().invoke(
        main,
        ["eval", "kitti_09", str(pred), "--root", str(c.root), "--preset", "short"]
        + ["--times", str(times), "-o", str(out)],
    )
    assert r.exit_code == 1, r.output
    assert "covers 75 of 150 ground-truth poses (50.0 %)" in r.output
    rep = json.loads(out.read_text())
    assert rep["failed"] and rep["sequences"]["kitti_09"]["status"] == "failed"
    assert rep["mean"]["sequences"] == 0 and rep["mean"]["rte_pct"] is None
    r = CliRunner().invoke(
        main,
        ["eval", "kitti_09", str(pred), "--root", str(c.root), "--preset", "short"]
        + ["--times", str(times), "--min-coverage", "0.4"],
    )
    assert r.exit_code == 0, r.output
    # the sequence's whole times.txt with the first half of its poses: frames 0..74, failing
    r = CliRunner().invoke(
        main,
        ["eval", "kitti_09", str(pred), "--root", str(c.root), "--preset", "short"]
        + ["--times", str(c.times())],
    )
    assert r.exit_code == 1 and "75 poses for the 150 stamps of times.txt" in r.output
    assert "covers 75 of 150" in r.output


def test_a_times_file_of_another_clock_is_not_silent(cases, tmp_path: Path) -> None:
    """The right number of stamps at twice the spacing: half the prediction matches nothing."""
    c = cases["kitti"]
    pred = _kitti(tmp_path / "p.txt", c.in_frame(_drifted(c.T), "camera"))
    wrong = _times(tmp_path / "t2.txt", c.t_ns[0] + 2 * (c.t_ns - c.t_ns[0]))
    rep = evaluate([(c.gt, pred)], OPT, times=[wrong])
    w = rep["sequences"]["kitti_09"]["warnings"]
    assert any("75 of 150 predicted poses match no ground-truth pose" in x for x in w), w


def test_a_frame_the_motion_contradicts_gives_a_warning(cases, tmp_path: Path) -> None:
    c = cases["kitti"]
    pred = c.kitti_src / "poses" / "09.txt"  # camera axes
    rep = evaluate([(c.gt, pred)], EvalOptions(preset="short", frame="ego"))
    w = rep["sequences"]["kitti_09"]["warnings"]
    assert any(
        "--frame ego was given, but the prediction's motion says camera axes" in x for x in w
    )
    assert not evaluate([(c.gt, pred)], OPT)["sequences"]["kitti_09"]["warnings"]


def test_a_prediction_at_a_stride_covers_its_frames(cases) -> None:
    """FrameDataset(stride=8) predictions cover every 8th frame: coverage 1, stride 8."""
    c = cases["zjhvo"]
    k = np.arange(0, len(c.T), 8)
    rep = evaluate([(c.gt, _tum(c.work / "stride.tum", c.t_ns[k], c.T[k]))], OPT)
    m = rep["sequences"][c.seq]
    assert m["stride"] == 8 and m["coverage"] == 1.0 and m["expected_poses"] == k.size
    k2 = k[: k.size // 2]
    rep = evaluate([(c.gt, _tum(c.work / "stride2.tum", c.t_ns[k2], c.T[k2]))], OPT)
    assert rep["sequences"][c.seq]["coverage"] == pytest.approx(k2.size / k.size)
    assert rep["failed"]
    k3 = k[: round(k.size * 0.6)]  # a prediction that stops at 60 % of the sequence
    rep = evaluate([(c.gt, _tum(c.work / "stride3.tum", c.t_ns[k3], c.T[k3]))], OPT)
    assert rep["sequences"][c.seq]["coverage"] == pytest.approx(k3.size / k.size)
    assert rep["sequences"][c.seq]["gt_span_coverage"] is None  # a converted sequence's rule
    assert rep["failed"]


def test_a_file_that_cannot_be_placed_names_frame(cases, tmp_path: Path) -> None:
    c = cases["zjhvo"]
    # a body that moves along its y axis: neither convention
    S = np.array([[0, 1.0, 0, 0], [-1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    bad = _kitti(tmp_path / "sideways.txt", c.T @ S)
    with pytest.raises(ZjhvoError, match="cannot tell the frame") as err:
        evaluate([(c.gt, bad)], OPT)
    assert "--frame" in str(err.value)
    # told, it is taken as it is (and scores badly, as it should)
    rep = evaluate([(c.gt, bad)], EvalOptions(preset="short", frame="ego"))
    assert rep["sequences"][c.seq]["placement"]["how"] == "--frame ego"


def test_files_in_different_frames_need_the_sequence(cases, tmp_path: Path) -> None:
    c = cases["kitti"]
    poses = c.kitti_src / "poses" / "09.txt"
    ego = _kitti(tmp_path / "ego.txt", c.T)
    with pytest.raises(ZjhvoError, match="camera axes .* the prediction in ego axes") as err:
        evaluate([(poses, ego)], OPT)
    assert "--root" in str(err.value)


def test_table_rows_are_methods_and_columns_the_ground_truths(cases, tmp_path: Path) -> None:
    """Two methods evaluated in separate runs under different file names line up by the ground
    truth's sequence; a report over fewer sequences is marked and the Average covers the
    sequences both have."""
    k, z = cases["kitti"], cases["zjhvo"]
    ours = {
        c.name: _tum(tmp_path / f"ours_{c.name}.tum", c.t_ns, _drifted(c.T, 1.01)) for c in (k, z)
    }
    base = _tum(tmp_path / "baseline.tum", k.t_ns, _drifted(k.T, 1.05))
    a = evaluate([(k.gt, ours["kitti"]), (z.gt, ours["zjhvo"])], OPT, output=tmp_path / "a.json")
    b = evaluate([(k.gt, base)], OPT, output=tmp_path / "b.json")
    assert list(a["sequences"]) == ["kitti_09", z.seq] and list(b["sequences"]) == ["kitti_09"]
    md = paper_table([("ours", a), ("baseline", b)])
    head, _, row_a, row_b = md.splitlines()[:4]
    assert head.startswith("| method | kitti_09 RTE (%)") and f"| {z.seq} RTE (%)" in head
    cells_b = [x.strip() for x in row_b.split("|")[1:-1]]
    assert cells_b[0] == "baseline" and cells_b[1] == f"{b['sequences']['kitti_09']['rte_pct']:.2f}"
    assert cells_b[4:7] == ["-", "-", "-"]  # it lacks the ZJH-VO sequence
    # the Average is over kitti_09 only, for both rows
    cells_a = [x.strip() for x in row_a.split("|")[1:-1]]
    assert cells_a[7] == f"{a['sequences']['kitti_09']['rte_pct']:.2f}"
    assert cells_b[7] == cells_b[1]
    assert (
        f"Average over the 1 sequence every method has with all three figures (kitti_09; not {z.seq})"
        in md
    )
    assert "coverage 100.0 %" in md and "segments" in md
    r = CliRunner().invoke(main, ["table", str(tmp_path / "a.json"), str(tmp_path / "b.json")])
    assert r.exit_code == 0 and r.output == paper_table([("a", a), ("b", b)])
    # the baseline first: the columns are still every ground truth's, in order of appearance
    head = paper_table([("baseline", b), ("ours", a)]).splitlines()[0]
    assert head.index("kitti_09 RTE") < head.index(f"{z.seq} RTE") < head.index("Average RTE")
    # reports scored otherwise are not comparable
    for key, value in (("lengths_m", [100.0]), ("score_frame", "gt"), ("align", "sim3")):
        other = json.loads(json.dumps(b))
        other["options"][key] = value
        with pytest.raises(ZjhvoError, match=f"scored differently \\({key}"):
            paper_table([("ours", a), ("x", other)])
    # the same name against another ground truth is an error
    other = json.loads(json.dumps(b))
    other["sequences"]["kitti_09"]["gt_sha256"] = "0" * 64
    with pytest.raises(ZjhvoError, match="another ground truth"):
        paper_table([("ours", a), ("x", other)])


def test_the_average_is_over_one_set_of_sequences_for_every_column(cases, tmp_path: Path) -> None:
    """A sequence without RTE (too short for its lengths) stays out of every Average column, and
    the caption and the report's mean say so."""
    k, n = cases["kitti"], cases["nclt"]  # 45 m and 26 m
    opt = EvalOptions(lengths_m=(30.0,))
    preds = [_tum(tmp_path / f"{c.name}.tum", c.t_ns, _drifted(c.T, 1.02)) for c in (k, n)]
    rep = evaluate([(k.gt, preds[0]), (n.gt, preds[1])], opt)
    assert rep["sequences"][n.seq]["rte_pct"] is None and rep["sequences"][n.seq]["ate_m"] > 0
    assert rep["mean"]["left_out"]["rte_pct"] == [n.seq] and "ate_m" not in rep["mean"]["left_out"]
    md = paper_table([("ours", rep)])
    row = [x.strip() for x in md.splitlines()[2].split("|")[1:-1]]
    assert row[7:10] == row[1:4]  # the Average is kitti_09's, ATE included
    assert f"not {n.seq})" in md and f"{n.seq}: not in the Average: a row lacks a figure" in md


def test_a_sequence_that_fails_its_coverage_stays_out_of_mean_pooled_and_average(
    cases, tmp_path: Path
) -> None:
    """nclt's prediction covers a third of its frames: its figures are shown (daggered in the
    table) but the report's mean and pooled, and the table's Average, are kitti_09's alone."""
    k, n = cases["kitti"], cases["nclt"]
    opt = EvalOptions(lengths_m=(5.0,))
    third = len(n.T) // 3
    preds = [
        _tum(tmp_path / "k.tum", k.t_ns, _drifted(k.T, 1.02)),
        _tum(tmp_path / "n.tum", n.t_ns[:third], _drifted(n.T[:third], 1.3)),
    ]
    rep = evaluate([(k.gt, preds[0]), (n.gt, preds[1])], opt)
    alone = evaluate([(k.gt, preds[0])], opt)
    assert n.seq in rep["failed"] and rep["sequences"][n.seq]["rte_pct"] is not None
    for key in ("rte_pct", "rre_deg_per_100m", "ate_m"):
        assert rep["mean"][key] == alone["mean"][key], key
        assert rep["pooled"][key] == alone["pooled"][key], key
    assert rep["mean"]["sequences"] == 1
    md = paper_table([("ours", rep)])
    row = [x.strip() for x in md.splitlines()[2].split("|")[1:-1]]
    assert row[-3:] == row[1:4]  # the Average is kitti_09's
    assert row[4].endswith("†")  # nclt's figure shown, marked as failed


def test_align_sets_the_reported_ate_and_few_segments_warn(cases, tmp_path: Path) -> None:
    c = cases["nclt"]
    pred = _tum(tmp_path / "scaled.tum", c.t_ns, _drifted(c.T, 1.2, 0.0))
    reps = {
        a: evaluate([(c.gt, pred)], EvalOptions(preset="short", align=a)) for a in ("se3", "sim3")
    }
    se3, sim3 = (reps[a]["sequences"][c.seq] for a in ("se3", "sim3"))
    assert se3["ate_m"] == se3["ate_se3_m"] and sim3["ate_m"] == sim3["ate_sim3_m"]
    assert sim3["ate_m"] < 0.5 * se3["ate_m"]  # a scale error: Sim(3) absorbs it
    assert "Sim(3)-aligned" in paper_table([("x", reps["sim3"])])
    short = EvalOptions(lengths_m=(20.0,))
    rep = evaluate([(c.gt, pred)], short)
    m = rep["sequences"][c.seq]
    assert 0 < m["segments"] < 10
    assert any("segments only" in w for w in m["warnings"])
    r = CliRunner().invoke(
        main, ["eval", c.seq, str(pred), "--root", str(c.root), "--preset", "kitti"]
    )
    assert r.exit_code == 0 and "warning: nclt_2012-02-02: no RTE/RRE segment" in r.output


def test_arguments_in_the_wrong_order_say_so(cases) -> None:
    c = cases["zjhvo"]
    tum = c.work / "export.tum"
    CliRunner().invoke(main, ["export-tum", str(c.root), c.seq, "-o", str(tum)])
    r = CliRunner().invoke(main, ["eval", c.seq, str(tum)])  # no --root
    assert r.exit_code == 2 and "needs --root ROOT" in r.output
    r = CliRunner().invoke(main, ["eval", str(tum), c.seq, "--root", str(c.root)])  # swapped
    assert r.exit_code == 2 and "the arguments go GT PRED" in r.output


def test_two_poses_say_so(cases, tmp_path: Path) -> None:
    c = cases["zjhvo"]
    pred = _tum(tmp_path / "two.tum", c.t_ns[:2], c.T[:2])
    r = CliRunner().invoke(main, ["eval", c.seq, str(pred), "--root", str(c.root)])
    assert r.exit_code == 2
    assert "the prediction holds 2 poses: the metrics need at least 10" in r.output


def test_plots_are_labelled_and_show_the_whole_path(cases, tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zjhvo.evaluation.ground_truth import read_ground_truth
    from zjhvo.evaluation.plots import _devkit, _overview, plane_axes
    from zjhvo.evaluation.run import evaluate_one
    from zjhvo.evaluation.trajectory import read_trajectory

    c = cases["kitti"]
    pred = _kitti(tmp_path / "d.txt", c.in_frame(_drifted(c.T), "camera"))
    res = evaluate_one(read_ground_truth(c.gt), read_trajectory(pred), OPT, c.seq)
    fig = _overview(res, plt)
    traj, along, drift, lateral = fig.axes
    assert (traj.get_xlabel(), traj.get_ylabel()) == ("x (m)", "y (m)")
    assert traj.get_title().startswith("kitti_09: trajectories")
    x0, x1 = traj.get_xlim()
    y0, y1 = traj.get_ylim()
    P = res.ref.positions
    assert (
        x0 <= P[:, 0].min() and x1 >= P[:, 0].max() and y0 <= P[:, 1].min() <= P[:, 1].max() <= y1
    )
    path = res.ref.path_lengths()[-1]
    for ax in (along, drift):
        assert ax.get_xlim() == pytest.approx((0, path)) and "(m)" in ax.get_xlabel()
        assert ax.get_ylabel() and ax.get_title()
    assert lateral.get_xlabel() == "dead-reckoning horizon (s)"
    plt.close(fig)
    fig = _devkit(res, plt)
    labels = [(a.get_xlabel(), a.get_ylabel()) for a in fig.axes]
    assert labels == [
        ("segment length (m)", "translation error (%)"),
        ("speed (m/s)", "translation error (%)"),
        ("segment length (m)", "rotation error (deg/100 m)"),
        ("speed (m/s)", "rotation error (deg/100 m)"),
    ]
    assert all(len(a.lines[0].get_xdata()) >= 1 for a in fig.axes)
    plt.close(fig)
    # camera axes (y down, z forward) are seen as x-z; an ego path as x-y, also when straight
    cam = (_inv(C) @ c.T @ C)[:, :3, 3]
    assert plane_axes(cam) == (0, 2) and plane_axes(c.T[:, :3, 3]) == (0, 1)
    line = np.zeros((20, 3))
    line[:, 0] = np.arange(20.0)
    assert plane_axes(line) == (0, 1)
    files = evaluate([(c.gt, pred)], OPT, plots=tmp_path / "plots")["plots"]
    assert sorted(Path(f).name for f in files) == ["eval_kitti_09.png", "eval_kitti_09_kitti.png"]


def test_rerunning_with_another_root_copy_keeps_names(cases, tmp_path: Path) -> None:
    """Rows are named after the sequence, so the same method against a copy of the root (another
    path) lines up in a table; the ground truth's digest is the same."""
    c = cases["zjhvo"]
    copy = tmp_path / "copy"
    shutil.copytree(c.root, copy)
    pred = _tum(tmp_path / "p.tum", c.t_ns, c.T)
    a = evaluate([(c.gt, pred)], OPT)
    b = evaluate([(f"{copy}::{c.seq}", pred)], OPT)
    assert a["sequences"][c.seq]["gt_sha256"] == b["sequences"][c.seq]["gt_sha256"]
    assert "| x |" in paper_table([("x", a), ("y", b)])


def _readme_block(heading: str) -> list[str]:
    text = (Path(__file__).parents[1] / "README.md").read_text()
    rest = text[text.index(heading) :]
    block = rest[rest.index("```bash\n") + 8 :]
    return block[: block.index("```")].strip().splitlines()


def test_the_readme_paper_table_recipe_runs(tmp_path: Path, monkeypatch) -> None:
    """The README's copy-paste block from predictions to table.tex, line by line through the CLI.
    Its first two lines (``zjhvo demo`` and the example model, a minute together) are stood in
    for by a small recording converted to ``zjhvo-demo/data`` and the example's own prediction
    rule (``constant_velocity_model`` at stride 8) written with ``RelativePredictionWriter``."""
    import importlib.util

    from zjhvo.evaluation.writer import RelativePredictionWriter

    lines = _readme_block("### The paper's tables, from a model's predictions to `table.tex`")
    assert lines[0] == "zjhvo demo"
    assert lines[1] == "python3 examples/evaluate_model.py --root zjhvo-demo/data --out preds"
    monkeypatch.chdir(tmp_path)
    converted_recording(
        Path("recording.mcap"),
        Path("zjhvo-demo/data"),
        duration_s=30.0,
        width=48,
        height=30,
        keep_images=False,
        seed=1,
    )
    spec = importlib.util.spec_from_file_location(
        "evaluate_model", Path(__file__).parents[1] / "examples" / "evaluate_model.py"
    )
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    t = np.asarray(Root("zjhvo-demo/data")["recording"].t_ns)
    k = np.arange(0, len(t) - 8, 8)
    import torch

    stamps = torch.tensor(np.stack([t[k], t[k + 8]], 1))
    with RelativePredictionWriter("preds/recording_pred.txt") as w:
        w.add(stamps, example.constant_velocity_model(stamps))
    import shlex

    for line in lines[2:]:
        args = shlex.split(line)
        assert args[0] == "zjhvo", line
        r = CliRunner().invoke(main, args[1:])
        assert r.exit_code == 0, (line, r.output)
    tex = Path("table.tex").read_text()
    ours = json.loads(Path("reports/ours.json").read_text())["sequences"]["recording"]
    assert f"ours & {ours['rte_pct']:.2f} & " in tex and "oracle & 0.00 & 0.00 & 0.00" in tex
    assert ours["stride"] == 8 and ours["coverage"] == 1.0


def test_spec_pairs_is_the_cli_pairing_in_python(tmp_path: Path) -> None:
    from zjhvo.errors import ProfileError
    from zjhvo.evaluation.run import spec_pairs

    gt = tmp_path / "gt.tum"
    gt.write_text("0 0 0 0 0 0 0 1\n")
    assert spec_pairs([str(gt), "p.txt", "Floor_00_traj_3", "q.txt"], root="data") == [
        (str(gt), "p.txt"),  # a file stays a file
        ("data::Floor_00_traj_3", "q.txt"),  # a name is a sequence of the root
    ]
    assert spec_pairs(["a", "b"]) == [("a", "b")]
    with pytest.raises(ProfileError, match="GT PRED pairs"):
        spec_pairs(["a", "b", "c"])
