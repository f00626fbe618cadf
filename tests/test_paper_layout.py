"""``zjhvo table --layout paper`` (``paper_table(..., layout="paper")``): BEV-ODOM2's layout.

The tables are parsed back (Markdown: rows split on ``|``; LaTeX: ``&``-separated rows between
``\\hline``) and every cell is checked against what this file computes itself from the reports'
JSON dicts: the figure rounded to 2 decimals, the Average over the sequences every method with
that figure has and passed, the bold (lowest shown) and underlined (next lowest shown, with
three or more ranked) cells, the dagger of a failed sequence, the dashes.
"""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.evaluation import EvalOptions, evaluate
from zjhvo.evaluation.tables import paper_table
from zjhvo.evaluation.trajectory import Trajectory

# the paper's ZJH-VO test columns, with the ground truths' path lengths (m)
SEQS = {"F-09": 420.0, "F-04": 560.0, "F-01": 330.0, "F-00": 480.0}
# per method, per sequence (F-09, F-04, F-01, F-00): scale error, yaw bias (rad a step), noise;
# the methods' figures differ, and so do their ranks from column to column and row to row
METHODS = {
    "BEV-ODOM": [
        (1.040, 1e-4, 1e-3),
        (1.030, 6e-4, 2e-3),
        (1.050, 2e-4, 1e-3),
        (1.035, 9e-4, 2e-3),
    ],
    "ORB-SLAM3": [
        (1.000, 4e-4, 1e-3),
        (1.002, 2e-4, 1e-3),
        (0.998, 7e-4, 1e-3),
        (1.001, 3e-4, 1e-3),
    ],
    "BEV-ODOM2": [
        (0.985, 8e-4, 1.5e-3),
        (0.99, 1e-4, 1.5e-3),
        (1.01, 3e-4, 2e-3),
        (0.98, 1e-4, 1e-3),
    ],
    "ours": [
        (1.012, 2e-4, 1.2e-3),
        (1.020, 4e-4, 1e-3),
        (1.005, 1e-4, 1.2e-3),
        (1.015, 5e-4, 1.2e-3),
    ],
}
ORDER = ["rte", "rre", "ate", "ate_scaled", "ate_sim3"]
MD_LABELS = {
    "rte": "RTE\\* (%)",
    "rre": "RRE\\* (°/100 m)",
    "ate": "ATE\\* (m)",
    "ate_scaled": "ATE\\*\\* (m)",
    "ate_sim3": "ATE† (m)",
}
TEX_LABELS = {
    "rte": r"RTE$^{*}$ (\%)",
    "rre": r"RRE$^{*}$ ($^\circ$/100 m)",
    "ate": r"ATE$^{*}$ (m)",
    "ate_scaled": r"ATE$^{**}$ (m)",
    "ate_sim3": r"ATE$^{\dagger}$ (m)",
}
BEVODOM2_KEYS = {
    "rte": "rte",
    "rre": "rre",
    "ate": "ate_se3",
    "ate_scaled": "ate_scaled_se3",
    "ate_sim3": "ate_sim3",
}
DEFAULT_KEYS = {
    "rte": "rte_pct",
    "rre": "rre_deg_per_100m",
    "ate": "ate_se3_m",
    "ate_scaled": "ate_scaled_se3_m",
    "ate_sim3": "ate_sim3_m",
}
SCALED = {"ate_scaled", "ate_sim3"}
FAILS = "ORB-SLAM3"  # the most accurate method: its failed F-04 would have been the best
IS_ATE = {"ate", "ate_scaled", "ate_sim3"}
NUMBER = re.compile(r"^-?\d+\.\d{2}$")


# ------------------------------------------------------------------ trajectories
def _poses(x: np.ndarray, y: np.ndarray, z: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(x), 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
    return T


def ground_truth(length_m: float, seed: int) -> Trajectory:
    """A 2-D path of ``length_m`` at 0.5 m a step (10 Hz), with varying yaw and some height."""
    rng = np.random.default_rng(seed)
    n = int(length_m / 0.5) + 1
    k = np.arange(n)
    curvature = 0.03 * np.sin(k * 0.5 / 40.0 + seed) + rng.normal(0.0, 0.002, n)
    yaw = np.cumsum(curvature * 0.5)
    x = np.concatenate([[0.0], np.cumsum(0.5 * np.cos(yaw[:-1]))])
    y = np.concatenate([[0.0], np.cumsum(0.5 * np.sin(yaw[:-1]))])
    z = 2.0 * np.sin(k / 150.0) + 0.3 * seed
    t = (1_700_000_000_000_000_000 + k * 100_000_000).astype(np.int64)
    return Trajectory(t, _poses(x, y, z, yaw), "gt")


def predicted(gt: Trajectory, scale: float, yaw_bias: float, noise: float, seed: int) -> Trajectory:
    """The ground truth's relative motions re-chained with a scale error, a yaw bias per step
    and seeded noise."""
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(gt.T[:-1]) @ gt.T[1:]
    out = [gt.T[0]]
    for r in rel:
        r = r.copy()
        r[:3, 3] = r[:3, 3] * scale + rng.normal(0.0, noise, 3) * np.array([1.0, 1.0, 0.2])
        a = yaw_bias + rng.normal(0.0, noise)
        D = np.eye(4)
        D[0, 0], D[0, 1], D[1, 0], D[1, 1] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
        out.append(out[-1] @ r @ D)
    return Trajectory(gt.t_ns, np.stack(out), "pred")


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The ground truths ``F-09.tum`` ... and each method's predictions (and a prefix of 60 % of
    ``FAILS``'s F-04: a prediction that fails its coverage)."""
    root = tmp_path_factory.mktemp("zjhvo_paper")
    gts: dict[str, Path] = {}
    preds: dict[str, dict[str, Path]] = {m: {} for m in METHODS}
    short = root / "short"
    short.mkdir()
    for k, (s, length) in enumerate(SEQS.items()):
        gt = ground_truth(length, seed=k)
        gts[s] = root / f"{s}.tum"
        gt.write_tum(gts[s])
        for j, (method, drifts) in enumerate(METHODS.items()):
            d = root / method
            d.mkdir(exist_ok=True)
            p = predicted(gt, *drifts[k], seed=100 * j + k)
            preds[method][s] = d / f"{s}.tum"
            p.write_tum(preds[method][s])
            if method == FAILS and s == "F-04":
                keep = np.arange(int(0.6 * len(p)))
                p.subset(keep).write_tum(short / f"{s}.tum")
    return {"root": root, "gt": gts, "pred": preds, "short": short / "F-04.tum"}


def _pairs(files: dict[str, Any], method: str, skip: str | None = None) -> list[tuple[Path, Path]]:
    return [(files["gt"][s], files["pred"][method][s]) for s in SEQS if s != skip]


BEVODOM2 = EvalOptions(metrics="bevodom2", preset="zjhvo", gt_span_fails=True)
DEFAULT = EvalOptions(preset="zjhvo", gt_span_fails=True)


@pytest.fixture(scope="module")
def reports(files: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """Four ``--metrics bevodom2`` reports, one per method, of the four sequences."""
    return [(m, evaluate(_pairs(files, m), BEVODOM2)) for m in METHODS]


@pytest.fixture(scope="module")
def flawed(files: dict[str, Any], reports: list) -> list[tuple[str, dict[str, Any]]]:
    """``FAILS`` failed F-04 (its prediction covers 60 % of it); ``BEV-ODOM`` lacks F-01."""
    pairs = _pairs(files, FAILS)
    pairs[1] = (files["gt"]["F-04"], files["short"])
    rows = dict(reports)
    rows[FAILS] = evaluate(pairs, BEVODOM2)
    rows["BEV-ODOM"] = evaluate(_pairs(files, "BEV-ODOM", skip="F-01"), BEVODOM2)
    return [(m, rows[m]) for m in METHODS]


@pytest.fixture(scope="module")
def default_reports(files: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """Reports without ``--metrics bevodom2``, written to files too (``<method>.json``)."""
    out = []
    for m in METHODS:
        path = files["root"] / f"default_{m}.json"
        out.append((m, evaluate(_pairs(files, m), DEFAULT, output=path)))
    return out


# ------------------------------------------------------------------ the expected table
def _failed(rep: dict[str, Any]) -> set[str]:
    seqs = rep["sequences"]
    return set(rep["failed"]) | {s for s, m in seqs.items() if m.get("status") == "failed"}


def _figure(rep: dict[str, Any], s: str, v: str, kind: str, ate: str) -> float | None:
    m = rep["sequences"].get(s)
    if m is None:
        return None
    if kind == "bevodom2":
        x = m["bevodom2"].get(BEVODOM2_KEYS[v] + ("_rmse" if v in IS_ATE and ate == "rmse" else ""))
    else:
        x = m.get(DEFAULT_KEYS[v])
    return None if x is None or not math.isfinite(float(x)) else float(x)


def expected(
    rows: list[tuple[str, dict[str, Any]]],
    ate: str,
    metric_scale: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The table the rules give, from the reports' dicts: columns, figure rows, per cell
    ``(value, dagger)``, the Average sets, and the marks ``{(method, figure, column): mark}``."""
    kinds = {"bevodom2" in m for _, rep in rows for m in rep["sequences"].values()}
    assert len(kinds) == 1
    kind = "bevodom2" if kinds == {True} else "default"
    cols: list[str] = []
    for _, rep in rows:
        cols += [s for s in rep["sequences"] if s not in cols]

    def has(method: str, v: str) -> bool:
        return not (v in SCALED and method in metric_scale)

    def fig(method: str, rep: dict[str, Any], s: str, v: str) -> float | None:
        return _figure(rep, s, v, kind, ate) if has(method, v) else None

    figures = [
        v
        for v in ORDER
        if any(fig(m, rep, s, v) is not None for m, rep in rows for s in rep["sequences"])
    ]
    common = {
        v: [
            s
            for s in cols
            if all(
                s in rep["sequences"] and s not in _failed(rep) and fig(m, rep, s, v) is not None
                for m, rep in rows
                if has(m, v)
            )
        ]
        for v in figures
    }
    cells: dict[tuple[str, str], list[tuple[float | None, bool]]] = {}
    for m, rep in rows:
        for v in figures:
            row = [(fig(m, rep, s, v), s in _failed(rep)) for s in cols]
            vals = [fig(m, rep, s, v) for s in common[v]]
            avg = float(np.mean(vals)) if has(m, v) and common[v] else None
            cells[(m, v)] = [*row, (avg, False)]
    marks: dict[tuple[str, str, int], str] = {}
    for v in figures:
        for c in range(len(cols) + 1):
            ranked = {
                m: float(f"{cells[(m, v)][c][0]:.2f}")
                for m, _ in rows
                if cells[(m, v)][c][0] is not None and not cells[(m, v)][c][1]
            }
            if len(ranked) < 2:
                continue
            best = min(ranked.values())
            rest = [x for x in ranked.values() if x > best]
            second = min(rest) if rest and len(ranked) >= 3 else None
            for m, x in ranked.items():
                if x == best:
                    marks[(m, v, c)] = "best"
                elif x == second:
                    marks[(m, v, c)] = "second"
    return {
        "cols": cols,
        "figures": figures,
        "common": common,
        "cells": cells,
        "marks": marks,
        "methods": [m for m, _ in rows],
    }


# ------------------------------------------------------------------ the parsers
def _md_cell(text: str) -> tuple[str, str | None, bool]:
    """``(number or -, mark, dagger)`` of a Markdown cell."""
    dagger = text.endswith("‡")
    text = text.removesuffix("‡")
    mark = None
    if text.startswith("**") and text.endswith("**"):
        text, mark = text[2:-2], "best"
    elif text.startswith("<u>") and text.endswith("</u>"):
        text, mark = text[3:-4], "second"
    assert text == "-" or NUMBER.match(text), text
    return text, mark, dagger


def _tex_cell(text: str) -> tuple[str, str | None, bool]:
    dagger = text.endswith("$^{\\ddagger}$")
    text = text.removesuffix("$^{\\ddagger}$")
    mark = None
    if text.startswith("\\textbf{") and text.endswith("}"):
        text, mark = text[len("\\textbf{") : -1], "best"
    elif text.startswith("\\underline{") and text.endswith("}"):
        text, mark = text[len("\\underline{") : -1], "second"
    assert text == "-" or NUMBER.match(text), text
    return text, mark, dagger


def parse_markdown(text: str) -> dict[str, Any]:
    lines = text.split("\n")

    def split(line: str) -> list[str]:
        assert line.startswith("| ") and line.endswith(" |"), line
        return [c.strip() for c in line[1:-1].split(" | ")]

    header = split(lines[0])
    assert set(lines[1]) <= set("|-:"), lines[1]
    end = lines.index("")
    body = [split(line) for line in lines[2:end]]
    rows = [(r[0], r[1], [_md_cell(c) for c in r[2:]]) for r in body]
    captions = [line for line in lines[end:] if line.startswith("Table: ")]
    assert len(captions) == 1, lines[end:]
    notes = [line[2:] for line in lines[end:] if line.startswith("- ")]
    return {"header": header, "blocks": None, "rows": rows, "caption": captions[0], "notes": notes}


def parse_latex(text: str) -> dict[str, Any]:
    lines = text.split("\n")
    caption = next(line for line in lines if line.startswith("\\caption{"))
    start = lines.index("\\hline")
    stop = lines.index("\\end{tabular}")
    table = lines[start:stop]
    assert table[0] == "\\hline" and table[-1] == "\\hline"
    groups: list[list[str]] = [[]]
    for line in table[1:]:
        if line == "\\hline":
            groups.append([])
        else:
            assert line.endswith(" \\\\"), line
            groups[-1].append(line[: -len(" \\\\")])
    assert groups[-1] == []
    groups = groups[:-1]
    header = [c.strip() for c in groups[0][0].split("&")]
    assert len(groups[0]) == 1
    blocks = [[[c.strip() for c in row.split(" & ")] for row in g] for g in groups[1:]]
    rows = [(r[0], r[1], [_tex_cell(c) for c in r[2:]]) for b in blocks for r in b]
    notes = lines[lines.index("{\\footnotesize") + 1 : lines.index("\\end{table}") - 1]
    return {
        "header": header,
        "blocks": [len(b) for b in blocks],
        "rows": rows,
        "caption": caption,
        "notes": [n.removesuffix("\\\\") for n in notes],
    }


def _assert_shown(shown: str, value: float, where: str) -> None:
    """``shown`` is ``value`` with 2 decimals (the test's own mean: equal as strings, unless the
    two means may round apart at a half)."""
    want = f"{value:.2f}"
    if abs(abs(value * 100 - math.floor(value * 100)) - 0.5) > 1e-6:
        assert shown == want, f"{where}: {shown} != {want} ({value!r})"
    else:
        assert abs(float(shown) - value) <= 0.005 + 1e-9, where


def check_table(
    text: str,
    fmt: str,
    rows: list[tuple[str, dict[str, Any]]],
    ate: str,
    metric_scale: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Every cell of ``text`` against ``expected``; returns the parsed table and the expected."""
    exp = expected(rows, ate, metric_scale)
    got = parse_markdown(text) if fmt == "markdown" else parse_latex(text)
    assert got["header"] == ["Method", "Metric", *exp["cols"], "Average"]
    labels = MD_LABELS if fmt == "markdown" else TEX_LABELS
    want_rows = [
        (m if k == 0 else "", labels[v])
        for m in exp["methods"]
        for k, v in enumerate(exp["figures"])
    ]
    if fmt == "latex":
        want_rows = [(n.replace("_", "\\_"), lab) for n, lab in want_rows]
        assert got["blocks"] == [len(exp["figures"])] * len(exp["methods"])
    assert [(name, label) for name, label, _ in got["rows"]] == want_rows
    k = 0
    for m in exp["methods"]:
        for v in exp["figures"]:
            _, _, cells = got["rows"][k]
            k += 1
            want = exp["cells"][(m, v)]
            assert len(cells) == len(want)
            for c, ((shown, mark, dagger), (value, failed)) in enumerate(
                zip(cells, want, strict=True)
            ):
                where = f"{fmt} {m} {v} column {c}"
                if value is None:
                    assert shown == "-", where
                elif c < len(exp["cols"]):
                    assert shown == f"{value:.2f}", where
                else:
                    _assert_shown(shown, value, where)
                assert dagger == failed, where
                assert mark == exp["marks"].get((m, v, c)), where
    got["expected"] = exp
    return got


def _both(rows: list, ate: str | None = None, metric_scale: tuple[str, ...] = ()) -> list[dict]:
    """The table in Markdown and LaTeX, each checked cell by cell."""
    want = ate or "mean"
    return [
        check_table(
            paper_table(rows, fmt, layout="paper", ate=ate, metric_scale=metric_scale),
            fmt,
            rows,
            want,
            metric_scale,
        )
        for fmt in ("markdown", "latex")
    ]


# ------------------------------------------------------------------ the tests
def test_the_zjhvo_table_cell_by_cell(reports: list) -> None:
    exp = expected(reports, "mean")
    # the constructed figures rank without ties, and with a best and a second in every column
    for v in ORDER:
        for c in range(len(SEQS) + 1):
            shown = [f"{exp['cells'][(m, v)][c][0]:.2f}" for m in METHODS]
            assert len(set(shown)) == len(shown), (v, c, shown)
    assert exp["common"] == {v: list(SEQS) for v in ORDER}
    # ... and the ranks change from column to column and from row to row
    for c in range(len(SEQS) + 1):
        assert len({m for (m, _, cc), mk in exp["marks"].items() if cc == c and mk == "best"}) > 1
    for v in ORDER:
        assert len({m for (m, vv, _), mk in exp["marks"].items() if vv == v and mk == "best"}) > 1
    md, tex = _both(reports)
    assert md["header"] == ["Method", "Metric", "F-09", "F-04", "F-01", "F-00", "Average"]
    assert [r[0] for r in md["rows"]] == [x for m in METHODS for x in (m, "", "", "", "")]
    assert tex["blocks"] == [5, 5, 5, 5]
    # the figures are the bevodom2 block's (the mean ATE), not the default keys
    first = reports[0][1]["sequences"]["F-09"]
    row = {label: cells for _, label, cells in md["rows"][:5]}
    assert row[MD_LABELS["rte"]][0][0] == f"{first['bevodom2']['rte']:.2f}"
    assert row[MD_LABELS["ate"]][0][0] == f"{first['bevodom2']['ate_se3']:.2f}"
    assert f"{first['bevodom2']['ate_se3']:.2f}" != f"{first['bevodom2']['ate_se3_rmse']:.2f}"
    # every mark is there: per figure and column one bold and one underlined
    for v in ORDER:
        for c in range(len(SEQS) + 1):
            got = sorted(exp["marks"].get((m, v, c), "") for m in METHODS)
            assert got == ["", "", "best", "second"], (v, c)
    # the caption states the ATE definition and the Average's sequences
    assert md["caption"].startswith("Table: RTE\\* (%), RRE\\* (°/100 m), ATE\\* (m)")
    assert "ATE as the mean of the position errors" in md["caption"]
    assert "the Average is over the 4 sequences" in md["caption"]
    assert "RMSE" not in md["caption"]
    assert "ATE as the mean of the position errors" in tex["caption"]
    assert "ATE$^{**}$ (m), ATE$^{\\dagger}$ (m)" in tex["caption"]
    # the footnotes define *, **, † and the marks
    notes = md["notes"]
    assert notes[0].startswith("\\* RTE and RRE: the mean over the segments (BEV-ODOM2")
    assert "SE(3) Umeyama" in notes[0]
    assert any(n.startswith("ATE: the mean position error") for n in notes)
    assert any(n.startswith("\\*\\* ATE with the prediction scaled") and "10 m" in n for n in notes)
    assert any(n.startswith("† ATE after one Sim(3)") for n in notes)
    assert any("bold: the best" in n and "underlined: the second" in n for n in notes)
    assert not any("‡" in n for n in notes)  # nothing failed
    texn = tex["notes"]
    assert texn[0].startswith("$^{*}$ RTE and RRE")
    assert any(n.startswith("$^{**}$ ATE with the prediction scaled") for n in texn)
    assert any(n.startswith("$^{\\dagger}$ ATE after one Sim(3)") for n in texn)
    assert any("bold: the best" in n for n in texn)


def test_ate_rmse_reads_the_rmse_keys(reports: list) -> None:
    md, tex = _both(reports, ate="rmse")
    first = reports[0][1]["sequences"]["F-09"]["bevodom2"]
    row = {label: cells for _, label, cells in md["rows"][:5]}
    for v in ("ate", "ate_scaled", "ate_sim3"):
        key = BEVODOM2_KEYS[v]
        assert row[MD_LABELS[v]][0][0] == f"{first[key + '_rmse']:.2f}"
        assert f"{first[key + '_rmse']:.2f}" != f"{first[key]:.2f}"
    assert row[MD_LABELS["rte"]][0][0] == f"{first['rte']:.2f}"  # RTE is no ATE
    for t in (md, tex):
        assert "ATE as the root mean square (RMSE) of the position errors" in t["caption"]
        assert "mean of the position errors" not in t["caption"]
    assert any(n.startswith("ATE: the RMSE of the position errors") for n in md["notes"])


def test_a_failed_and_a_missing_sequence(flawed: list) -> None:
    rows = dict(flawed)
    assert set(rows[FAILS]["failed"]) == {"F-04"}
    assert "F-01" not in rows["BEV-ODOM"]["sequences"]
    assert rows[FAILS]["sequences"]["F-04"]["bevodom2"]["rte"] is not None
    exp = expected(flawed, "mean")
    # the columns in order of first appearance: BEV-ODOM, the first row, lacks F-01
    assert exp["cols"] == ["F-09", "F-04", "F-00", "F-01"]
    assert exp["common"] == {v: ["F-09", "F-00"] for v in ORDER}
    # the failed prediction's figures are low: ranked, some would have been the best
    col, gone = exp["cols"].index("F-04"), exp["cols"].index("F-01")
    lowest = [
        v
        for v in ORDER
        if exp["cells"][(FAILS, v)][col][0]
        < min(exp["cells"][(m, v)][col][0] for m in METHODS if m != FAILS)
    ]
    assert lowest, "the test needs a failed figure that would be the best"
    md, tex = _both(flawed)
    for t in (md, tex):
        by = {}
        m = None
        for name, label, cells in t["rows"]:
            m = name or m
            by[(m, label)] = cells
        labels = MD_LABELS if t is md else TEX_LABELS
        for v in ORDER:
            shown, mark, dag = by[(FAILS, labels[v])][col]
            value = rows[FAILS]["sequences"]["F-04"]["bevodom2"][BEVODOM2_KEYS[v]]
            assert (shown, mark, dag) == (f"{value:.2f}", None, True)
            # BEV-ODOM lacks F-01: dashes, unmarked
            assert by[("BEV-ODOM", labels[v])][gone] == ("-", None, False)
            # the Averages are over F-09 and F-00 only, for every method
            for meth in METHODS:
                avg = by[(meth, labels[v])][-1][0]
                rep = rows[meth]["sequences"]
                key = BEVODOM2_KEYS[v]
                _assert_shown(
                    avg, (rep["F-09"]["bevodom2"][key] + rep["F-00"]["bevodom2"][key]) / 2, v
                )
        # in the F-04 column three methods are ranked: a best and a second each
        for v in lowest:
            marks = sorted(
                mk
                for (meth, lab), cells in by.items()
                if lab == labels[v]
                for _, mk, _ in [cells[col]]
                if mk
            )
            assert marks == ["best", "second"]
    assert "F-09, F-00" in md["caption"] and "per figure" in md["caption"]
    assert any(n.startswith("‡: the prediction covers too little") for n in md["notes"])
    assert any(
        n.startswith("$^{\\ddagger}$: the prediction covers too little") for n in tex["notes"]
    )


def test_a_figure_a_method_lacks(reports: list) -> None:
    """A passed sequence without one figure (JSON null: no segment of that length): ``-`` in
    that cell, and that figure's Averages, only that one's, leave the sequence out."""
    rows = copy.deepcopy(reports)
    rows[2][1]["sequences"]["F-01"]["bevodom2"]["rre"] = None
    exp = expected(rows, "mean")
    assert exp["common"]["rre"] == ["F-09", "F-04", "F-00"]
    assert all(exp["common"][v] == list(SEQS) for v in ORDER if v != "rre")
    md, tex = _both(rows)
    assert md["rows"][11][1] == MD_LABELS["rre"]
    assert md["rows"][11][2][2] == ("-", None, False)
    for k, (m, rep) in enumerate(rows):
        seqs = rep["sequences"]
        want = np.mean([seqs[s]["bevodom2"]["rre"] for s in ("F-09", "F-04", "F-00")])
        _assert_shown(md["rows"][5 * k + 1][2][-1][0], float(want), m)
    assert "RRE\\* (°/100 m): F-09, F-04, F-00;" in md["caption"]


def test_metric_scale_through_the_cli(files: dict[str, Any]) -> None:
    runner = CliRunner()
    paths = []
    for m in METHODS:
        out = files["root"] / f"cli_{m}.json"
        args = ["eval"]
        for s in SEQS:
            args += [str(files["gt"][s]), str(files["pred"][m][s])]
        args += ["--preset", "zjhvo", "--metrics", "bevodom2", "-o", str(out)]
        res = runner.invoke(main, args)
        assert res.exit_code == 0, res.output
        paths.append(out)
    rows = [(m, json.loads(p.read_text())) for m, p in zip(METHODS, paths, strict=True)]
    names = [a for m in METHODS for a in ("--name", m)]
    base = ["table", *map(str, paths), *names, "--layout", "paper", "--metric-scale", "ORB-SLAM3"]
    shown = runner.invoke(main, base)
    assert shown.exit_code == 0, shown.output
    md = check_table(shown.output, "markdown", rows, "mean", ("ORB-SLAM3",))
    for suffix in ("md", "tex"):
        target = files["root"] / f"metric.{suffix}"
        res = runner.invoke(main, [*base, "-o", str(target)])
        assert res.exit_code == 0, res.output
        fmt = "markdown" if suffix == "md" else "latex"
        check_table(target.read_text(), fmt, rows, "mean", ("ORB-SLAM3",))
    assert target.read_text().count("\\hline") == 6
    exp = md["expected"]
    # ORB-SLAM3's ATE** and ATE† are dashes, Average included, unranked: without
    # --metric-scale its figures there would have been marked
    orb = {label: cells for name, label, cells in md["rows"][5:10]}
    assert md["rows"][5][0] == "ORB-SLAM3"
    with_it = expected(rows, "mean")
    for v in ("ate_scaled", "ate_sim3"):
        assert orb[MD_LABELS[v]] == [("-", None, False)] * (len(SEQS) + 1)
        assert any(with_it["marks"].get(("ORB-SLAM3", v, c)) for c in range(len(SEQS) + 1)), v
        # the three others are ranked: a best and a second per column
        for c in range(len(SEQS) + 1):
            got = sorted(exp["marks"].get((m, v, c), "") for m in METHODS)
            assert got == ["", "", "best", "second"], (v, c)
    # its other rows are ranked with the others (as without --metric-scale)
    for v in ("rte", "rre", "ate"):
        assert [c[1] for c in orb[MD_LABELS[v]]] == [
            with_it["marks"].get(("ORB-SLAM3", v, c)) for c in range(len(SEQS) + 1)
        ]
    assert {c[1] for v in ("rte", "rre", "ate") for c in orb[MD_LABELS[v]]} >= {"best", "second"}
    assert any(n.startswith("ORB-SLAM3: metric scale, no ATE") for n in md["notes"])


def test_default_reports(files: dict[str, Any], default_reports: list, reports: list) -> None:
    assert all("bevodom2" not in m for _, rep in default_reports for m in rep["sequences"].values())
    md, tex = _both(default_reports, ate="rmse")
    assert paper_table(default_reports, layout="paper") == paper_table(
        default_reports, layout="paper", ate="rmse"
    )
    # the default keys, which differ from the bevodom2 block's figures
    d = default_reports[0][1]["sequences"]["F-09"]
    b = reports[0][1]["sequences"]["F-09"]["bevodom2"]
    row = {label: cells for _, label, cells in md["rows"][:5]}
    assert row[MD_LABELS["rte"]][0][0] == f"{d['rte_pct']:.2f}" != f"{b['rte']:.2f}"
    assert row[MD_LABELS["ate"]][0][0] == f"{d['ate_se3_m']:.2f}"
    assert "ATE as the root mean square (RMSE)" in md["caption"]
    assert md["notes"][0].startswith("\\* RTE and RRE: the KITTI devkit's mean")
    # --ate mean is refused: these reports hold no mean ATE
    with pytest.raises(ZjhvoError, match="--metrics bevodom2"):
        paper_table(default_reports, layout="paper", ate="mean")
    paths = [str(files["root"] / f"default_{m}.json") for m in METHODS]
    res = CliRunner().invoke(main, ["table", *paths, "--layout", "paper", "--ate", "mean"])
    assert res.exit_code != 0
    assert "--metrics bevodom2" in res.output
    # a bevodom2 report beside a default one is refused
    with pytest.raises(ZjhvoError, match="--metrics"):
        paper_table([reports[0], default_reports[1]], layout="paper")
    with pytest.raises(ZjhvoError, match="--metrics"):
        paper_table([default_reports[0], reports[1]], "latex", layout="paper", ate="rmse")
    # a figure no report holds (ATE** of reports written before it) has no row
    old = copy.deepcopy(default_reports)
    for _, rep in old:
        for m in rep["sequences"].values():
            del m["ate_scaled_se3_m"]
    md_old, tex_old = _both(old, ate="rmse")
    assert [lab for _, lab, _ in md_old["rows"][:4]] == [
        MD_LABELS[v] for v in ("rte", "rre", "ate", "ate_sim3")
    ]
    assert tex_old["blocks"] == [4] * 4
    assert not any(n.startswith("\\*\\*") for n in md_old["notes"])


def test_ties_share_the_mark_and_two_methods_underline_nothing(reports: list) -> None:
    rows = copy.deepcopy(reports)
    exp = expected(rows, "mean")

    def by_rank(v: str, c: int) -> list[str]:
        return sorted(METHODS, key=lambda m: exp["cells"][(m, v)][c][0])

    def shown_as(x: float) -> float:
        """A value shown as ``x`` is (2 decimals), but another unrounded."""
        return float(f"{x:.2f}") + 0.004

    # F-09 RTE: the runner-up shown as the best (unrounded it is still worse)
    first, second, third, _ = by_rank("rte", 0)
    a = rows[list(METHODS).index(first)][1]["sequences"]["F-09"]["bevodom2"]
    b = rows[list(METHODS).index(second)][1]["sequences"]["F-09"]["bevodom2"]
    b["rte"] = shown_as(a["rte"])
    assert f"{a['rte']:.2f}" == f"{b['rte']:.2f}" and a["rte"] != b["rte"]
    # F-04 RRE: the third shown as the second
    _, second2, third2, _ = by_rank("rre", 1)
    p = rows[list(METHODS).index(second2)][1]["sequences"]["F-04"]["bevodom2"]
    q = rows[list(METHODS).index(third2)][1]["sequences"]["F-04"]["bevodom2"]
    q["rre"] = shown_as(p["rre"])
    md, tex = _both(rows)
    got = md["expected"]["marks"]
    assert got[(first, "rte", 0)] == got[(second, "rte", 0)] == "best"
    assert got[(third, "rte", 0)] == "second"  # the next lowest shown value
    assert got[(second2, "rre", 1)] == got[(third2, "rre", 1)] == "second"
    # two methods: the best bold, nothing underlined
    for pair in (rows[:2], rows[1:3]):
        md2, tex2 = _both(pair)
        for t in (md2, tex2):
            marks = [mk for _, _, cells in t["rows"] for _, mk, _ in cells]
            assert "second" not in marks
            assert marks.count("best") >= 5 * (len(SEQS) + 1)
    text = paper_table(rows[:2], layout="paper") + paper_table(rows[:2], "latex", layout="paper")
    assert "<u>" not in text and "\\underline" not in text
