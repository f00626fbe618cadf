"""YAML documents read the one way zjhvo reads them: safe tags only, libyaml's parser where
PyYAML was built with it (about 8x faster than the pure-Python one: a calibration.yaml 24 -> 3 ms),
and no aliases.

Aliases (``&a`` ... ``*a``) are refused before anything is built: none of zjhvo's documents
(calibration, profiles, splits, release calibration) needs them, and nested aliases expand a
1 KB file into 10^9 nodes ("billion laughs"). The events are read first, which expands nothing.
"""

from __future__ import annotations

from typing import Any

import yaml

#: libyaml's parser with PyYAML's safe constructor, or the pure-Python safe loader.
LOADER: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class YamlAliasError(yaml.YAMLError):
    """A YAML document uses an alias; zjhvo's documents are written without them."""


def safe_load(text: str) -> Any:
    """``yaml.safe_load(text)`` (the same values), refusing aliases with a ``YamlAliasError``
    (a ``yaml.YAMLError``) that gives the alias's line."""
    for event in yaml.parse(text, Loader=LOADER):
        if isinstance(event, yaml.AliasEvent):
            line = event.start_mark.line + 1 if event.start_mark is not None else "?"
            raise YamlAliasError(
                f"line {line}: alias *{event.anchor} (zjhvo documents are written without "
                "anchors and aliases; write the values out)"
            )
    return yaml.load(text, Loader=LOADER)  # noqa: S506 (LOADER is a safe loader)
