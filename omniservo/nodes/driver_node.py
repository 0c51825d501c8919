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

The obstacle guard (:mod:`robot_driver.collision`, step 3 of the loop's safety layer) is on whenever the
base configuration has sensors; ``--no-guard`` (or ``guard: {enabled: false}`` in the file) switches it
off, with a warning in the log. Every range reading is published on ``base/range/<sensor>``
(``sensor_msgs/Range``), the guard's state on ``guard/state`` at 10 Hz and on every change. An ``estop``
message with ``engage`` false (``omniservo stop --clear``) releases a bumper latch; it does not release
an e-stop (that needs a restart, as before).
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
    p.add_argument("--no-guard", action="store_true",
                   help="switch the obstacle guard off (a warning is logged: nothing stops the robot before "
                        "an obstacle)")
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


class _Stopped(Exception):
    """The node was asked to stop while the base was still connecting."""


def connect_with_retry(base, port: str | None, timeout: float, node: Node):
    """Connect, retrying until ``timeout`` s; None if the node was stopped meanwhile.

    A MAVLink vehicle that has just been switched on may take its arming timeout (the base file's
    ``arm_timeout``, 90 s) before it arms: meanwhile the node heartbeats ``connecting`` (the launcher
    waits for a process that does), logs each phase once, and stops at once when asked to."""
    from robot_driver.base import BaseError

    deadline = time.monotonic() + timeout
    last = ""
    kwargs = {}
    if hasattr(base, "arm_timeout"):  # a MAVLink base: its phases and its pre-arm wait
        said: set[str] = set()

        def on_progress(p) -> None:
            if node.stop.is_set():
                raise _Stopped()
            node.heartbeat("connecting")
            if p.phase not in said:
                said.add(p.phase)
                node.log(f"connecting: {p.line()}")

        kwargs["on_progress"] = on_progress
    while not node.stop.is_set():
        if port and "://" not in port and ":" not in port and not Path(port).exists():
            last = f"{port}: no such device (yet)"
        else:
            try:
                return base.connect(timeout=min(5.0, max(0.5, deadline - time.monotonic())), **kwargs)
            except _Stopped:
                return None
            except BaseError as e:
                last = str(e)
        node.heartbeat("connecting")
        if time.monotonic() >= deadline:
            raise TimeoutError(f"cannot connect to the base within {timeout:g} s: {last}")
        time.sleep(0.2)
    return None


def make_loop(base, cfg, cmd_timeout: float, no_guard: bool, log, clock=None):
    """The driver loop for a connected base and its configuration, with the obstacle guard on whenever
    the configuration has sensors (unless ``no_guard``); says which in ``log(text, level)``."""
    from robot_driver.clock import WALL
    from robot_driver.collision import CollisionMonitor
    from robot_driver.driver import DriverLoop

    guard = None if no_guard else CollisionMonitor.for_base(cfg)
    sensors = cfg.sensors
    if guard is None:
        why = "--no-guard" if no_guard else (f"guard.enabled: false in {cfg.path}" if sensors else
                                             f"no sensors in {cfg.path}")
        log(f"WARNING: obstacle guard OFF ({why}): nothing stops the robot before an obstacle", 30)
    else:
        log(f"obstacle guard on: {len(guard.sensors)} sensors, stop {guard.config.stop_margin} m, slow "
            f"{guard.config.slow_margin} m, approach {guard.config.approach_time} s, stale after "
            f"{guard.config.sensor_timeout} s", 20)
    return DriverLoop(base, cfg.limits, cmd_timeout=cmd_timeout, guard=guard,
                      ledge_ir=bool(sensors and sensors.ledge_ir), clock=clock or WALL)


class DriverCore:
    """The driver process without its bus and its loop: what the live process and a lockstep run share.

    :meth:`step` is one pass of the loop with the command and e-stop request taken since the last pass:
    an e-stop (or a guard clear: ``engage`` false) first, then the command, then
    :meth:`robot_driver.driver.DriverLoop.step`; publishes ``base/odom`` on new odometry, every range
    reading on ``base/range/<sensor>``, ``guard/state`` at 10 Hz and on every change, and
    ``base/status`` at 10 Hz and right after a new command's bytes were written, with
    ``send(topic, cls, **fields)``. ``sensors`` is the base configuration's; ``clock`` the loop's.
    """

    STATUS_PERIOD = 0.1  #: s

    def __init__(self, loop, info, send, log, clock=None, sensors=None) -> None:
        from robot_driver.clock import WALL

        self.loop = loop
        self.info = info
        self.send = send
        self.log = log
        self.clock = clock or WALL
        self.sensors = sensors
        self.commands = self.odoms = self.sends = 0
        self.cmd_stamp = self.pending_stamp = self.cmd_sent = 0
        self.new_cmd = False
        self.last_status = -math.inf
        self.state = "running"
        self.counters: dict[str, float] = {}
        self.cmd_slot: M.VelocityCommand | None = None
        self.estop_slot: M.EStop | None = None
        self.u_asked = (0.0, 0.0)
        self._last_guard = (-math.inf, "")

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

    def publish_guard(self, r) -> None:
        d = r.guard
        g = self.loop.guard
        if d is None or g is None:
            return
        now_m = self.clock.monotonic()
        last_t, last_state = self._last_guard
        if d.state == last_state and now_m - last_t < self.STATUS_PERIOD:
            return
        if d.state != last_state:
            self.log(f"guard {last_state or '-'} -> {d.state}" + (f": {d.reason}" if d.reason else ""),
                     30 if d.state in ("stopped", "latched") else 20)
        self._last_guard = (now_m, d.state)
        u_in = self.u_asked
        self.send("guard/state", M.GuardState, state=d.state, reason=d.reason, nearest_m=d.nearest,
                  nearest_bearing=d.nearest_bearing, u1_in=u_in[0], u2_in=u_in[1], u1_out=d.u1,
                  u2_out=d.u2, scale=d.scale, readings=g.status.readings, invalid=g.status.invalid,
                  stale=g.status.stale)

    def publish_ranges(self, r) -> None:
        sensors = self.sensors
        if not sensors:
            return
        for rd in r.ranges:
            sp = sensors.specs[rd.sensor]
            self.send(f"base/range/{sp.name}", M.Range, stamp=rd.stamp_ns, frame_id=sp.name,
                      radiation_type=0 if sp.name.startswith("sonar") else 1, field_of_view=sp.fov,
                      min_range=sp.min_range, max_range=sp.max_range,
                      range=rd.range if math.isfinite(rd.range) else math.nan)

    def _estop_request(self, es: M.EStop) -> None:
        loop = self.loop
        if es.engage:
            if not loop.estopped:
                loop.estop()
                self.log(f"E-STOP from {es.source or '?'}: {es.reason}", 40)
            return
        # a clear: releases a bumper latch (not an e-stop)
        age = M.request_age_s(es, self.clock.time_ns())
        if abs(age) > M.REQUEST_MAX_AGE_S:
            self.log(f"guard clear from {es.source or '?'} refused: stamped {age:+.1f} s from now", 30)
        elif loop.clear_guard():
            self.log(f"guard latch cleared by {es.source or '?'}: {es.reason}", 30)
        else:
            self.log(f"guard clear from {es.source or '?'}: nothing was latched", 20)

    def step(self, cmd: M.VelocityCommand | None, es: M.EStop | None):
        """One pass (see the class docstring); returns the loop's StepResult."""
        loop = self.loop
        if es is not None:
            self._estop_request(es)
        if cmd is not None:
            self.commands += 1
            if loop.command(cmd.u1, cmd.u2, cmd.stamp):
                self.pending_stamp, self.new_cmd = cmd.stamp, True
                self.u_asked = (cmd.u1, cmd.u2)
        r = loop.step()
        if r.timed_out:
            self.u_asked = (0.0, 0.0)
        self.publish_ranges(r)
        self.publish_guard(r)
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
            guard_stopped=float(bool(r.guard and r.guard.state in ("stopped", "latched"))),
            sensor_invalid=float(loop.guard.status.invalid if loop.guard else 0),
        )
        return r

    def take_and_step(self):
        """Take what arrived and run :meth:`step` (a lockstep run; the live loop takes under its lock)."""
        cmd, self.cmd_slot = self.cmd_slot, None
        es, self.estop_slot = self.estop_slot, None
        return self.step(cmd, es)


def run(args) -> int:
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
    try:
        info = connect_with_retry(base, args.port, args.connect_timeout, node)
    except BaseException as e:
        node.log(f"cannot start: {e}", level=40)
        node.close()  # say so on the bus and leave it now, not at the interpreter's exit
        raise
    if info is None:
        node.close()
        return 0
    node.log(
        f"connected: {info.protocol} {info.name} {info.robot_class} {info.subclass}; limits {cfg.limits}"
    )

    def log(text: str, level: int = 20) -> None:
        node.log(text, level=level)

    loop = make_loop(base, cfg, args.cmd_timeout, args.no_guard, log)
    core = DriverCore(loop, info, node.bus.send, log, sensors=cfg.sensors)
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
