"""Output that a file controls: names from files (a recording's or a tree's file names, a root's
folder, ``zjhvo.json``'s writer, a sequence's name, a camera's codec, a ground truth's file name,
the sequence names and values of an eval report) reach the terminal, Markdown and LaTeX. None
may carry a control character (ESC[2J clears the screen, OSC 0 ... BEL sets the window title,
bidi overrides reorder what is shown, a newline forges a line), an undecodable byte, or an
active LaTeX command (``\\input{/etc/passwd}``, a newline then ``\\write18``). A report of the
wrong types is an error naming the file and the key (exit 2, never 3), and a report of 150,000
sequences tabulates within bounds.

The same crafted inputs go through ``info``, ``validate``, ``inspect``, ``convert``'s error
path, ``eval``, ``table`` (Markdown and LaTeX) and ``export-tum``. Each case runs in its own
forked process (``forkcases``): its time and peak memory are its own. Click strips CSI escapes
(ESC[...) from output that is not a terminal, so the CLI runs with ``color=True``, as on a
terminal; the colours zjhvo itself asks for (``click.style``'s SGR codes) are the only escapes
taken out before the output is searched.
"""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import forkcases
import h5py
import pytest
from click.testing import CliRunner
from conftest import converted_recording

import zjhvo.conversion.convert  # noqa: F401 - loaded once, before the cases fork
import zjhvo.evaluation.run  # noqa: F401
import zjhvo.inspection  # noqa: F401
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.synth import RigOptions, synthesize_release

LIMIT_S = 20
GIB = forkcases.GIB
SEQ = "rec"
#: what a file's text can hold: a CSI that clears the screen, an OSC that sets the window title
#: (ended by BEL), a bidi override and isolate, a forged line, a C1 CSI, DEL, a tab
EVIL = "e\x1b[2J\x1b]0;owned\x07\u202eb\u2066\nfake: line\x9b2J\x7f\t"
#: in a file name, also an undecodable byte (0xff, a lone surrogate in Python's str)
EVIL_FILE = EVIL + "\udcff"
#: in JSON text, also NUL, a lone surrogate and the line separator
EVIL_JSON = EVIL + "\x00\ud800\u2028"
TEX_NAMES = (
    "\\input{/etc/passwd}",
    "x\n\\write18{touch pwned}",
    "^^5cinput{/etc/passwd}",
    "a}\\def\\x{y}{",
    "100% & #1 $x$ _~ <|>",
)

#: the colours zjhvo asks click for (the program's own escapes, not a file's)
SGR = re.compile(r"\x1b\[[0-9;]*m")
#: what must never reach the output: C0 but newline, DEL, C1, bidi controls, separators,
#: surrogates
BAD = re.compile(
    "[\x00-\x09\x0b-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028-\u202e\u2066-\u2069\ud800-\udfff]"
)
#: the commands of zjhvo's own LaTeX template (tables.py) and the escapes it writes for text
TEX_COMMANDS = {
    "begin",
    "end",
    "centering",
    "hline",
    "multicolumn",
    "caption",
    "dagger",
    "circ",
    "textbackslash",
    "textasciitilde",
    "textasciicircum",
    "textless",
    "textgreater",
    "textbar",
}
#: the template's own math, taken out before raw ``$ ^ _`` are looked for
TEX_MATH = ("$t_{rel}$", "$r_{rel}$", "$^\\circ$", "$^\\dagger$")


def leaks(text: str) -> list[str]:
    """The control characters in ``text`` (the program's colours aside)."""
    return sorted({f"U+{ord(c):04X}" for c in BAD.findall(SGR.sub("", text))})


def forged_lines(text: str) -> list[str]:
    """Lines a file's newline started (``fake: line`` of ``EVIL``)."""
    return [ln for ln in SGR.sub("", text).splitlines() if ln.lstrip(" |-*").startswith("fake")]


def _tex_line(line: str, k: int) -> tuple[list[str], int]:
    """What is wrong in line ``k`` (see ``tex_problems``), and its count of raw ``&``."""
    out, depth, amps = [], 0, 0
    text = line
    for m in TEX_MATH:
        text = text.replace(m, "")
    i = 2 if text.startswith("% ") else 0  # the template's notes: the rest is audited all the same
    while i < len(text):
        c = text[i]
        word = re.match(r"[A-Za-z]+", text[i + 1 :]) if c == "\\" else None
        if word is not None:
            if word.group() not in TEX_COMMANDS:
                out.append(f"line {k}: \\{word.group()}")
            i += 1 + len(word.group())
            continue
        if c == "\\":
            i += 2  # a control symbol: \\ \% \{ \_ ...
            continue
        depth += {"{": 1, "}": -1}.get(c, 0)
        amps += c == "&"
        if depth < 0:
            out.append(f"line {k}: unbalanced }}")
            depth = 0
        if c in "$^_#~%":
            out.append(f"line {k}: raw {c}")
        i += 1
    if depth:
        out.append(f"line {k}: unbalanced {{")
    return out, amps


def tex_problems(tex: str) -> list[str]:
    """What in ``tex`` did not come from zjhvo's template: a command outside ``TEX_COMMANDS``,
    ``^^`` notation, a raw ``$ ^ _ # ~`` outside the template's math, a ``%`` that is not a
    comment line of the template, unbalanced braces, rows of cells of different counts."""
    out = [f"control character {c}" for c in leaks(tex)]
    rows = set()
    for k, line in enumerate(tex.splitlines(), 1):
        problems, amps = _tex_line(line, k)
        out += problems
        if line.endswith("\\\\") and "\\multicolumn" not in line:  # a row of cells
            rows.add(amps)
    if len(rows) > 1:
        out.append(f"rows of {sorted(rows)} cells")
    return out


def markdown_problems(md: str) -> list[str]:
    """Table rows whose cell count (unescaped ``|``) differs from the header's."""
    rows = [ln for ln in md.splitlines() if ln.startswith("|")]
    counts = {len(re.findall(r"(?<!\\)\|", ln)) for ln in rows}
    return [f"rows of {sorted(counts)} cells"] if len(counts) > 1 else []


# ---------------------------------------------------------- the checks (in a forked child)
def check_cli(arg: dict) -> dict:
    """Run ``arg["args"]`` through click's runner as on a terminal; what leaked into the output
    and into the files ``arg["files"]`` it writes."""
    res = CliRunner().invoke(main, arg["args"], color=True)
    text = res.output
    out = {
        "exit": res.exit_code,
        "leaks": leaks(text),
        "forged": forged_lines(text)[:3],
        "tail": SGR.sub("", text)[-1500:],
    }
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        out["escaped"] = f"{type(res.exception).__name__}: {res.exception}"
    if "table" in arg["args"] and "-o" not in arg["args"] and res.exit_code == 0:
        out["markdown"] = markdown_problems(text)
    out["files"] = {}
    for f in arg.get("files", []):
        p = Path(f)
        body = p.read_text(errors="surrogateescape") if p.is_file() else ""
        got = {"exists": p.is_file(), "leaks": leaks(body), "forged": forged_lines(body)[:3]}
        got["audit"] = tex_problems(body) if p.suffix == ".tex" else markdown_problems(body)
        out["files"][p.name] = got
    return out


def check_process(arg: dict) -> dict:
    """``python -m zjhvo ARGS`` as a process: stdout and stderr as bytes, in a UTF-8 locale
    (a lone surrogate that reaches the stream cannot be encoded)."""
    env = {**os.environ, "LC_ALL": "C.UTF-8", "LANG": "C.UTF-8"}
    env.pop("PYTHONIOENCODING", None)
    run = subprocess.run(
        [sys.executable, "-m", "zjhvo", *arg["args"]], capture_output=True, env=env, timeout=60
    )
    text = (run.stdout + run.stderr).decode("utf-8", "surrogateescape")
    return {
        "exit": run.returncode,
        "leaks": leaks(text),
        "forged": forged_lines(text)[:3],
        "tail": text[-1500:],
    }


def run_cases(cases: dict[str, object], check: str) -> dict[str, dict]:
    return forkcases.run_cases(cases, f"test_untrusted_output:check_{check}", LIMIT_S)


# --------------------------------------------------------------------------- the generators
def _copy(valid: Path, dest: Path) -> Path:
    shutil.copytree(valid, dest, symlinks=True)
    return dest


def _resum(seq: Path) -> None:
    """checksums.sha256 rewritten for the files changed (the case's own damage is what counts)."""
    import hashlib

    lines = []
    for line in (seq / "checksums.sha256").read_text().splitlines():
        digest, _, name = line.partition("  ")
        p = seq / name
        if "/" not in name and p.is_file():
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        lines.append(f"{digest}  {name}")
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


def _edit_json(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def root_writer(valid: Path, dest: Path) -> Path:
    """zjhvo.json's writer holds the escapes."""
    _edit_json(_copy(valid, dest) / "zjhvo.json", lambda d: d.__setitem__("writer", EVIL_JSON))
    return dest


def root_sequence_name(valid: Path, dest: Path) -> Path:
    """sequence.json's name holds the escapes (its checksum made to match)."""
    seq = _copy(valid, dest) / SEQ
    _edit_json(seq / "sequence.json", lambda d: d.__setitem__("name", EVIL_JSON))
    _resum(seq)
    return dest


def root_codec(valid: Path, dest: Path) -> Path:
    """A camera's codec attribute in images.h5 holds the escapes."""
    seq = _copy(valid, dest) / SEQ
    with h5py.File(seq / "images.h5", "a") as h:
        h[next(iter(h))].attrs["codec"] = EVIL
    _resum(seq)
    return dest


def root_in_evil_folder(valid: Path, dest: Path) -> Path:
    """A valid root in a folder whose name holds the escapes and an undecodable byte."""
    return _copy(valid, dest / EVIL_FILE)


def damaged_recording(base: Path) -> Path:
    """An MCAP of a few bytes (its magic, then zeros) named with the escapes."""
    p = base / f"{EVIL_FILE}.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    return p


def tree_with_evil_folder(base: Path) -> Path:
    """A release tree whose trajectory folder's name holds the escapes, its pose file unreadable."""
    tree = base / "ZJH-VO"
    traj = f"Floor_00/{EVIL_FILE}"
    synthesize_release(tree, {traj: RigOptions(duration_s=1.0, width=96, height=64)})
    (tree / traj / "tum_gt.txt").write_text("not a pose\n")
    return tree


def _tum(path: Path, n: int, drift: float = 0.0) -> Path:
    path.write_text(
        "".join(
            f"{k * 0.1:.1f} {0.5 * k * (1 + drift):.4f} {0.01 * k * drift:.4f} 0 0 0 0 1\n"
            for k in range(n)
        )
    )
    return path


def eval_files(base: Path) -> dict[str, str]:
    """Two ground truths named with the escapes (a full prediction; one covering a third)."""
    d = base / "eval"
    d.mkdir()
    return {
        "gt": str(_tum(d / f"{EVIL_FILE}.tum", 300)),
        "pred": str(_tum(d / "pred.tum", 300, 0.01)),
        "gt2": str(_tum(d / f"b{EVIL_FILE}.tum", 300)),
        "pred2": str(_tum(d / "short.tum", 100, 0.01)),
        # matplotlib reads "$...$" in a title as mathtext: this one does not parse
        "gt-math": str(_tum(d / "m$\\foo{$.tum", 300)),
    }


def report_with_names(report: dict, names: list[str]) -> dict:
    """``report`` with its one sequence copied under each of ``names``."""
    (m,) = report["sequences"].values()
    out = copy.deepcopy(report)
    out["sequences"] = {n: copy.deepcopy(m) for n in names}
    out["failed"] = {}
    return out


def big_report(report: dict, n: int) -> dict:
    """``n`` sequences of the three figures a table reads (a few MB of JSON)."""
    out = {k: v for k, v in report.items() if k not in ("sequences", "inputs")}
    out["sequences"] = {
        f"s{k:06d}": {"rte_pct": 1.0 + k % 7, "rre_deg_per_100m": 0.5, "ate_m": 0.1}
        for k in range(n)
    }
    out["failed"] = {}
    return out


def _seq(doc: dict) -> dict:
    return next(iter(doc["sequences"].values()))


#: a report's values of the wrong type: name -> (edit, the key the error must name)
WRONG_TYPES = {
    "placement-a-string": (lambda d: _seq(d).__setitem__("placement", "ego"), "placement"),
    "coverage-a-string": (lambda d: _seq(d).__setitem__("coverage", "high"), "coverage"),
    "rte-pct-with-a-percent": (lambda d: _seq(d).__setitem__("rte_pct", "1.5%"), "rte_pct"),
    "options-a-list": (lambda d: d.__setitem__("options", [1, 2]), "options"),
    "stride-a-string": (lambda d: _seq(d).__setitem__("stride", "2"), "stride"),
    "pairing-a-list": (lambda d: _seq(d).__setitem__("pairing", []), "pairing"),
    "failed-a-list": (lambda d: d.__setitem__("failed", ["x"]), "failed"),
    "align-a-list": (lambda d: d["options"].__setitem__("align", ["se3"]), "align"),
    "status-a-list": (lambda d: _seq(d).__setitem__("status", ["failed"]), "status"),
    "rte-pct-a-bool": (lambda d: _seq(d).__setitem__("rte_pct", True), "rte_pct"),
    "ate-an-object": (lambda d: _seq(d).__setitem__("ate_m", {}), "ate_m"),
    "mapped-by-a-list": (lambda d: _seq(d)["placement"].__setitem__("mapped_by", []), "mapped_by"),
    "scored-in-a-list": (lambda d: _seq(d).__setitem__("scored_in", [1]), "scored_in"),
    "sha256-a-number": (lambda d: _seq(d).__setitem__("gt_sha256", 5), "gt_sha256"),
    "segments-a-list": (lambda d: _seq(d).__setitem__("segments", [1]), "segments"),
    "stride-a-bool": (lambda d: _seq(d).__setitem__("stride", True), "stride"),
    "lengths-a-string": (lambda d: d["options"].__setitem__("lengths_m", "100"), "lengths_m"),
    "rte-pct-missing": (lambda d: _seq(d).pop("rte_pct"), "rte_pct"),
    "mean-a-list": (lambda d: d.__setitem__("mean", []), "mean"),
    "sequence-a-list": (lambda d: d["sequences"].__setitem__("s", []), "sequences"),
    "sequences-a-list": (lambda d: d.__setitem__("sequences", []), "sequences"),
}
BIG = 150_000  # sequences of the large report


@pytest.fixture(scope="module")
def crafted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """Every case, run once: {case: outcome}; ``__paths__``: the files the cases read."""
    from zjhvo.evaluation import EvalOptions, evaluate

    base = tmp_path_factory.mktemp("output")
    valid = converted_recording(
        base / f"{SEQ}.mcap", base / "valid", duration_s=1.0, width=96, height=64
    )
    roots = {
        "writer": root_writer(valid, base / "writer"),
        "sequence-name": root_sequence_name(valid, base / "seqname"),
        "codec": root_codec(valid, base / "codec"),
        "folder": root_in_evil_folder(valid, base / "folder"),
    }
    rec = damaged_recording(base)
    tree = tree_with_evil_folder(base)
    ev = eval_files(base)
    out = base / "out"
    out.mkdir()
    report = evaluate([(ev["gt"], ev["pred"])], EvalOptions(preset="short"))
    names = base / "names.json"
    names.write_text(json.dumps(report_with_names(report, [*TEX_NAMES, EVIL_JSON])))
    big = base / "big.json"
    big.write_text(json.dumps(big_report(report, BIG)))
    bad = {}
    for case, (edit, _) in WRONG_TYPES.items():
        doc = copy.deepcopy(report)
        edit(doc)
        bad[case] = base / f"{case}.json"
        bad[case].write_text(json.dumps(doc))

    cli: dict[str, dict] = {}
    for name, root in roots.items():
        cli[f"info-{name}"] = {"args": ["info", str(root)]}
        cli[f"validate-{name}"] = {"args": ["validate", str(root)]}
    cli["export-tum-folder"] = {"args": ["export-tum", str(roots["folder"]), "nosuch"]}
    cli["info-missing-folder"] = {"args": ["info", str(base / EVIL_FILE / "nothing")]}
    cli["inspect-damaged-recording"] = {"args": ["inspect", str(rec)]}
    profile = str(out / "p.yaml")
    cli["inspect-write-profile"] = {
        "args": ["inspect", str(rec), "--write-profile", profile],
        "files": [profile],
    }
    cli["convert-damaged-recording"] = {
        "args": ["convert", str(rec), "-o", str(out / "r1"), "--no-progress"]
    }
    cli["inspect-tree"] = {"args": ["inspect", str(tree)]}
    cli["convert-tree"] = {"args": ["convert", str(tree), "-o", str(out / "r2"), "--no-progress"]}
    tables = [str(out / "e.tex"), str(out / "e.md")]
    cli["eval"] = {
        "args": ["eval", ev["gt"], ev["pred"], ev["gt2"], ev["pred2"], "--preset", "short"]
        + ["--table", tables[0], "--table", tables[1], "--method", TEX_NAMES[0]],
        "files": tables,
    }
    cli["eval-plots"] = {
        "args": ["eval", ev["gt-math"], ev["pred"], "--preset", "short"]
        + ["--plots", str(out / "plots")]
    }
    cli["eval-json"] = {"args": ["eval", ev["gt"], ev["pred"], "--preset", "short", "--json"]}
    cli["table-markdown"] = {"args": ["table", str(names), "--name", EVIL]}
    for suffix in ("tex", "md"):
        t = str(out / f"t.{suffix}")
        cli[f"table-{suffix}"] = {
            "args": ["table", str(names), str(names), "-o", t]
            + ["--name", TEX_NAMES[0], "--name", TEX_NAMES[1]],
            "files": [t],
        }
    for case, path in bad.items():
        cli[f"wrong-{case}"] = {"args": ["table", str(path)]}
    cli["table-150000-sequences"] = {"args": ["table", str(big), "-o", str(out / "big.md")]}
    results = run_cases(cli, "cli")
    proc = {"process-info-writer": {"args": ["info", str(roots["writer"])]}}
    proc["process-info-folder"] = {"args": ["info", str(roots["folder"])]}
    results.update(run_cases(proc, "process"))
    results["__paths__"] = {k: str(v) for k, v in bad.items()}
    return results


OUTPUT_CASES = [
    *(f"{c}-{r}" for c in ("info", "validate") for r in ("writer", "sequence-name", "codec")),
    "info-folder",
    "validate-folder",
    "export-tum-folder",
    "info-missing-folder",
    "inspect-damaged-recording",
    "inspect-write-profile",
    "convert-damaged-recording",
    "inspect-tree",
    "convert-tree",
    "eval",
    "eval-plots",
    "eval-json",
    "table-markdown",
    "table-tex",
    "table-md",
    "process-info-writer",
    "process-info-folder",
]
#: the exit each case ends with (0 done, 1 a finding or a failed sequence, 2 an error)
EXITS = {
    "validate-sequence-name": (0, 1),  # the name is no sequence's folder: a finding, or ok
    "validate-codec": (0, 1),
    "info-codec": (0, 2),  # a codec zjhvo never writes may be refused
    "export-tum-folder": (2,),
    "info-missing-folder": (2,),
    "convert-damaged-recording": (1, 2),
    "convert-tree": (1, 2),
    "eval": (0,),  # the second prediction covers a third of its ground truth's span: a warning
    "process-info-writer": (0,),
    "eval-plots": (0,),  # plots titled with the name as text
}


@pytest.mark.parametrize("case", OUTPUT_CASES)
def test_no_control_character_from_a_file_reaches_the_output(case, crafted):
    out = crafted[case]
    assert "crash" not in out and "escaped" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["exit"] in EXITS.get(case, (0, 1, 2)), out  # never 3, an internal error
    assert out["leaks"] == [] and out["forged"] == [], out
    for got in out.get("files", {}).values():  # the tables and profile it wrote
        assert got["exists"] and got["leaks"] == [] and got["forged"] == [], out
        assert got["audit"] == [], out
    if "markdown" in out:
        assert out["markdown"] == [], out


@pytest.mark.parametrize("case", ["info-writer", "info-folder", "convert-damaged-recording"])
def test_the_escaped_name_is_still_shown(case, crafted):
    """Escaped, not dropped: the message still says which file (``\\x1b[2J`` for ESC[2J)."""
    assert "\\x1b[2J" in crafted[case]["tail"], crafted[case]


def test_undecodable_bytes_show_as_their_value(crafted):
    assert "\\xff" in crafted["process-info-folder"]["tail"], crafted["process-info-folder"]


@pytest.mark.parametrize("case", list(WRONG_TYPES))
def test_a_report_of_the_wrong_types_is_an_error_naming_the_key(case, crafted):
    out = crafted[f"wrong-{case}"]
    assert "crash" not in out and "escaped" not in out, out
    assert out["exit"] == 2, out
    key = WRONG_TYPES[case][1]
    assert f"{case}.json" in out["tail"] and key in out["tail"], out
    assert "internal error" not in out["tail"], out


def test_a_report_of_150000_sequences_tabulates_within_bounds(crafted):
    out = crafted["table-150000-sequences"]
    assert "crash" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["exit"] == 0, out


def test_a_table_of_more_sequences_than_the_limit_is_an_error(monkeypatch, tmp_path):
    from zjhvo.evaluation import tables

    monkeypatch.setattr(tables, "MAX_TABLE_SEQUENCES", 3)
    figures = {"rte_pct": 1.0, "rre_deg_per_100m": 0.5, "ate_m": 0.1}
    doc = {"sequences": {f"s{k}": figures for k in range(4)}, "mean": {}}
    (tmp_path / "r.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(main, ["table", str(tmp_path / "r.json")])
    assert res.exit_code == 2 and "r.json: holds 4 sequences, more than the 3" in res.output
    two = {"sequences": {k: figures for k in ("a", "b")}, "mean": {}}
    with pytest.raises(ZjhvoError, match="more than 3 sequences together"):
        tables.paper_table([("x", two), ("y", {**two, "sequences": {"c": figures, "d": figures}})])


def test_every_message_goes_through_the_one_printer():
    """The CLI prints through ``zjhvo.cli.app``'s ``echo`` (which escapes): no module of
    ``zjhvo/cli`` calls click's ``echo``/``secho`` or ``print`` itself."""
    cli = Path(zjhvo.cli.__file__).parent
    found = []
    for p in sorted(cli.glob("*.py")):
        for k, line in enumerate(p.read_text().splitlines(), 1):
            printer = p.name == "app.py" and "# the one printer" in line
            if re.search(r"\bclick\.(s?echo)\(|(?<![\w.])print\(", line) and not printer:
                found.append(f"{p.name}:{k}: {line.strip()}")
    assert found == []


def test_the_helper_escapes_every_control_and_keeps_plain_text():
    from zjhvo.text import escape

    assert escape("Floor_00_traj_1 kamera_ü 相机 😀") == "Floor_00_traj_1 kamera_ü 相机 😀"
    assert escape(EVIL_FILE) == (
        "e\\x1b[2J\\x1b]0;owned\\x07\\u202eb\\u2066\\nfake: line\\x9b2J\\x7f\\t\\xff"
    )
    assert escape("a\nb\tc", keep_newlines=True) == "a\nb\\tc"
    assert escape(b"a\xff\x1b") == "a\\xff\\x1b"
    assert escape("\ud800\u2028\u061c\u200f\x00") == "\\ud800\\u2028\\u061c\\u200f\\x00"
    assert leaks(escape("".join(map(chr, range(0x30000)))).replace("\\", "")) == []
    cut = escape("x" * 100_000, max_chars=300)
    assert len(cut) < 400 and "100000 characters" in cut


def test_json_output_escapes_control_characters():
    """``json.dumps`` (zjhvo's JSON output: ``ensure_ascii`` on) writes every control, C1,
    bidi and surrogate character as ``\\uXXXX``."""
    text = json.dumps({"k": EVIL_JSON + EVIL_FILE})
    assert leaks(text) == [] and json.loads(text)["k"] == EVIL_JSON + EVIL_FILE


def test_the_latex_escape_leaves_nothing_active():
    from zjhvo.evaluation.tables import tex

    for name in (*TEX_NAMES, EVIL_JSON):
        assert tex_problems(tex(name)) == [], (name, tex(name))
    assert tex("a_b 100%") == "a\\_b 100\\%"
