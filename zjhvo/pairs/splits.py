"""Train/test splits by sequence, from a small YAML file (``splits/paper.yaml`` by default)."""

from __future__ import annotations

import fnmatch
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from ..errors import LayoutError, ProfileError
from ..inputs import read_text
from ..yamlio import safe_load

if TYPE_CHECKING:
    from ..layout.root import Root

SPLITS_DIR = Path(__file__).resolve().parent / "splits"


def load_split(name_or_path: str | Path = "paper") -> dict[str, Any]:
    """A split document: ``{"name", "train": [...], "test": [...], ...}``."""
    p = Path(name_or_path)
    if not p.is_file():
        p = SPLITS_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        raise ProfileError(
            f"no split {str(name_or_path)!r}",
            hint=f"shipped: {sorted(x.stem for x in SPLITS_DIR.glob('*.yaml'))}, or give a YAML path",
        )
    try:
        doc = safe_load(read_text(p)) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ProfileError(f"cannot read the split file: {err}", path=p) from err
    if not isinstance(doc, dict) or not any(k in doc for k in ("train", "test", "val")):
        raise ProfileError("a split file needs 'train' and/or 'test' lists", path=p)
    unknown = set(doc) - {"name", "assumption", "train", "val", "test", "notes"}
    if unknown:
        raise ProfileError(f"unknown keys {sorted(unknown)}", path=p)
    doc["_path"] = str(p)
    return doc


def split_sequences(split: dict[str, Any], available: list[str], which: str) -> list[str]:
    """The available sequence names in part ``which`` of ``split`` (patterns allowed)."""
    if which not in split:
        parts = [k for k in ("train", "val", "test") if k in split]
        where = Path(str(split.get("_path", "")))
        shipped = where.parent == SPLITS_DIR
        raise ProfileError(
            f"split {which!r} is not a part of the {where.stem!r} split file (its parts: "
            f"{', '.join(parts)})",
            path=None if shipped else where,
            hint=f"pass split={parts[0]!r}"
            + (f" or {parts[1]!r}" if len(parts) > 1 else "")
            + f", or split_file=YOUR.yaml with a {which!r} list; shipped split files: "
            f"{sorted(x.stem for x in SPLITS_DIR.glob('*.yaml'))}",
        )
    pats = [str(x) for x in split[which] or []]
    return [n for n in available if any(fnmatch.fnmatchcase(n, p) for p in pats)]


def select_sequences(
    ds: Root,
    split: str | None,
    split_file: str | Path | None,
    sequences: list[str] | tuple[str, ...] | None,
) -> list[str]:
    """The sequences of ``ds`` a dataset reads: ``sequences`` when given (each checked), else
    those of part ``split`` of ``split_file`` (default: the paper's), else all."""
    if sequences or not ds.names:
        return ds.select(sequences)
    if split is None:
        return list(ds.names)
    names = split_sequences(load_split(split_file or "paper"), ds.names, split)
    if not names:
        raise LayoutError(
            f"no sequence of {ds.root} is in split {split!r}",
            path=split_file or "split 'paper'",
            hint=f"sequences here: {ds.names}; pass split=None, sequences=[...] or your own split file",
        )
    return names
