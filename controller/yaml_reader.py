"""The controller's YAML reader: its configuration and arm files, a syntax error in one line.

PyYAML's own message spans four lines (context, the line again, a caret); a bad file must
be one line naming it (docs/cli.md), so the error is `FILE:LINE:COLUMN: not valid YAML:
PROBLEM`, the shape compilers use. The controller never imports hil (DESIGN.md), so it
keeps its own reader; hil/yaml_file.py's is a different loader (strict: unique keys,
YAML 1.2 booleans) for the harness's hand-edited files.
"""

from __future__ import annotations

from typing import Any

import yaml

# libyaml's loader when PyYAML has it: the same documents, ~10× faster to parse.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class YamlSyntaxError(ValueError):
    """Text that is not YAML; the message is one line `LABEL:LINE:COLUMN: not valid YAML: …`."""


def parse_yaml(text: str, label: str) -> Any:
    """The document of `text` (a safe loader); `label` names the file in the error."""
    try:
        return yaml.load(text, Loader=_LOADER)  # a safe loader (C or Python)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{label}:{mark.line + 1}:{mark.column + 1}" if mark is not None else label
        problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
        raise YamlSyntaxError(f"{where}: not valid YAML: {problem}") from None
