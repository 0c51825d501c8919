"""``omniservo node NAME --config LAUNCH --run-id ID``: start one node of a run across machines by hand.

The node runs on this machine as the launch file's ``nodes: NAME: {host: ...}`` says, under the run id
printed by ``omniservo run`` on another host, and reaches the bus as a client of one host's router
(``--via HOST``, default: the first other host of ``hosts:``) over TLS with this host's certificate. It
waits for the run's recorders, then starts, follows the run like ``omniservo run`` and stops with it
(Ctrl-C stops it: a driver stops the base first). Its log is ``<out>/<run id>/<host>/NAME.log``.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    from omniservo.commands.run import add_placement_args, add_viz_args

    p = subparsers.add_parser(
        "node", help="start one node of a run across machines by hand", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("name", help="the node (recorder, camera, vision, controller, driver, recorder.LABEL)")
    p.add_argument("--config", required=True, help="the run's launch file (with hosts: and nodes:)")
    p.add_argument("--via", metavar="HOST", help="reach the bus through this host's router (default: the "
                   "first other host of the launch file)")
    p.add_argument("--no-report", action="store_true", help="skip the report (a recorder's) at the end")
    add_placement_args(p)
    add_viz_args(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from omniservo.commands.run import LaunchError, load_launch, run_placed

    try:
        cfg = load_launch(args.config)
        if cfg["placement"] is None:
            raise LaunchError(f"{args.config}: no 'hosts:' and 'nodes:'; start a one-machine run with "
                              "omniservo run")
        return run_placed(args, cfg, only=args.name)
    except (LaunchError, FileNotFoundError, ValueError) as e:
        print(f"omniservo node: {e}", file=sys.stderr)
        return 2
