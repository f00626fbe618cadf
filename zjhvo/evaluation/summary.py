"""The human-readable summary of an eval report: one table row per sequence (with its coverage,
segment count and frame), then notes on how each prediction was paired and placed, warnings and
failures. ``zjhvo eval`` prints these (through its printer, which escapes every line); nothing
here computes a metric. Sequence names come from file names: a table cell escapes them
(``zjhvo.text.markdown_cell``)."""

from __future__ import annotations

import math
from typing import Any

from ..text import markdown_cell

ALIGN_NAMES = {"se3": "SE3", "sim3": "Sim3", "se2": "SE2", "4dof": "4DoF", "none": "unaligned"}
#: the columns of the BEV-ODOM2 table (``--metrics bevodom2``): its released keys, their units
BEVODOM2_COLUMNS = (
    ("rte", "rte %"),
    ("rre", "rre deg/100m"),
    ("t_err_avg", "t_err_avg m"),
    ("R_err_avg", "R_err_avg deg"),
    ("ate_se3", "ate_se3 m (mean)"),
    ("ate_sim3", "ate_sim3 m (mean)"),
)


def plural(n: Any, what: str = "segment") -> str:
    """``1 segment``, ``4 segments``."""
    return f"{n} {what}" + ("" if n == 1 else "s")


def number(v: Any, digits: int = 3) -> str:
    """A figure with ``digits`` decimals, ``-`` for none (JSON null, NaN)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{float(v):.{digits}f}"


def metric(m: dict[str, Any], key: str) -> Any:
    """Figure ``key`` of a sequence's metrics (``ate_m`` of a report written before it: SE(3))."""
    if key == "ate_m" and "ate_m" not in m:
        return m.get("ate_se3_m")
    return m.get(key)


def _cov(m: dict[str, Any]) -> str:
    c = m.get("coverage")
    return "-" if c is None else f"{100 * c:.1f}"


def markdown_table(report: dict[str, Any]) -> str:
    """Per sequence, then ``mean`` and ``pooled``: RTE/RRE (mean and RMSE), ATE (the report's
    alignment, and Sim3), RPE, the lateral error, segments, coverage (%) and frame."""
    align = report.get("options", {}).get("align", "se3")
    cols = [
        ("rte_pct", "RTE %"),
        ("rre_deg_per_100m", "RRE deg/100m"),
        ("rte_rmse_pct", "RTE rmse %"),
        ("rre_rmse_deg_per_100m", "RRE rmse deg/100m"),
        ("ate_m", f"ATE {ALIGN_NAMES.get(align, align)} m"),
        ("ate_se3_m", "ATE SE3 m") if align == "sim3" else ("ate_sim3_m", "ATE Sim3 m"),
        ("rpe_trans_rmse_m", "RPE m"),
        ("rpe_rot_rmse_deg", "RPE deg"),
        ("dr_lateral_median_m", "DR lat. med. m"),
    ]
    head = "| sequence | " + " | ".join(c[1] for c in cols) + " | segments | coverage % | frame |"
    sep = "|" + "---|" * (len(cols) + 4)
    rows = [head, sep]
    failed = report.get("failed", {})
    for name, m in report["sequences"].items():
        mark = " (failed)" if name in failed else ""
        frame = m.get("placement", {}).get("frame", m.get("frame", "-"))
        rows.append(
            f"| {markdown_cell(name)}{mark} | "
            + " | ".join(number(metric(m, k)) for k, _ in cols)
            + f" | {markdown_cell(m.get('segments', '-'))} | {_cov(m)} | {markdown_cell(frame)} |"
        )
    for label, key in (("**mean**", "mean"), ("**pooled**", "pooled")):
        m = report[key]
        rows.append(
            f"| {label} | "
            + " | ".join(number(m.get(k)) for k, _ in cols)
            + f" | {m.get('segments', '-')} | | |"
        )
    if all("bevodom2" in m for m in report["sequences"].values()) and report["sequences"]:
        rows += ["", *_bevodom2_rows(report)]
    return "\n".join(rows)


def _bevodom2_rows(report: dict[str, Any]) -> list[str]:
    """The BEV-ODOM2 figures (``--metrics bevodom2``): per sequence and their mean."""
    arith = next(iter(report["sequences"].values()))["bevodom2"].get("arithmetic", "float64")
    rows = [
        f"BEV-ODOM2's released figures (evaluate_trajectory; {arith}):",
        "",
        "| sequence | " + " | ".join(c[1] for c in BEVODOM2_COLUMNS) + " | segments |",
        "|" + "---|" * (len(BEVODOM2_COLUMNS) + 2),
    ]
    failed = report.get("failed", {})
    for name, m in report["sequences"].items():
        b = m["bevodom2"]
        mark = " (failed)" if name in failed else ""
        rows.append(
            f"| {markdown_cell(name)}{mark} | "
            + " | ".join(number(b.get(k)) for k, _ in BEVODOM2_COLUMNS)
            + f" | {markdown_cell(b.get('segments', '-'))} |"
        )
    b = report.get("mean", {}).get("bevodom2", {})
    rows.append(
        "| **mean** | "
        + " | ".join(number(b.get(k)) for k, _ in BEVODOM2_COLUMNS)
        + f" | {b.get('segments', '-')} |"
    )
    return rows


def notes(report: dict[str, Any]) -> list[str]:
    """One line per fact a reader of the table needs: the preset and lengths, per sequence how
    the prediction was paired, which frame it was found in and how, what it was scored in, its
    coverage, skipped lengths, and what the mean covers."""
    o = report.get("options", {})
    out = []
    if o.get("preset_used") not in (None, "custom"):
        out.append(f"segment lengths of preset {o['preset_used']} ({o.get('preset_reason', '')})")
    for name, m in report["sequences"].items():
        pl = m.get("placement", {})
        pairing = m.get("pairing", {})
        # two trajectory files: coverage counts the estimate's own poses (see matching.Match)
        n = m.get("expected_poses")
        of = f"{n} ground-truth" if m.get("gt_span_coverage") is None else f"the estimate's {n}"
        out.append(
            f"{name}: paired {pairing.get('how', '?')}; {m.get('poses_matched')} of "
            f"{of} poses ({_cov(m)} % coverage"
            + (f", at stride {m['stride']:g}" if m.get("stride", 1) > 1.001 else "")
            + ")"
        )
        mapped = {"T_ego_gt": "mapped through T_ego_gt", "axes": "axes turned", "none": "as read"}
        out.append(
            f"{name}: prediction in the {pl.get('frame', '?')} frame ({pl.get('how', '?')}); "
            f"{mapped.get(pl.get('mapped_by', ''), pl.get('mapped_by', ''))}; scored in "
            f"{m.get('scored_in', '?')}; {plural(m.get('segments'), 'RTE/RRE segment')}"
        )
        if m.get("lengths_skipped_m"):
            tip = "; --preset short suits indoor runs" if o.get("preset_used") == "kitti" else ""
            out.append(
                f"{name}: segment lengths {m['lengths_skipped_m']} m exceed the trajectory "
                f"({m['path_length_m']:.0f} m) and were skipped{tip}"
            )
    mean = report.get("mean", {})
    for key in ("rte_pct", "ate_m", "dr_lateral_median_m"):
        lacking = mean.get("left_out", {}).get(key)
        if lacking and len(lacking) < mean.get("sequences", 0):
            out.append(f"mean {key} leaves out {', '.join(lacking)} (no figure)")
    if report.get("failed"):
        out.append(
            f"mean and pooled cover the {mean.get('sequences', 0)} sequences that passed: "
            + (", ".join(mean.get("names", [])) or "none")
        )
    return out


def warnings(report: dict[str, Any]) -> list[str]:
    """Every warning of the report, each prefixed with what it is about."""
    out = []
    for name, m in report["sequences"].items():
        out += [f"{name}: {w}" for w in m.get("warnings", [])]
    for inp in report.get("inputs", []):
        for side in ("gt", "pred"):
            out += [f"{inp[side]['spec']}: {w}" for w in inp[side].get("warnings", [])]
    return out


def failures(report: dict[str, Any]) -> list[str]:
    return [f"{name}: {why}" for name, why in report.get("failed", {}).items()]
