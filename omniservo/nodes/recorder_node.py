"""The recorder process: every topic of the run → one MCAP file (see :mod:`omniservo.recorder`).

``--attach NAME=FILE`` adds a file (configuration, calibration, goal image) as an attachment;
``--meta KEY=VALUE`` adds to the ``run`` metadata. SIGINT/SIGTERM: drain, finish the file (summary and
footer), exit. Killed outright, the file still reads up to its last chunk (closed every second).
``--split-minutes`` / ``--split-mb`` split a long log into parts (``run.mcap``, ``run_001.mcap``, ...;
each a complete MCAP file; :func:`omniservo.recorder.read_log` given the first reads them all), which
keeps the recorder's memory bounded however long the run (default: 5 minutes or 1024 MB; 0: never).
"""

from __future__ import annotations

import sys
from pathlib import Path

from omniservo.nodes._node import Node, main_guard, parser

NAME = "recorder"


def build_parser():
    from omniservo.recorder import SPLIT_BYTES, SPLIT_S

    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="the MCAP file to write")
    p.add_argument("--attach", action="append", default=[], metavar="NAME=FILE")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--flush-period", type=float, default=1.0, help="s between chunk flushes (1)")
    p.add_argument("--split-minutes", type=float, default=SPLIT_S / 60.0,
                   help=f"start a new part of the log after this many minutes ({SPLIT_S / 60.0:g}; 0: never)")
    p.add_argument("--split-mb", type=float, default=SPLIT_BYTES / 2**20,
                   help=f"... or this many MB (MiB) ({SPLIT_BYTES / 2**20:g}; 0: never)")
    return p


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"--{what} {it!r}: expected NAME=VALUE")
        k, v = it.split("=", 1)
        out[k] = v
    return out


def run(args) -> int:
    from omniservo.recorder import LogWriteError, Recorder

    attachments = {k: Path(v) for k, v in _pairs(args.attach, "attach").items()}
    for name, p in attachments.items():
        if not p.is_file():
            raise FileNotFoundError(f"--attach {name}={p}: no such file")
    node = Node(NAME, args)
    rec = Recorder(
        node.bus,
        args.out,
        attachments=attachments,
        metadata=_pairs(args.meta, "meta"),
        flush_period=args.flush_period,
        split_s=args.split_minutes * 60.0,
        split_bytes=int(args.split_mb * 2**20),
    )
    node.log(f"recording to {args.out}")
    node.heartbeat("running", force=True)
    parts = 0
    try:
        while not node.stop.is_set():
            node.stop.wait(0.1)
            if rec.writer.part != parts:
                parts = rec.writer.part
                node.log(f"log continues in {rec.writer.current.name} (part {parts})")
            node.counters.update(messages=rec.count, bytes=rec.writer.bytes, parts=parts + 1)
            if rec.error:
                node.log(rec.error, level=40)
                raise RuntimeError(rec.error)  # the launcher sees a failed recorder and stops the run
            node.heartbeat()
    finally:
        # Let the other processes' last words arrive before closing.
        node.stop.wait(0.0)
        try:
            rec.stop()
        except LogWriteError as e:  # said on the bus and in the exit status, and the node still closes
            node.log(f"log closed with an error: {e}", level=40)
            node.close()
            raise
        more = len(rec.writer.parts) - 1
        where = f"{args.out} and {more} more part(s)" if more else args.out
        node.log(f"log closed: {rec.count} messages, {rec.writer.bytes / 1e6:.1f} MB in {where}")
        node.close()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
