"""``zjhvo table --layout paper``: the layout of BEV-ODOM2's tables.

One block of rows per method, one row per figure: RTE* (%), RRE* (deg/100 m), ATE* (m, SE(3)),
ATE** (m, the prediction scaled on the first 10 m of ground truth, then SE(3)) and ATE† (m,
Sim(3)); the sequences and the Average are the columns. Per column and figure, among the methods
with a figure, the best (lowest, as shown) is bold and the second underlined (with three or
more figures to rank; ties share the mark). A method without a figure (a missing variant, a
sequence it lacks, ``--metric-scale`` for ATE** and ATE†) shows ``-``, never 0; a sequence whose
prediction failed its coverage shows its figure marked ‡, unranked and out of the Average. The
Average of a figure is over the sequences every method with that figure has and passed. A
figure no report holds (ATE** of a report written before it) has no row.

The figures follow the reports' definitions, and the footnotes say which:
- reports of ``zjhvo eval --metrics bevodom2``: the ``bevodom2`` block, BEV-ODOM2's released
  ``evaluate_trajectory`` (RTE/RRE the mean over the segments; ATE the mean position error, or
  its RMSE with ``ate="rmse"``);
- other reports: the KITTI devkit's RTE/RRE (the mean) and evo's ATE (the RMSE; ``ate="mean"``
  is refused: those reports hold no mean ATE).
Reports of both kinds in one table are refused: their numbers are not comparable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ProfileError, ZjhvoError
from ..text import escape, markdown_cell
from .metrics import finite_mean
from .summary import number
from .tables import TableReport, _count, _Layout, _typed, tex

ATE_DEFINITIONS = ("mean", "rmse")


@dataclass(frozen=True, slots=True)
class Variant:
    """One row of a method's block: its mark, its label (Markdown, LaTeX) and where its figure is
    in a report (``default`` reports; ``bevodom2`` reports, per ATE definition)."""

    name: str
    markdown: str
    latex: str
    default_key: str
    bevodom2_key: str
    is_ate: bool = False
    scaled: bool = False  # ATE** and ATE†: left out for a method with metric scale


VARIANTS = (
    Variant("rte", "RTE* (%)", r"RTE$^{*}$ (\%)", "rte_pct", "rte"),
    Variant("rre", "RRE* (°/100 m)", r"RRE$^{*}$ ($^\circ$/100 m)", "rre_deg_per_100m", "rre"),
    Variant("ate", "ATE* (m)", r"ATE$^{*}$ (m)", "ate_se3_m", "ate_se3", True),
    Variant(
        "ate_scaled",
        "ATE** (m)",
        r"ATE$^{**}$ (m)",
        "ate_scaled_se3_m",
        "ate_scaled_se3",
        True,
        True,
    ),
    Variant("ate_sim3", "ATE† (m)", r"ATE$^{\dagger}$ (m)", "ate_sim3_m", "ate_sim3", True, True),
)


def _key(v: Variant, definitions: str, ate: str) -> str:
    """The key of ``v``'s figure in a sequence (``SequenceFigures.more``)."""
    if definitions == "default":
        return v.default_key
    suffix = "_rmse" if v.is_ate and ate == "rmse" else ""
    return f"bevodom2.{v.bevodom2_key}{suffix}"


class _PaperLayout:
    """Rows, columns, Average sets, marks and notes of the paper's layout (plain text names:
    each format escapes them)."""

    def __init__(
        self,
        rows: Sequence[tuple[str, TableReport]],
        ate: str | None,
        metric_scale: Sequence[str],
        digits: int,
    ) -> None:
        base = _Layout(rows)  # the sequences in order, the digests and options checked
        self.rows, self.seqs, self.digits = rows, base.seqs, digits
        kinds = {rep.sequences[s].has_bevodom2 for _, rep in rows for s in rep.sequences} or {False}
        if len(kinds) > 1:
            raise ZjhvoError(
                "some reports hold BEV-ODOM2's figures (eval --metrics bevodom2) and some do "
                "not: their RTE, RRE and ATE follow other definitions",
                hint="evaluate every method with the same --metrics",
            )
        self.definitions = "bevodom2" if kinds == {True} else "default"
        if ate is None:
            ate = "mean" if self.definitions == "bevodom2" else "rmse"
        if ate not in ATE_DEFINITIONS:
            raise ProfileError(f"ATE definition {ate!r} is unknown", hint="use mean or rmse")
        if ate == "mean" and self.definitions == "default":
            raise ZjhvoError(
                "--ate mean needs reports with the mean ATE: these reports hold ATE as the RMSE",
                hint="evaluate with zjhvo eval ... --metrics bevodom2 (the released code's "
                "mean ATE), or tabulate with --ate rmse",
            )
        self.ate = ate
        names = [m for m, _ in rows]
        unknown = sorted(set(metric_scale) - set(names))
        if unknown:
            raise ProfileError(
                f"--metric-scale names no row: {unknown}", hint=f"the rows are {names}"
            )
        self.metric_scale = set(metric_scale)
        self.variants = [v for v in VARIANTS if self._held(v)]
        self.common = {v.name: self._common(v) for v in self.variants}

    # -------------------------------------------------------------- figures
    def figure(self, rep: TableReport, method: str, s: str, v: Variant) -> float | None:
        """The figure of ``v`` for ``s`` (``None``: none)."""
        m = rep.sequences.get(s)
        if m is None or (v.scaled and method in self.metric_scale):
            return None
        return m.more.get(_key(v, self.definitions, self.ate))

    def _held(self, v: Variant) -> bool:
        return any(
            self.figure(rep, method, s, v) is not None
            for method, rep in self.rows
            for s in rep.sequences
        )

    def _ranked(self, v: Variant) -> list[tuple[str, TableReport]]:
        """The methods that have ``v`` at all."""
        return [(m, rep) for m, rep in self.rows if not (v.scaled and m in self.metric_scale)]

    def _common(self, v: Variant) -> list[str]:
        """The sequences of ``v``'s Average: every method with ``v`` has them, passed, with a
        figure."""
        having = self._ranked(v)
        return [
            s
            for s in self.seqs
            if having
            and all(
                s in rep.sequences and s not in rep.failed and self.figure(rep, m, s, v) is not None
                for m, rep in having
            )
        ]

    def cells(self, method: str, rep: TableReport, v: Variant) -> list[float | None]:
        """The figures of a row: per sequence, then the Average (``None``: ``-``)."""
        out = [self.figure(rep, method, s, v) for s in self.seqs]
        if v.scaled and method in self.metric_scale:
            return [*out, None]
        common = self.common[v.name]
        avg = finite_mean([self.figure(rep, method, s, v) for s in common]) if common else None
        return [*out, avg if avg is not None and math.isfinite(avg) else None]

    def marks(self, v: Variant) -> dict[tuple[str, int], str]:
        """``(method, column) -> "best" | "second"``: per column, the lowest figure as shown,
        and the next lowest when three or more figures are ranked (failed ones are not)."""
        out: dict[tuple[str, int], str] = {}
        table = {m: self.cells(m, rep, v) for m, rep in self.rows}
        failed = {m: rep.failed for m, rep in self.rows}
        for col in range(len(self.seqs) + 1):
            shown: dict[str, float] = {}
            for m, vals in table.items():
                x = vals[col]
                if x is None or (col < len(self.seqs) and self.seqs[col] in failed[m]):
                    continue
                shown[m] = float(number(x, self.digits))
            if len(shown) < 2:
                continue
            levels = sorted(set(shown.values()))
            for m, x in shown.items():
                if x == levels[0]:
                    out[(m, col)] = "best"
                elif len(shown) >= 3 and len(levels) > 1 and x == levels[1]:
                    out[(m, col)] = "second"
        return out

    # -------------------------------------------------------------- words
    def caption(self) -> str:
        labels = ", ".join(v.markdown for v in self.variants)
        ate = "mean" if self.ate == "mean" else "root mean square (RMSE)"
        full = [v for v in self.variants if self.common[v.name] == self.seqs]
        if len(full) == len(self.variants) and self.seqs:
            avg = f"the Average is over {_count(self.seqs)}"
        else:
            parts = []
            for v in self.variants:
                c = self.common[v.name]
                parts.append(f"{v.markdown}: {', '.join(c) if c else 'none'}")
            avg = "the Average is over the sequences every method has, per figure (" + (
                "; ".join(parts) + ")"
            )
        return f"{labels} per sequence; ATE as the {ate} of the position errors; {avg}."

    def footnotes(self) -> list[str]:
        if self.definitions == "bevodom2":
            rte = (
                "* RTE and RRE: the mean over the segments (BEV-ODOM2's released "
                "evaluate_trajectory, on relative poses chained from the identity; the paper's "
                "text says RMSE); ATE*: after one SE(3) Umeyama alignment"
            )
        else:
            rte = (
                "* RTE and RRE: the KITTI devkit's mean over the segments; ATE*: after one "
                "SE(3) Umeyama alignment (evo)"
            )
        ate = (
            "ATE: the mean position error (as the released code; the paper's text says RMSE)"
            if self.ate == "mean"
            else "ATE: the RMSE of the position errors (the paper's text; the released code "
            "takes the mean)"
        )
        out = [rte, ate]
        names = {v.name for v in self.variants}
        if "ate_scaled" in names:
            out.append(
                "** ATE with the prediction scaled so its path over the first 10 m of ground "
                "truth matches, then SE(3)"
            )
        if "ate_sim3" in names:
            out.append("† ATE after one Sim(3) Umeyama alignment")
        if self.metric_scale:
            out.append(
                f"{', '.join(sorted(self.metric_scale))}: metric scale, no ATE** or ATE† (-)"
            )
        out.append(
            "bold: the best of a column, underlined: the second (lower is better; ranked as "
            "shown, with three or more figures); -: no figure"
        )
        if any(rep.failed & rep.sequences.keys() for _, rep in self.rows):
            out.append(
                "‡: the prediction covers too little of the sequence (not ranked, not in the "
                "Average)"
            )
        return out


def _cell(x: float | None, mark: str | None, failed: bool, digits: int, fmt: str) -> str:
    text = number(x, digits)
    if text == "-":
        return text
    if fmt == "latex":
        if mark == "best":
            text = f"\\textbf{{{text}}}"
        elif mark == "second":
            text = f"\\underline{{{text}}}"
        return text + ("$^{\\ddagger}$" if failed else "")
    if mark == "best":
        text = f"**{text}**"
    elif mark == "second":
        text = f"<u>{text}</u>"
    return text + ("‡" if failed else "")


def paper_layout_table(
    rows: Sequence[tuple[str, TableReport | Mapping[str, Any]]],
    fmt: str = "markdown",
    digits: int = 2,
    ate: str | None = None,
    metric_scale: Sequence[str] = (),
) -> str:
    """The paper's layout of ``rows`` (``(method, report)``) in ``fmt`` (``markdown`` or
    ``latex``); ``ate``: ``mean`` or ``rmse`` (default: the reports' own, ``mean`` for
    ``--metrics bevodom2`` reports, else ``rmse``); ``metric_scale``: methods without ATE**
    and ATE† rows' figures."""
    if fmt not in ("markdown", "latex"):
        raise ProfileError(f"table format {fmt!r} is unknown", hint="use markdown or latex")
    if not rows:
        raise ProfileError("no reports to tabulate", hint="give at least one eval report")
    typed = _typed(rows)
    lay = _PaperLayout(typed, ate, metric_scale, digits)
    if not lay.variants:
        raise ZjhvoError(
            "the reports hold no figure to tabulate", hint="give reports that zjhvo eval wrote"
        )
    marks = {v.name: lay.marks(v) for v in lay.variants}
    ncol = len(lay.seqs) + 1

    def body(method: str, rep: TableReport, v: Variant) -> list[str]:
        vals = lay.cells(method, rep, v)
        return [
            _cell(
                vals[c],
                marks[v.name].get((method, c)),
                c < len(lay.seqs) and lay.seqs[c] in rep.failed,
                digits,
                fmt,
            )
            for c in range(ncol)
        ]

    if fmt == "markdown":
        lines = [
            "| Method | Metric | "
            + " | ".join(markdown_cell(s) for s in lay.seqs)
            + " | Average |",
            "|---|---|" + "---:|" * ncol,
        ]
        for method, rep in typed:
            for k, v in enumerate(lay.variants):
                name = markdown_cell(method) if k == 0 else ""
                lines.append(
                    f"| {name} | {_md(v.markdown)} | " + " | ".join(body(method, rep, v)) + " |"
                )
        lines += ["", f"Table: {_md(escape(lay.caption()))}", ""]
        lines += [f"- {_md(escape(n))}" for n in lay.footnotes()]
        return "\n".join(lines) + "\n"
    caption = _tex_marks(lay.caption())
    lines = [
        "\\begin{table}[t]",
        "\\centering",
        f"\\caption{{{caption}}}",
        f"\\begin{{tabular}}{{ll|{'c' * len(lay.seqs)}|c}}",
        "\\hline",
        "Method & Metric & " + " & ".join(tex(s) for s in lay.seqs) + " & Average \\\\",
        "\\hline",
    ]
    for method, rep in typed:
        for k, v in enumerate(lay.variants):
            name = tex(method) if k == 0 else ""
            lines.append(f"{name} & {v.latex} & " + " & ".join(body(method, rep, v)) + " \\\\")
        lines.append("\\hline")
    lines += ["\\end{tabular}", "", "\\smallskip", "{\\footnotesize"]
    notes = [_tex_note(n) for n in lay.footnotes()]
    lines += [n + ("\\\\" if k < len(notes) - 1 else "") for k, n in enumerate(notes)]
    lines += ["}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def _md(text: str) -> str:
    """``text`` with its asterisks as Markdown text (``RTE\\*``), not emphasis."""
    return text.replace("*", "\\*")


def _tex_marks(text: str) -> str:
    """``text`` made inert (``tex``), then the marks of the figures' names as LaTeX's."""
    out = tex(text)
    for plain, latex in (
        ("ATE**", "ATE$^{**}$"),
        ("ATE†", "ATE$^{\\dagger}$"),
        ("ATE*", "ATE$^{*}$"),
        ("RTE*", "RTE$^{*}$"),
        ("RRE*", "RRE$^{*}$"),
        ("°", "$^\\circ$"),
        ("‡", "$^{\\ddagger}$"),
        ("†", "$^{\\dagger}$"),
    ):
        out = out.replace(plain, latex)
    return out


def _tex_note(note: str) -> str:
    """A footnote in LaTeX: its leading mark as math, the rest as text."""
    for mark, t in (("** ", "$^{**}$ "), ("* ", "$^{*}$ ")):
        if note.startswith(mark):
            return t + _tex_marks(note[len(mark) :])
    return _tex_marks(note)
