"""The machine-readable schema (``schema/``): version checks and checks of written files.

Version history (also in ``schema/versions.json``):

- 1 (2026-12): initial layout.

A reader refuses a dataset whose major version is newer than ``SCHEMA_VERSION``. For an older one
it names the migration when ``MIGRATIONS`` has one (``zjhvo migrate ROOT``), and otherwise says to
re-convert. Version 1 is the first, so ``MIGRATIONS`` is empty today.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from .errors import LayoutError, SchemaVersionError
from .resources import data_dir

SCHEMA_VERSION = 1

#: from-version -> (description, function(root)) bringing a root to from-version + 1
MIGRATIONS: dict[int, tuple[str, object]] = {}

_ARROW_TYPES = {
    "int32": "int32",
    "int64": "int64",
    "float32": "float",
    "float64": "double",
    "bool": "bool",
    "string": "string",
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
            f"schema file says version {doc.get('schema_version')}, code is {SCHEMA_VERSION}",
            path=path,
            hint="reinstall zjhvo; the package and its schema/ folder disagree",
        )
    return doc


def check_version(found: Any, path: str | Path) -> None:
    """Refuse documents of a newer (or unknown) schema version, name the migration for older."""
    if not isinstance(found, int):
        raise LayoutError(f"schema_version is {found!r}, expected an integer", path=path)
    if found > SCHEMA_VERSION:
        raise SchemaVersionError(
            f"written with schema version {found}, this zjhvo reads up to {SCHEMA_VERSION}",
            path=path,
            hint="upgrade zjhvo (pip install -U zjhvo) to read this dataset",
        )
    if found < SCHEMA_VERSION:
        if all(v in MIGRATIONS for v in range(found, SCHEMA_VERSION)):
            hint = (
                f"run `zjhvo migrate {Path(path).parent}` to bring it to version {SCHEMA_VERSION}"
            )
        else:
            hint = (
                f"no migration from version {found} exists; re-convert the source with this zjhvo"
            )
        raise SchemaVersionError(f"written with old schema version {found}", path=path, hint=hint)


def table_columns(name: str) -> list[dict[str, Any]]:
    return list(load(name)["columns"])


def check_table(name: str, arrow_schema: Any) -> list[str]:
    """Findings (empty when fine) comparing a pyarrow schema with ``schema/<name>.json``."""
    findings = []
    present = {f.name: str(f.type) for f in arrow_schema}
    for col in table_columns(name):
        want = _ARROW_TYPES[col["type"]]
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
