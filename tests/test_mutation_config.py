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


def test_a_deselected_test_exists_and_leaves_the_module_run_through_the_narrowed_configuration():
    """A test left out of a module's mutation run (a rule on the source text) is named exactly (a renamed
    test would silently come back and time out the run), and the narrowed configuration passes it to
    pytest as ``--deselect`` after the shared arguments."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("_mutation_script", ROOT / "benchmarks" / "mutation.py")
    mutation = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mutation  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(mutation)
    finally:
        del sys.modules[spec.name]
    assert mutation.DESELECT
    for name, entries in mutation.DESELECT.items():
        _, tests = mutation.MODULES[name]
        for test_id, why in entries:
            path, func = test_id.split("::")
            assert path in tests, (name, test_id)
            assert f"def {func}(" in (ROOT / path).read_text(), test_id
            assert why
    text = (ROOT / "pyproject.toml").read_text()
    narrowed = tomllib.loads(mutation._narrowed_pyproject(text, "robot_driver/mavlink.py",
                                                          ("tests/test_mavlink.py",), ("tests/x.py::t",)))
    args = narrowed["tool"]["mutmut"]["pytest_add_cli_args"]
    assert args[-2:] == ["--deselect", "tests/x.py::t"]
    assert "-n0" in args
    assert narrowed["tool"]["mutmut"]["only_mutate"] == ["robot_driver/mavlink.py"]
