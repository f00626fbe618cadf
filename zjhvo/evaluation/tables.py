"""The paper's tables from ``zjhvo eval`` reports: per test sequence RTE (%), RRE (deg/100 m)
and ATE (m), then the Average column (the mean over sequences), one row per method.

``paper_table([("BEV-ODOM2", report), ("ours", other)], "latex")``; the sequences are the
columns of the first report, in its order (a method that lacks one shows ``-``). ATE is the
SE(3)-aligned one (``ate_se3_m``), as the odometry papers of this family report it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ProfileError

METRICS = (
    ("rte_pct", "RTE (%)", r"$t_{rel}$ (\%)"),
    ("rre_deg_per_100m", "RRE (°/100 m)", r"$r_{rel}$ ($^\circ$/100m)"),
    ("ate_se3_m", "ATE (m)", "ATE (m)"),
)
FORMATS = ("markdown", "latex")


def _num(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{float(v):.{digits}f}"


def _tex(text: str) -> str:
    return "".join("\\" + c if c in "_%&#$" else c for c in text)


def paper_table(
    rows: Sequence[tuple[str, dict[str, Any]]], fmt: str = "markdown", digits: int = 2
) -> str:
    """One table: ``rows`` are ``(method, report)``; ``fmt`` is ``markdown`` or ``latex``."""
    if fmt not in FORMATS:
        raise ProfileError(f"table format {fmt!r} is unknown", hint=f"use one of {FORMATS}")
    if not rows:
        raise ProfileError("no reports to tabulate", hint="give at least one eval report")
    seqs = list(rows[0][1]["sequences"])
    cols = [*seqs, "Average"]

    def cells(rep: dict[str, Any]) -> list[str]:
        out = []
        for c in cols:
            m = rep["mean"] if c == "Average" else rep["sequences"].get(c, {})
            out += [_num(m.get(k), digits) for k, _, _ in METRICS]
        return out

    if fmt == "markdown":
        head = "| method | " + " | ".join(f"{c} {lab}" for c in cols for _, lab, _ in METRICS)
        lines = [head + " |", "|---|" + "---:|" * (len(cols) * len(METRICS))]
        lines += [f"| {name} | " + " | ".join(cells(rep)) + " |" for name, rep in rows]
        return "\n".join(lines) + "\n"
    spec = "l" + "|ccc" * len(cols)
    groups = " & ".join(f"\\multicolumn{{3}}{{c}}{{{_tex(c)}}}" for c in cols)
    subs = " & ".join(tex for _ in cols for _, _, tex in METRICS)
    lines = [
        f"\\begin{{tabular}}{{{spec}}}",
        "\\hline",
        f"Method & {groups} \\\\",
        f" & {subs} \\\\",
        "\\hline",
        *(f"{_tex(name)} & " + " & ".join(cells(rep)) + " \\\\" for name, rep in rows),
        "\\hline",
        "\\end{tabular}",
    ]
    return "\n".join(lines) + "\n"


def write_paper_table(rows: Sequence[tuple[str, dict[str, Any]]], path: str | Path) -> Path:
    """``paper_table`` written atomically to ``path``: LaTeX for ``.tex``, else Markdown."""
    from ..layout import atomic_write_text, ensure_parent

    out = Path(path)
    ensure_parent(out)
    atomic_write_text(out, paper_table(rows, "latex" if out.suffix == ".tex" else "markdown"))
    return out


def read_report(path: str | Path) -> dict[str, Any]:
    """An eval report written by ``zjhvo eval -o`` (checked for its per-sequence and mean parts)."""
    import json

    from ..errors import ZjhvoError

    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ZjhvoError(f"cannot read the report: {err}", path=p) from err
    if not isinstance(doc, dict) or not isinstance(doc.get("sequences"), dict) or "mean" not in doc:
        raise ZjhvoError(
            "not a zjhvo eval report (no 'sequences' and 'mean')",
            path=p,
            hint="write one with zjhvo eval ... -o report.json",
        )
    return doc
