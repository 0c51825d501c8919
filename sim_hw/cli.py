"""``omniservo sim base pioneer|mavlink``: run a fake base on its own until Ctrl-C.

``register_base(sim_subparsers)`` adds the ``base`` sub-command to the ``sim`` command. The same
commands run without the runtime as ``python -m sim_hw.cli pioneer ...`` / ``... mavlink ...``.
Heavy imports happen inside the run functions.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path


def _world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", metavar="YAML",
                   help="world parameters: a YAML file of WorldConfig keys, or one with a 'world:' section "
                        "(a scenario file)")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "THETA"),
                   help="true start pose in the world frame (m, m, rad)")
    p.add_argument("--seed", type=int, help="random seed of the world (slip, encoder noise)")
    p.add_argument("--faults", metavar="YAML",
                   help="fault configuration (corrupt_rate, drop_rate, latency, direction, seed, events); "
                        "a file of those keys or one with a 'faults:' section")
    p.add_argument("--status-period", type=float, default=1.0, metavar="S",
                   help="seconds between status lines (0: none)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop by itself after this many seconds (default: run until Ctrl-C)")
    p.add_argument("--quiet", action="store_true", help="no protocol log lines (status lines only)")


def _add_pioneer(sub: argparse._SubParsersAction) -> None:
    from sim_hw.arcos_server import MODELS  # small, pure

    p = sub.add_parser(
        "pioneer", help="a fake Pioneer 2/3 (ARCOS server) on a pseudo-terminal or TCP",
        description="Serve a fake Pioneer (ARCOS/P2OS) that drives a simulated differential-drive robot. "
                    "Point any ARCOS client at it: this project's driver, ARIA's demo (-rp PATH or "
                    "-rh localhost -rrtp PORT), ROS p2os.")
    p.add_argument("--model", default="p3dx", choices=sorted(MODELS), help="robot subclass (default p3dx)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--pty", metavar="PATH",
                   help="serve a pseudo-terminal and make PATH a symlink to it "
                        "(default: a pty, its path printed)")
    g.add_argument("--tcp", type=int, metavar="PORT",
                   help="serve TCP on 127.0.0.1:PORT (MobileSim uses 8101)")
    p.add_argument("--name", default="omniservo-sim", help="robot name in the SYNC2 answer")
    p.add_argument("--watchdog", type=float, default=2.0, metavar="S", help="drive watchdog (s)")
    p.add_argument("--motors-enabled", action="store_true",
                   help="motors enabled right after OPEN (like AMRISim; a real Pioneer 2 needs ENABLE 1)")
    _world_args(p)
    p.set_defaults(func=run_pioneer)


def _add_mavlink(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mavlink", help="a fake ArduPilot Rover (MAVLink 2) on UDP, TCP or a pseudo-terminal",
        description="Serve a fake ArduPilot Rover that drives a simulated differential-drive robot. "
                    "--udp sends to a ground station listening there (like SITL's --out; the client "
                    "uses udpin:0.0.0.0:PORT), --udp-in listens (the client uses udpout:127.0.0.1:PORT), "
                    "--tcp serves like SITL's 5760 (the client uses tcp:127.0.0.1:PORT).")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--udp", metavar="[HOST:]PORT", help="send to a listening ground station (default 14550)")
    g.add_argument("--udp-in", type=int, metavar="PORT", help="listen on UDP 127.0.0.1:PORT")
    g.add_argument("--tcp", type=int, metavar="PORT", help="serve TCP on 127.0.0.1:PORT")
    g.add_argument("--pty", metavar="PATH", help="serve a pseudo-terminal with PATH a symlink to it")
    p.add_argument("--ready-delay", type=float, default=None, metavar="S",
                   help="seconds after power-on before the EKF has a position and arming in GUIDED is "
                        "allowed (default 5; with --boot: the boot's prearm_s)")
    p.add_argument("--boot", choices=("fast", "sitl"),
                   help="model the boot as ArduPilot Rover does: INITIALISING, then INITIAL_MODE (MANUAL) "
                        "resetting a mode asked for earlier, arming in MANUAL before GUIDED; 'fast' (0.5, "
                        "1, 2 s) or 'sitl' (1.3, 25, 41 s, as Rover SITL from power-on). Default: no boot "
                        "model (no arming in any mode for --ready-delay s)")
    p.add_argument("--initialising", type=float, metavar="S",
                   help="with a boot model: seconds in INITIALISING (implies --boot fast)")
    p.add_argument("--manual-arm", type=float, metavar="S",
                   help="with a boot model: seconds before arming in MANUAL is allowed (implies --boot fast)")
    p.add_argument("--prearm-report", type=float, metavar="S",
                   help="with a boot model: period of the unasked PreArm: texts (default 30, as ArduPilot)")
    p.add_argument("--wp-speed", type=float, default=1.0, metavar="M/S", help="WP_SPEED, the speed clamp")
    p.add_argument("--gcs-failsafe", action="store_true",
                   help="FS_GCS_ENABLE=1: HOLD when GCS heartbeats stop")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key: a file of 32 raw bytes or 64 hex digits")
    p.add_argument("--accept-unsigned", action="store_true",
                   help="with signing, still accept unsigned frames (like ArduPilot's USB port)")
    _world_args(p)
    p.set_defaults(func=run_mavlink)


def register_base(sim_subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``base pioneer|mavlink`` to the ``sim`` command's sub-parsers."""
    p = sim_subparsers.add_parser("base", help="run a fake robot base (Pioneer ARCOS or MAVLink rover)",
                                  description="Run a fake robot base on its own until Ctrl-C.")
    sub = p.add_subparsers(dest="base_kind", metavar="KIND")
    _add_pioneer(sub)
    _add_mavlink(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    return p


# ---------------------------------------------------------------------------- shared


def _section(path: str, key: str) -> dict:
    import yaml

    from robot_driver.safe_yaml import load_yaml

    p = Path(path)
    try:
        data = load_yaml(p)
    except OSError as exc:
        raise SystemExit(f"{p}: cannot read: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise SystemExit(f"{p}: not valid YAML: {exc}") from exc
    if isinstance(data, dict) and key in data and isinstance(data[key], dict):
        return data[key]
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SystemExit(f"{p}: expected a mapping of {key} parameters")
    return data


def _make_world(args: argparse.Namespace):
    from sim_hw.world import DiffDriveWorld, WorldConfig

    d = _section(args.world, "world") if args.world else {}
    if args.start is not None:
        d["start_pose"] = list(args.start)
    if args.seed is not None:
        d["seed"] = args.seed
    try:
        cfg = WorldConfig.from_dict(d, source=args.world or "world")
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc
    return DiffDriveWorld(cfg)


def _faults(args: argparse.Namespace):
    from sim_hw.faults import FaultConfig

    if not args.faults:
        return None
    try:
        return FaultConfig.from_dict(_section(args.faults, "faults"), source=args.faults)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc


def _serve(fake, args: argparse.Namespace, what: str) -> int:
    # the handler only sets a flag: an Event.set() there could wait forever for the lock that the main
    # thread holds inside Event.wait() when the signal lands (Python runs handlers between bytecodes)
    stopping = [False]

    def on_signal(signum, frame):
        stopping[0] = True

    def sleep(seconds: float) -> None:
        end = time.monotonic() + seconds
        while not stopping[0] and (left := end - time.monotonic()) > 0:
            time.sleep(min(left, 0.05))

    old = signal.signal(signal.SIGTERM, on_signal)
    fake.start()
    print(f"{what}: serving {fake.where()}", flush=True)
    t0 = time.monotonic()
    try:
        while not stopping[0]:
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            period = args.status_period if args.status_period > 0 else 0.2
            if args.duration is not None:
                period = max(0.01, min(period, args.duration - (time.monotonic() - t0)))
            sleep(period)
            if args.status_period > 0 and not stopping[0]:
                print(f"[{time.monotonic() - t0:7.1f} s] {fake.status_line()}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        fake.stop()
        signal.signal(signal.SIGTERM, old)
    print(f"{what}: stopped after {time.monotonic() - t0:.1f} s", flush=True)
    return 0


def _log(args: argparse.Namespace, what: str):
    if args.quiet:
        return lambda m: None
    return lambda m: print(f"{what}: {m}", flush=True)


def run_pioneer(args: argparse.Namespace) -> int:
    from sim_hw.fake_pioneer import FakePioneer

    world = _make_world(args)
    try:
        fake = FakePioneer(world, args.model, pty=args.tcp is None, symlink=args.pty, tcp_port=args.tcp,
                           name=args.name, watchdog=args.watchdog, motors_enabled_on_open=args.motors_enabled,
                           faults=_faults(args), log=_log(args, "fake pioneer"))
    except OSError as exc:
        print(f"fake pioneer: {exc}", file=sys.stderr)
        return 1
    return _serve(fake, args, f"fake pioneer ({args.model})")


def _read_key(path: str) -> bytes:
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", "replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise SystemExit(f"{path}: a signing key must be 32 raw bytes or 64 hex digits")
    return key


def run_mavlink(args: argparse.Namespace) -> int:
    from sim_hw.fake_rover import FakeRover

    world = _make_world(args)
    kw: dict = {}
    if args.tcp is not None:
        kw["tcp_port"] = args.tcp
    elif args.udp_in is not None:
        kw["udp_port"] = args.udp_in
    elif args.pty is not None:
        kw["symlink"] = args.pty
    else:
        host, _, port = (args.udp or "14550").rpartition(":")
        try:
            kw["udp_out"] = (host or "127.0.0.1", int(port))
        except ValueError as exc:
            raise SystemExit(f"--udp: expected [HOST:]PORT, got {args.udp!r}") from exc
    boot = None
    overrides = {k: v for k, v in (("initialising_s", args.initialising), ("manual_arm_s", args.manual_arm),
                                   ("prearm_report_s", args.prearm_report)) if v is not None}
    if args.boot or overrides:
        import dataclasses

        from sim_hw.fake_rover import SITL_BOOT, RoverBoot

        if args.ready_delay is not None:
            overrides["prearm_s"] = args.ready_delay
        try:
            boot = dataclasses.replace(SITL_BOOT if args.boot == "sitl" else RoverBoot(), **overrides)
        except ValueError as exc:
            raise SystemExit(f"fake rover: {exc}") from exc
    try:
        fake = FakeRover(world, ready_delay=5.0 if args.ready_delay is None else args.ready_delay, boot=boot,
                         wp_speed=args.wp_speed,
                         gcs_failsafe=args.gcs_failsafe,
                         signing_key=_read_key(args.signing_key) if args.signing_key else None,
                         accept_unsigned=args.accept_unsigned, faults=_faults(args),
                         log=_log(args, "fake rover"), **kw)
    except OSError as exc:
        print(f"fake rover: {exc}", file=sys.stderr)
        return 1
    return _serve(fake, args, "fake rover (ArduPilot Rover, sys 1 comp 1)")


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_hw.cli pioneer|mavlink ...`` (the same options as ``omniservo sim base``)."""
    parser = argparse.ArgumentParser(prog="python -m sim_hw.cli", description="Run a fake robot base.")
    sub = parser.add_subparsers(dest="base_kind", metavar="KIND", required=True)
    _add_pioneer(sub)
    _add_mavlink(sub)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
