"""``omniservo bus certs --out DIR --hosts robot,station``: the certificates of an authenticated bus.

Writes the run's certificate authority (``ca.crt``, ``ca.key``) and, for each host, ``<host>.crt`` and
``<host>.key`` (keys 0600, the folder 0700). ``--config LAUNCH`` takes the hosts and their addresses from
a launch file's ``hosts:`` (a certificate names its host and its addresses, so a peer that dials an
address checks it reached that host); ``--hosts NAME[=ADDRESS[+ADDRESS...]],...`` names them directly,
and extra hosts (an operator's laptop for ``omniservo stop``) can be added to either. Copy ``ca.crt``
and the host's own pair to each host; keep ``ca.key`` on the machine that makes certificates. An
existing CA in DIR is reused (new hosts join the run); ``--force`` makes everything new.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bus", help="the bus across machines: certificates", description=__doc__.split(
        "\n\n")[0])
    sub = p.add_subparsers(dest="bus_command", metavar="SUBCOMMAND")
    c = sub.add_parser("certs", help="make a run's CA and host certificates", description=__doc__)
    c.add_argument("--out", required=True, metavar="DIR", help="the certificates folder")
    c.add_argument("--hosts", help="NAME[=ADDRESS[+ADDRESS...]],... (comma-separated)")
    c.add_argument("--config", metavar="LAUNCH", help="a launch file: its hosts and their addresses")
    c.add_argument("--days", type=int, default=365, help="validity of the certificates, days (365)")
    c.add_argument("--force", action="store_true", help="replace existing CA and host files")
    c.set_defaults(func=_certs)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def parse_hosts(text: str) -> list[tuple[str, list[str]]]:
    """``robot=10.0.0.2+robot.lab,station`` → [("robot", ["10.0.0.2", "robot.lab"]), ("station", [])]."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, _, addrs = item.partition("=")
        out.append((name.strip(), [a.strip() for a in addrs.split("+") if a.strip()]))
    return out


def _certs(args: argparse.Namespace) -> int:
    import os

    from omniservo.certs import CertError, make_certs

    hosts: dict[str, list[str]] = {}
    try:
        if args.config:
            from omniservo.commands.run import LaunchError, load_launch

            try:
                pl = load_launch(args.config)["placement"]
            except LaunchError as e:
                print(f"omniservo bus certs: {e}", file=sys.stderr)
                return 2
            if pl is None:
                print(f"omniservo bus certs: {args.config}: no 'hosts:' to make certificates for",
                      file=sys.stderr)
                return 2
            for h in pl.hosts.values():
                hosts[h.name] = h.names[1:]
        given = [n for n, _ in parse_hosts(args.hosts or "")]
        dup = sorted({n for n in given if given.count(n) > 1})
        if dup:
            raise CertError(f"--hosts names {', '.join(dup)} twice")
        for name, addrs in parse_hosts(args.hosts or ""):
            hosts.setdefault(name, [])
            hosts[name] += [a for a in addrs if a not in hosts[name]]
        if not hosts:
            print("omniservo bus certs: give --hosts NAME,... or --config LAUNCH", file=sys.stderr)
            return 2
        if args.days < 1:
            raise CertError(f"--days {args.days}: expected at least 1")
        written = make_certs(args.out, list(hosts.items()), days=args.days, force=args.force)
    except CertError as e:
        print(f"omniservo bus certs: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"omniservo bus certs: {args.out}: {e.strerror}", file=sys.stderr)
        return 2
    for f in written:
        print(f"  {f}  ({os.stat(f).st_mode & 0o777:04o})")
    names = ", ".join(f"{h} ({' '.join(a) or 'name only'})" for h, a in hosts.items())
    print(f"omniservo bus certs: {len(hosts)} host(s) in {args.out}: {names}. Copy ca.crt and each host's "
          "own .crt/.key to that host; keep ca.key here.")
    return 0
