"""Shared fixtures of the plant tests."""

from __future__ import annotations

import numpy as np
import pytest
from plant_rig import sra7_table


@pytest.fixture(scope="session")
def table() -> np.ndarray:
    """The sra7 DH table, read from the arm data file as the bench hands it to the plant."""
    return sra7_table()
