"""The driver process: ``controller/cmd_vel`` and ``estop`` → the driver loop and its base → the robot.

Opens the base named by ``--base`` (a ``config/bases/`` file: ARCOS on ``--port`` — a serial device, a
pseudo-terminal or ``socket://host:port`` — or MAVLink on ``--port`` or the file's ``url``), connects
(retrying until ``--connect-timeout``), then steps :class:`robot_driver.driver.DriverLoop` at ``--rate``
Hz (and at once when a command arrives). The safety layer is the loop's: ``--cmd-timeout`` without a
command → zero; the base's limits; e-stop latched by an ``estop`` message with ``engage`` true.
Publishes ``base/odom`` on every new odometry and ``base/status`` at 10 Hz and right after a new
command's bytes were written (``cmd_stamp``: the command's stamp = its frame time; ``cmd_sent``: the
write time). SIGINT/SIGTERM stop the base (zero velocity, then ENABLE 0 + CLOSE / disarm) before the
process exits.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

from omniservo import messages as M
from omniservo.nodes._node import Node, main_guard, parser

NAME = "driver"


def build_parser():
    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="base configuration (config/bases/ name or file)")
    p.add_argument("--port", help="serial device / pty / socket:// URL (ARCOS), or MAVLink URL")
    p.add_argument("--baud", type=int, help="serial baud rate (default: the configuration's)")
    p.add_argument("--cmd-timeout", type=float, default=0.5, help="s without a command before zero (0.5)")
    p.add_argument("--rate", type=float, default=50.0, help="loop rate, Hz (default 50)")
    p.add_argument("--connect-timeout", type=float, default=15.0, help="s to keep trying to connect (15)")
    return p


def open_base(base: str, port: str | None, baud: int | None, clock=None):
    """(base configuration, unconnected Base) — the same rules as ``omniservo base``. ``clock``: a
    :class:`robot_driver.clock.Clock` for the base (the wall clock by default)."""
    from robot_driver.clock import WALL
    from robot_driver.models import load_base_config

    clock = clock or WALL
    cfg = load_base_config(base)
    if cfg.protocol == "arcos":
        from robot_driver.arcos_base import ArcosBase

        if not port:
            raise ValueError(f"--port is required for the ARCOS base {cfg.name} (e.g. /dev/ttyUSB0)")
        return cfg, ArcosBase(port, cfg, baudrate=baud, clock=clock)
    from robot_driver.mavlink import MavlinkBase

    if clock is not WALL:
        return cfg, MavlinkBase.from_config(cfg.path, port=port, baud=baud, clock=clock)
    return cfg, MavlinkBase.from_config(cfg.path, port=port, baud=baud)


def connect_with_retry(base, port: str | None, timeout: float, node: Node):
    from robot_driver.base import BaseError

    deadline = time.monotonic() + timeout
    last = ""
    while not node.stop.is_set():
        if port and "://" not in port and ":" not in port and not Path(port).exists():
            last = f"{port}: no such device (yet)"
        else:
            try:
                return base.connect(timeout=min(5.0, max(0.5, deadline - time.monotonic())))
            except BaseError as e:
                last = str(e)
        node.heartbeat("connecting")
        if time.monotonic() >= deadline:
            raise TimeoutError(f"cannot connect to the base within {timeout:g} s: {last}")
        time.sleep(0.2)
    return None


class DriverCore:
    """The driver process without its bus and its loop: what the live process and a lockstep run share.

    :meth:`step` is one pass of the loop with the command and e-stop request taken since the last pass:
    e-stop first, then the command, then :meth:`robot_driver.driver.DriverLoop.step`; publishes
    ``base/odom`` on new odometry and ``base/status`` at 10 Hz and right after a new command's bytes
    were written, with ``send(topic, cls, **fields)``. ``clock`` is the loop's.
    """

    STATUS_PERIOD = 0.1  #: s

    def __init__(self, loop, info, send, log, clock=None) -> None:
        from robot_driver.clock import WALL

        self.loop = loop
        self.info = info
        self.send = send
        self.log = log
        self.clock = clock or WALL
        self.commands = self.odoms = self.sends = 0
        self.cmd_stamp = self.pending_stamp = self.cmd_sent = 0
        self.new_cmd = False
        self.last_status = -math.inf
        self.state = "running"
        self.counters: dict[str, float] = {}
        self.cmd_slot: M.VelocityCommand | None = None
        self.estop_slot: M.EStop | None = None

    def publish_status(self, r) -> None:
        st = r.status
        self.send(
            "base/status",
            M.BaseStatus,
            protocol=self.info.protocol,
            connected=bool(r.connected),
            ready=bool(st.ready) if st else False,
            motors_enabled=bool(st.motors_enabled) if st else False,
            estop_pressed=bool(st.estop_pressed) if st else False,
            stall_left=bool(st.stall_left) if st else False,
            stall_right=bool(st.stall_right) if st else False,
            bumpers_front=int(st.bumpers_front) if st else 0,
            bumpers_rear=int(st.bumpers_rear) if st else 0,
            battery_v=float(st.battery_v) if st else math.nan,
            mode=st.mode if st else "",
            state=self.state,
            u1_sent=r.u1,
            u2_sent=r.u2,
            commands_sent=self.sends,
            cmd_stamp=self.cmd_stamp,
            cmd_sent=self.cmd_sent,
            faults=tuple(st.faults) if st else (),
        )

    def step(self, cmd: M.VelocityCommand | None, es: M.EStop | None):
        """One pass (see the class docstring); returns the loop's StepResult."""
        loop = self.loop
        if es is not None and es.engage and not loop.estopped:
            loop.estop()
            self.log(f"E-STOP from {es.source or '?'}: {es.reason}", 40)
        if cmd is not None:
            self.commands += 1
            if loop.command(cmd.u1, cmd.u2, cmd.stamp):
                self.pending_stamp, self.new_cmd = cmd.stamp, True
        r = loop.step()
        fresh = False
        if r.sent:
            self.sends += 1
            if self.new_cmd:
                self.cmd_stamp, self.cmd_sent = self.pending_stamp, self.clock.time_ns()
                self.new_cmd, fresh = False, True
        self.state = "estop" if r.estopped else "timeout" if r.timed_out else "running"
        if r.event:
            self.log(f"base: {r.event}", 30)
        if r.new_odometry and r.odometry is not None:
            o = r.odometry
            self.send("base/odom", M.Odometry, stamp=o.stamp_ns, x=o.x, y=o.y, theta=o.theta, v=o.v, w=o.w)
            self.odoms += 1
        now = self.clock.monotonic()
        if fresh or now - self.last_status >= self.STATUS_PERIOD:
            self.publish_status(r)
            self.last_status = now
        self.counters.update(
            commands_received=self.commands,
            commands_sent=self.sends,
            odometry=self.odoms,
            rejected=loop.rejected,
            u1=r.u1,
            u2=r.u2,
        )
        return r

    def take_and_step(self):
        """Take what arrived and run :meth:`step` (a lockstep run; the live loop takes under its lock)."""
        cmd, self.cmd_slot = self.cmd_slot, None
        es, self.estop_slot = self.estop_slot, None
        return self.step(cmd, es)


def run(args) -> int:
    from robot_driver.driver import DriverLoop

    cfg, base = open_base(args.base, args.port, args.baud)
    node = Node(NAME, args)
    node.bus.never_block()  # a stalled bus link must not hold up the loop that stops the base
    lock = threading.Lock()
    wake = threading.Event()
    slots: dict[str, M.Message | None] = {"cmd": None, "estop": None}

    def on_cmd(_t: str, msg: M.Message) -> None:
        with lock:
            slots["cmd"] = msg
        wake.set()

    def on_estop(_t: str, msg: M.Message) -> None:
        with lock:
            slots["estop"] = msg
        wake.set()

    node.bus.subscribe_messages("controller/cmd_vel", on_cmd)
    node.bus.subscribe_messages("estop", on_estop)
    info = connect_with_retry(base, args.port, args.connect_timeout, node)
    if info is None:
        node.close()
        return 0
    node.log(
        f"connected: {info.protocol} {info.name} {info.robot_class} {info.subclass}; limits {cfg.limits}"
    )
    loop = DriverLoop(base, cfg.limits, cmd_timeout=args.cmd_timeout)
    core = DriverCore(loop, info, node.bus.send, lambda text, level: node.log(text, level=level))
    node.counters = core.counters
    period = 1.0 / args.rate
    node.heartbeat("running", force=True)
    try:
        while not node.stop.is_set():
            wake.wait(period)
            wake.clear()
            with lock:
                cmd, slots["cmd"] = slots["cmd"], None
                es, slots["estop"] = slots["estop"], None
            core.step(cmd, es)  # type: ignore[arg-type]
            node.heartbeat()
    finally:
        node.log(f"stopping ({node.stop_reason or 'end'}): stopping the base")
        loop.shutdown()  # zero velocity, then close the base: before anything else
        core.state = "stopped"
        node.log(f"base stopped and closed after {core.sends} sends, {core.commands} commands")
        node.close()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
