"""Large valid-looking text files (issue 32, class 6): pose files, ``--times`` lists, INS and
ground-truth CSVs of many megabytes, each valid (or refused at its first line), must be read
streaming into typed arrays: the peak memory grows by a small constant per MiB of input (not
the 10-30 MiB per MiB that Python lists of strings and floats cost), the time stays a fraction
of a second per MiB, and the column count is checked on the first data line.

Each file is written by a generator below at two sizes (``SIZES_MIB``); each case runs in its
own forked child (``forkcases``), and the test compares the two: the growth of the peak RSS and
of the time from the small file to the large one, per MiB of input, must stay under the kind's
``BOUNDS``. A growth is what a size adds, so the start-up (imports, the recording ``view``
opens) drops out; each time bound is 3-4 times what this code measures (it holds on a loaded
machine), each memory bound 1.5 times (memory hardly varies with load), and each memory bound is
under what the line-by-line readers measured (``BOUNDS`` gives both; the time bounds too, but
for one kind). The limits themselves were measured once at full size (the README's section
on untrusted input): a test at those sizes would write 2 GB of text.

The other tests check that the streaming readers read what the line-by-line ones did (numbers,
stamps, comments, commas, CRLF, blank lines), name the line of every refusal past the first
block read, refuse a file past its limit, and that the vectorised chaining of relative motions
equals the loop it replaced.
"""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import forkcases
import numpy as np
import pytest
from click.testing import CliRunner
from published_formats import write_kitti, write_nclt, write_oxford

import zjhvo.conversion.convert  # noqa: F401 - loaded once, before the cases fork
import zjhvo.evaluation.run  # noqa: F401
import zjhvo.view  # noqa: F401
from zjhvo.cli import main
from zjhvo.errors import SourceError
from zjhvo.synth import RigOptions, synthesize_release

LIMIT_S = 60  # a case still running then is a hang
SIZES_MIB = (4, 16)  # each crafted file at these two sizes
#: kind -> (the most the peak RSS may grow per MiB of input from the small size to the large,
#: in MiB; the most the time may grow per MiB, in seconds). Measured from 4 to 16 MiB on the
#: 2-core machine (this code / the line-by-line readers it replaced), MiB per MiB and s per MiB:
#: eval-tum 5.6 / 12.5 and 0.13 / 0.45; eval-relative 10 / 19 and 0.23 / 1.27; eval-times
#: 0.25 / 31 and 0.16 / 1.63; eval-1333-columns 0 / 10.3 and 0 / 0.36; view-tum 2.1 / 10.5
#: and 0.02 / 0.24; convert-nclt 5.3 / 12.3 and 0.09 / 0.15 (memory tells them apart);
#: convert-oxford 1.2 / 7 and 0.04 / 0.25; convert-release 4.4 / 11.3 and 0.03 / 0.36;
#: convert-kitti-poses 0 / 2.6 and 0 / 0.14. The peak RSS of one case varies by up to 20 MiB
#: from run to run (1.7 MiB per MiB over this span): each memory bound leaves that and more.
#: Times vary with the load (one case measured 0.03 to 0.12 s per MiB beside other suites):
#: each time bound is 3-4x this code's usual figure and under the old readers' for all
#: kinds but convert-nclt, which the memory bound tells apart.
BOUNDS = {
    "eval-tum": (9.0, 0.4),
    "eval-relative": (15.0, 1.0),  # 0.84 once at the lowest versions (numpy 1.24)
    "eval-times": (1.5, 0.6),
    "eval-1333-columns": (1.5, 0.15),
    "view-tum": (5.0, 0.12),
    "convert-nclt": (8.0, 0.3),
    "convert-oxford": (3.5, 0.2),
    "convert-release": (7.0, 0.25),
    "convert-kitti-poses": (1.5, 0.1),
}
GIB = forkcases.GIB
MIB = 1 << 20
T0_S = 1_700_000_000


# ------------------------------------------------------------------- checks (in a forked child)
def _cli(args: list[str]) -> dict:
    res = CliRunner().invoke(main, args)
    out = {"exit": res.exit_code, "output": res.output[-3000:]}
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        out["escaped"] = f"{type(res.exception).__name__}: {res.exception}"
    return out


def check_eval(args: list[str]) -> dict:
    return _cli(["eval", *args, "--preset", "short"])


def check_view(args: list[str]) -> dict:
    return _cli(["view", *args])


def check_convert(arg: dict) -> dict:
    out = _cli(["convert", arg["src"], "-o", arg["root"], "--no-progress"])
    docs = list(Path(arg["root"]).glob("*/sequence.json"))
    out["counts"] = json.loads(docs[0].read_text())["counts"] if docs else {}
    return out


# ------------------------------------------------------------------------------ the generators
def _lines_to(path: Path, target_bytes: int, head: str, line_of, tail: str = "") -> int:
    """``head``, then ``line_of(k)`` for k = 0, 1, ... until the file holds ``target_bytes``,
    then ``tail``; returns the number of lines written by ``line_of``."""
    with path.open("w") as f:
        f.write(head)
        size, k, block = len(head), 0, 20_000
        while size < target_bytes:
            text = "".join(line_of(i) for i in range(k, k + block))
            if size + len(text) > target_bytes:  # the last block: only what fits
                text = text[: max(text.rfind("\n", 0, target_bytes - size) + 1, 0)]
                if not text:
                    break
                k += text.count("\n")
                f.write(text)
                break
            f.write(text)
            size += len(text)
            k += block
        f.write(tail)
    return k


def _stamp(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def tum_file(path: Path, size: int, rate_hz: float = 100.0) -> int:
    """A TUM trajectory of ``size`` bytes: a drive along x turning slowly, at ``rate_hz``."""
    dt = round(1e9 / rate_hz)

    def line(k: int) -> str:
        yaw = 1e-4 * k
        return (
            f"{_stamp(T0_S * 10**9 + k * dt)} {0.01 * k:.9f} {0.5 * math.sin(1e-3 * k):.9f} "
            f"0.000000000 0.000000000 0.000000000 {math.sin(yaw / 2):.9f} {math.cos(yaw / 2):.9f}\n"
        )

    return _lines_to(path, size, "# timestamp x y z qx qy qz qw\n", line)


def relative_file(path: Path, size: int) -> int:
    """A relative 3-DoF file (``t_i t_j tx ty yaw``) of ``size`` bytes, consecutive at 10 Hz."""

    def line(k: int) -> str:
        return (
            f"{_stamp(T0_S * 10**9 + k * 10**8)} {_stamp(T0_S * 10**9 + (k + 1) * 10**8)} "
            f"{-0.1 - 0.01 * math.sin(k):.9f} {0.002 * math.cos(k):.9f} {0.001 * math.sin(0.1 * k):.9f}\n"
        )

    return _lines_to(path, size, "# zjhvo-relative\n", line)


def times_case(d: Path, size: int) -> list[str]:
    """200 KITTI poses, their ground truth (TUM at the same stamps) and a ``--times`` file of
    ``size`` bytes whose first 200 stamps are theirs (a times.txt of a longer sequence)."""
    kitti, gt, times = d / "pred.txt", d / "gt.tum", d / "times.txt"
    rows, tum = [], ["# timestamp x y z qx qy qz qw\n"]
    for k in range(200):
        x, y = 0.5 * k, 0.2 * math.sin(0.05 * k)
        rows.append(f"1 0 0 {x:.6f} 0 1 0 {y:.6f} 0 0 1 0\n")
        tum.append(f"{0.1 * k:.6f} {x:.6f} {y:.6f} 0 0 0 0 1\n")
    kitti.write_text("".join(rows))
    gt.write_text("".join(tum))
    _lines_to(times, size, "", lambda k: f"{0.1 * k:.6e}\n")
    return [str(gt), str(kitti), "--times", str(times)]


def wide_file(path: Path, size: int) -> None:
    """Lines of 1,333 columns (2,666 characters: under the line limit)."""
    row = "1 " * 1332 + "1\n"
    with path.open("w") as f:
        for _ in range(max(size // len(row), 1)):
            f.write(row)


def _prefix_rows(path: Path, size: int, header_lines: int, step_us: int, sep: str) -> int:
    """Rows before the first data row of a CSV (after ``header_lines``): the first row's values
    at stamps ``step_us`` apart running up to it (the vehicle standing still before the
    images), until the file holds ``size`` bytes; returns the rows added."""
    lines = path.read_text().splitlines(keepends=True)
    head, first, rest = lines[:header_lines], lines[header_lines], lines[header_lines:]
    t0, _, values = first.partition(sep)
    t0_us = int(t0)
    budget = size - sum(map(len, lines))
    n = max(budget // (len(first) + 1), 0)
    with path.open("w") as f:
        f.write("".join(head))
        for s in range(0, n, 50_000):
            f.write(
                "".join(
                    f"{t0_us - (n - k) * step_us}{sep}{values}"
                    for k in range(s, min(n, s + 50_000))
                )
            )
        f.write("".join(rest))
    return n


def _release_prefix(path: Path, size: int) -> int:
    """TUM rows before the first of a release's ``tum_gt.txt`` at 100 Hz (standing still)."""
    lines = path.read_text().splitlines(keepends=True)
    head, first = lines[0], lines[1]
    stamp, _, values = first.partition(" ")
    sec, _, frac = stamp.partition(".")
    t0 = int(sec) * 10**9 + int(frac.ljust(9, "0"))
    n = max((size - sum(map(len, lines))) // len(first), 0)
    with path.open("w") as f:
        f.write(head)
        for s in range(0, n, 50_000):
            f.write(
                "".join(
                    f"{_stamp(t0 - (n - k) * 10**7)} {values}" for k in range(s, min(n, s + 50_000))
                )
            )
        f.write("".join(lines[1:]))
    return n


# --------------------------------------------------------------------------------- the cases
KINDS = (
    "eval-tum",
    "eval-relative",
    "eval-times",
    "eval-1333-columns",
    "view-tum",
    "convert-nclt",
    "convert-oxford",
    "convert-release",
    "convert-kitti-poses",
)

#: kind -> (exit code, a part of the output)
EXPECT = {
    "eval-tum": (0, "of the estimate's"),
    "eval-relative": (0, "of the estimate's"),
    "eval-times": (0, "taken as frames 0..199"),
    "eval-1333-columns": (2, "1333 columns: not TUM (8), KITTI (12) or relative 3-DoF (5)"),
    "view-tum": (2, "estimated poses match"),
    "convert-nclt": (0, "converted"),
    "convert-oxford": (0, "converted"),
    "convert-release": (0, "converted"),
    "convert-kitti-poses": (1, "poses for 8 frames"),
}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    from conftest import converted_recording

    base = tmp_path_factory.mktemp("text")
    view_root = converted_recording(base / "rec.mcap", base / "view-root", duration_s=2.0)
    evals: dict[str, object] = {}
    views: dict[str, object] = {}
    converts: dict[str, object] = {}
    for mib in SIZES_MIB:
        size = mib * MIB
        d = base / f"{mib}"
        d.mkdir()
        tum = d / "pred.tum"
        tum_file(tum, size)
        evals[f"eval-tum@{mib}"] = [str(tum), str(tum)]
        rel = d / "rel.txt"
        relative_file(rel, size)
        evals[f"eval-relative@{mib}"] = [str(rel), str(rel)]
        (d / "times").mkdir()
        evals[f"eval-times@{mib}"] = times_case(d / "times", size)
        wide = d / "wide.txt"
        wide_file(wide, size)
        small_gt = d / "gt-small.tum"
        tum_file(small_gt, 64 << 10)
        evals[f"eval-1333-columns@{mib}"] = [str(small_gt), str(wide)]
        views[f"view-tum@{mib}"] = [str(view_root), "rec", "--save", str(d / "v.rrd")]
        views[f"view-tum@{mib}"] += ["--pred", str(tum), "--no-pairs"]  # type: ignore[operator]
        write_nclt(d / "nclt", n=10)
        _prefix_rows(
            d / "nclt/2012-02-02/ground_truth/groundtruth_2012-02-02.csv", size, 1, 10_000, ","
        )
        write_oxford(d / "oxford", n=10)
        _prefix_rows(d / "oxford/2019-01-11-12-26-55/gps/ins.csv", size, 1, 20_000, ",")
        rel_tree = d / "release" / "ZJH-VO"
        synthesize_release(
            rel_tree, {"Floor_00/traj_1": RigOptions(duration_s=1.0, width=96, height=64)}
        )
        _release_prefix(rel_tree / "Floor_00/traj_1/tum_gt.txt", size)
        write_kitti(d / "kitti", "00", n=8)
        poses = d / "kitti/dataset/poses/00.txt"
        row = poses.read_text().splitlines(keepends=True)[0]
        with poses.open("a") as f:
            f.write(row * ((size - poses.stat().st_size) // len(row)))
        for kind, src in (
            ("nclt", d / "nclt"),
            ("oxford", d / "oxford"),
            ("release", rel_tree),
            ("kitti-poses", d / "kitti/dataset"),
        ):
            converts[f"convert-{kind}@{mib}"] = {"src": str(src), "root": str(d / f"root-{kind}")}
    out = forkcases.run_cases(evals, "test_untrusted_text:check_eval", LIMIT_S)
    out |= forkcases.run_cases(views, "test_untrusted_text:check_view", LIMIT_S)
    out |= forkcases.run_cases(converts, "test_untrusted_text:check_convert", LIMIT_S)
    shutil.rmtree(base, ignore_errors=True)  # 300 MB of text
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_a_large_text_file_is_read_streaming_within_bounds(kind: str, outcomes) -> None:
    if kind.startswith("view") and importlib.util.find_spec("rerun") is None:
        pytest.skip("zjhvo view needs rerun-sdk: pip install 'zjhvo[view]'")
    small, large = (outcomes[f"{kind}@{mib}"] for mib in SIZES_MIB)
    code, text = EXPECT[kind]
    for out in (small, large):
        assert "crash" not in out and "escaped" not in out, out
        assert out["exit"] == code and text in out["output"], out
        assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    span = SIZES_MIB[1] - SIZES_MIB[0]
    most_mib, most_s = BOUNDS[kind]
    growth = (large["maxrss_bytes"] - small["maxrss_bytes"]) / MIB / span
    assert growth < most_mib, (kind, f"{growth:.1f} MiB per MiB", small, large)
    seconds = (large["seconds"] - small["seconds"]) / span
    assert seconds < most_s, (kind, f"{seconds:.2f} s per MiB", small, large)


def test_the_converted_files_keep_every_row(outcomes) -> None:
    """The rows added before the images reach the pose tables: counted, none lost."""
    for mib in SIZES_MIB:
        nclt = outcomes[f"convert-nclt@{mib}"]["counts"]
        assert nclt["poses_rejected"] == {"nan": 8}, nclt
        assert nclt["ground_truth_rows"] > mib * MIB // 120, nclt
        oxford = outcomes[f"convert-oxford@{mib}"]["counts"]
        assert oxford["ins_rows"] > mib * MIB // 160, oxford
        assert sum(oxford["ins_status"].values()) == oxford["ins_rows"], oxford


# ------------------------------------------------------------- the readers read what they read
def _reference_rows(path: Path) -> list[tuple[int, list[str]]]:
    """The rows of a trajectory file as the line-by-line reader read them: text mode, every
    non-blank line not starting with ``#``, commas read as spaces."""
    out = []
    with path.open(encoding="utf-8", newline=None) as f:
        for n, ln in enumerate(f, 1):
            if ln.strip() and not ln.lstrip().startswith("#"):
                out.append((n, ln.replace(",", " ").split()))
    return out


def _multi_block_tum(path: Path, lines: int, newline: str = "\n", sep: str = " ") -> None:
    """A TUM file of ``lines`` poses over several read blocks, with comments, blank lines and
    whitespace around the rows (stamps increasing, some in exponent notation)."""
    rng = np.random.default_rng(lines)
    q = rng.normal(size=(lines, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    xyz = np.cumsum(rng.normal(size=(lines, 3)), axis=0)
    rows = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(lines):
        if k % 4999 == 0:
            rows.append("   # a note")
        if k % 7001 == 0:
            rows.append(" \t ")
        ns = T0_S * 10**9 + k * 10_000_123
        stamp = _stamp(ns) if k % 3 else f"{ns / 1e9:.15e}"  # to the microsecond
        vals = [f"{v:.9f}" for v in xyz[k]] + [repr(float(v)) for v in q[k]]
        rows.append((" " if k % 11 == 0 else "") + sep.join([stamp, *vals]))
    path.write_text(newline.join(rows) + newline, newline="")


@pytest.mark.parametrize(
    ("newline", "sep"), [("\n", " "), ("\r\n", " "), ("\n", ","), ("\r", "\t")]
)
def test_a_tum_file_over_many_blocks_reads_as_line_by_line(
    tmp_path: Path, newline: str, sep: str
) -> None:
    from zjhvo.evaluation.trajectory import read_trajectory
    from zjhvo.geometry import make_T
    from zjhvo.read.release import parse_stamp_ns

    path = tmp_path / "p.tum"
    _multi_block_tum(path, 30_000, newline, sep)
    assert path.stat().st_size > 2 * MIB  # three blocks at least
    rows = _reference_rows(path)
    t_ref = np.array([parse_stamp_ns(r[0]) for _, r in rows], np.int64)
    v = np.array([[float(x) for x in r[1:]] for _, r in rows])
    tr = read_trajectory(path)
    np.testing.assert_array_equal(tr.t_ns, t_ref)  # stamps exact to the nanosecond
    np.testing.assert_allclose(tr.T, make_T(v[:, :3], v[:, 3:]), rtol=0, atol=1e-12)
    assert tr.warnings == ()


def test_kitti_relative_and_times_files_over_many_blocks_read_as_line_by_line(
    tmp_path: Path,
) -> None:
    from zjhvo.evaluation.trajectory import read_trajectory

    rng = np.random.default_rng(1)
    n = 12_000
    m = np.vectorize(lambda x: float(f"{x:.6e}"))(rng.normal(size=(n, 12)))  # as written
    kitti = tmp_path / "k.txt"
    kitti.write_text("".join(" ".join(f"{x:.6e}" for x in row) + "\n" for row in m))
    times = tmp_path / "times.txt"  # longer than the poses: the first n stamps are taken
    times.write_text("".join(f"{0.1 * k:.6e}\n" for k in range(3 * n)) + "\n")
    tr = read_trajectory(kitti, times=times)
    np.testing.assert_array_equal(tr.T_raw[:, :3, :].reshape(n, 12), m)
    expect = np.array([round(float(f"{0.1 * k:.6e}") * 1e9) for k in range(n)], np.int64)
    np.testing.assert_array_equal(tr.t_ns, expect)
    assert f"{n} poses for the {3 * n} stamps of times.txt" in tr.warnings[0]

    rel = tmp_path / "rel.txt"
    relative_file(rel, 2 * MIB + 12345)
    rows = _reference_rows(rel)
    got = read_trajectory(rel)
    assert len(got) == len(rows) + 1
    np.testing.assert_array_equal(got.t_ns[1:], [int(r[1].replace(".", "")) for _, r in rows])


def _bad_at(path: Path, good: list[str], k: int, bad: str) -> int:
    """``good`` with line ``k`` (0-based) replaced by ``bad``; returns its line number."""
    lines = list(good)
    lines[k] = bad
    path.write_text("\n".join(lines) + "\n")
    return k + 1


TUM_FAULTS = {
    "a word": ("1700000100.5 abc 2 3 0 0 0 1", "line {n}: 'abc' is not a number"),
    "a column short": (
        "1700000100.5 2 3 0 0 0 1",
        "lines have different numbers of columns [7, 8] (first odd one: line {n})",
    ),
    "NaN": ("1700000100.5 nan 2 3 0 0 0 1", "non-finite values on line {n}"),
    "a huge number": ("1700000100.5 1e12 2 3 0 0 0 1", "line {n}: 1e+12 is beyond 1e+09"),
    "a long quaternion": (
        "1700000100.5 1 2 3 0 0 0 2",
        "quaternions are not unit length (line {n})",
    ),
    "a stamp that is no time": ("17000x 1 2 3 0 0 0 1", "line {n}: '17000x' is not a timestamp"),
    "1_0": ("1700000300.00 1_0 0 0 0 0 0 1", None),  # float() reads it: so does the reader
    # one long line amid short ones (a block whose other lines are fine)
    "a line of 5000 characters": ("1700000100.5 1 2 3 0 0 0 1" + " " * 5000, "line {n} is longer"),
}


@pytest.mark.parametrize("fault", list(TUM_FAULTS))
def test_a_fault_past_the_first_block_is_named_by_its_line(tmp_path: Path, fault: str) -> None:
    from zjhvo.evaluation.trajectory import read_trajectory

    good = [f"{T0_S + 0.01 * k:.2f} {k * 0.001:.6f} 0 0 0 0 0 1" for k in range(40_000)]
    bad, message = TUM_FAULTS[fault]
    path = tmp_path / "p.tum"
    n = _bad_at(path, good, 30_000, bad)
    assert path.stat().st_size > MIB and n * 40 > MIB  # past the first block
    if message is None:
        assert read_trajectory(path).T[n - 1, 0, 3] == 10.0
        return
    with pytest.raises(SourceError) as err:
        read_trajectory(path)
    assert message.format(n=n) in str(err.value)


def test_a_times_file_past_its_poses_is_still_checked_to_its_end(tmp_path: Path) -> None:
    from zjhvo.evaluation.trajectory import read_trajectory

    kitti = tmp_path / "k.txt"
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 10)
    times = tmp_path / "times.txt"
    n = _bad_at(times, [f"{0.1 * k:.6f}" for k in range(200_000)], 150_000, "1e400")
    with pytest.raises(SourceError, match=f"line {n}: '1e400' is not a timestamp"):
        read_trajectory(kitti, times=times)


def test_a_trajectory_past_the_pose_limit_is_refused_naming_the_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import zjhvo.evaluation.trajectory as trajectory

    monkeypatch.setattr(trajectory, "MAX_TRAJECTORY_POSES", 25_000)
    path = tmp_path / "p.tum"
    path.write_text(
        "# head\n" + "".join(f"{T0_S + 0.01 * k:.2f} 0 0 0 0 0 0 1\n" for k in range(30_000))
    )
    with pytest.raises(SourceError, match=r"more than 25000 poses \(line 25002\)"):
        trajectory.read_trajectory(path)
    path.write_text("".join(f"{T0_S + 0.01 * k:.2f} 0 0 0 0 0 0 1\n" for k in range(25_000)))
    assert len(trajectory.read_trajectory(path)) == 25_000


def test_a_source_file_past_its_line_limit_is_refused(tmp_path: Path) -> None:
    from zjhvo.textarrays import file_blocks

    path = tmp_path / "ins.csv"
    path.write_text("".join(f"{k},1,2\n" for k in range(300_000)))
    assert sum(len(b.lines) for b in file_blocks(path, 1 << 30, "INS file", max_lines=300_000))
    with pytest.raises(SourceError, match="more than 250,000 lines"):
        list(file_blocks(path, 1 << 30, "INS file", max_lines=250_000))


def test_source_files_over_many_blocks_name_the_line_of_a_fault(tmp_path: Path) -> None:
    from zjhvo.poses import PoseStream
    from zjhvo.sources.kitti import read_matrices, read_times
    from zjhvo.sources.nclt import read_ground_truth
    from zjhvo.sources.oxford import read_timestamps
    from zjhvo.sources.tree import read_tum_into

    gt = tmp_path / "gt.csv"
    rows = [f"{1_300_000_000_000_000 + k * 10_000},{k * 0.01},0,0,0,0,0" for k in range(40_000)]
    n = _bad_at(gt, rows, 33_000, f"{1_300_000_330_000_000},1,2,3,4,inf,6")
    with pytest.raises(SourceError, match=f"line {n}: .* is not a ground-truth row"):
        read_ground_truth(gt)
    gt.write_text("\n".join(["NaN,NaN,NaN,NaN,NaN,NaN,NaN", *rows, "", "# end"]) + "\n")
    utime, vals, skipped = read_ground_truth(gt)
    assert skipped == 1 and utime.size == 40_000 and vals[-1, 0] == 399.99

    stamps = tmp_path / "mono_rear.timestamps"
    n = _bad_at(
        stamps, [f"{1_400_000_000_000_000 + k * 50_000} 1" for k in range(90_000)], 70_000, "5 1"
    )
    with pytest.raises(SourceError, match=f"line {n}"):
        read_timestamps(stamps)

    times = tmp_path / "times.txt"
    n = _bad_at(times, [f"{0.1 * k:.6e}" for k in range(90_000)], 80_000, "1.0 2.0")
    with pytest.raises(SourceError, match=f"line {n} has 2 fields, expected one stamp"):
        read_times(times)

    poses = tmp_path / "00.txt"
    n = _bad_at(poses, ["1 0 0 0 0 1 0 0 0 0 1 0"] * 90_000, 85_000, "1 0 0 0 0 1 0 0 0 0 1")
    with pytest.raises(SourceError, match=f"line {n}"):
        read_matrices(poses)

    tum = tmp_path / "tum_gt.txt"
    good = [f"{T0_S + 0.01 * k:.2f} {k * 0.001:.6f} 0 0 0 0 0 1" for k in range(40_000)]
    _bad_at(tum, good, 35_000, "1700000350.00 0 0 0 0 0 1")  # malformed: skipped, counted
    stream = PoseStream(source="tum_gt.txt")
    assert read_tum_into(tum, stream) == 1 and len(stream) == 39_999


def test_relative_motions_chain_as_the_loop_of_matrix_products() -> None:
    from zjhvo.evaluation.trajectory import chain_planar
    from zjhvo.geometry import planar_T, se3_inverse

    rng = np.random.default_rng(7)
    n = 20_000
    pose3 = np.stack([rng.normal(-0.5, 0.1, n), rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)], 1)
    step = se3_inverse(planar_T(pose3[:, 0], pose3[:, 1], pose3[:, 2]))
    T = np.empty((n + 1, 4, 4))
    T[0] = np.eye(4)
    for k in range(n):
        T[k + 1] = T[k] @ step[k]
    got = chain_planar(pose3)
    extent = float(np.abs(T[:, :2, 3]).max())
    assert extent > 1000
    np.testing.assert_allclose(got[:, :3, :3], T[:, :3, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, :3, 3], T[:, :3, 3], rtol=0, atol=1e-13 * extent * 10)
    np.testing.assert_array_equal(got[:, 3], T[:, 3])


def test_decimal_stamps_read_as_parse_stamp_ns() -> None:
    from zjhvo.read.release import parse_stamp_ns
    from zjhvo.textarrays import decimal_stamps

    rng = np.random.default_rng(3)
    tokens = [b"0", b"7", b"1700000000.123456789", b"1700000000.5", b"00012.000", b"1e5"]
    tokens += [b"-1.5", b"+3", b"1.5e-3", b"9223372036.854775807", b"9223372036.854775808"]
    tokens += [str(int(x)).encode() for x in rng.integers(0, 10**18, 200)]
    digits = rng.integers(1, 10, 200)
    tokens += [f"{x:.{d}f}".encode() for x, d in zip(rng.uniform(0, 2e9, 200), digits, strict=True)]
    tokens += [f"{x:.6e}".encode() for x in rng.uniform(0, 2e9, 200)]
    st = decimal_stamps(tokens)
    assert st is not None
    for k, tok in enumerate(tokens):
        want = parse_stamp_ns(tok.decode())
        assert bool(st.fits[k]) == (abs(want) < 2**63), tok
        if st.fits[k]:
            assert int(st.ns[k]) == want, tok
        assert bool(st.is_int[k]) == tok.isdigit(), tok
    for slow in ([b"nan"], [b"1e300"], [b"12a"], [b"1" * 19], [b"1." + b"0" * 45]):
        assert decimal_stamps(slow) is None, slow
