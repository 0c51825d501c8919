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


def pytest_collection_modifyitems(session, config, items):
    """Files with real-time SIL runs first, then the other slow ones, then the rest (in their order): the
    suite's files are spread over the workers (pytest-xdist, ``--dist loadfile``) as they come, and a
    long file taken last keeps one worker busy while the other waits."""
    def weight(item) -> int:
        marks = {m.name for m in item.iter_markers()}
        return 0 if "sil" in marks else 1 if "slow" in marks else 2

    by_file: dict[str, int] = {}
    for it in items:
        f = str(it.path)
        by_file[f] = min(by_file.get(f, 2), weight(it))
    order = {f: i for i, f in enumerate(dict.fromkeys(str(it.path) for it in items))}
    items.sort(key=lambda it: (by_file[str(it.path)], order[str(it.path)]))
