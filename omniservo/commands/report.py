"""``omniservo report LOG|CAMPAIGN_DIR``: the paper's figures (6-9, 11) from a run's log as PNG files and one
HTML page, or a campaign folder's page (summary, outcome map, error histograms, failures)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    from omniservo import report

    p = subparsers.add_parser(
        "report",
        help="figures (PNG) and an HTML page from a run's log or a campaign folder",
        description=__doc__.split("\n\n")[0].strip('"'),
    )
    report.register_arguments(p)
    p.set_defaults(func=report.run_command)
