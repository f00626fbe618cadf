"""The paper's tables from ``zjhvo eval`` reports: one row per method, one column group per
ground-truth sequence (RTE %, RRE deg/100 m, ATE m), then the Average column.

``paper_table([("BEV-ODOM2", report), ("ours", other)], "latex")``. Columns are the sequences of
the reports' ground truths (a report names each sequence after its ground truth, whatever the
prediction files are called), in the order they first appear. The Average of every row is the
mean over the sequences *every* row has and passed, so rows stay comparable; the caption says
which. A sequence a method lacks shows ``-``; one that failed its coverage shows its figure
marked with a dagger and stays out of the Average. The same sequence name evaluated against
different ground truths (another sha256) in two reports is an error. ATE is the report's
``ate_m`` (SE(3)-aligned by default, as the odometry papers of this family report it); reports
with different alignments are an error. Below the table: per method and sequence the coverage,
the frame the prediction was found in, the pairing and the segment count.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ProfileError, ZjhvoError
from .metrics import finite_mean
from .options import ALIGN_LABELS
from .summary import metric, number, plural

METRICS = (
    ("rte_pct", "RTE (%)", r"$t_{rel}$ (\%)"),
    ("rre_deg_per_100m", "RRE (°/100 m)", r"$r_{rel}$ ($^\circ$/100m)"),
    ("ate_m", "ATE (m)", "ATE (m)"),
)
FORMATS = ("markdown", "latex")


def _tex(text: str) -> str:
    return "".join("\\" + c if c in "_%&#$" else c for c in text)


def _count(seqs: list[str]) -> str:
    return "the 1 sequence" if len(seqs) == 1 else f"the {len(seqs)} sequences"


def _norm(v: Any) -> Any:
    return [float(x) for x in v] if isinstance(v, (list, tuple)) else v


#: options a table's rows must share to be comparable (eval report ``options``)
SHARED_OPTIONS = ("lengths_m", "step", "kitti_arithmetic", "score_frame", "align", "scale_first_m")


def _finite(v: Any) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(float(v))


class _Layout:
    """The columns, the sequences of the Average, and what the caption and notes say."""

    def __init__(self, rows: Sequence[tuple[str, dict[str, Any]]]) -> None:
        self.rows = rows
        self.seqs: list[str] = []
        digests: dict[str, tuple[str, str]] = {}
        for method, rep in rows:
            for s, m in rep["sequences"].items():
                if s not in self.seqs:
                    self.seqs.append(s)
                d = m.get("gt_sha256")
                if d:
                    seen = digests.setdefault(s, (d, method))
                    if seen[0] != d:
                        raise ZjhvoError(
                            f"sequence {s!r} of {method!r} was evaluated against another ground "
                            f"truth than in {seen[1]!r} (sha256 {d[:12]} vs {seen[0][:12]})",
                            hint="evaluate every method against the same ground truth",
                        )
        self._check_options()
        self.align = str(rows[0][1].get("options", {}).get("align", "se3"))
        present = [
            s
            for s in self.seqs
            if all(s in rep["sequences"] and not self.failed(rep, s) for _, rep in rows)
        ]
        # one set for every Average column: the sequences with all three figures in every row
        self.no_figure = [
            s
            for s in present
            if not all(
                _finite(metric(rep["sequences"][s], k)) for _, rep in rows for k, _, _ in METRICS
            )
        ]
        self.common = [s for s in present if s not in self.no_figure]

    def _check_options(self) -> None:
        first_method, first = self.rows[0][0], self.rows[0][1].get("options", {})
        for method, rep in self.rows[1:]:
            o = rep.get("options", {})
            differ = [
                k
                for k in SHARED_OPTIONS
                if k in o and k in first and _norm(o[k]) != _norm(first[k])
            ]
            if differ:
                what = ", ".join(f"{k} {first[k]!r} vs {o[k]!r}" for k in differ)
                raise ZjhvoError(
                    f"{first_method!r} and {method!r} were scored differently ({what}): their "
                    "figures are not comparable",
                    hint="evaluate every method with the same --preset, --score-frame, --align, "
                    "--kitti-arithmetic and --scale-first-m",
                )

    def failed(self, rep: dict[str, Any], s: str) -> bool:
        return s in rep.get("failed", {}) or rep["sequences"].get(s, {}).get("status") == "failed"

    def cells(self, rep: dict[str, Any], digits: int, dagger: str) -> list[str]:
        out = []
        for s in self.seqs:
            m = rep["sequences"].get(s)
            for k, _, _ in METRICS:
                if m is None:
                    out.append("-")
                else:
                    v = number(metric(m, k), digits)
                    out.append(v + dagger if self.failed(rep, s) and v != "-" else v)
        for k, _, _ in METRICS:
            out.append(
                number(finite_mean([metric(rep["sequences"][s], k) for s in self.common]), digits)
            )
        return out

    def caption(self) -> str:
        aligned = (
            f"{ALIGN_LABELS[self.align]}-aligned" if self.align in ALIGN_LABELS else "unaligned"
        )
        what = f"RTE (%), RRE (deg/100 m) and ATE (m, {aligned})"
        if not self.common:
            avg = "no sequence has all three figures in every row, so there is no Average"
        elif self.common == self.seqs:
            avg = f"Average over {_count(self.common)} ({', '.join(self.common)})"
        else:
            missing = [s for s in self.seqs if s not in self.common]
            avg = (
                f"Average over {_count(self.common)} every method has with all three figures "
                f"({', '.join(self.common)}; not {', '.join(missing)})"
            )
        return f"{what} per sequence; {avg}."

    def notes(self) -> list[str]:
        out = []
        for method, rep in self.rows:
            parts = []
            for s, m in rep["sequences"].items():
                cov = m.get("coverage")
                pl = m.get("placement", {})
                by = m.get("pairing", {}).get("by", "?")
                stride = m.get("stride", 1) or 1
                parts.append(
                    f"{s}: coverage {'-' if cov is None else f'{100 * cov:.1f} %'}"
                    + (f" at stride {stride:g}" if stride > 1.001 else "")
                    + f", {pl.get('frame', m.get('frame', '?'))} frame"
                    + (
                        f" (via {pl['mapped_by']})"
                        if pl.get("mapped_by") not in (None, "none")
                        else ""
                    )
                    + f", paired by {'stamp' if by == 'stamps' else by}, "
                    + plural(m.get("segments"))
                    + (" (failed)" if self.failed(rep, s) else "")
                )
            scored = {m.get("scored_in") for m in rep["sequences"].values()} - {None}
            out.append(
                f"{method}: "
                + "; ".join(parts)
                + (f"; scored in {', '.join(sorted(scored))}" if scored else "")
            )
        for s in self.seqs:
            strides = {
                method: rep["sequences"][s].get("stride", 1)
                for method, rep in self.rows
                if s in rep["sequences"]
            }
            if len({round(float(v or 1), 1) for v in strides.values()}) > 1:
                each = ", ".join(f"{k} {v:g}" for k, v in strides.items())
                out.append(
                    f"{s}: the rows rest on different frames (stride {each}): their RTE and RRE "
                    "come from different segments"
                )
        for s in self.no_figure:
            out.append(f"{s}: not in the Average: a row lacks a figure (no RTE/RRE segment?)")
        if any(self.failed(rep, s) for _, rep in self.rows for s in rep["sequences"]):
            out.append(
                "dagger: the prediction covers too little of the sequence (not in the Average)"
            )
        return out


def paper_table(
    rows: Sequence[tuple[str, dict[str, Any]]], fmt: str = "markdown", digits: int = 2
) -> str:
    """One table: ``rows`` are ``(method, report)``; ``fmt`` is ``markdown`` or ``latex``."""
    if fmt not in FORMATS:
        raise ProfileError(f"table format {fmt!r} is unknown", hint=f"use one of {FORMATS}")
    if not rows:
        raise ProfileError("no reports to tabulate", hint="give at least one eval report")
    lay = _Layout(rows)
    cols = [*lay.seqs, "Average"]
    if fmt == "markdown":
        head = "| method | " + " | ".join(f"{c} {lab}" for c in cols for _, lab, _ in METRICS)
        lines = [head + " |", "|---|" + "---:|" * (len(cols) * len(METRICS))]
        lines += [
            f"| {name} | " + " | ".join(lay.cells(rep, digits, "†")) + " |" for name, rep in rows
        ]
        lines += ["", f"*{lay.caption()}*", ""]
        lines += [f"- {n}" for n in lay.notes()]
        return "\n".join(lines) + "\n"
    spec = "l" + "|ccc" * len(cols)
    groups = " & ".join(f"\\multicolumn{{3}}{{c}}{{{_tex(c)}}}" for c in cols)
    subs = " & ".join(tex for _ in cols for _, _, tex in METRICS)
    caption = _tex(lay.caption()).replace("(deg", "($^\\circ$")
    lines = [
        "\\begin{table}[t]",
        "\\centering",
        f"\\begin{{tabular}}{{{spec}}}",
        "\\hline",
        f"Method & {groups} \\\\",
        f" & {subs} \\\\",
        "\\hline",
        *(
            f"{_tex(name)} & " + " & ".join(lay.cells(rep, digits, "$^\\dagger$")) + " \\\\"
            for name, rep in rows
        ),
        "\\hline",
        "\\end{tabular}",
        f"\\caption{{{caption}}}",
        "\\end{table}",
        *(f"% {n}" for n in lay.notes()),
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
    from ..inputs import DocumentError, load_json

    p = Path(path)
    if not p.exists():
        raise ZjhvoError(
            "no such report", path=p, hint="write one with zjhvo eval GT PRED -o report.json"
        )
    try:
        doc = load_json(p)  # a regular file, bounded, strict JSON
    except OSError as err:
        raise ZjhvoError(f"cannot read the report: {err.strerror or err}", path=p) from err
    except DocumentError as err:
        raise ZjhvoError(f"the report {err}", path=p) from err
    if not isinstance(doc, dict) or not isinstance(doc.get("sequences"), dict) or "mean" not in doc:
        raise ZjhvoError(
            "not a zjhvo eval report (no 'sequences' and 'mean')",
            path=p,
            hint="write one with zjhvo eval ... -o report.json",
        )
    if not all(isinstance(m, dict) for m in doc["sequences"].values()):
        raise ZjhvoError("a sequence of the report is not an object", path=p)
    return doc
