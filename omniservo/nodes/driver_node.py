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


def open_base(base: str, port: str | None, baud: int | None):
    """(base configuration, unconnected Base) — the same rules as ``omniservo base``."""
    from robot_driver.models import load_base_config

    cfg = load_base_config(base)
    if cfg.protocol == "arcos":
        from robot_driver.arcos_base import ArcosBase

        if not port:
            raise ValueError(f"--port is required for the ARCOS base {cfg.name} (e.g. /dev/ttyUSB0)")
        return cfg, ArcosBase(port, cfg, baudrate=baud)
    from robot_driver.mavlink import MavlinkBase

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


def run(args) -> int:
    from robot_driver.driver import DriverLoop

    cfg, base = open_base(args.base, args.port, args.baud)
    node = Node(NAME, args)
    node.bus.never_block()  # a stalled bus link must not hold up the loop that stops the base
    cmd_slot: list[M.VelocityCommand | None] = [None]
    estop_req: list[M.EStop | None] = [None]
    lock = threading.Lock()
    wake = threading.Event()

    def on_cmd(_t: str, msg: M.Message) -> None:
        with lock:
            cmd_slot[0] = msg  # type: ignore[assignment]
        wake.set()

    def on_estop(_t: str, msg: M.Message) -> None:
        with lock:
            estop_req[0] = msg  # type: ignore[assignment]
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
    from robot_driver.collision import CollisionMonitor

    guard = None if args.no_guard else CollisionMonitor.for_base(cfg)
    sensors = cfg.sensors
    if guard is None:
        why = "--no-guard" if args.no_guard else (f"guard.enabled: false in {cfg.path}" if sensors else
                                                  f"no sensors in {cfg.path}")
        node.log(f"WARNING: obstacle guard OFF ({why}): nothing stops the robot before an obstacle", level=30)
    else:
        node.log(f"obstacle guard on: {len(guard.sensors)} sensors, stop {guard.config.stop_margin} m, slow "
                 f"{guard.config.slow_margin} m, approach {guard.config.approach_time} s, stale after "
                 f"{guard.config.sensor_timeout} s")
    loop = DriverLoop(base, cfg.limits, cmd_timeout=args.cmd_timeout, guard=guard,
                      ledge_ir=bool(sensors and sensors.ledge_ir))
    last_guard = [0.0, ""]

    def publish_guard(r, u_in) -> None:
        d = r.guard
        g = loop.guard
        if d is None or g is None:
            return
        now_m = time.monotonic()
        if d.state == last_guard[1] and now_m - last_guard[0] < 0.1:
            return
        if d.state != last_guard[1]:
            node.log(f"guard {last_guard[1] or '-'} -> {d.state}" + (f": {d.reason}" if d.reason else ""),
                     level=30 if d.state in ("stopped", "latched") else 20)
        last_guard[:] = [now_m, d.state]
        node.bus.send("guard/state", M.GuardState, state=d.state, reason=d.reason, nearest_m=d.nearest,
                      nearest_bearing=d.nearest_bearing, u1_in=u_in[0], u2_in=u_in[1], u1_out=d.u1,
                      u2_out=d.u2, scale=d.scale, readings=g.status.readings, invalid=g.status.invalid,
                      stale=g.status.stale)

    def publish_ranges(r) -> None:
        if not sensors:
            return
        for rd in r.ranges:
            sp = sensors.specs[rd.sensor]
            node.bus.send(f"base/range/{sp.name}", M.Range, stamp=rd.stamp_ns, frame_id=sp.name,
                          radiation_type=0 if sp.name.startswith("sonar") else 1, field_of_view=sp.fov,
                          min_range=sp.min_range, max_range=sp.max_range,
                          range=rd.range if math.isfinite(rd.range) else math.nan)

    u_asked = (0.0, 0.0)
    period = 1.0 / args.rate
    commands = odoms = sends = 0
    cmd_stamp = pending_stamp = 0
    cmd_sent = 0
    new_cmd = False
    last_status = 0.0
    state = "running"
    node.heartbeat("running", force=True)

    def publish_status(r) -> None:
        st = r.status
        node.bus.send(
            "base/status",
            M.BaseStatus,
            protocol=info.protocol,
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
            state=state,
            u1_sent=r.u1,
            u2_sent=r.u2,
            commands_sent=sends,
            cmd_stamp=cmd_stamp,
            cmd_sent=cmd_sent,
            faults=tuple(st.faults) if st else (),
        )

    try:
        while not node.stop.is_set():
            wake.wait(period)
            wake.clear()
            with lock:
                cmd, cmd_slot[0] = cmd_slot[0], None
                es, estop_req[0] = estop_req[0], None
            if es is not None and es.engage and not loop.estopped:
                loop.estop()
                node.log(f"E-STOP from {es.source or '?'}: {es.reason}", level=40)
            elif es is not None and not es.engage:  # a clear: releases a bumper latch (not an e-stop)
                age = M.request_age_s(es, M.now_ns())
                if abs(age) > M.REQUEST_MAX_AGE_S:
                    node.log(f"guard clear from {es.source or '?'} refused: stamped {age:+.1f} s from now",
                             level=30)
                elif loop.clear_guard():
                    node.log(f"guard latch cleared by {es.source or '?'}: {es.reason}", level=30)
                else:
                    node.log(f"guard clear from {es.source or '?'}: nothing was latched")
            if cmd is not None:
                commands += 1
                if loop.command(cmd.u1, cmd.u2, cmd.stamp):
                    pending_stamp, new_cmd = cmd.stamp, True
                    u_asked = (cmd.u1, cmd.u2)
            r = loop.step()
            if r.timed_out:
                u_asked = (0.0, 0.0)
            publish_ranges(r)
            publish_guard(r, u_asked)
            fresh = False
            if r.sent:
                sends += 1
                if new_cmd:
                    cmd_stamp, cmd_sent, new_cmd, fresh = pending_stamp, M.now_ns(), False, True
            state = "estop" if r.estopped else "timeout" if r.timed_out else "running"
            if r.event:
                node.log(f"base: {r.event}", level=30)
            if r.new_odometry and r.odometry is not None:
                o = r.odometry
                node.bus.send(
                    "base/odom", M.Odometry, stamp=o.stamp_ns, x=o.x, y=o.y, theta=o.theta, v=o.v, w=o.w
                )
                odoms += 1
            now = time.monotonic()
            if fresh or now - last_status >= 0.1:
                publish_status(r)
                last_status = now
            node.counters.update(
                commands_received=commands,
                commands_sent=sends,
                odometry=odoms,
                rejected=loop.rejected,
                u1=r.u1,
                u2=r.u2,
                guard_stopped=float(bool(r.guard and r.guard.state in ("stopped", "latched"))),
                sensor_invalid=float(loop.guard.status.invalid if loop.guard else 0),
            )
            node.heartbeat()
    finally:
        node.log(f"stopping ({node.stop_reason or 'end'}): stopping the base")
        loop.shutdown()  # zero velocity, then close the base: before anything else
        state = "stopped"
        node.log(f"base stopped and closed after {sends} sends, {commands} commands")
        node.close()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
