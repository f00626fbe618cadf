"""Coverage and tables against computations of their own (issue 33): how much of a sequence a
prediction with gaps covers, counted by brute force over the sampling lattice; which sequences a
table's Average is over, when any row, not only the first, lacks a figure or failed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zjhvo.evaluation.ground_truth import GroundTruth
from zjhvo.evaluation.matching import match
from zjhvo.evaluation.tables import paper_table
from zjhvo.evaluation.trajectory import Trajectory

PERIOD_NS = 66_666_667  # 15 Hz frames


def sequence_gt(n: int) -> GroundTruth:
    t = np.arange(n, dtype=np.int64) * PERIOD_NS + 1_700_000_000_000_000_000
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * 0.05
    traj = Trajectory(t, T, name="seq")
    return GroundTruth(traj, "seq", "seq", is_sequence=True, frame_t_ns=t)


def lattice(n: int, stride: float, offset: int) -> np.ndarray:
    """The frames a prediction at ``stride`` (frames per prediction) starting at ``offset``
    samples: round(offset + k * stride) within the sequence."""
    k = np.arange(int((n - 1 - offset) / stride) + 1)
    idx = np.unique(np.round(offset + k * stride).astype(int))
    return idx[idx <= n - 1]


def dropped(idx: np.ndarray, data, max_share: float) -> np.ndarray:
    """``idx`` less some runs of 1-3 consecutive poses (at most ``max_share`` of them, never the
    first or last, never two runs side by side)."""
    keep = np.ones(idx.size, bool)
    budget = int(max_share * idx.size)
    starts = data.draw(st.lists(st.integers(1, max(1, idx.size - 5)), max_size=12, unique=True))
    for s in sorted(starts):
        run = data.draw(st.integers(1, 3))
        lo, hi = s, min(s + run, idx.size - 1)
        if hi <= lo or budget < hi - lo or not keep[lo - 1 : hi + 1].all():
            continue
        keep[lo:hi] = False
        budget -= hi - lo
    return idx[keep]


def brute_coverage(n: int, stride: float, kept: int) -> tuple[int, float]:
    """Poses expected at ``stride`` over ``n`` frames (the most lattice points that fit), and the
    share of them the prediction holds."""
    expected = math.floor((n - 1) / stride + 1e-9) + 1
    return expected, min(1.0, kept / expected)


def coverage_of(n: int, idx: np.ndarray) -> tuple[float, int, float]:
    gt = sequence_gt(n)
    ref = gt.trajectory
    pred = Trajectory(ref.t_ns[idx], ref.T[idx], name="pred")
    m = match(gt, pred, max_dt_ns=PERIOD_NS // 4, min_matches=2)
    assert m.matched == idx.size
    return m.stride, m.expected, m.coverage


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(200, 1500),
    stride=st.integers(1, 12),
    offset=st.integers(0, 3),
    data=st.data(),
)
def test_coverage_of_an_integer_stride_with_gaps_is_the_brute_force_count(n, stride, offset, data):
    """Every s-th frame with runs of poses missing: the stride stays s (a missing pose is a
    gap, also a single one) and coverage is the kept poses over the lattice's."""
    idx = dropped(lattice(n, stride, offset % stride), data, 0.15 if stride == 1 else 0.3)
    expected, coverage = brute_coverage(n, stride, idx.size)
    got_stride, got_expected, got_coverage = coverage_of(n, idx)
    assert got_stride == pytest.approx(stride, abs=1e-12)
    assert got_expected == expected
    assert got_coverage == pytest.approx(coverage, abs=1e-12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(300, 1500),
    stride=st.floats(2.0, 12.0),
    offset=st.integers(0, 1),
    data=st.data(),
)
def test_coverage_of_another_rate_with_gaps_is_the_brute_force_count(n, stride, offset, data):
    """A prediction at another rate than the frames' (steps of floor and ceil of the stride)
    with gaps: its stride is the rate's ratio and its coverage the brute-force share, within
    the poses a mean of the steps can be off by."""
    idx = dropped(lattice(n, stride, offset), data, 0.3)
    expected, coverage = brute_coverage(n, stride, idx.size)
    got_stride, got_expected, got_coverage = coverage_of(n, idx)
    assert got_stride == pytest.approx(stride, rel=0.06)
    assert abs(got_expected - expected) <= max(2, 0.03 * expected)
    assert got_coverage == pytest.approx(coverage, abs=max(2, 0.03 * expected) / expected)


@pytest.mark.parametrize("stride", [1.25, 1.5, 1.6, 1.9])
def test_coverage_of_a_rate_between_the_frames_and_half_of_them(stride):
    """Steps of 1 and 2 without gaps: a rate of 1/stride of the frames', fully covered."""
    idx = lattice(900, stride, 0)
    got_stride, _, got_coverage = coverage_of(900, idx)
    assert got_stride == pytest.approx(stride, rel=0.01)
    assert got_coverage == pytest.approx(1.0, abs=0.01)


def test_every_frame_with_single_poses_missing_is_not_a_slower_rate():
    """KITTI's every frame, 10 % of the poses missing one at a time: 90 % covered (a stride
    estimate that takes the steps of 2 for the rate says 100 %)."""
    idx = np.arange(1000)
    idx = idx[(idx % 10 != 5)]
    got_stride, got_expected, got_coverage = coverage_of(1000, idx)
    assert (got_stride, got_expected) == (1.0, 1000)
    assert got_coverage == pytest.approx(0.9)


# -- tables ----------------------------------------------------------------------------------

KEYS = ("rte_pct", "rre_deg_per_100m", "ate_m")
SEQS = ("s0", "s1", "s2", "s3", "s4")


@st.composite
def reports(draw):
    """2-4 methods, each with some of the sequences; a figure may be null, a sequence may have
    failed, in any row."""
    rows = []
    for k in range(draw(st.integers(2, 4))):
        have = draw(st.lists(st.sampled_from(SEQS), min_size=1, max_size=len(SEQS), unique=True))
        seqs = {}
        for s in have:
            # each row's and sequence's figures apart (drawn values alone are often all 1.0)
            apart = 100.0 * k + 10.0 * SEQS.index(s)
            figures = {
                key: None if draw(st.integers(0, 4)) == 0 else apart + draw(st.floats(0.01, 9.0))
                for key in KEYS
            }
            if draw(st.integers(0, 5)) == 0:
                figures["status"] = "failed"
            seqs[s] = figures
        rows.append((f"method{k}", {"sequences": seqs, "mean": {}}))
    return rows


def expected_average(rows) -> tuple[list[str], list[list[float | None]]]:
    """The sequences in order of first appearance that every row has, has passed and has all
    three figures of; each row's mean over them (None where there are none)."""
    order: list[str] = []
    for _, rep in rows:
        order += [s for s in rep["sequences"] if s not in order]
    common = [
        s
        for s in order
        if all(
            s in rep["sequences"]
            and rep["sequences"][s].get("status") != "failed"
            and all(rep["sequences"][s][k] is not None for k in KEYS)
            for _, rep in rows
        )
    ]
    means = [
        [
            sum(rep["sequences"][s][k] for s in common) / len(common) if common else None
            for k in KEYS
        ]
        for _, rep in rows
    ]
    return common, means


def cells_of(table: str) -> dict[str, list[str]]:
    out = {}
    for line in table.splitlines():
        if line.startswith("| method |") or line.startswith("|---") or not line.startswith("| "):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[cells[0]] = cells[1:]
    return out


@settings(max_examples=80, deadline=None)
@given(rows=reports())
def test_the_average_is_over_what_every_row_has_passed_and_has_figures_for(rows):
    common, means = expected_average(rows)
    table = paper_table(rows, "markdown", digits=6)
    order: list[str] = []
    for _, rep in rows:
        order += [s for s in rep["sequences"] if s not in order]
    cells = cells_of(table)
    for (method, rep), mean in zip(rows, means, strict=True):
        got = cells[method]
        assert len(got) == 3 * len(order) + 3
        for j, s in enumerate(order):
            shown = got[3 * j : 3 * j + 3]
            m = rep["sequences"].get(s)
            for key, cell in zip(KEYS, shown, strict=True):
                if m is None or m[key] is None:
                    assert cell == "-", (method, s, key, cell)
                else:
                    failed = m.get("status") == "failed"
                    assert cell.endswith("†") == failed, (method, s, cell)
                    assert float(cell.rstrip("†")) == pytest.approx(m[key], abs=1e-6)
        for v, cell in zip(mean, got[-3:], strict=True):
            if v is None:
                assert cell == "-"
            else:
                assert float(cell) == pytest.approx(v, abs=1e-6), (method, common)
    caption = next(line for line in table.splitlines() if line.startswith("*"))
    if common:
        assert f"({', '.join(common)}" in caption
    else:
        assert "there is no Average" in caption


def test_a_figure_missing_in_the_last_row_only_keeps_the_sequence_out_of_every_average():
    full = {"rte_pct": 1.0, "rre_deg_per_100m": 2.0, "ate_m": 3.0}
    rows = [
        ("a", {"sequences": {"x": full, "y": {**full, "rte_pct": 5.0}}, "mean": {}}),
        ("b", {"sequences": {"x": full, "y": full}, "mean": {}}),
        ("c", {"sequences": {"x": full, "y": {**full, "ate_m": None}}, "mean": {}}),
    ]
    cells = cells_of(paper_table(rows, "markdown", digits=3))
    assert cells["a"][-3:] == ["1.000", "2.000", "3.000"]  # x only: y lacks c's ATE
    assert "y: not in the Average" in paper_table(rows, "markdown")


# -- a CRLF pose file cut by a block ---------------------------------------------------------


def crlf_file(path, cr_at: int, bad: bool) -> tuple[int, np.ndarray]:
    """A CRLF TUM file whose CRLF falls across byte ``cr_at`` (the CR at ``cr_at - 1``): a
    comment line pads it there. With ``bad``, a line with a word for a number 50 lines on:
    its line number, counted here; else the x column, read here with ``float``."""
    from zjhvo.textarrays import BLOCK_BYTES

    def line(k: int) -> bytes:
        return b"%d.000000 %d.5 0 0 0 0 0 1\r\n" % (1000 + k, k)

    out, k = bytearray(), 0
    while len(out) < cr_at - 200:
        out += line(k)
        k += 1
    out += b"#" + b"x" * (cr_at - 2 - len(out)) + b"\r\n"
    assert out[cr_at - 1 : cr_at + 1] == b"\r\n" and cr_at % BLOCK_BYTES == 0
    for _ in range(50):
        out += line(k)
        k += 1
    bad_line = out.count(b"\r\n") + 1
    if bad:
        out += b"%d.000000 oops 0 0 0 0 0 1\r\n" % (1000 + k)
    for _ in range(5):
        k += 1
        out += line(k)
    path.write_bytes(bytes(out))
    rows = [r.split() for r in bytes(out).split(b"\r\n") if r and not r.startswith(b"#")]
    return bad_line, np.array([] if bad else [float(r[1]) for r in rows])


@pytest.mark.parametrize("blocks", [1, 2])
def test_a_crlf_cut_by_a_block_is_one_line_end(tmp_path, blocks):
    """The CR of a CRLF at the end of a 1 MiB block and its LF at the start of the next are one
    line end: line numbers after it are the file's, and no pose is lost or gained."""
    from zjhvo.errors import SourceError
    from zjhvo.evaluation.trajectory import read_trajectory
    from zjhvo.textarrays import BLOCK_BYTES

    bad_line, _ = crlf_file(tmp_path / "bad.tum", blocks * BLOCK_BYTES, bad=True)
    with pytest.raises(SourceError, match=rf"bad\.tum: line {bad_line}: 'oops' is not a number"):
        read_trajectory(tmp_path / "bad.tum")
    _, x = crlf_file(tmp_path / "good.tum", blocks * BLOCK_BYTES, bad=False)
    tr = read_trajectory(tmp_path / "good.tum")
    assert len(tr) == x.size
    np.testing.assert_allclose(tr.positions[:, 0], x, rtol=0, atol=1e-9)


@pytest.mark.parametrize("end", [b"", b"\n", b"\r\n", b"\r"])
@pytest.mark.parametrize("size", ["small", "blocks"])
def test_the_last_pose_counts_with_any_line_end_or_none(tmp_path, end, size):
    """The last line of a pose file without a line end after it is a pose like the others."""
    from zjhvo.evaluation.trajectory import read_trajectory
    from zjhvo.textarrays import BLOCK_BYTES

    n = 40 if size == "small" else BLOCK_BYTES // 30 + 7
    lines = [b"%d.000000 %d.25 0 0 0 0 0 1" % (1000 + k, k) for k in range(n)]
    (tmp_path / "p.tum").write_bytes(b"\n".join(lines) + end)
    tr = read_trajectory(tmp_path / "p.tum")
    assert len(tr) == n
    np.testing.assert_allclose(tr.positions[-1, 0], n - 1 + 0.25, rtol=0, atol=1e-12)
    assert tr.t_ns[-1] == (1000 + n - 1) * 10**9


@pytest.mark.parametrize("min_coverage", [0.4, 0.95])
def test_a_prediction_below_its_minimum_coverage_fails(tmp_path, min_coverage):
    """Half of the prediction's poses match the ground truth (the other half fall 33 ms off every
    pose): coverage 0.5, so the sequence fails below --min-coverage 0.95 and passes above 0.4."""
    from test_eval import gt_traj

    from zjhvo.evaluation import EvalOptions, evaluate

    gt = gt_traj(120.0, seed=1)
    n = len(gt)
    off = gt.t_ns.copy()
    off[n // 2 :] += 33_000_000
    pred = Trajectory(off, gt.T.copy(), name="pred")
    gt.write_tum(tmp_path / "gt.tum")
    pred.write_tum(tmp_path / "pred.tum")
    rep = evaluate(
        [(str(tmp_path / "gt.tum"), str(tmp_path / "pred.tum"))],
        EvalOptions(min_coverage=min_coverage),
    )
    (m,) = rep["sequences"].values()
    assert m["coverage"] == pytest.approx(0.5, abs=0.01)
    failed = min_coverage > m["coverage"]
    assert (m.get("status") == "failed") == failed, m.get("status")
    assert bool(rep.get("failed")) == failed
