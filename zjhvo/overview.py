"""``zjhvo info``: what a converted root holds."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from . import layout
from .errors import ZjhvoError
from .layout.root import Root
from .layout.tables import count_rows
from .text import markdown_cell


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def codecs(seq: Any) -> dict[str, str]:
    """How each camera's images are stored: ``jpeg (source)``, ``jpeg (encoded by zjhvo, q95)``,
    ``png (encoded by zjhvo)``..."""
    out = {}
    for cam in seq.cameras:
        a = seq.image_attrs(cam)
        codec = str(a.get("codec", "jpeg"))
        if str(a.get("encoded_by", "source")) == "zjhvo":
            q = f", q{int(a['quality'])}" if codec == "jpeg" and "quality" in a else ""
            out[cam] = f"{codec} (encoded by zjhvo{q})"
        else:
            out[cam] = f"{codec} (source)"
    return out


def _pair_count(path: Path) -> int | None:
    """The pairs of a pairs.parquet (from its footer), ``None`` where none are built or the file
    cannot be read (``zjhvo validate`` says why)."""
    if not os.path.lexists(path):
        return None
    try:  # a link or another kind of file is refused unopened, as by every reader of a root
        return count_rows(path)
    except ZjhvoError:  # damaged: info shows what it can, validate reports it
        return None


def _stored_bytes(ds: Root, s: Any) -> int:
    """The bytes of a sequence's files (of its objects, for a root on object storage)."""
    if ds.remote is None:
        return _du(s.dir)
    return sum(m.size for m in ds.remote.storage.listing(f"{s.name}/"))


def info(root: str | Path) -> dict[str, Any]:
    """A summary of every sequence in ``root`` (plain data, for printing or JSON); ``pairs``:
    how many pairs its pairs.parquet holds, ``None`` when none are built."""
    ds = Root(root)
    seqs = []
    for s in ds:
        m = s.info
        seqs.append(
            {
                "name": s.name,
                "source_kind": m.source.get("kind"),
                "frames": m.counts.frames,
                "frames_with_pose": m.counts.frames_with_pose,
                "dropped_frames": sum(m.counts.dropped_frames.values()),
                "duration_s": round(m.time_span.duration_s, 2),
                "path_length_m": round(m.path_length_m, 2),
                "cameras": len(m.cameras),
                "codecs": codecs(s),
                "size_mb": round(_stored_bytes(ds, s) / 1e6, 1),
                "pairs": _pair_count(s.dir / layout.PAIRS),
                "warnings": len(m.warnings),
            }
        )
    return {
        "root": ds.url,
        "schema_version": ds.manifest.schema_version,
        "writer": ds.manifest.writer,
        "sequences": seqs,
    }


def format_table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    """A plain aligned text table (also valid Markdown); each cell escaped (``markdown_cell``:
    no control character, a ``|`` as ``\\|``), as names from files fill them."""
    cells = [[markdown_cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [
        max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(columns)
    ]
    line = lambda xs: "| " + " | ".join(x.ljust(w) for x, w in zip(xs, widths, strict=True)) + " |"  # noqa: E731
    out = [line(columns), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(x) for x in cells]
    return "\n".join(out)
