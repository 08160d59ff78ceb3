"""Loading an EDS the strict way: every project EDS must load without a warning or a log line."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import canopen
import pytest


def import_od_strictly(
    path: str | Path, node_id: int | None, caplog: pytest.LogCaptureFixture
) -> canopen.ObjectDictionary:
    """canopen.import_od with warnings as errors, asserting canopen logged nothing."""
    caplog.clear()
    with caplog.at_level(logging.DEBUG, logger="canopen"), warnings.catch_warnings():
        warnings.simplefilter("error")
        od = canopen.import_od(str(path), node_id)
    assert [r.getMessage() for r in caplog.records if r.name.startswith("canopen")] == []
    return od
