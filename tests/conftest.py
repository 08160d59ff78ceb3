"""Suite-wide settings: hypothesis profiles (CI: fixed seed, ≥ 1000 examples per property)."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# CI runs every property with 1000 examples, derandomised so a red run reproduces.
# Locally the same count runs with fresh randomness; HYPOTHESIS_PROFILE=dev is quicker.
settings.register_profile(
    "ci",
    max_examples=1000,
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("default", max_examples=1000, deadline=None, print_blob=True)
settings.register_profile("dev", max_examples=100, deadline=None, print_blob=True)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default")
)
