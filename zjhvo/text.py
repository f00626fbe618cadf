"""Text from files, made safe to print: the one escape every message, table and report of zjhvo
goes through before it reaches a terminal or a Markdown file.

A name that a file holds (a file name, a link target, ``zjhvo.json``'s writer, a sequence's or
a topic's name, a frame id) can hold any character: ESC[2J clears the screen, OSC 0 ... BEL
sets the window title, a bidi override shows text reordered, a newline forges a line of output,
an undecodable byte (a lone surrogate in Python's ``str``) cannot even be encoded to UTF-8.
``escape`` writes each of these as a backslash escape (``\\x1b``, ``\\n``, ``\\u202e``,
``\\xff`` for an undecodable byte), in the notation of Python's ``repr``; every other character
(accents, CJK, emoji) is kept. The CLI's printer (``zjhvo.cli.app.echo``) escapes all it prints
(keeping the newlines between the lines it writes itself); a message or table cell escapes the
names it holds, newlines and tabs included. JSON output needs none of this: ``json.dumps``
(``ensure_ascii`` on, as zjhvo calls it) writes every such character as ``\\uXXXX``.
"""

from __future__ import annotations

import re

#: besides C0 (U+0000-U+001F: NUL, BEL, TAB, LF, CR, ESC, ...), what is never printed as it
#: is: DEL, C1 (U+0080-U+009F, CSI U+009B and OSC U+009D among them), the Arabic letter mark,
#: the left-to-right and right-to-left marks, the line and paragraph separators, the bidi
#: embeddings and overrides (U+202A-U+202E) and isolates (U+2066-U+2069), and surrogates (a
#: file name's undecodable bytes, or a lone one from JSON's ``\\ud800``)
_OTHER = "\x7f-\x9f\u061c\u200e\u200f\u2028-\u202e\u2066-\u2069\ud800-\udfff"
_CONTROL = re.compile(f"[\x00-\x1f{_OTHER}]")
_CONTROL_BUT_NEWLINE = re.compile(f"[\x00-\x09\x0b-\x1f{_OTHER}]")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
CUT_TO = 200  # characters kept of a text cut at ``max_chars``


def _escaped(m: re.Match[str]) -> str:
    c = m.group()
    if c in _NAMED:
        return _NAMED[c]
    o = ord(c)
    if 0xDC80 <= o <= 0xDCFF:  # an undecodable byte of a file name (os.fsdecode's surrogateescape)
        return f"\\x{o - 0xDC00:02x}"
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}"


def escape(text: object, *, keep_newlines: bool = False, max_chars: int | None = None) -> str:
    """``text`` (a ``str``, ``bytes`` read as UTF-8, or anything ``str()`` makes text of) with
    every control character (C0 and those of ``_OTHER``) written as a backslash escape; ``keep_newlines``:
    ``\\n`` stays (the line breaks of output the program writes itself). ``max_chars``: a text
    longer than this (once escaped) is cut to its first ``CUT_TO`` characters (fewer if
    ``max_chars`` is smaller), followed by its length and the start of its sha256 (names from
    files can be megabytes long). Plain text is returned as it is."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        text = bytes(text).decode("utf-8", "backslashreplace")
    elif not isinstance(text, str):
        text = str(text)
    pattern = _CONTROL_BUT_NEWLINE if keep_newlines else _CONTROL
    if pattern.search(text) is not None:
        text = pattern.sub(_escaped, text)
    if max_chars is not None and len(text) > max_chars:
        import hashlib

        digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:16]
        text = f"{text[: min(CUT_TO, max_chars)]}...[{len(text)} characters, sha256 {digest}]"
    return text


def markdown_cell(text: object) -> str:
    """``text`` as one cell of a Markdown (or aligned text) table: escaped (``escape``), its
    ``|`` written ``\\|`` so it stays one cell."""
    return escape(text).replace("|", "\\|")
