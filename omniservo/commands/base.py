"""``omniservo base check`` and ``omniservo base drive``: the first things to run on a new robot.

``check`` connects, prints the model, firmware strings, battery, pose and flags, and disconnects
cleanly. ``drive`` drives at (u1 m/s, u2 rad/s) for T seconds through the driver's safety layer (the
base's limits apply), stops, and prints the odometry before and after. ``--json`` prints one object:
``protocol``, ``name``, ``class``, ``subclass``, ``battery_v`` (V, null if unknown), ``motors_enabled``,
``pose`` [x m, y m, θ rad] (odometry frame), and for ``drive`` also ``pose_before`` and ``pose_after``.
Errors are one line on stderr and exit status 1.

MAVLink: ``check`` never arms. It sets GUIDED (the mode the driver uses; the vehicle is put back in
the mode it was in), asks the vehicle to run its pre-arm checks and tells whether it is armable now and
why not (``armable``, ``arm_blockers``, ``ekf``, ``gps`` in the JSON); exit status 0 when armable, 1
when not (the report is still printed). ``--wait`` waits until it is armable, up to ``--arm-timeout``.
``drive`` waits up to ``--arm-timeout`` s (default: the base file's ``arm_timeout``, 90 s) for the
vehicle to arm in GUIDED, and stops at once if it leaves GUIDED while driving. Both print the connect
phases and what the vehicle waits for on stderr, one line each.

The obstacle guard (``robot_driver/collision.py``, the base file's ``footprint``, ``sensors`` and
``guard``): ``check`` reads the range sensors for a moment and prints the nearest reading on each side
(front, left, rear, right; which sensor; "no echo" when nothing is within its range, "stale" when it
gave no reading), the bumpers, and what the guard would allow now (forward, backward, a turn in place);
``sensors`` and ``guard`` in the JSON. ``drive`` goes through the driver loop *with* the guard, as the
driver process does: it first waits (up to 2 s) for a reading of every sensor, and a drive the guard
stops (stop zone, stale sensor, bumper latch) ends there, says why on stderr and exits with status 3
(the robot did not do what was asked); slowing down is reported, not a failure. ``--no-guard`` drives
without it, with a warning. Exit status: 0 done, 1 error, 3 blocked by the guard, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

#: s between two progress lines of the same phase (a new phase is printed at once)
PROGRESS_PERIOD = 5.0
#: s to wait for a first reading of every range sensor (a Pioneer ring cycles in 0.32 s)
SENSOR_WAIT = 2.0
#: exit status of a drive the obstacle guard stopped
BLOCKED = 3
SIDES = ("front", "left", "rear", "right")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("base", help="check or drive a mobile base (Pioneer/ARCOS or MAVLink)",
                              description=__doc__.split("\n\n")[1])
    actions = p.add_subparsers(dest="base_action", metavar="ACTION")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--base", required=True, metavar="CONFIG",
                        help="base configuration: a YAML file or a name in config/bases/ (pioneer3dx, ...)")
        sp.add_argument("--port", metavar="URL",
                        help="/dev/ttyUSB0, a pseudo-terminal, socket://host:8101, or a MAVLink URL "
                             "(required for ARCOS; MAVLink defaults to the configuration's url)")
        sp.add_argument("--baud", type=int, help="serial baud rate (default: the configuration's)")
        sp.add_argument("--timeout", type=float, default=10.0, help="connection timeout, s (default 10)")
        sp.add_argument("--arm-timeout", type=float, metavar="S",
                        help="MAVLink: how long to wait for the vehicle to become armable in GUIDED, s "
                             "(default: the base file's arm_timeout, 90 s; a vehicle just switched on "
                             "needs about a minute)")
        sp.add_argument("--json", action="store_true", help="print one JSON object")

    c = actions.add_parser("check", help="connect, print model, firmware, battery, pose, flags; disconnect "
                                         "(MAVLink: whether it is armable now and why not, without arming)")
    common(c)
    c.add_argument("--wait", action="store_true",
                   help="MAVLink: wait until the vehicle is armable (up to --arm-timeout), printing what "
                        "it waits for")
    c.set_defaults(base_func=_check)
    d = actions.add_parser("drive", help="drive at u1, u2 for T seconds, stop, print odometry before/after")
    common(d)
    d.add_argument("--u1", type=float, required=True, metavar="V", help="forward speed, m/s")
    d.add_argument("--u2", type=float, required=True, metavar="W", help="yaw rate, rad/s, CCW positive")
    d.add_argument("--seconds", type=float, required=True, metavar="T", help="how long to drive, s")
    d.add_argument("--no-guard", action="store_true",
                   help="drive without the obstacle guard (a warning is printed: nothing stops the robot "
                        "before an obstacle)")
    d.set_defaults(base_func=_drive)
    p.set_defaults(func=lambda args: _dispatch(p, args))


def _dispatch(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    func = getattr(args, "base_func", None)
    if func is None:
        p.print_help()
        return 2
    return func(args)


class _Fail(Exception):
    pass


def _open(args: argparse.Namespace):
    """(config, base) for the arguments; raises _Fail with a one-line message."""
    from robot_driver.base import BaseError
    from robot_driver.models import ConfigError, load_base_config

    try:
        cfg = load_base_config(args.base)
    except (FileNotFoundError, ConfigError) as e:
        raise _Fail(str(e)) from None
    try:
        if cfg.protocol == "arcos":
            if not args.port:
                raise _Fail(f"--port is required for the ARCOS base {cfg.name} (e.g. /dev/ttyUSB0)")
            from robot_driver.arcos_base import ArcosBase

            return cfg, ArcosBase(args.port, cfg, baudrate=args.baud)
        try:
            from robot_driver import mavlink
        except ImportError as e:
            raise _Fail(f"MAVLink support is not available ({e})") from None
        return cfg, mavlink.MavlinkBase.from_config(cfg.path, port=args.port, baud=args.baud)
    except BaseError as e:
        raise _Fail(str(e)) from None


def _arm_timeout(args: argparse.Namespace, cfg) -> float | None:
    """--arm-timeout checked (None: the base file's); raises _Fail."""
    v = args.arm_timeout
    if v is None:
        return None
    if not (math.isfinite(v) and 0 < v <= 3600):
        raise _Fail(f"--arm-timeout must be in (0, 3600] s, got {v}")
    if cfg.protocol != "mavlink":
        print(f"omniservo base {args.base_action}: warning: --arm-timeout applies to MAVLink bases only",
              file=sys.stderr)
    return v


class _Progress:
    """Prints the connect phases on stderr: a new phase at once, the same phase every
    :data:`PROGRESS_PERIOD` s (or when what the vehicle says changes), one line each."""

    def __init__(self, action: str) -> None:
        self.action = action
        self.phase = ""
        self.detail = ""
        self.last = -math.inf

    def __call__(self, p) -> None:
        now = time.monotonic()
        same = p.phase == self.phase
        if same and p.detail == self.detail and now - self.last < PROGRESS_PERIOD:
            return
        if same and now - self.last < 1.0:
            return  # what it says changes fast (texts of one refusal): not more than a line a second
        self.phase, self.detail, self.last = p.phase, p.detail, now
        print(f"omniservo base {self.action}: {p.line()}", file=sys.stderr, flush=True)


def _pose(odom) -> list[float] | None:
    return None if odom is None else [odom.x, odom.y, odom.theta]


def side_of(heading: float) -> str:
    """The side a sensor looks to (heading rad, counter-clockwise from ahead): front within 45° of
    ahead, rear within 45° of behind, else left or right."""
    a = math.degrees(math.atan2(math.sin(heading), math.cos(heading)))
    if abs(a) <= 45.0:
        return "front"
    if abs(a) >= 135.0:
        return "rear"
    return "left" if a > 0 else "right"


class _Sensors:
    """The latest reading of each range sensor of a base configuration, for the lines and the JSON."""

    def __init__(self, cfg) -> None:
        self.specs = cfg.sensors.specs if cfg.sensors is not None else ()
        self.last: dict[int, tuple[float, float]] = {}  # sensor index -> (range m, receive time s)

    def take(self, ranges) -> None:
        for r in ranges:
            if 0 <= r.sensor < len(self.specs) and math.isfinite(r.range):
                self.last[r.sensor] = (r.range, r.mono)

    def nearest(self, now: float, timeout: float) -> dict[str, dict | None]:
        """Per side: the nearest fresh reading {range_m, sensor, echo}, {"stale": names} when none of its
        sensors read within ``timeout`` s, None when the base has no sensor there."""
        out: dict[str, dict | None] = {}
        for side in SIDES:
            idx = [i for i, sp in enumerate(self.specs) if side_of(sp.heading) == side]
            if not idx:
                out[side] = None
                continue
            fresh = [(self.last[i][0], i) for i in idx if i in self.last and now - self.last[i][1] <= timeout]
            stale = [self.specs[i].name for i in idx if i not in self.last or now - self.last[i][1] > timeout]
            if not fresh:
                out[side] = {"range_m": None, "sensor": None, "echo": False, "stale": stale}
                continue
            r, i = min(fresh)
            sp = self.specs[i]
            out[side] = {"range_m": round(r, 3), "sensor": sp.name, "echo": r < sp.max_range,
                         "max_range_m": sp.max_range, "stale": stale}
        return out


def _fmt_side(v: dict | None) -> str:
    if v is None:
        return "-"
    if v["range_m"] is None:
        return "stale"
    text = f"{v['range_m']:.2f} m ({v['sensor']})" if v["echo"] else f"no echo within {v['max_range_m']:g} m"
    return text + (f", {len(v['stale'])} stale" if v["stale"] else "")


def _guard_view(monitor, now: float) -> dict:
    """What the guard allows now for a slow motion forward, backward and a turn in place."""
    out = {}
    for name, (u1, u2) in (("forward", (0.1, 0.0)), ("backward", (-0.1, 0.0)), ("turn", (0.0, 0.3))):
        d = monitor.limit(u1, u2, now)
        out[name] = d.state + (f": {d.reason}" if d.reason else "")
    d = monitor.status.decision
    st = monitor.status
    out.update(readings=st.readings, invalid=st.invalid, stale=list(st.stale), latched=st.latched,
               nearest_m=None if not math.isfinite(d.nearest) else round(d.nearest, 3))
    return out


def _monitor(cfg, no_guard: bool, action: str):
    """The guard for ``cfg`` (None when off, with a warning on stderr saying why)."""
    from robot_driver.collision import CollisionMonitor

    monitor = None if no_guard else CollisionMonitor.for_base(cfg)
    if monitor is None:
        why = "--no-guard" if no_guard else ("guard.enabled: false in the base file" if cfg.sensors
                                             else "no sensors in the base file")
        print(f"omniservo base {action}: warning: obstacle guard OFF ({why}): nothing stops the robot before "
              f"an obstacle", file=sys.stderr)
    return monitor


def _read_sensors(base, cfg, seconds: float) -> _Sensors:
    """Poll the base for up to ``seconds`` s, until every range sensor has read once."""
    from robot_driver.base import BaseError

    view = _Sensors(cfg)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            base.poll(0.05)
        except BaseError:
            break
        view.take(base.take_ranges())
        if len(view.last) == len(view.specs):
            break
    return view


def _settle(base, seconds: float) -> None:
    from robot_driver.base import BaseError

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            base.poll(min(0.05, max(0.0, end - time.monotonic())))
        except BaseError:
            return


def _report(cfg, base, info) -> dict:
    st = base.status
    out = {
        "protocol": info.protocol,
        "name": info.name,
        "class": info.robot_class,
        "subclass": info.subclass,
        "battery_v": None if math.isnan(st.battery_v) else round(st.battery_v, 2),
        "motors_enabled": st.motors_enabled,
        "pose": _pose(base.odometry),
        "config": cfg.name,
        "model": cfg.model,
        "firmware": info.firmware,
        "ready": st.ready,
        "estop_pressed": st.estop_pressed,
        "stall_left": st.stall_left,
        "stall_right": st.stall_right,
        "bumpers_front": st.bumpers_front,
        "bumpers_rear": st.bumpers_rear,
        "mode": st.mode,
        "faults": list(st.faults),
        "warnings": list(getattr(base, "warnings", []) or []),
    }
    return out


def _fmt_pose(p: list[float] | None) -> str:
    if p is None:
        return "unknown (no odometry yet)"
    return f"x {p[0]:+.3f} m  y {p[1]:+.3f} m  θ {p[2]:+.4f} rad ({math.degrees(p[2]):+.1f}°)"


def _add_sensors(r: dict, cfg, base, view: _Sensors | None, monitor) -> None:
    """The range sensors and the guard's view into the report ``r`` (check)."""
    if view is None or not view.specs:
        return
    now = time.monotonic()
    timeout = cfg.sensors.guard.sensor_timeout
    r["sensors"] = view.nearest(now, max(timeout, 1.0))
    r["sensor_errors"] = int(getattr(base, "sensor_errors", 0))
    if monitor is not None:
        for k, (rng, t) in view.last.items():
            monitor.reading(k, rng, t)
        st = base.status
        monitor.bumpers(int(st.bumpers_front), int(st.bumpers_rear))
        monitor.invalid(r["sensor_errors"])
        r["guard"] = {"enabled": True, **_guard_view(monitor, now)}
    else:
        r["guard"] = {"enabled": False}


def _print_text(r: dict) -> None:
    rows = [
        ("protocol", r["protocol"]),
        ("config", f"{r['config']} ({r['model']})"),
        ("name", r["name"]),
        ("class", r["class"]),
        ("subclass", r["subclass"]),
        ("firmware", r["firmware"] or "-"),
        ("battery", "unknown" if r["battery_v"] is None else f"{r['battery_v']:.1f} V"),
        ("motors", "enabled" if r["motors_enabled"] else "DISABLED"),
        ("ready", "yes" if r["ready"] else "no"),
        ("STOP button", "PRESSED" if r["estop_pressed"] else "released"),
        ("stall", ", ".join(s for s, on in (("left", r["stall_left"]), ("right", r["stall_right"])) if on)
         or "none"),
        ("bumpers", f"front {r['bumpers_front']:#04x}  rear {r['bumpers_rear']:#04x}"),
    ]
    if r["mode"]:
        rows.append(("mode", r["mode"]))
    if "pose_before" in r:
        rows += [("pose before", _fmt_pose(r["pose_before"])), ("pose after", _fmt_pose(r["pose_after"]))]
    else:
        rows.append(("pose", _fmt_pose(r["pose"])))
    if "armable" in r:
        if r["armed_already"]:
            armable = "armed already"
        else:
            armable = {True: "yes", False: "NO", None: "unknown"}[r["armable"]]
            if r["arm_blockers"]:
                armable += ": " + "; ".join(r["arm_blockers"])
        rows += [("armable", armable), ("EKF", r["ekf"]), ("GPS", r["gps"])]
    if "sensors" in r:
        rows.append(("sensors", "  ".join(f"{side} {_fmt_side(r['sensors'][side])}" for side in SIDES)))
    g = r.get("guard")
    if g is not None and "forward" in g:
        extra = f", {g['invalid']} invalid" if g["invalid"] else ""
        rows.append(("guard", f"forward {g['forward']}; backward {g['backward']}; turn {g['turn']} "
                              f"({g['readings']} readings{extra})"))
    elif g is not None and g.get("enabled") is False:
        rows.append(("guard", "OFF"))
    if g is not None and "states" in g:
        rows.append(("guard", " · ".join(f"{k} {v:.1f} s" for k, v in g["states"].items())
                     + (f"; BLOCKED: {g['reason']}" if g["blocked"] else "")))
    if r["faults"]:
        rows.append(("faults", "; ".join(r["faults"])))
    for k, v in rows:
        print(f"{k:<12} {v}")


def _emit(args: argparse.Namespace, r: dict) -> None:
    for w in r.get("warnings", []):
        print(f"omniservo base: warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps(r))
    else:
        _print_text(r)


def _fail(args: argparse.Namespace, msg: str) -> int:
    print(f"omniservo base {args.base_action}: error: {msg}", file=sys.stderr)
    return 1


def _check(args: argparse.Namespace) -> int:
    from robot_driver.base import BaseError

    try:
        cfg, base = _open(args)
        arm_timeout = _arm_timeout(args, cfg)
    except _Fail as e:
        return _fail(args, str(e))
    if cfg.protocol == "mavlink":
        return _check_mavlink(args, cfg, base, arm_timeout)
    if args.wait:
        print("omniservo base check: warning: --wait applies to MAVLink bases only", file=sys.stderr)
    try:
        info = base.connect(timeout=args.timeout)
        view = _read_sensors(base, cfg, SENSOR_WAIT) if cfg.sensors and cfg.sensors.specs else None
        _settle(base, 0.3)
        r = _report(cfg, base, info)
        _add_sensors(r, cfg, base, view, _check_monitor(cfg))
    except BaseError as e:
        base.close()
        return _fail(args, str(e))
    base.close()
    _emit(args, r)
    _warn_stale(args, r)
    return 0


def _check_monitor(cfg):
    from robot_driver.collision import CollisionMonitor

    return CollisionMonitor.for_base(cfg)


def _warn_stale(args: argparse.Namespace, r: dict) -> None:
    """A warning when sensors gave no reading: with the guard on, the robot will not move that way."""
    stale = sorted({n for v in (r.get("sensors") or {}).values() if v for n in v["stale"]})
    if stale and r.get("guard", {}).get("enabled"):
        shown = ", ".join(stale[:6]) + (f" and {len(stale) - 6} more" if len(stale) > 6 else "")
        print(f"omniservo base {args.base_action}: warning: no reading from {shown}: the obstacle guard "
              f"holds the robot on their side (a sensor without readings is blocked, never free)",
              file=sys.stderr)


def _check_mavlink(args: argparse.Namespace, cfg, base, arm_timeout: float | None) -> int:
    """Armable now, and why not, without arming (MavlinkBase.check_armable)."""
    from robot_driver.base import BaseError

    wait = (base.arm_timeout if arm_timeout is None else arm_timeout) if args.wait else 0.0
    try:
        st = base.check_armable(timeout=args.timeout, wait=wait, on_progress=_Progress(args.base_action))
        view = _read_sensors(base, cfg, SENSOR_WAIT) if cfg.sensors and cfg.sensors.specs else None
        _settle(base, 0.3)
        r = _report(cfg, base, base.info)
        _add_sensors(r, cfg, base, view, _check_monitor(cfg))
    except BaseError as e:
        base.close()
        return _fail(args, str(e))
    base.close()
    r.update(armable=st.armable, arm_blockers=list(st.reasons), ekf=st.ekf, gps=st.gps,
             prearm_check=st.prearm_check, armed_already=st.armed)
    _emit(args, r)
    _warn_stale(args, r)
    if st.armed:
        return 0  # armed already (by someone else): nothing to check
    if st.armable is not True:
        why = "; ".join(st.reasons) or ("pre-arm checks failing" if st.prearm_check is False
                                        else "the vehicle did not say")
        waited = f" within {wait:g} s" if wait else " now"
        print(f"omniservo base check: vehicle not armable in GUIDED{waited}: {why} (EKF: {st.ekf}; "
              f"GPS: {st.gps})", file=sys.stderr)
        return 1
    return 0


def _drive(args: argparse.Namespace) -> int:
    from robot_driver.base import BaseError
    from robot_driver.collision import LATCHED, STOPPED
    from robot_driver.driver import DriverLoop, install_signal_handlers

    if not (math.isfinite(args.u1) and math.isfinite(args.u2)):
        return _fail(args, f"--u1 and --u2 must be finite numbers, got {args.u1}, {args.u2}")
    if not 0 < args.seconds <= 3600:
        return _fail(args, f"--seconds must be in (0, 3600], got {args.seconds}")
    try:
        cfg, base = _open(args)
        arm_timeout = _arm_timeout(args, cfg)
    except _Fail as e:
        return _fail(args, str(e))
    lim = cfg.limits
    if abs(args.u1) > lim.max_v or abs(args.u2) > lim.max_w:
        print(f"omniservo base drive: warning: command limited to |u1| <= {lim.max_v} m/s, "
              f"|u2| <= {lim.max_w} rad/s ({cfg.name} limits)", file=sys.stderr)
    monitor = _monitor(cfg, args.no_guard, "drive")
    try:
        if cfg.protocol == "mavlink":
            info = base.connect(timeout=args.timeout, arm_timeout=arm_timeout,
                                on_progress=_Progress(args.base_action))
        else:
            info = base.connect(timeout=args.timeout)
        _settle(base, 0.3)
    except BaseError as e:
        base.close()
        return _fail(args, str(e))
    before = _pose(base.odometry)
    loop = DriverLoop(base, lim, cmd_timeout=0.5, reconnect=False, guard=monitor,
                      ledge_ir=bool(cfg.sensors and cfg.sensors.ledge_ir))
    view = _Sensors(cfg)
    restore = install_signal_handlers(loop.request_stop)
    error = ""
    left = ""  # MAVLink: the vehicle left GUIDED (the pilot's switch, a failsafe): the driver let go
    blocked = ""  # the obstacle guard stopped the drive: why
    states: dict[str, float] = {}
    nearest = math.inf
    t0 = time.monotonic()
    try:
        if monitor is not None:  # a reading of every sensor first: a sensor without one is blocked
            end = time.monotonic() + SENSOR_WAIT
            while not loop.stop_requested:
                r = loop.step()
                view.take(r.ranges)
                if not r.connected:
                    error = loop.last_error or r.event
                    break
                if not monitor.status.stale or time.monotonic() >= end:
                    break
                time.sleep(0.02)
            if not error and monitor.status.stale:
                names = list(monitor.status.stale)
                shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
                blocked = f"no reading from {shown} within {SENSOR_WAIT:g} s (stale sensors are blocked)"
        t0 = time.monotonic()
        last = t0
        next_report = t0 + 1.0
        while not (error or blocked or loop.stop_requested) and time.monotonic() - t0 < args.seconds:
            loop.command(args.u1, args.u2)
            r = loop.step()
            now = time.monotonic()
            view.take(r.ranges)
            if not r.connected:
                error = loop.last_error or r.event
                break
            d = r.guard
            if d is not None:
                states[d.state] = states.get(d.state, 0.0) + (now - last)
                nearest = min(nearest, d.nearest)
                if d.state in (STOPPED, LATCHED):
                    at = f" (nearest obstacle {d.nearest:.2f} m)" if math.isfinite(d.nearest) else ""
                    blocked = f"{d.state}: {d.reason or 'no motion allowed'}{at}"
            last = now
            if info.protocol == "mavlink" and r.status is not None and not r.status.ready:
                left = "; ".join(r.status.faults) or f"not ready (mode {r.status.mode})"
                break
            if now >= next_report and not args.json:
                o = r.odometry
                v = f"v {o.v:+.2f} m/s  w {o.w:+.2f} rad/s" if o else "no odometry"
                g = ""
                if d is not None:
                    g = f"  guard {d.state}" + (f" ({d.nearest:.2f} m)" if math.isfinite(d.nearest) else "")
                print(f"  t {now - t0:4.1f} s  out u1 {r.u1:+.2f} u2 {r.u2:+.2f}  {v}{g}", file=sys.stderr)
                next_report += 1.0
            time.sleep(0.02)
        t_end = time.monotonic() - t0
        # stop and let the base come to rest so the final pose is the resting one
        loop.halt()
        settle_end = time.monotonic() + 2.0
        while not error and not left and time.monotonic() < settle_end:
            r = loop.step()
            view.take(r.ranges)
            if not r.connected:
                error = loop.last_error or r.event
                break
            o = r.odometry
            if o is not None and abs(o.v) < 1e-3 and abs(o.w) < 1e-3 and time.monotonic() > settle_end - 1.5:
                break
            time.sleep(0.02)
        rep = None if error else _report(cfg, base, info)
        after = _pose(base.odometry)
    finally:
        loop.shutdown()
        restore()
    if error:
        return _fail(args, f"link lost while driving, base stopped: {error}")
    if left:
        return _fail(args, f"stopped commanding after {time.monotonic() - t0:.1f} s: {left}")
    rep["pose_before"] = before
    rep["pose_after"] = after
    rep["pose"] = after
    rep["interrupted"] = loop.stop_requested
    if view.specs:
        rep["sensors"] = view.nearest(time.monotonic(), max(cfg.sensors.guard.sensor_timeout, 1.0))
    if monitor is None:
        rep["guard"] = {"enabled": False}
    else:
        rep["guard"] = {"enabled": True, "blocked": bool(blocked), "reason": blocked,
                        "states": {k: round(v, 2) for k, v in sorted(states.items())},
                        "nearest_m": None if not math.isfinite(nearest) else round(nearest, 3),
                        "invalid": monitor.status.invalid, "latched": monitor.status.latched}
    _emit(args, rep)
    if loop.stop_requested:
        return 130
    if blocked:
        print(f"omniservo base drive: blocked by the obstacle guard after {t_end:.1f} s of "
              f"{args.seconds:g} s: {blocked}", file=sys.stderr)
        return BLOCKED
    return 0
