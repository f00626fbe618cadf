"""The paper's splits, evaluation presets and tables, for KITTI, NCLT, Oxford and ZJH-VO."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_eval import drifted, gt_traj

from zjhvo.cli import main
from zjhvo.errors import ProfileError
from zjhvo.evaluation import EvalOptions, evaluate
from zjhvo.evaluation.metrics import KITTI_LENGTHS_M, SHORT_LENGTHS_M
from zjhvo.evaluation.tables import paper_table
from zjhvo.pairs.splits import load_split, split_sequences


def test_the_splits_are_the_papers() -> None:
    kitti = load_split("kitti")
    names = [f"kitti_{k:02d}" for k in range(22)]
    assert split_sequences(kitti, names, "train") == names[:9]
    assert split_sequences(kitti, names, "test") == ["kitti_09", "kitti_10"]
    nclt = split_sequences(
        load_split("nclt"),
        ["nclt_2012-01-08", "nclt_2012-02-02", "nclt_2012-02-19", "nclt_2012-03-17"]
        + ["nclt_2012-08-20", "nclt_2013-04-05"],
        "test",
    )
    assert nclt == [f"nclt_2012-{d}" for d in ("02-02", "02-19", "03-17", "08-20")]
    runs = ["2019-01-11-12-26-55", "2019-01-11-13-24-51", "2019-01-15-13-06-37"]
    runs += ["2019-01-16-14-15-33", "2019-01-17-12-48-25", "2019-01-14-14-15-12"]
    ox = load_split("oxford")
    names = [f"oxford_{r}" for r in runs]
    assert len(split_sequences(ox, names, "test")) == 4
    assert set(split_sequences(ox, names, "train")).isdisjoint(split_sequences(ox, names, "test"))
    for name in ("nclt", "oxford"):
        assert "assumption" in load_split(name)


def _pairs(
    tmp_path: Path, n: int = 2, seconds: float = 600.0, yaw_deg_per_m: float = 0.02
) -> list[tuple[str, str]]:
    out = []
    for k in range(n):
        gt = gt_traj(seconds, seed=k)
        est = drifted(gt, scale=1.01 + 0.01 * k, yaw_deg_per_m=yaw_deg_per_m, seed=k)
        seq = ["09", "10"][k]
        (tmp_path / "gt").mkdir(exist_ok=True)
        (tmp_path / "pred").mkdir(exist_ok=True)
        g, p = tmp_path / "gt" / f"{seq}.tum", tmp_path / "pred" / f"{seq}.tum"
        gt.write_tum(g)
        est.write_tum(p)
        out.append((str(g), str(p)))
    return out


@pytest.mark.parametrize(
    ("preset", "lengths", "ceiling"),
    [
        ("kitti", KITTI_LENGTHS_M, 3.66),
        ("oxford", KITTI_LENGTHS_M, 1.83),
        ("nclt", KITTI_LENGTHS_M, 0.50),
        ("zjhvo", SHORT_LENGTHS_M, 0.25),
    ],
)
def test_dataset_presets_give_lengths_and_the_lateral_tier(
    tmp_path: Path, preset: str, lengths: tuple, ceiling: float
) -> None:
    rep = evaluate(_pairs(tmp_path, 1, yaw_deg_per_m=3.0), EvalOptions(preset=preset))
    assert rep["options"]["lengths_m"] == list(lengths)
    assert rep["options"]["lateral_ceiling_m"] == ceiling
    m = rep["sequences"]["09"]
    assert m["dr_ceiling_m"] == ceiling
    within = m["dr_within_ceiling"]
    assert list(within) == ["5", "10", "15", "20", "25", "30"]
    # the share under the ceiling is that of the lateral errors, and it falls with the horizon
    for h, share in within.items():
        assert share == m["dr_by_horizon"][h]["availability"][f"{ceiling:g}"]
    assert within["5"] >= within["30"]
    lane = {h: v["availability"]["3.66"] for h, v in m["dr_by_horizon"].items()}
    assert 0 < within["30"] < 1 < within["5"] + 1e-9  # the drift crosses the tier
    if ceiling < 3.66:  # a tighter tier keeps fewer windows
        assert any(within[h] < lane[h] for h in within)
    assert rep["mean"]["dr_within_ceiling"]["10"] == within["10"]


def test_paper_table_in_markdown_and_latex(tmp_path: Path) -> None:
    rep = evaluate(_pairs(tmp_path), EvalOptions(preset="kitti"))
    other = json.loads(json.dumps(rep))
    other["sequences"]["09"]["rte_pct"] = 9.87654
    md = paper_table([("ours", rep), ("theirs", other)], "markdown")
    lines = md.strip().splitlines()
    assert lines[0].startswith("| method | 09 RTE (%) | 09 RRE (°/100 m) | 09 ATE (m) | 10 RTE")
    assert "Average ATE (m)" in lines[0]
    ours = lines[2].split("|")[1:-1]
    assert ours[0].strip() == "ours"
    s09, avg = rep["sequences"]["09"], rep["mean"]
    assert ours[1].strip() == f"{s09['rte_pct']:.2f}"
    assert ours[3].strip() == f"{s09['ate_se3_m']:.2f}"
    assert ours[7].strip() == f"{avg['rte_pct']:.2f}"
    assert math.isclose(avg["rte_pct"], np.mean([m["rte_pct"] for m in rep["sequences"].values()]))
    assert lines[3].split("|")[2].strip() == "9.88"
    tex = paper_table([("ours", rep)], "latex")
    assert "\\multicolumn{3}{c}{09}" in tex and "\\multicolumn{3}{c}{Average}" in tex
    assert f"ours & {s09['rte_pct']:.2f} & " in tex and "\\end{tabular}\n\\caption{" in tex
    assert "Average over the 2 sequences (09, 10)" in tex and "\\end{table}" in tex
    with pytest.raises(ProfileError):
        paper_table([("ours", rep)], "html")


def test_cli_writes_the_tables_and_combines_reports(tmp_path: Path) -> None:
    pairs = _pairs(tmp_path)
    args = [x for p in pairs for x in p]
    r = CliRunner().invoke(
        main,
        ["eval", *args, "--preset", "kitti", "-o", str(tmp_path / "a.json")]
        + ["--table", str(tmp_path / "t.md"), "--table", str(tmp_path / "t.tex")]
        + ["--method", "ours"],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "t.md").read_text().splitlines()[2].startswith("| ours |")
    assert "ours &" in (tmp_path / "t.tex").read_text()
    r = CliRunner().invoke(
        main, ["table", str(tmp_path / "a.json"), str(tmp_path / "a.json"), "--name", "x"]
    )
    assert r.exit_code == 2 and "names" in r.output
    (tmp_path / "bad.json").write_text("{}")
    r = CliRunner().invoke(main, ["table", str(tmp_path / "bad.json")])
    assert r.exit_code == 2 and "bad.json" in r.output and "not a zjhvo eval report" in r.output
    r = CliRunner().invoke(main, ["table", str(tmp_path / "a.json"), "-o", str(tmp_path / "c.tex")])
    tex = (tmp_path / "c.tex").read_text()
    assert r.exit_code == 0 and tex.startswith("\\begin{table}") and "\\begin{tabular}" in tex


def test_the_cli_offers_every_preset() -> None:
    from zjhvo.cli.evaluate import eval_cmd
    from zjhvo.evaluation.run import PRESET_CHOICES

    opt = next(p for p in eval_cmd.params if p.name == "preset")
    assert tuple(opt.type.choices) == PRESET_CHOICES
