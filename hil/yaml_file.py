"""The harness's YAML files (topologies, scenarios, suites): one strict reader for all.

Strict because a bench file is hand-edited: a key given twice is an error (PyYAML keeps
the last silently), and booleans are YAML 1.2's (`true` / `false` only; in YAML 1.1 `on`
is True, which would turn `stop: {on: controller_exit}` into `{True: ...}`). Every error
message starts with the file as the user named it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml


class StrictLoader(yaml.SafeLoader):
    """A safe loader: unique keys, YAML 1.2 booleans (module docstring)."""


_BOOL_TAG = "tag:yaml.org,2002:bool"
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _BOOL_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
StrictLoader.add_implicit_resolver(
    _BOOL_TAG, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))


def _unique_mapping(loader: StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    lines: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in lines:
            raise yaml.constructor.ConstructorError(
                None, None,
                f"key {key!r} given twice (first on line {lines[key]})", key_node.start_mark)
        lines[key] = key_node.start_mark.line + 1
    return loader.construct_mapping(node, deep=True)


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def load_strict(text: str) -> Any:
    """Parse YAML text with the strict loader (yaml.YAMLError on bad input)."""
    return yaml.load(text, Loader=StrictLoader)  # a SafeLoader subclass


def read_yaml_file(file: Path, label: str, error: type[Exception], *, missing: str,
                   directory: str) -> Any:
    """The parsed document of `file`, or `error` naming `label`: "no such file; {missing}",
    "is a directory; {directory}", unreadable, or not valid YAML (with its line)."""
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{label}: no such file; {missing}") from None
    except IsADirectoryError:
        raise error(f"{label}: is a directory; {directory}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{label}: cannot be read: {exc}") from None
    try:
        return load_strict(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise error(f"{label}: {where}not valid YAML: {problem}") from None
