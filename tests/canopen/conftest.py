"""Fixtures the emulation-core tests share: a loop that must leave no thread behind, a channel."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator

import pytest

from hil.canopen.loop import EmulationLoop


@pytest.fixture
def loop() -> Iterator[EmulationLoop]:
    before = set(threading.enumerate())
    lp = EmulationLoop()
    yield lp
    lp.close()
    leaked = [t for t in threading.enumerate() if t not in before]
    assert not leaked, leaked


@pytest.fixture
def channel() -> str:
    """A virtual channel of this test alone: no two tests share a bus."""
    return f"core-test-{uuid.uuid4().hex}"
