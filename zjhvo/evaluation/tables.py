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

A report is read through ``TableReport`` (``read_report`` for a file): each value a table reads
of the type ``zjhvo eval`` writes, or an error naming the file and the key. Names come from
files (a ground truth's file name, a report's keys): in Markdown they are escaped
(``zjhvo.text``), in LaTeX every special character is text (``tex``), so no control character
and no LaTeX command reaches the table from a report.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from types import MappingProxyType
from typing import Any

from ..errors import ProfileError, ZjhvoError
from ..text import escape, markdown_cell
from .bevodom2 import FIGURE_KEYS
from .metrics import finite_mean
from .options import ALIGN_LABELS
from .summary import number, plural

METRICS = (
    ("rte_pct", "RTE (%)", r"$t_{rel}$ (\%)"),
    ("rre_deg_per_100m", "RRE (°/100 m)", r"$r_{rel}$ ($^\circ$/100m)"),
    ("ate_m", "ATE (m)", "ATE (m)"),
)
FORMATS = ("markdown", "latex")

#: LaTeX's special characters as text (``<``, ``>`` and ``|`` too: OT1 fonts set other glyphs)
_TEX = str.maketrans(
    {
        "\\": r"\textbackslash{}",
        "{": r"\{",
        "}": r"\}",
        "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}",
        "#": r"\#",
        "$": r"\$",
        "%": r"\%",
        "&": r"\&",
        "_": r"\_",
        "<": r"\textless{}",
        ">": r"\textgreater{}",
        "|": r"\textbar{}",
    }
)


def tex(text: str) -> str:
    """``text`` (a name from a file, a caption) as inert LaTeX text: control characters escaped
    (``zjhvo.text.escape``: a newline is ``\\n``, never a new line), then every special
    character written as text (``\\input{x}`` becomes ``\\textbackslash{}input\\{x\\}``,
    ``^^5c`` is no character code): no command, group, math or comment comes from ``text``."""
    return escape(text).translate(_TEX)


def _count(seqs: list[str]) -> str:
    return "the 1 sequence" if len(seqs) == 1 else f"the {len(seqs)} sequences"


#: options a table's rows must share to be comparable (eval report ``options``)
SHARED_OPTIONS = (
    "lengths_m",
    "step",
    "kitti_arithmetic",
    "score_frame",
    "align",
    "scale_first_m",
    "bevodom2_arithmetic",
    "scale_first_ate_m",
)
_REPORT_HINT = "give a report that zjhvo eval wrote (zjhvo eval GT PRED -o report.json)"
#: the largest report file read (bytes): eval writes about 2.5 kB a sequence, so this holds
#: thousands; a 16 MiB document of the smallest JSON values parses in about 430 MiB
MAX_REPORT_BYTES = 16 << 20
#: the most sequences (columns) one table takes, over all its reports: at the limit, one report
#: in Markdown takes about 6 s and 280 MiB, two in LaTeX about 19 s and 380 MiB (2 busy cores)
MAX_TABLE_SEQUENCES = 150_000


# ------------------------------------------------------------------------ the typed report
@dataclass(frozen=True, slots=True)
class SequenceFigures:
    """What a table reads of one sequence of an eval report (``sequences[NAME]``): the three
    figures (``None``: none, JSON null), the ground truth's digest, and how the prediction was
    paired and placed (for the notes below the table)."""

    name: str
    rte_pct: float | None
    rre_deg_per_100m: float | None
    ate_m: float | None  # the report's ``ate_m`` (``ate_se3_m`` in a report written before it)
    gt_sha256: str | None = None
    status: str | None = None
    coverage: float | None = None  # 0..1
    stride: float = 1.0
    frame: str = "?"
    mapped_by: str | None = None
    paired_by: str = "?"
    segments: int | None = None
    scored_in: str | None = None
    #: the figures the paper's layout reads (``paper_layout.VARIANTS``): ``rte_pct``,
    #: ``rre_deg_per_100m``, ``ate_se3_m``, ``ate_sim3_m``, ``ate_scaled_se3_m`` and, of a
    #: ``--metrics bevodom2`` report, ``bevodom2.KEY`` (``None``: no figure, or not in the report)
    more: Mapping[str, float | None] = field(default_factory=lambda: MappingProxyType({}))
    has_bevodom2: bool = False

    @property
    def figures(self) -> tuple[float | None, float | None, float | None]:
        """The figures of ``METRICS``, in its order."""
        return (self.rte_pct, self.rre_deg_per_100m, self.ate_m)


@dataclass(frozen=True, slots=True)
class TableReport:
    """An eval report as a table reads it (``read_report``, or ``from_dict`` on the dict
    ``evaluate`` returns): its sequences in order, those that failed, and the options rows must
    share (``SHARED_OPTIONS`` present in it; ``lengths_m`` as floats)."""

    sequences: Mapping[str, SequenceFigures]
    failed: frozenset[str]  # the report's ``failed``, and the sequences of status ``failed``
    options: Mapping[str, Any]
    align: str

    @classmethod
    def from_dict(
        cls, doc: object, path: str | Path | None = None, where: str | None = None
    ) -> TableReport:
        """The report ``doc`` (parsed JSON), each value of the type ``zjhvo eval`` writes: a
        ``ZjhvoError`` naming ``path`` (or ``where``) and the key otherwise."""
        return _Reader(path, where).report(doc)


def _shown(value: object) -> str:
    """``repr(value)`` for a message, bounded before it is made (a value read from a report can
    be a list of millions) and escaped."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring = r.maxother = 60
    r.maxlist = r.maxdict = 4
    return escape(r.repr(value), max_chars=80)


class _Reader:
    """Reads a report's values, each of its type, failing with the key it is under. A key is
    ``options.align``, or within a sequence (``seq``) ``sequences['09'].placement.frame``; it
    is written out only for a message."""

    def __init__(self, path: str | Path | None, where: str | None) -> None:
        self.path, self.where = path, where

    def error(self, problem: str) -> ZjhvoError:
        return ZjhvoError(problem, path=self.path, where=self.where, hint=_REPORT_HINT)

    def fail(self, key: str, seq: str | None, value: object, expected: str) -> ZjhvoError:
        name = key if seq is None else f"sequences[{_shown(seq)}]" + (f".{key}" if key else "")
        return self.error(f"{name} is {_shown(value)}, not {expected}")

    def obj(self, doc: Mapping[str, Any], key: str, seq: str | None = None) -> Mapping[str, Any]:
        v = doc.get(key.rpartition(".")[2], {})
        if not isinstance(v, dict):
            raise self.fail(key, seq, v, "an object")
        return v

    def number(
        self, doc: Mapping[str, Any], key: str, seq: str | None = None, required: bool = False
    ) -> float | None:
        """A number or JSON null (``None``; NaN, as ``evaluate``'s dict may hold it, too)."""
        k = key.rpartition(".")[2]
        if k not in doc:
            if required:
                name = key if seq is None else f"sequences[{_shown(seq)}].{key}"
                raise self.error(f"{name} is missing")
            return None
        v = doc[k]
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, Real):
            raise self.fail(key, seq, v, "a number or null")
        f = float(v)
        return f if math.isfinite(f) else None

    def text(self, doc: Mapping[str, Any], key: str, seq: str | None = None) -> str | None:
        v = doc.get(key.rpartition(".")[2])
        if v is not None and not isinstance(v, str):
            raise self.fail(key, seq, v, "a string or null")
        return v

    def report(self, doc: object) -> TableReport:
        if not isinstance(doc, dict):
            raise self.error("is not a zjhvo eval report (not a JSON object)")
        if "sequences" not in doc or "mean" not in doc:
            raise ZjhvoError(
                "not a zjhvo eval report (no 'sequences' and 'mean')",
                path=self.path,
                where=self.where,
                hint="write one with zjhvo eval ... -o report.json",
            )
        seqs = self.obj(doc, "sequences")
        if len(seqs) > MAX_TABLE_SEQUENCES:
            raise ZjhvoError(
                f"holds {len(seqs)} sequences, more than the {MAX_TABLE_SEQUENCES} a table takes",
                path=self.path,
                where=self.where,
                hint="tabulate a report of fewer sequences",
            )
        self.obj(doc, "mean")
        failed = self.obj(doc, "failed")
        options = self.options(self.obj(doc, "options"))
        out = {name: self.sequence(name, m) for name, m in seqs.items()}
        return TableReport(
            MappingProxyType(out),
            frozenset(failed) | {s for s, m in out.items() if m.status == "failed"},
            MappingProxyType(options),
            options.get("align") or "se3",
        )

    def options(self, o: Mapping[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k in ("kitti_arithmetic", "score_frame", "align", "bevodom2_arithmetic"):
            if k in o:
                out[k] = self.text(o, f"options.{k}")
        for k in ("step", "scale_first_m", "scale_first_ate_m"):
            if k in o:
                out[k] = self.number(o, f"options.{k}")
        if "lengths_m" in o:
            v = o["lengths_m"]
            if not isinstance(v, list) or any(
                isinstance(x, bool) or not isinstance(x, Real) for x in v
            ):
                raise self.fail("options.lengths_m", None, v, "a list of numbers")
            out["lengths_m"] = [float(x) for x in v]
        return out

    def sequence(self, name: str, m: object) -> SequenceFigures:
        if not isinstance(m, dict):
            raise self.fail("", name, m, "an object")
        ate = "ate_m" if "ate_m" in m or "ate_se3_m" not in m else "ate_se3_m"
        placement = self.obj(m, "placement", name)
        pairing = self.obj(m, "pairing", name)
        rte = self.number(m, "rte_pct", name, required=True)
        rre = self.number(m, "rre_deg_per_100m", name, required=True)
        more: dict[str, float | None] = {"rte_pct": rte, "rre_deg_per_100m": rre}
        for k in ("ate_se3_m", "ate_sim3_m", "ate_scaled_se3_m"):
            more[k] = self.number(m, k, name)
        b = m.get("bevodom2")
        if b is not None:
            b = self.obj(m, "bevodom2", name)
            for k in FIGURE_KEYS:
                more[f"bevodom2.{k}"] = self.number(b, f"bevodom2.{k}", name, required=True)
        segments = m.get("segments")
        if segments is not None and (
            isinstance(segments, bool)
            or not isinstance(segments, Real)
            or not float(segments).is_integer()
        ):
            raise self.fail("segments", name, segments, "a whole number or null")
        return SequenceFigures(
            name=name,
            rte_pct=rte,
            rre_deg_per_100m=rre,
            ate_m=self.number(m, ate, name, required=True),
            gt_sha256=self.text(m, "gt_sha256", name),
            status=self.text(m, "status", name),
            coverage=self.number(m, "coverage", name),
            stride=self.number(m, "stride", name) or 1.0,
            frame=self.text(placement, "placement.frame", name)
            or self.text(m, "frame", name)
            or "?",
            mapped_by=self.text(placement, "placement.mapped_by", name),
            paired_by=self.text(pairing, "pairing.by", name) or "?",
            segments=None if segments is None else int(float(segments)),
            scored_in=self.text(m, "scored_in", name),
            more=MappingProxyType(more),
            has_bevodom2=b is not None,
        )


def _typed(
    rows: Sequence[tuple[str, TableReport | Mapping[str, Any]]],
) -> list[tuple[str, TableReport]]:
    return [
        (
            method,
            rep
            if isinstance(rep, TableReport)
            else TableReport.from_dict(rep, where=f"report of {method!r}"),
        )
        for method, rep in rows
    ]


class _Layout:
    """The columns, the sequences of the Average, and what the caption and notes say (plain
    text, names as they are: each format escapes them). Linear in the sequences: a report of
    150,000 sequences tabulates in seconds."""

    def __init__(self, rows: Sequence[tuple[str, TableReport]]) -> None:
        self.rows = rows
        seqs: dict[str, None] = {}  # in order of first appearance
        digests: dict[str, tuple[str, str]] = {}
        for method, rep in rows:
            for s, m in rep.sequences.items():
                seqs.setdefault(s)
                if len(seqs) > MAX_TABLE_SEQUENCES:
                    raise ZjhvoError(
                        f"the reports hold more than {MAX_TABLE_SEQUENCES} sequences together, "
                        "more than a table takes",
                        hint="tabulate fewer reports, or reports of fewer sequences",
                    )
                d = m.gt_sha256
                if d:
                    seen = digests.setdefault(s, (d, method))
                    if seen[0] != d:
                        raise ZjhvoError(
                            f"sequence {s!r} of {method!r} was evaluated against another ground "
                            f"truth than in {seen[1]!r} (sha256 {d[:12]} vs {seen[0][:12]})",
                            hint="evaluate every method against the same ground truth",
                        )
        self.seqs = list(seqs)
        self._check_options()
        self.align = rows[0][1].align
        present = [
            s
            for s in self.seqs
            if all(s in rep.sequences and s not in rep.failed for _, rep in rows)
        ]
        # one set for every Average column: the sequences with all three figures in every row
        self.no_figure = [
            s
            for s in present
            if not all(_finite(v) for _, rep in rows for v in rep.sequences[s].figures)
        ]
        lacking = set(self.no_figure)
        self.common = [s for s in present if s not in lacking]

    def _check_options(self) -> None:
        first_method, first = self.rows[0][0], self.rows[0][1].options
        for method, rep in self.rows[1:]:
            o = rep.options
            differ = [k for k in SHARED_OPTIONS if k in o and k in first and o[k] != first[k]]
            if differ:
                what = ", ".join(f"{k} {first[k]!r} vs {o[k]!r}" for k in differ)
                raise ZjhvoError(
                    f"{first_method!r} and {method!r} were scored differently ({what}): their "
                    "figures are not comparable",
                    hint="evaluate every method with the same --preset, --score-frame, --align, "
                    "--kitti-arithmetic, --bevodom2-arithmetic and --scale-first-m",
                )

    def cells(self, rep: TableReport, digits: int, dagger: str) -> list[str]:
        out: list[str] = []
        none = ("-",) * len(METRICS)
        for s in self.seqs:
            m = rep.sequences.get(s)
            if m is None:
                out += none
                continue
            shown = [number(v, digits) for v in m.figures]
            if s in rep.failed:
                shown = [v + dagger if v != "-" else v for v in shown]
            out += shown
        for k in range(len(METRICS)):
            figures = [rep.sequences[s].figures[k] for s in self.common]
            out.append(number(finite_mean(figures), digits))
        return out

    def caption(self) -> str:
        aligned = (
            f"{ALIGN_LABELS[self.align]}-aligned" if self.align in ALIGN_LABELS else "unaligned"
        )
        what = f"RTE (%), RRE (deg/100 m) and ATE (m, {aligned})"
        if not self.common:
            avg = (
                "no sequence has passed with all three figures in every row, so there is no Average"
            )
        elif len(self.common) == len(self.seqs):
            avg = f"Average over {_count(self.common)} ({', '.join(self.common)})"
        else:
            common = set(self.common)
            missing = [s for s in self.seqs if s not in common]
            avg = (
                f"Average over {_count(self.common)} every method has with all three figures "
                f"({', '.join(self.common)}; not {', '.join(missing)})"
            )
        return f"{what} per sequence; {avg}."

    def notes(self) -> list[str]:
        out = []
        for method, rep in self.rows:
            parts = []
            for s, m in rep.sequences.items():
                cov = m.coverage
                by = m.paired_by
                parts.append(
                    f"{s}: coverage {'-' if cov is None else f'{100 * cov:.1f} %'}"
                    + (f" at stride {m.stride:g}" if m.stride > 1.001 else "")
                    + f", {m.frame} frame"
                    + (f" (via {m.mapped_by})" if m.mapped_by not in (None, "none") else "")
                    + f", paired by {'stamp' if by == 'stamps' else by}, "
                    + (plural(m.segments) if m.segments is not None else "segments not given")
                    + (" (failed)" if s in rep.failed else "")
                )
            scored = {m.scored_in for m in rep.sequences.values()} - {None}
            out.append(
                f"{method}: "
                + "; ".join(parts)
                + (f"; scored in {', '.join(sorted(s for s in scored if s))}" if scored else "")
            )
        if len(self.rows) > 1:
            for s in self.seqs:
                strides = {
                    method: rep.sequences[s].stride
                    for method, rep in self.rows
                    if s in rep.sequences
                }
                if len({round(v, 1) for v in strides.values()}) > 1:
                    each = ", ".join(f"{k} {v:g}" for k, v in strides.items())
                    out.append(
                        f"{s}: the rows rest on different frames (stride {each}): their RTE and "
                        "RRE come from different segments"
                    )
        for s in self.no_figure:
            out.append(f"{s}: not in the Average: a row lacks a figure (no RTE/RRE segment?)")
        if any(rep.failed & rep.sequences.keys() for _, rep in self.rows):
            out.append(
                "dagger: the prediction covers too little of the sequence (not in the Average)"
            )
        return out


def _finite(v: float | None) -> bool:
    return v is not None and math.isfinite(v)


LAYOUTS = ("wide", "paper")


def paper_table(
    rows: Sequence[tuple[str, TableReport | Mapping[str, Any]]],
    fmt: str = "markdown",
    digits: int = 2,
    layout: str = "wide",
    ate: str | None = None,
    metric_scale: Sequence[str] = (),
) -> str:
    """One table: ``rows`` are ``(method, report)`` (a report as ``read_report`` reads it, or
    the dict ``evaluate`` returns); ``fmt`` is ``markdown`` or ``latex``. Names (the methods',
    the sequences') are written as text: escaped (``zjhvo.text``), in LaTeX with every special
    character as text (``tex``). ``layout``: ``wide`` (one row per method, see the module
    text) or ``paper`` (a block of rows per method, ``paper_layout``; ``ate`` and
    ``metric_scale`` are its options)."""
    if layout not in LAYOUTS:
        raise ProfileError(f"table layout {layout!r} is unknown", hint=f"use one of {LAYOUTS}")
    if layout == "paper":
        from .paper_layout import paper_layout_table

        return paper_layout_table(rows, fmt, digits, ate, metric_scale)
    if ate is not None or metric_scale:
        raise ProfileError(
            "ate and metric_scale are options of the paper layout", hint="pass layout='paper'"
        )
    if fmt not in FORMATS:
        raise ProfileError(f"table format {fmt!r} is unknown", hint=f"use one of {FORMATS}")
    if not rows:
        raise ProfileError("no reports to tabulate", hint="give at least one eval report")
    typed = _typed(rows)
    lay = _Layout(typed)
    cols = [*lay.seqs, "Average"]
    if fmt == "markdown":
        head = "| method | " + " | ".join(
            f"{markdown_cell(c)} {lab}" for c in cols for _, lab, _ in METRICS
        )
        lines = [head + " |", "|---|" + "---:|" * (len(cols) * len(METRICS))]
        lines += [
            f"| {markdown_cell(name)} | " + " | ".join(lay.cells(rep, digits, "†")) + " |"
            for name, rep in typed
        ]
        lines += ["", f"*{escape(lay.caption())}*", ""]
        lines += [f"- {escape(n)}" for n in lay.notes()]
        return "\n".join(lines) + "\n"
    spec = "l" + "|ccc" * len(cols)
    groups = " & ".join(f"\\multicolumn{{3}}{{c}}{{{tex(c)}}}" for c in cols)
    subs = " & ".join(label for _ in cols for _, _, label in METRICS)
    caption = tex(lay.caption()).replace("(deg", "($^\\circ$")
    lines = [
        "\\begin{table}[t]",
        "\\centering",
        f"\\begin{{tabular}}{{{spec}}}",
        "\\hline",
        f"Method & {groups} \\\\",
        f" & {subs} \\\\",
        "\\hline",
        *(
            f"{tex(name)} & " + " & ".join(lay.cells(rep, digits, "$^\\dagger$")) + " \\\\"
            for name, rep in typed
        ),
        "\\hline",
        "\\end{tabular}",
        f"\\caption{{{caption}}}",
        "\\end{table}",
        *(f"% {tex(n)}" for n in lay.notes()),
    ]
    return "\n".join(lines) + "\n"


def write_paper_table(
    rows: Sequence[tuple[str, TableReport | Mapping[str, Any]]],
    path: str | Path,
    layout: str = "wide",
    ate: str | None = None,
    metric_scale: Sequence[str] = (),
) -> Path:
    """``paper_table`` written atomically to ``path``: LaTeX for ``.tex``, else Markdown."""
    from ..layout import atomic_write_text, ensure_parent

    out = Path(path)
    fmt = "latex" if out.suffix == ".tex" else "markdown"
    text = paper_table(rows, fmt, layout=layout, ate=ate, metric_scale=metric_scale)
    ensure_parent(out)
    atomic_write_text(out, text)
    return out


def read_report(path: str | Path) -> TableReport:
    """An eval report written by ``zjhvo eval -o``, read through ``TableReport``: every value a
    table reads of the type eval writes, or a ``ZjhvoError`` naming the file and the key."""
    from ..inputs import DocumentError, load_json

    p = Path(path)
    if not p.exists():
        raise ZjhvoError(
            "no such report", path=p, hint="write one with zjhvo eval GT PRED -o report.json"
        )
    try:
        doc = load_json(p, MAX_REPORT_BYTES)  # a regular file, bounded, strict JSON
    except OSError as err:
        raise ZjhvoError(f"cannot read the report: {err.strerror or err}", path=p) from err
    except DocumentError as err:
        raise ZjhvoError(f"the report {err}", path=p) from err
    return TableReport.from_dict(doc, path=p)
