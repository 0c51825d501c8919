"""``omniservo report LOG``: the paper's figures (6-9, 11) from a run's log as PNG files and one HTML page."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="figures (PNG) and an HTML page from a run's log",
        description=__doc__.split("\n\n")[0].strip('"'),
    )

    def run(args: argparse.Namespace) -> int:
        from omniservo.report import run_command

        return run_command(args)

    p.add_argument("log", help="the run's MCAP log")
    p.add_argument("--out", help="output folder (default: report/ next to the log)")
    p.set_defaults(func=run)
