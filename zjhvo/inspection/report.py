"""The text report (``rosbag info`` style) and the proposed profile written as YAML."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..text import escape
from .model import Inspection, iso_utc

MAX_LINE = 4000  # characters of one report line; two cut names and a sample fit


def format_text(insp: Inspection) -> str:
    """A human-readable report, ``rosbag info`` style, ending with the proposed profile."""
    import yaml

    lines = [
        f"path:      {insp.path}",
        f"kind:      {insp.kind}",
        f"size:      {_mb(insp.size_bytes)}",
    ]
    if insp.span_ns:
        a, b = insp.span_ns
        lines.append(f"duration:  {(b - a) / 1e9:.3f} s")
        lines.append(f"start:     {_when(a)}")
        lines.append(f"end:       {_when(b)}")
    n_msgs = insp.messages
    files = bool(insp.topics) and all(t.definition == "file" for t in insp.topics)
    what = "images" if files else "messages"
    known = sum(t.count or 0 for t in insp.topics)
    total = str(n_msgs) if n_msgs is not None else f">= {known} (some topics are not counted)"
    k = len(insp.topics)
    unit = ("folder" if files else "topic") + "s" * (k != 1)
    lines.append(f"{what + ':':<10} {total}  ({k} {unit})")
    lines.append("topics:")
    w = max((len(t.topic) for t in insp.topics), default=5)
    tw = max((len(t.msgtype) for t in insp.topics), default=4)
    for t in insp.topics:
        approx = " " if t.range_exact else "~"
        rate = f"{approx}{t.rate_hz:6.2f} Hz" if t.rate_hz else " " * 10
        count = "?" if t.count is None else str(t.count)
        lines.append(
            f"  {t.topic:<{w}}  {t.msgtype:<{tw}}  {count:>7} msgs  {rate}  def: {t.definition:<9}"
            f"  {_sample_text(t.sample)}".rstrip()
        )
    if insp.tf_static:
        lines.append("tf_static: " + ", ".join(f"{a} -> {b}" for a, b in insp.tf_static))
    if insp.tf_dynamic:
        lines.append("tf:        " + ", ".join(f"{a} -> {b}" for a, b in insp.tf_dynamic))
    if insp.candidates:
        lines.append("localisation candidates (best first):")
        for c in insp.candidates:
            lines.append(f"  {c['topic']}  {c['type']}  ({c['how']})")
    for n in insp.notes:
        lines.append(f"note: {n}")
    lines.append("proposed profile:")
    text = yaml.safe_dump(insp.profile_dict(), sort_keys=False)
    lines += ["  " + ln for ln in text.splitlines()]
    # names and samples come from the recording (frame ids, topics, tf names): escaped, so no
    # newline or terminal escape in them reaches the terminal, and megabyte names are cut (the
    # topic table's lines, of names cut at the source, stay whole)
    return "\n".join(escape(ln, max_chars=MAX_LINE) for ln in lines)


def _sample_text(s: dict[str, Any]) -> str:
    if not s:
        return ""
    if "error" in s:
        return f"[undecodable: {s['error']}]"
    if s.get("kind") == "image":
        size = f"{s.get('width', '?')}x{s.get('height', '?')}"
        return f"[image {size} {s.get('encoding', s.get('codec', ''))}]"
    if s.get("kind") == "camera_info":
        return f"[camera {s['width']}x{s['height']} frame {s['frame_id']}]"
    if s.get("kind") in ("pose", "pose-like"):
        return "[pose: " + ", ".join(f"{k}={v}" for k, v in s["pose_fields"].items()) + "]"
    return ""


def _when(t_ns: int) -> str:
    """``2023-11-14T22:13:20.000000000Z  (1700000000.000000000)``, as ``mcap info`` shows a
    stamp; a relative stamp (before 2000, e.g. KITTI's times.txt) as seconds."""
    sec, ns = divmod(int(t_ns), 10**9)
    date = iso_utc(t_ns)
    if date is None:
        return f"{sec}.{ns:09d} s (relative stamps, not a date)"
    return f"{date}  ({sec}.{ns:09d})"


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def write_profile(insp: Inspection, path: str | Path) -> Path:
    """Write the proposed profile as YAML (atomically), with a header saying where it came from."""
    import yaml

    from ..layout import atomic_write_text

    p = Path(path)
    # comment lines: a newline in the recording's path or a note would start YAML of its own
    head = f"# proposed by zjhvo inspect from {escape(insp.path, max_chars=MAX_LINE)}\n"
    head += "".join(f"# note: {escape(n, max_chars=MAX_LINE)}\n" for n in insp.notes)
    atomic_write_text(p, head + yaml.safe_dump(insp.profile_dict(), sort_keys=False), mkdir=True)
    return p
