"""``omniservo replay LOG [--speed F]`` and ``omniservo replay LOG --rerun vision [--set key=value ...]``."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    from omniservo import replay

    p = subparsers.add_parser(
        "replay",
        help="publish a run's log again, or re-run the vision on its frames",
        description=replay.__doc__.split("\n\n")[0],
    )
    replay.register_arguments(p)
    p.set_defaults(func=replay.run_command)
