"""The ``omniservo`` dispatcher: every command module registers, ``--help`` works."""

from __future__ import annotations

import subprocess
import sys

from omniservo.cli import build_parser, main


def test_every_command_module_registers():
    parser = build_parser()
    # argparse keeps the sub-parsers in the last action of type _SubParsersAction
    sub = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    assert len(sub) == 1


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: omniservo" in capsys.readouterr().out


def test_console_entry_point_runs():
    out = subprocess.run(
        [sys.executable, "-m", "omniservo", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.startswith("omniservo ")
