"""Shared test configuration.

Hypothesis runs without deadlines (timing depends on the machine's load; speed is measured in
``benchmarks/``, not asserted here).

Several tests stop the processes they start with SIGINT, as Ctrl-C would. A test run started in the
background of a non-interactive shell (``cmd &``) inherits SIGINT as ignored, and an ignored signal stays
ignored in every child, so those processes would never see the Ctrl-C; the test process takes SIGINT back
(a handled signal is default again in a child after exec).
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "default", deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("default")

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``tests/data``: real calibration data (see ``tests/data/omnidir/SOURCE.md``)."""
    return DATA


@pytest.fixture(scope="session")
def sil_close_start_run(tmp_path_factory):
    """One real-time SIL run of the close_start scenario, with its log, summary and report (about 25 s on a
    busy 2-core machine), shared by the tests that read a real run's files. Tests using it are ``slow`` and
    ``sil``."""
    from omniservo.sil import SilOptions, SilRun

    out = tmp_path_factory.mktemp("sil_close_start")
    return SilRun(SilOptions(scenario="close_start", out_dir=str(out), timeout=60.0, report=True)).run()
