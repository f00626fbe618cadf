"""The machine-readable schema (``schema/``): version checks and checks of written files.

Version history (also in ``schema/versions.json``):

- 1 (2026-12): initial layout.
- 2 (2026-12): ``images.h5`` per camera ``bytes`` + ``offsets`` (read through public HDF5 calls);
  ``sequence.json`` one typed document; ``pairs.parquet`` ``kind`` a dictionary column and the
  derived ``dt_s``/``dist_m``/``yaw_deg`` float32. Migration: ``zjhvo migrate ROOT``.

A reader refuses a dataset whose major version is newer than ``SCHEMA_VERSION``. For an older one
it names the migration when ``MIGRATIONS`` has one (``zjhvo migrate ROOT``), and otherwise says to
re-convert.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from ..errors import LayoutError, SchemaVersionError
from ..resources import data_dir

SCHEMA_VERSION = 2

#: the versions validate and migrate read (the current one and those a migration brings to it)
READABLE = (1, SCHEMA_VERSION)

#: from-version -> what its migration (``zjhvo migrate``, ``zjhvo.migration``) changes
MIGRATIONS: dict[int, str] = {
    1: "images.h5 vlen -> bytes + offsets; pairs.parquet kind as dictionary, derived floats float32",
}

_ARROW_TYPES = {
    "int32": "int32",
    "int64": "int64",
    "float32": "float",
    "float64": "double",
    "bool": "bool",
    "string": "string",
    "dictionary": "dictionary<values=string, indices=int8, ordered=0>",
}


@cache
def load(name: str) -> dict[str, Any]:
    """The schema document ``schema/<name>.json`` (e.g. ``"frames"``)."""
    path = data_dir("schema") / f"{name}.json"
    if not path.is_file():
        raise LayoutError(f"no schema named {name!r}", path=path)
    doc = json.loads(path.read_text())
    if name != "versions" and doc.get("schema_version") != SCHEMA_VERSION:
        raise SchemaVersionError(
            int(doc.get("schema_version") or 0),
            SCHEMA_VERSION,
            path=path,
            problem=f"schema file says version {doc.get('schema_version')}, code is "
            f"{SCHEMA_VERSION}",
            hint="reinstall zjhvo; the package and its schema/ folder disagree",
        )
    return doc


def check_version(found: Any, path: str | Path, root: str | Path | None = None) -> None:
    """Refuse documents of a newer (or unknown) schema version, name the migration for older
    (``zjhvo migrate ROOT``, with ``root`` or else the document's folder's parent)."""
    if not isinstance(found, int):
        raise LayoutError(f"schema_version is {found!r}, expected an integer", path=path)
    if found == SCHEMA_VERSION:
        return
    migrates = found < SCHEMA_VERSION and all(v in MIGRATIONS for v in range(found, SCHEMA_VERSION))
    where = (root if root is not None else _root_of(Path(path))) if migrates else None
    raise SchemaVersionError(found, SCHEMA_VERSION, path=path, migrate_root=where)


def _root_of(path: Path) -> Path:
    """The root a layout file belongs to: its folder for ``zjhvo.json``, else the parent's."""
    return path.parent if path.name == "zjhvo.json" else path.parent.parent


def table_columns(name: str) -> list[dict[str, Any]]:
    return list(load(name)["columns"])


#: column types that version 1 wrote where version 2 writes others (read by validate, migrate)
V1_TYPES = {
    "pairs": {"dt_s": "float64", "dist_m": "float64", "yaw_deg": "float64", "kind": "string"},
}


def check_table(name: str, arrow_schema: Any, version: int = SCHEMA_VERSION) -> list[str]:
    """Findings (empty when fine) comparing a pyarrow schema with ``schema/<name>.json`` (as
    written by schema ``version``)."""
    findings = []
    old = V1_TYPES.get(name, {}) if version == 1 else {}
    present = {f.name: str(f.type) for f in arrow_schema}
    for col in table_columns(name):
        want = _ARROW_TYPES[old.get(col["name"], col["type"])]
        got = present.get(col["name"])
        if got is None:
            if col.get("required", False):
                findings.append(f"missing column {col['name']!r}")
            continue
        # float32 columns may be stored as float64 and vice versa only where the schema says so.
        if got != want and not (want == "string" and got == "large_string"):
            findings.append(f"column {col['name']!r} has type {got}, expected {want}")
    return findings


_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "string": (str,),
    "integer": (int,),
    "number": (int, float),
    "array": (list,),
    "object": (dict,),
    "null": (type(None),),
}


def check_document(name: str, doc: Any) -> list[str]:
    """Findings comparing a JSON/YAML document with ``schema/<name>.json``'s fields."""
    if not isinstance(doc, dict):
        return [f"expected a mapping, found {type(doc).__name__}"]
    spec = load(name)
    findings = []
    for key, field in spec["fields"].items():
        if key not in doc:
            if field.get("required", False):
                findings.append(f"missing key {key!r}")
            continue
        kinds = field["type"] if isinstance(field["type"], list) else [field["type"]]
        ok = any(
            isinstance(doc[key], _JSON_TYPES[k])
            and not (k != "bool" and isinstance(doc[key], bool))
            for k in kinds
        )
        if not ok:
            findings.append(f"key {key!r} should be {'/'.join(kinds)}")
        if "const" in field and doc.get(key) != field["const"]:
            findings.append(f"key {key!r} should be {field['const']!r}, found {doc.get(key)!r}")
    return findings
