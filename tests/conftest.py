"""Shared test configuration.

Hypothesis runs without deadlines (timing depends on the machine's load; speed is measured in
``benchmarks/``, not asserted here).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "default", deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("default")

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``tests/data``: real calibration data (see ``tests/data/omnidir/SOURCE.md``)."""
    return DATA
