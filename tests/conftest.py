"""Shared test configuration.

Hypothesis runs without deadlines (timing depends on the machine's load; speed is measured in
``benchmarks/``, not asserted here).

Several tests stop the processes they start with SIGINT, as Ctrl-C would. A test run started in the
background of a non-interactive shell (``cmd &``) inherits SIGINT as ignored, and an ignored signal stays
ignored in every child, so those processes would never see the Ctrl-C; the test process takes SIGINT back
(a handled signal is default again in a child after exec).
"""

from __future__ import annotations

import os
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


#: Files run one after the other on one worker (pytest-xdist, see pytest_xdist_make_scheduler): the
#: real-time SIL runs (each about 1.1 cores for its duration: two at once on a 2-core machine starve
#: each other's vision), and the CPU-bound lockstep runs (one core each). The suite runs on three
#: workers: one for each of these, and the rest of the files (many of them waiting on real time, with
#: little CPU) spread over all three as they come free.
SERIAL_SCOPES = {
    "realtime SIL": ("tests/test_faults_sil.py", "tests/test_sil.py", "tests/test_netns.py",
                     "tests/test_repeat_sil.py", "tests/test_viz_cli.py"),
    "lockstep SIL": ("tests/test_guard_sil.py", "tests/test_lockstep.py", "tests/test_lockstep_faults.py",
                     "tests/test_study_sil.py"),
}
_SCOPE_OF = {f: scope for scope, files in SERIAL_SCOPES.items() for f in files}


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile``, except that each of :data:`SERIAL_SCOPES` is one unit of work."""
    if config.getoption("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class SerialScopes(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            f = super()._split_scope(nodeid)
            return _SCOPE_OF.get(f, f)

    return SerialScopes(config, log)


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


_TIMELINE = os.environ.get("OMNISERVO_TEST_TIMELINE")  #: a file: each test's worker, start and end (s)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With ``OMNISERVO_TEST_TIMELINE=FILE``: one line per test (worker, wall start, wall end, CPU s of
    the worker and of its waited-for children, test id) appended to FILE, to see how the workers were
    kept busy (``benchmarks/suite_timeline.py FILE`` sums it up)."""
    if not _TIMELINE:
        yield
        return
    import resource
    import time

    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    t0, c0 = time.time(), cpu()
    yield
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(_TIMELINE, "a") as f:
        f.write(f"{worker}\t{t0:.3f}\t{time.time():.3f}\t{cpu() - c0:.3f}\t{item.nodeid}\n")
