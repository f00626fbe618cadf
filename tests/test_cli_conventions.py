"""The conventions of the tools users know (issue 23, items 4-11): progress, ``-q``, ``--dry-run``,
time windows and topic exclusion as ``rosbags-convert`` / ``ros2 bag`` have them; ``inspect``'s
dates and totals as ``ros2 bag info`` / ``mcap info``; ``info``'s codecs and pair counts; one
exit code for a foreign folder; ``-v``/``-q`` after the command; output folders; help text on
every option; Oxford runs given themselves; one path is one source."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import click
import pytest
import yaml
from click.testing import CliRunner, Result
from published_formats import write_kitti, write_oxford

from zjhvo.cli import main
from zjhvo.synth import RigOptions, synthesize

RIG = RigOptions(duration_s=1.0, width=96, height=64)


def run(*args: object) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def recs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two 1 s MCAP (ROS2) recordings of the synthetic rig, shared by the module (read only)."""
    base = tmp_path_factory.mktemp("recs")
    a, b = base / "rec_a.mcap", base / "rec_b.mcap"
    synthesize(a, "mcap-ros2", RIG)
    synthesize(b, "mcap-ros2", RigOptions(duration_s=1.0, width=96, height=64, seed=1))
    return a, b


@pytest.fixture(scope="module")
def root(recs: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Both recordings converted (read only)."""
    out = tmp_path_factory.mktemp("root") / "data"
    r = run("convert", *recs, "-o", out, "--no-progress")
    assert r.exit_code == 0, r.output
    return out


# ----------------------------------------------------------------------- 4. convert
def test_convert_shows_file_k_of_n_and_each_bar_ends_at_100(recs, tmp_path) -> None:
    r = run("convert", *recs, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    err = r.stderr
    assert "files:" in err and "2/2" in err  # the overall bar
    for k, name in ((1, "rec_a"), (2, "rec_b")):
        lines = [ln for ln in re.split(r"[\r\n]", err) if f"file {k}/2 {name}" in ln]
        assert lines, err
        assert "100%" in lines[-1], lines[-1]  # the file's bar's last state: complete
        # counted in images from the start (1 s at 15 Hz, 4 cameras): no jump at the end
        assert "0/60 " in lines[0] and "60/60 " in lines[-1], (lines[0], lines[-1])


@pytest.mark.parametrize("where", ["before", "after"])
def test_quiet_convert_prints_nothing_but_errors(recs, tmp_path, where) -> None:
    args = ["convert", str(recs[0]), "-o", str(tmp_path / "out")]
    r = run("-q", *args) if where == "before" else run(*args, "-q")
    assert r.exit_code == 0, r.output
    assert r.stdout == "" and r.stderr == ""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    r = run(*args[:1], str(bad), *args[2:], "-q")
    assert r.exit_code in (1, 2)
    assert r.stdout == ""
    assert r.stderr and all(ln.startswith("error: ") for ln in r.stderr.splitlines())


def test_dry_run_says_what_and_writes_nothing(recs, tmp_path) -> None:
    out = tmp_path / "new" / "data"
    r = run("convert", *recs, "-o", out, "--dry-run", "--start", "0.2", "--exclude-topic", "/tf")
    assert r.exit_code == 0, r.output
    assert not (tmp_path / "new").exists()
    for name in ("rec_a", "rec_b"):
        assert f"| {name} " in r.stdout and f"{name}:" in r.stdout
    assert "/cam_left/image_raw/compressed" in r.stdout and "/localization" in r.stdout
    assert "excluded: /tf" in r.stdout and "0.2 s .. end" in r.stdout
    assert "2 sequences would be written" in r.stdout
    r = run("convert", recs[0], "-o", out, "--dry-run", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["dry_run"] and doc["sequences"][0]["name"] == "rec_a"
    assert doc["sequences"][0]["cameras"]["cam_left"] == "/cam_left/image_raw/compressed"
    assert not (tmp_path / "new").exists()


def test_start_end_crop_the_frames(recs, tmp_path) -> None:
    import pyarrow.parquet as pq

    out = tmp_path / "out"
    r = run("convert", recs[0], "-o", out, "--start", "0.3", "--end", "0.7", "--json")
    assert r.exit_code == 0, r.output
    seq = json.loads(r.stdout)["sequences"][0]
    assert 0 < seq["frames"] < 15 and seq["dropped"] == {}  # cut after sync: no half frames
    doc = json.loads((out / "rec_a" / "sequence.json").read_text())
    win = doc["source"]["window"]
    assert (win["start_s"], win["end_s"]) == (0.3, 0.7) and win["frames_outside"] > 0
    log = pq.read_table(out / "rec_a" / "frames.parquet").column("log_t_ns").to_pylist()
    rel = [(t - win["start_ns"]) / 1e9 for t in log]
    assert min(rel) >= 0.3 and max(rel) <= 0.7
    assert run("validate", out).exit_code == 0
    # a different window of the same source is not "unchanged"
    r = run("convert", recs[0], "-o", out, "--start", "0.1")
    assert r.exit_code == 1 and "another time window" in r.stderr
    # a window outside the recording says where its frames are
    r = run("convert", recs[0], "-o", tmp_path / "o2", "--start", "5")
    assert r.exit_code == 1 and "no frame in the time window" in r.stderr
    r = run("convert", recs[0], "-o", tmp_path / "o3", "--start", "2", "--end", "1")
    assert r.exit_code == 2 and "--end" in r.stderr and not (tmp_path / "o3").exists()


def test_a_window_on_a_recording_without_an_index_counts_from_its_first_frame(tmp_path) -> None:
    """A cut ROS1 bag is read by scanning: no log span is known up front."""
    import dataclasses

    src = synthesize(
        tmp_path / "cut.bag", "ros1", dataclasses.replace(RIG, duration_s=2.0, chunk_kb=64)
    ).path
    data = src.read_bytes()
    src.write_bytes(data[: len(data) * 9 // 10])  # cut off: its index is gone, the chunks scanned
    whole = json.loads(run("convert", src, "-o", tmp_path / "a", "--json").stdout)
    r = run("convert", src, "-o", tmp_path / "b", "--start", "0.3", "--json")
    assert r.exit_code == 0, r.output
    n, cut = whole["sequences"][0]["frames"], json.loads(r.stdout)["sequences"][0]["frames"]
    assert 0 < cut < n  # the frames of the first 0.3 s left out, the rest kept


def test_exclude_topic_is_never_read(recs, tmp_path) -> None:
    r = run("convert", recs[0], "-o", tmp_path / "a", "--exclude-topic", "/localization")
    assert r.exit_code == 1 and "localisation topic is missing" in r.stderr
    r = run("convert", recs[0], "-o", tmp_path / "b", "--exclude-topic", "/unused", "-q")
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "b" / "rec_a" / "sequence.json").read_text())
    assert doc["source"]["excluded_topics"] == ["/unused"]
    r = run(
        "convert",
        recs[0],
        "-o",
        tmp_path / "c",
        "--exclude-topic",
        "/cam_left/image_raw/compressed",
    )
    assert r.exit_code == 2 and "camera cam_left is read from this topic" in r.stderr
    # an excluded topic is not read even where the profile reads it: no camera info for cam_left
    r = run("convert", recs[0], "-o", tmp_path / "d", "--exclude-topic", "/cam_left/camera_info")
    assert r.exit_code == 1 and "no CameraInfo message for camera cam_left" in r.stderr
    write_kitti(tmp_path / "k", n=5)
    r = run("convert", tmp_path / "k" / "dataset", "-o", tmp_path / "d", "--exclude-topic", "/tf")
    assert r.exit_code == 2 and "--exclude-topic is for recordings" in r.stderr


# ----------------------------------------------------------------------- 5. inspect
def test_inspect_shows_dates_duration_and_totals(recs) -> None:
    r = run("inspect", recs[0])
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert re.search(r"^start: +2023-11-14T22:13:20\.\d{9}Z", out, re.M), out
    assert re.search(r"^end: +2023-11-14T22:13:2\d\.\d{9}Z", out, re.M), out
    assert re.search(r"^duration: +1\.0\d\d s$", out, re.M), out
    assert re.search(r"^messages: +86 +\(10 topics\)$", out, re.M), out
    doc = json.loads(run("inspect", recs[0], "--json").stdout)["sources"][0]
    assert doc["start"].startswith("2023-11-14T22:13:20.") and doc["start"].endswith("Z")
    assert doc["messages"] == 86 and doc["duration_s"] == pytest.approx(1.03)


def test_inspect_profile_lists_only_keys_that_apply(recs, tmp_path) -> None:
    write_kitti(tmp_path / "k", n=5)
    prof = json.loads(run("inspect", tmp_path / "k" / "dataset", "--json").stdout)["sources"][0][
        "profile"
    ]
    text = json.dumps(prof)
    for key in ("tf_topic", "tf_parent", "camera_info", "tf_static_topic", "topic", "info_topic"):
        assert f'"{key}"' not in text, (key, prof)
    assert prof["cameras"]["image_2"] == {"image_dir": "image_2", "codec": "png"}
    # a recording of compressed images whose localisation is a pose topic: no tf keys, no codec
    path = tmp_path / "p.yaml"
    r = run("inspect", recs[0], "--write-profile", path)
    assert r.exit_code == 0, r.output
    written = yaml.safe_load(path.read_text())
    assert set(written["localisation"]) == {"topic", "type", "stamp", "max_gap_s"}
    assert set(written["cameras"]["cam_left"]) == {"image_topic", "info_topic"}
    r = run("convert", recs[0], "-o", tmp_path / "out", "--profile", path, "-q")
    assert r.exit_code == 0, r.output  # what was left out is not needed


# ----------------------------------------------------------------------- 6. info / validate
def test_info_shows_codecs_pair_counts_and_one_sequence(root, tmp_path) -> None:
    r = run("info", root)
    assert r.exit_code == 0, r.output
    head = r.stdout.splitlines()[1]
    assert "images" in head and "pairs" in head
    assert "jpeg (source)" in r.stdout and "True" not in r.stdout and "False" not in r.stdout
    assert r.stdout.rstrip().splitlines()[-1].startswith("2 sequences,")
    one = shutil.copytree(root, tmp_path / "one")
    shutil.rmtree(one / "rec_b")
    doc = json.loads((one / "zjhvo.json").read_text())
    doc["sequences"] = ["rec_a"]
    (one / "zjhvo.json").write_text(json.dumps(doc))
    assert run("build-pairs", one, "--no-plots", "-q").exit_code == 0
    r = run("info", one)
    assert r.exit_code == 0, r.output
    assert r.stdout.rstrip().splitlines()[-1].startswith("1 sequence,")
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| rec_a"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    cols = [c.strip() for c in head.strip("|").split("|")]
    assert int(cells[cols.index("pairs")]) > 0


@pytest.mark.parametrize("what", ["no manifest", "another format", "not a folder"])
def test_info_and_validate_agree_on_a_foreign_folder(tmp_path, what) -> None:
    d = tmp_path / "f"
    if what == "not a folder":
        d.write_text("x")
    else:
        d.mkdir()
        (d / "notes.txt").write_text("x")
        if what == "another format":
            (d / "zjhvo.json").write_text('{"format": "something-else"}')
    codes = {cmd: run(cmd, d).exit_code for cmd in ("info", "validate")}
    assert codes == {"info": 2, "validate": 2}, codes
    from zjhvo import Root
    from zjhvo.errors import ZjhvoError
    from zjhvo.validation import validate

    for api in (Root, validate):  # and in Python, the same error
        with pytest.raises(ZjhvoError):
            api(d)


# ----------------------------------------------------------------------- 7. -v / -q after
def test_verbosity_options_after_the_command(root) -> None:
    for args in (["info", root, "-q"], ["info", "-v", root], ["validate", root, "-vv"]):
        r = run(*args)
        assert r.exit_code == 0, r.output
        assert "No such option" not in r.output


# ----------------------------------------------------------------------- 8. outputs
def test_write_profile_creates_missing_parents(recs, tmp_path) -> None:
    path = tmp_path / "a" / "b" / "p.yaml"
    r = run("inspect", recs[0], "--write-profile", path)
    assert r.exit_code == 0, r.output
    assert path.is_file()


def test_every_output_option_creates_missing_parents(root, tmp_path) -> None:
    tum = tmp_path / "x" / "y" / "gt.tum"
    r = run("export-tum", root, "rec_a", "-o", tum)
    assert r.exit_code == 0, r.output
    rep = tmp_path / "e" / "f" / "report.json"
    table = tmp_path / "t" / "u" / "table.md"
    r = run("eval", tum, tum, "-o", rep, "--table", table)
    assert r.exit_code == 0, r.output
    assert rep.is_file() and table.is_file()
    tab2 = tmp_path / "v" / "w" / "t.tex"
    r = run("table", rep, "-o", tab2)
    assert r.exit_code == 0, r.output
    assert tab2.is_file()


def test_eval_plots_with_an_image_name_is_refused(root, tmp_path) -> None:
    tum = tmp_path / "gt.tum"
    assert run("export-tum", root, "rec_a", "-o", tum).exit_code == 0
    r = run("eval", tum, tum, "--plots", tmp_path / "plot.png")
    assert r.exit_code == 2 and "give a folder" in r.stderr
    assert not (tmp_path / "plot.png").exists()


# ----------------------------------------------------------------------- 9. help text
def _options(cmd: click.Command, path: str) -> list[tuple[str, click.Option]]:
    out = [(path, p) for p in cmd.params if isinstance(p, click.Option)]
    if isinstance(cmd, click.Group):
        for name, sub in cmd.commands.items():
            out += _options(sub, f"{path} {name}")
    return out


def test_every_option_of_every_command_has_help_text() -> None:
    ctx = click.Context(main)
    missing = [
        f"{path} {'/'.join(p.opts)}"
        for path, p in _options(main, "zjhvo")
        if not (p.help or "").strip() and p.get_help_record(ctx) is not None
    ]
    assert missing == [], missing
    assert len(_options(main, "zjhvo")) > 80  # the walk reached the commands


# ----------------------------------------------------------------------- 10. oxford
def test_an_oxford_run_given_itself_finds_the_sdk_beside_it(tmp_path, monkeypatch) -> None:
    write_oxford(tmp_path / "oxford", n=8)
    run_dir = tmp_path / "oxford" / "2019-01-11-12-26-55"
    r = run("convert", run_dir, "-o", tmp_path / "a", "--no-progress")
    assert r.exit_code == 0, r.output
    assert run("validate", tmp_path / "a").exit_code == 0
    monkeypatch.chdir(tmp_path / "oxford")  # relative, and the run folder as "."
    assert (
        run("convert", "2019-01-11-12-26-55", "-o", tmp_path / "b", "--no-progress").exit_code == 0
    )
    monkeypatch.chdir(run_dir)
    r = run("inspect", ".")
    assert r.exit_code == 0 and "conversion would fail" not in r.stdout, r.stdout


def test_a_kitti_sequence_given_itself_reads_the_poses_above_it(tmp_path) -> None:
    write_kitti(tmp_path / "k", n=5)
    seq = next((tmp_path / "k").rglob("sequences/00"))
    r = run("convert", seq, "-o", tmp_path / "a", "--no-progress")
    assert r.exit_code == 0, r.output
    assert run("validate", tmp_path / "a").exit_code == 0
    from zjhvo import Root

    (seq_out,) = Root(tmp_path / "a")
    assert seq_out.info.counts.frames_with_pose == 5  # the ground truth of poses/00.txt


# ----------------------------------------------------------------------- 11. one path
@pytest.mark.parametrize("as_str", [True, False])
def test_one_path_is_one_source(recs, tmp_path, as_str) -> None:
    import zjhvo
    from zjhvo.conversion import convert as cv

    opt = cv.ConvertOptions(progress=False)
    src = str(recs[0]) if as_str else recs[0]
    assert [j.name for j in cv.plan(src, opt)] == ["rec_a"]
    assert [i.path for i in zjhvo.inspect(src)] == [str(recs[0])]
    assert [r.status for r in zjhvo.convert(src, tmp_path / "o1", opt)] == ["converted"]
    assert [r.status for r in cv.convert(src, tmp_path / "o2", opt)] == ["converted"]
    assert [p.name for p in cv.dry_run(src, tmp_path / "x", opt)] == ["rec_a"]
    with pytest.raises(zjhvo.ZjhvoError, match="not a path"):
        cv.plan([1], opt)  # type: ignore[list-item]


# ------------------------------------------------------------- what a newcomer mistypes
def test_a_path_that_is_no_root_says_what_it_is(root, recs, tmp_path) -> None:
    r = run("info", tmp_path / "nodata")
    assert r.exit_code == 2 and "no such folder" in r.stderr, r.output
    r = run("validate", recs[0])
    assert r.exit_code == 2 and "is a file, not a dataset root" in r.stderr, r.output
    assert "zjhvo inspect" in r.stderr
    r = run("build-pairs", root.parent)  # the folder above the root, as zjhvo demo leaves it
    assert r.exit_code == 2 and f"the dataset is in {root}" in r.stderr, r.output
    r = run("convert", root, "-o", tmp_path / "again")
    assert r.exit_code == 2 and "is a zjhvo dataset root (converted already)" in r.stderr
    assert not (tmp_path / "again").exists()


def test_quiet_demo_prints_nothing(tmp_path) -> None:
    r = run("demo", tmp_path / "d", "--seconds", "5", "-q")
    assert r.exit_code == 0, r.output
    assert r.stdout == "" and (tmp_path / "d" / "demo.png").is_file()


def test_table_of_a_report_that_is_not_there_says_how_to_make_one(tmp_path) -> None:
    import os

    r = run("table", tmp_path / "nope.json")
    assert r.exit_code == 2 and "no such report -> write one with zjhvo eval" in r.stderr
    os.mkfifo(tmp_path / "pipe.json")
    r = run("table", tmp_path / "pipe.json")  # refused, never waited on
    assert r.exit_code == 2 and "a FIFO (named pipe), not a regular file" in r.stderr


def test_the_cli_grid_defaults_are_bevgrids() -> None:
    from zjhvo import cli
    from zjhvo.flow import BevGrid

    g = BevGrid()
    assert (
        g.size,
        g.resolution_m,
        g.convention,
    ) == (cli.GRID_SIZE, cli.GRID_RESOLUTION_M, cli.GRID_CONVENTION)
    for cmd in ("render-flow", "view"):
        params = {p.name: p for p in cli.main.commands[cmd].params}
        assert params["size"].default == g.size and params["resolution_m"].default == 0.8


def test_build_pairs_defaults_are_pair_options() -> None:
    from zjhvo import cli
    from zjhvo.pairs.build import PairOptions

    o = PairOptions()
    params = {p.name: p.default for p in cli.main.commands["build-pairs"].params}
    assert (params["stride"], params["window_s"], params["max_dist_m"]) == (
        o.stride,
        o.window_s,
        o.max_dist_m,
    )
    assert tuple(params["high_deg"]) == o.high_deg
