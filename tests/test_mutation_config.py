"""The standing mutation check's configuration agrees with the suite's (benchmarks/mutation.py)."""

from __future__ import annotations

import shlex
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_mutmut_runs_the_tests_in_its_own_process_whatever_the_suites_workers():
    """mutmut learns which tests call which mutated function from the process that runs them: with the
    suite's xdist workers (pytest's addopts) it saw no call at all and stopped ("could not find any test
    case for any mutant"). Its arguments must turn the workers off, and name test files that exist."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    tool = cfg["tool"]
    addopts = shlex.split(tool["pytest"]["ini_options"]["addopts"])
    assert "-n" in addopts  # the suite runs on workers...
    assert "-n0" in tool["mutmut"]["pytest_add_cli_args"]  # ...and mutmut's run of it does not
    for f in tool["mutmut"]["pytest_add_cli_args_test_selection"]:
        assert (ROOT / f).is_file(), f
    for f in tool["mutmut"]["only_mutate"]:
        assert (ROOT / f).is_file(), f
