"""The controller process: ``vision/measurement`` → servo controller → ``controller/cmd_vel``.

One controller update per measurement. The command's stamp is the frame time of the measurement it was
computed from (the driver refuses commands computed from frames older than its ``cmd_timeout``). When no
measurement arrives for the controller's ``max_measurement_age``, it is updated with none and publishes
zero (phase held) every 0.1 s. Every update also publishes ``controller/state``. The controller's speed
limits (speeds, accelerations and command resolution) are the base's (``--base-config``) when given.

A ``controller/restart`` request (:class:`~omniservo.messages.ServoRestart`) starts the phase machine
afresh toward the same goal, in whatever phase it is ("go again" after done); a request stamped more
than ``REQUEST_MAX_AGE_S`` away from this process's clock is refused with a log line. The ``restarts``
counter of the heartbeat counts the accepted ones.

The driver's ``guard/state`` (the obstacle guard's state, never its sensor data) is passed to
:meth:`controller.servo.ServoController.guard`: held for ``blocked_timeout`` s, the run ends in phase
``blocked``.
"""

from __future__ import annotations

import math
import sys
import threading

from omniservo import messages as M
from omniservo.nodes._node import Node, main_guard, parser

NAME = "controller"


def build_parser():
    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--config", default="robust", help="controller configuration (config/controller/)")
    p.add_argument("--base-config", help="base configuration: its limits replace the controller's")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a controller setting (e.g. heading_tol_deg=0.5)",
    )
    return p


def load_config(config: str, base_config: str | None, overrides: list[str] | None = None):
    """The controller configuration: file (or name), ``KEY=VALUE`` overrides, the base's limits."""
    from controller.config import SpeedLimits, config_from_dict, load_controller_config
    from omniservo.paths import resolve_config
    from robot_driver.safe_yaml import load_yaml

    limits = None
    if base_config:
        from robot_driver.models import load_base_config

        base = load_base_config(base_config)
        lim = base.limits
        limits = SpeedLimits(
            max_v=lim.max_v, max_w=lim.max_w, max_acc_v=lim.max_acc_v, max_acc_w=lim.max_acc_w,
            v_quantum=base.v_quantum, w_quantum=base.w_quantum,
        )
    if not overrides:
        return load_controller_config(config, limits=limits)
    path = resolve_config(config, "controller")
    data = load_yaml(path) or {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        data[k.strip()] = load_yaml(f"--set {k.strip()}", text=v)
    cfg = config_from_dict(data, where=f"{path} with {', '.join(overrides)}")
    return cfg.with_limits(limits) if limits is not None else cfg


def to_measurement(m: M.EpipolarMeasurement):
    from controller.types import Measurement

    return Measurement(
        stamp_ns=m.stamp,
        y1=m.y1,
        y2=m.y2,
        e_goal=tuple(m.e_goal),
        e_current=tuple(m.e_current),
        s=m.s,
        s_px=m.s_px,
        inliers=m.inliers,
        quality=m.quality,
        latency_s=m.latency_s,
    )


class ControllerCore:
    """The controller process without its bus and its loop: what the live process and a lockstep run share.

    ``on_measurement`` / ``on_restart`` take what arrived (the newest measurement wins); :meth:`step` is
    one pass of the loop at ``now_ns``: restart requests, then one update (a new measurement, or none
    when the last one is older than ``max_measurement_age``, every 0.1 s), published with
    ``send(topic, cls, **fields)``. ``log(text, level)`` says what happened; :attr:`counters` feed the
    heartbeat.
    """

    ZERO_PERIOD_NS = 100_000_000  #: ns between the zero commands while no measurement arrives

    def __init__(self, cfg, send, log) -> None:
        from controller.servo import ServoController

        self.cfg = cfg
        self.ctrl = ServoController(cfg)
        self.send = send
        self.log = log
        self.slot: M.EpipolarMeasurement | None = None
        self.restarts: list[M.ServoRestart] = []
        self.guard_state: str | None = None  #: the last guard/state, None before the first
        self.updates = 0
        self.last_meas_ns = 0
        self.last_update_ns = 0
        self.phase = ""
        self.counters: dict[str, float] = {"restarts": 0.0}

    def on_measurement(self, msg: M.EpipolarMeasurement) -> None:
        self.slot = msg

    def on_restart(self, msg: M.ServoRestart) -> None:
        self.restarts.append(msg)

    def on_guard(self, msg: M.GuardState) -> None:
        """The driver's obstacle guard state (the controller never sees the sensors themselves)."""
        self.guard_state = msg.state

    def step(self, now: int, meas: M.EpipolarMeasurement | None, asked: list[M.ServoRestart]) -> bool:
        """One pass at ``now`` (ns) with what was taken from the slot and the restart list; True if it
        updated the controller (and published a command and the state)."""
        ctrl, cfg = self.ctrl, self.cfg
        if self.guard_state is not None:
            was = ctrl.phase
            ctrl.guard(self.guard_state, now)
            if ctrl.phase is not was:
                self.log(f"blocked: the obstacle guard held the robot for {cfg.blocked_timeout:g} s "
                         f"(phase {was.value} -> {ctrl.phase.value})", 30)
        for req in asked:
            age = M.request_age_s(req, now)
            who = f"{req.source or '?'}" + (f" ({req.reason})" if req.reason else "")
            if abs(age) > M.REQUEST_MAX_AGE_S:
                self.log(f"restart from {who} refused: stamped {age:+.1f} s from now "
                         f"(more than {M.REQUEST_MAX_AGE_S:g} s)", 30)
                continue
            was = ctrl.restart()
            self.log(f"restart from {who}: phase {was.value} -> {ctrl.phase.value} "
                     f"(run {ctrl.restarts + 1})", 20)
            self.counters.update(restarts=float(ctrl.restarts), done=0.0)
        if meas is not None:
            cmd = ctrl.update(to_measurement(meas), now)
            self.last_meas_ns = now
            stamp = meas.stamp
        elif (now - self.last_meas_ns) * 1e-9 > cfg.max_measurement_age and (
            now - self.last_update_ns
        ) > self.ZERO_PERIOD_NS:
            cmd = ctrl.update(None, now)
            stamp = now
        else:
            return False
        self.last_update_ns = now
        u1 = cmd.u1 if math.isfinite(cmd.u1) else 0.0
        u2 = cmd.u2 if math.isfinite(cmd.u2) else 0.0
        self.send("controller/cmd_vel", M.VelocityCommand, stamp=stamp, u1=u1, u2=u2)
        new_phase = str(cmd.phase.value)
        self.send(
            "controller/state",
            M.ControllerState,
            stamp=now,
            phase=new_phase,
            y1=meas.y1 if meas else math.nan,
            y2=meas.y2 if meas else math.nan,
            s=meas.s if meas else math.nan,
            d_hat=float(cmd.d_hat),
            u1=u1,
            u2=u2,
            measurement_stamp=meas.stamp if meas else 0,
            reason=cmd.reason,
        )
        if new_phase != self.phase:
            self.log(f"phase {self.phase or '-'} -> {new_phase}", 20)
            self.phase = new_phase
        self.updates += 1
        self.counters.update(
            updates=self.updates,
            done=float(new_phase == "done"),
            refinements=float(getattr(ctrl, "refinements", 0)),
        )
        return True

    def take_and_step(self, now: int) -> bool:
        """Take what arrived and run :meth:`step` (a lockstep run; the live loop takes under its lock)."""
        meas, self.slot = self.slot, None
        asked, self.restarts = self.restarts, []
        return self.step(now, meas, asked)


def run(args) -> int:
    cfg = load_config(args.config, args.base_config, args.set)
    node = Node(NAME, args)
    core = ControllerCore(cfg, node.bus.send, lambda text, level: node.log(text, level=level))
    lock = threading.Lock()
    ready = threading.Event()

    def on_meas(_topic: str, msg: M.Message) -> None:
        with lock:
            core.on_measurement(msg)  # type: ignore[arg-type]
        ready.set()

    node.bus.subscribe_messages("vision/measurement", on_meas)

    def on_restart(_topic: str, msg: M.Message) -> None:
        if isinstance(msg, M.ServoRestart):
            with lock:
                core.on_restart(msg)
            ready.set()

    node.bus.subscribe_messages("controller/restart", on_restart)

    def on_guard(_topic: str, msg: M.Message) -> None:
        if isinstance(msg, M.GuardState):
            with lock:
                core.on_guard(msg)

    node.bus.subscribe_messages("guard/state", on_guard)
    node.log(f"mode {cfg.mode}, limits {cfg.limits}" + (f", overrides {args.set}" if args.set else ""))
    node.counters = core.counters
    node.heartbeat("running", force=True)
    try:
        while not node.stop.is_set():
            got = ready.wait(0.05)
            now = M.now_ns()
            meas, asked = None, []
            if got:
                with lock:
                    meas, core.slot = core.slot, None
                    asked, core.restarts = core.restarts, []
                    ready.clear()
            core.step(now, meas, asked)
            node.heartbeat()
    finally:
        node.log(f"stopping ({node.stop_reason or 'end'}) in phase {core.phase or '-'} after {core.updates} "
                 "updates")
        node.close()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
