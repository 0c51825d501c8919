"""``omniservo stop``: emergency stop of a running run (the ``estop`` topic: ARCOS E_STOP / MAVLink disarm).

The driver process latches the e-stop: zero velocity until it is restarted. Give the run's id and the
launcher's bus endpoint (printed when the run starts, and in ``<run folder>/bus.txt``).

``omniservo stop --clear`` instead releases the obstacle guard's bumper latch (an ``estop`` message with
``engage`` false): after a bumper hit the robot stays stopped until the user says so. It does not
release an e-stop.
"""

from __future__ import annotations

import argparse
import sys
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "stop", help="emergency-stop a running run (E_STOP / disarm)", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--run-id", help="the run's id (default: from --run-dir's bus.txt)")
    p.add_argument("--connect", default=None, help="the launcher's bus endpoint (e.g. tcp/127.0.0.1:7447)")
    p.add_argument("--run-dir", help="a run folder: read the endpoint and run id from its bus.txt")
    p.add_argument("--reason", default="omniservo stop", help="why (logged)")
    p.add_argument("--clear", action="store_true",
                   help="release the obstacle guard's bumper latch instead (not an e-stop)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omniservo import messages as M
    from omniservo.bus import BusError, open_bus

    endpoint, run_id = args.connect, args.run_id
    if args.run_dir:
        f = Path(args.run_dir) / "bus.txt"
        try:
            words = f.read_text().split()
            endpoint, run_id = endpoint or words[0], run_id or words[1]
        except (OSError, IndexError):
            print(f"omniservo stop: cannot read the endpoint and run id from {f}", file=sys.stderr)
            return 2
    if not endpoint or not run_id:
        print("omniservo stop: give --run-dir DIR, or --connect ENDPOINT and --run-id ID", file=sys.stderr)
        return 2
    args.run_id = run_id
    try:
        bus = open_bus(run_id, connect=[endpoint])
    except BusError as e:
        print(f"omniservo stop: {e}", file=sys.stderr)
        return 2
    try:
        if not bus.wait_for_peers(1, timeout=3.0):
            print(f"omniservo stop: nobody on {endpoint}", file=sys.stderr)
            return 1
        time.sleep(0.3)  # let the subscriptions propagate
        if args.clear:
            bus.send("estop", M.EStop, engage=False, source="omniservo stop --clear", reason=args.reason)
            print(f"omniservo stop: guard clear sent to run {args.run_id} on {endpoint}")
            return 0
        for _ in range(5):  # a few times: one lost sample must not leave the robot moving
            bus.send("estop", M.EStop, engage=True, source="omniservo stop", reason=args.reason)
            time.sleep(0.05)
        print(f"omniservo stop: e-stop sent to run {args.run_id} on {endpoint}")
        return 0
    finally:
        bus.close()
