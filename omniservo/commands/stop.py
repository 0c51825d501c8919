"""``omniservo stop``: emergency stop of a running run (the ``estop`` topic: ARCOS E_STOP / MAVLink disarm).

The driver process latches the e-stop: zero velocity until it is restarted. Give the run's id and the
launcher's bus endpoint (printed when the run starts, and in ``<run folder>/bus.txt``).

``omniservo stop --clear`` instead releases the obstacle guard's bumper latch (an ``estop`` message with
``engage`` false): after a bumper hit the robot stays stopped until the user says so. It does not
release an e-stop.

Across machines, from any host that has a certificate of the run (``omniservo bus certs``, e.g. an
operator's laptop): ``omniservo stop --config LAUNCH --run-id ID --as NAME`` connects over TLS, with
``NAME.crt`` of the launch file's certificates folder, to one host's router (``--via HOST``, default the
first host of ``hosts:``), which passes the e-stop on to the driver wherever it runs.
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
    p.add_argument("--config", metavar="LAUNCH",
                   help="across machines: the run's launch file (hosts, certificates)")
    p.add_argument("--as", dest="as_host", metavar="NAME",
                   help="across machines: this host's name in the certificates folder (NAME.crt, NAME.key); "
                   "default: the launch file's host whose address this machine has")
    p.add_argument("--via", metavar="HOST", help="across machines: the host whose router to reach "
                   "(default: the first host of the launch file)")
    p.add_argument("--reason", default="omniservo stop", help="why (logged)")
    p.add_argument("--clear", action="store_true",
                   help="release the obstacle guard's bumper latch instead (not an e-stop)")
    p.add_argument("--timeout", type=float, default=5.0, help="s to reach the bus before giving up (5)")
    p.set_defaults(func=_run)


def _placed(args):
    """(endpoint, TLS files) for ``--config``; raises LaunchError / CertError with a one-line reason."""
    from omniservo.certs import TlsFiles, check_host_files
    from omniservo.commands.run import LaunchError, load_launch, this_host

    pl = load_launch(args.config)["placement"]
    if pl is None:
        raise LaunchError(f"{args.config}: no 'hosts:'; for a one-machine run give --run-dir or --connect")
    me = args.as_host or this_host(pl, None, args.config)
    via = args.via or next(iter(pl.hosts))
    if via not in pl.hosts:
        raise LaunchError(f"--via {via!r}: not one of the hosts of {args.config} ({', '.join(pl.hosts)})")
    tls = None if pl.certs is None else TlsFiles.in_dir(pl.certs, me)
    if tls is not None:
        check_host_files(tls)
    return args.connect or pl.hosts[via].endpoint(pl.proto), tls


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omniservo import messages as M
    from omniservo.bus import BusError, open_bus
    from omniservo.certs import CertError

    endpoint, run_id, tls = args.connect, args.run_id, None
    if args.config:
        from omniservo.commands.run import LaunchError

        try:
            endpoint, tls = _placed(args)
        except (LaunchError, CertError) as e:
            print(f"omniservo stop: {e}", file=sys.stderr)
            return 2
    if args.run_dir:
        f = Path(args.run_dir) / "bus.txt"
        try:
            words = f.read_text().split()
            endpoint, run_id = endpoint or words[0], run_id or words[1]
        except (OSError, IndexError):
            print(f"omniservo stop: cannot read the endpoint and run id from {f}", file=sys.stderr)
            return 2
    if not endpoint or not run_id:
        print("omniservo stop: give --run-dir DIR, or --connect ENDPOINT and --run-id ID, or --config LAUNCH "
              "and --run-id ID", file=sys.stderr)
        return 2
    args.run_id = run_id
    try:
        if tls is not None:  # a client of that router; an unreachable one is an error, not a wait
            from omniservo.bus import Bus, BusConfig

            bus = Bus(BusConfig(run_id=run_id, connect=(endpoint,), mode="client", tls=tls,
                                connect_timeout=args.timeout))
        else:
            bus = open_bus(run_id, connect=[endpoint])
    except BusError as e:
        print(f"omniservo stop: {e}", file=sys.stderr)
        return 2
    try:
        if not bus.wait_for_peers(1, timeout=max(3.0, args.timeout)):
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
