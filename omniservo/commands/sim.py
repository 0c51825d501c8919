"""``omniservo sim``: software-in-the-loop hardware.

Sub-commands: ``sim base pioneer|mavlink`` (a fake base on its own, see ``sim_hw.cli``) and, when the
renderer is installed, ``sim camera`` (one rendered frame, ``sim_hw.render_cli``). With no
sub-command it runs the whole system in SIL (``omniservo.sil``: fake base, fake camera, vision,
controller, driver and recorder processes) and reports.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util

DESCRIPTION = ("Software-in-the-loop hardware. 'sim base pioneer|mavlink' runs a fake base on its own; "
               "'sim camera' renders one frame of the fake omnicamera.")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim", help="software-in-the-loop hardware: fake bases, fake camera",
                              description=DESCRIPTION)
    sim_sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    from sim_hw.cli import register_base

    register_base(sim_sub)
    if importlib.util.find_spec("sim_hw.render_cli") is not None:
        importlib.import_module("sim_hw.render_cli").register_camera(sim_sub)

    from omniservo.sil import add_run_arguments, run_command

    add_run_arguments(p)  # ``omniservo sim`` with no sub-command: the main SIL run

    def run(args: argparse.Namespace) -> int:
        return run_command(args)

    p.set_defaults(func=run)
