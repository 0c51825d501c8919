"""One lockstep SIL run: the whole loop through rendered images on one simulated clock, in one process.

It runs the same component code as the live processes (see :mod:`omniservo.sil`):

* the fake omnicamera renderer (:class:`~omniservo.nodes.camera_node.CameraCore`);
* :class:`~omniservo.nodes.vision_node.VisionCore` around :class:`vision.pipeline.VisionPipeline`;
* :class:`~omniservo.nodes.controller_node.ControllerCore` around :class:`controller.servo.ServoController`;
* :class:`~omniservo.nodes.driver_node.DriverCore` around :class:`robot_driver.driver.DriverLoop` with its
  safety layer, and the real ARCOS or MAVLink driver and codec;
* the fake base's own protocol code and world (:class:`sim_hw.fake_pioneer.FakePioneer`,
  :class:`sim_hw.fake_rover.FakeRover`).

Each is a simulated process (:class:`~omniservo.lockstep.scheduler.Process`) on a
:class:`~omniservo.lockstep.simbus.SimNetwork` bus; the driver and the fake base talk over a simulated line
(:mod:`omniservo.lockstep.lines`). Nothing reads the wall clock; the timing that matters on a robot is
modelled explicitly (:class:`Timing`). The log is an MCAP file like a live run's (same topics, types,
attachments, ``run`` metadata plus ``clock: simulated`` and the timing model), with simulated stamps
(:data:`~omniservo.lockstep.scheduler.SIM_EPOCH_NS` + run time): the same scenario, start, settings and
seed give the same bytes.

What it does not model: the processes' heartbeats and supervision (the launcher's business), CPU
contention between the processes (each costs its modelled time), bus or link loss (the fault campaign's
real-time runs cover those).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omniservo import messages as M
from omniservo.launcher import Failure
from omniservo.lockstep.lines import Line, register, unregister
from omniservo.lockstep.scheduler import NS, Process, Scheduler, to_ns
from omniservo.lockstep.simbus import SimBus, SimNetwork
from omniservo.sil import GOAL, WATCHDOG, SilOptions, SilRun

__all__ = ["LockstepOptions", "LockstepRun", "Timing", "run_lockstep"]


@dataclass(frozen=True)
class Timing:
    """The timing model of a lockstep run (seconds). Defaults: what the real-time SIL measures on this
    project's loop (docs/benchmarks.md, "Loop" and "Driver"), so a lockstep run behaves like a live one."""

    camera_delay_s: float = 0.012  #: exposure → frame on the bus (SIL: render + JPEG; a camera: its delivery)
    bus_latency_s: float = 0.0005  #: one bus hop, publisher to subscriber
    vision_s: float | None = 0.013  #: decode + pipeline per frame; None: the measured CPU time of the call
    controller_s: float = 0.0005  #: measurement in → command out
    driver_period_s: float = 0.02  #: the driver loop's period (it also steps at once on a command)
    controller_period_s: float = 0.05  #: the controller's wake-up without a measurement
    serial_latency_s: float = 0.0002  #: one write to its arrival (pseudo-terminal / USB adapter)
    serial_baud: int | None = None  #: bits/s of the serial line (10 bits a byte); None: unlimited (a pty)
    udp_latency_s: float = 0.0003  #: one MAVLink datagram
    base_period_s: float = 0.01  #: the fake base's loop period (world step, timers)
    ground_truth_hz: float = 100.0  #: sim/ground_truth rate

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in ("vision_s", "serial_baud"):
                continue
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"timing {f.name}: expected a finite number >= 0, got {v!r}")
        for name in ("driver_period_s", "controller_period_s", "base_period_s", "ground_truth_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"timing {name}: must be > 0, got {getattr(self, name)!r}")
        if self.serial_baud is not None and self.serial_baud <= 0:
            raise ValueError(f"timing serial_baud: must be > 0 or None, got {self.serial_baud!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_overrides(cls, items: list[str]) -> Timing:
        """``KEY=VALUE`` overrides of the defaults (``vision_s=cpu`` for the measured CPU time)."""
        from robot_driver.safe_yaml import load_yaml

        names = {f.name for f in dataclasses.fields(cls)}
        kw: dict[str, Any] = {}
        for item in items:
            if "=" not in item:
                raise ValueError(f"--timing {item!r}: expected KEY=VALUE")
            k, v = (x.strip() for x in item.split("=", 1))
            if k not in names:
                raise ValueError(f"--timing {k!r}: unknown (expected one of {', '.join(sorted(names))})")
            if k == "vision_s" and v.lower() == "cpu":
                kw[k] = None
                continue
            val = load_yaml(f"--timing {k}", text=v)
            if k == "serial_baud" and val is not None:
                if not isinstance(val, int) or isinstance(val, bool):
                    raise ValueError(f"--timing serial_baud: expected a whole number of bits/s, got {v!r}")
            kw[k] = val
        return cls(**kw)


@dataclass
class LockstepOptions(SilOptions):
    """:class:`omniservo.sil.SilOptions` plus the run's seed and timing model."""

    seed: int | None = None  #: world slip and camera noise seed; None: the scenario's own
    timing: Timing = field(default_factory=Timing)
    wall_limit_s: float | None = None  #: a campaign's per-run limit (checked by the caller's executor)


class _Ticker:
    """A process loop that wakes every ``period`` s and at once when kicked (a message arrived)."""

    def __init__(self, proc: Process, period_s: float, body: Callable[[], None],
                 next_wake: Callable[[int], int] | None = None) -> None:
        self.proc = proc
        self.period_ns = to_ns(period_s)
        self.body = body
        self.next_wake = next_wake
        self._ev = None
        self.on = True

    def _fire(self) -> None:
        if not self.on:
            return
        self._ev = None
        self.body()
        self._arm()

    def _arm(self) -> None:
        if not self.on:
            return
        if self._ev is not None:
            self._ev.cancel()
        now = self.proc.scheduler.t_ns
        t = now + self.period_ns
        if self.next_wake is not None:
            t = min(t, max(now + 1, self.next_wake(now)))  # never again at the same instant
        self._ev = self.proc.at(t, self._fire)

    def start(self, first_s: float = 0.0) -> None:
        self._ev = self.proc.after(first_s, self._fire)

    def kick(self) -> None:
        """Wake now (after the events already due now)."""
        if not self.on:
            return
        if self._ev is not None:
            self._ev.cancel()
        self._ev = self.proc.at(self.proc.scheduler.t_ns, self._fire)

    def stop(self) -> None:
        self.on = False
        if self._ev is not None:
            self._ev.cancel()


class LockstepRun(SilRun):
    """One lockstep run (see the module docstring); ``run()`` returns the same summary as :class:`SilRun`."""

    def __init__(self, opts: LockstepOptions, progress: Callable[[str], None] | None = None):
        self.sched = Scheduler()
        self.clock = self.sched
        super().__init__(opts, progress)
        self.opts: LockstepOptions = opts
        self._counters: dict[str, dict[str, float]] = {}
        self.failures: list[Failure] = []
        #: what a campaign needs to say why a run failed: phase changes (t, phase, distance to the goal),
        #: measurement qualities (t, quality), the driver's state every 0.5 s (t, state)
        self.trace: dict[str, list] = {"phases": [], "qualities": [], "driver": []}

    # -- identity: the same run gives the same id (the id is in the log) --------------------------
    def make_run_id(self) -> str:
        o = self.opts
        key = json.dumps(
            {
                "scenario": o.scenario, "base": o.base, "start": list(o.start) if o.start else None,
                "controller": o.controller, "controller_set": list(o.controller_set),
                "vision_config": o.vision_config, "vision_set": list(o.vision_set),
                "frame_rate": o.frame_rate, "frame_format": o.frame_format, "jpeg_quality": o.jpeg_quality,
                "seed": o.seed, "timing": o.timing.to_dict(),  # type: ignore[attr-defined]
                "guard": o.guard, "timeout": o.timeout, "settle_s": o.settle_s,
            },
            sort_keys=True,
        )
        return "lockstep-" + hashlib.sha256(key.encode()).hexdigest()[:12]

    def counter(self, process: str, key: str) -> float:
        return float(self._counters.get(process, {}).get(key, 0.0))

    # -- building the run -----------------------------------------------------------------------
    def _scenario_for_run(self):
        sc = self.scenario
        o = self.opts
        world = dataclasses.replace(sc.world, start_pose=tuple(self.start))
        sensor = dict(sc.camera_sensor)
        if o.seed is not None:
            world = dataclasses.replace(world, seed=int(o.seed))
            sensor["seed"] = int(o.seed)
        return world, sensor

    def _build(self) -> None:
        import cv2

        from omniservo.nodes.camera_node import CameraCore
        from omniservo.nodes.controller_node import ControllerCore, load_config
        from omniservo.nodes.vision_node import VisionCore, build_pipeline, pipeline_settings
        from omniservo.recorder import McapLogWriter, _media_type
        from sim_hw.camera_faults import CameraFaultInjector
        from sim_hw.omnicam import OmniRenderer
        from sim_hw.world import DiffDriveWorld

        cv2.setNumThreads(1)  # one simulated process at a time on one core
        o, f, sc, sched = self.opts, self.files, self.scenario, self.sched
        tm: Timing = o.timing
        net = SimNetwork(sched, self.run_id, latency_s=tm.bus_latency_s)
        self.net = net

        # the log: every topic, as the recorder process writes it
        self.writer = McapLogWriter(self.out / "run.mcap", flush_period=1.0, clock=sched)
        meta = {
            "run_id": self.run_id, "scenario": sc.name, "base": o.base,
            "start": json.dumps(list(self.start)), "clock": "simulated", "sim_epoch_ns": str(sched.epoch_ns),
            "seed": "" if o.seed is None else str(o.seed),
            "timing": json.dumps(tm.to_dict(), sort_keys=True),
        }
        self.writer.metadata("run", meta)
        for name, key in (("scenario.yaml", "scenario"), ("camera.yaml", "camera"),
                          ("controller.yaml", "controller"), ("base.yaml", "base"),
                          ("goal.png", "goal_image"), ("run.yaml", "run"), ("vision.yaml", "vision")):
            p = Path(f[key])
            self.writer.attach(name, p.read_bytes(), _media_type(p))
        self.writer.maybe_flush(force=True)
        rec = net.session("recorder")
        rec.subscribe("**", self.writer.write_received)

        # the world and the fake base
        world_cfg, sensor = self._scenario_for_run()
        self.world = DiffDriveWorld(world_cfg)
        self.p_base = sched.process("simbase")
        self._build_base(world_cfg)

        # ground truth (the simbase process) and the run's own view of it
        gt_bus = net.session("simbase", self.p_base)
        self.gt_bus = gt_bus
        self._gt_n = 0
        self.p_base.every(1.0 / tm.ground_truth_hz, self._publish_gt)

        # the camera
        self.p_cam = sched.process("camera")
        renderer = OmniRenderer(sc.camera_path(), sc.scene(), **sensor)
        self.camera = CameraCore(renderer, CameraFaultInjector(sc.fault_config()), o.frame_format,
                                 o.jpeg_quality)
        self._counters["camera"] = self.camera.counters
        cam_bus = net.session("camera", self.p_cam)
        self.cam_bus = cam_bus
        rate = o.frame_rate or sc.frame_rate
        self.p_cam.every(1.0 / rate, self._expose)

        # the vision
        self.p_vis = sched.process("vision")
        settings = pipeline_settings(o.vision_config, list(o.vision_set))
        # no worker thread: the next frame does the deferred re-match first (the same numbers)
        settings["match_in_background"] = False
        pipeline, _rec = build_pipeline(f["goal_dir"], settings)
        vis_bus = net.session("vision", self.p_vis)
        self.vision = VisionCore(pipeline, vis_bus.publish, self._logger(vis_bus, "vision"), clock=sched)
        self.vision.next_seq = vis_bus.next_seq
        self._counters["vision"] = self.vision.counters
        self._vis_busy = False
        vis_bus.subscribe_messages("camera/image", self._on_frame)
        vis_bus.subscribe_messages("base/odom", lambda _t, m: self.vision.on_odom(m))  # type: ignore[arg-type]

        # the controller
        self.p_ctl = sched.process("controller")
        ctl_bus = net.session("controller", self.p_ctl)
        cfg = load_config(str(f["controller"]), str(f["base"]), list(o.controller_set))
        delay = tm.controller_s

        def ctl_send(topic, cls, **fields):
            self.p_ctl.after(delay, lambda: ctl_bus.send(topic, cls, **fields), timer=False)

        self.controller = ControllerCore(cfg, ctl_send, self._logger(ctl_bus, "controller"))
        self._counters["controller"] = self.controller.counters
        self.ctl_ticker = _Ticker(self.p_ctl, tm.controller_period_s,
                                  lambda: self.controller.take_and_step(sched.time_ns()))
        ctl_bus.subscribe_messages("vision/measurement", self._on_measurement)
        ctl_bus.subscribe_messages("controller/restart", self._on_restart)
        ctl_bus.subscribe_messages("guard/state", self._on_guard)

        # the driver
        self.p_drv = sched.process("driver")
        self.drv_bus = net.session("driver", self.p_drv)
        self.driver_core = None
        self.drv_bus.subscribe_messages("controller/cmd_vel", self._on_cmd)
        self.drv_bus.subscribe_messages("estop", self._on_estop)

        # the run's own view (as SilRun follows a live run)
        mon = net.session("monitor")
        mon.subscribe_messages("controller/state", self._on_state)
        mon.subscribe_messages("sim/ground_truth", self._on_gt)

    def _logger(self, bus: SimBus, node: str):
        def log(text: str, level: int = 20) -> None:
            bus.log(node, text, level)
            self.log_lines.append(f"[{self.sched.t:8.3f} s] {node}: {text}")

        return log

    def _build_base(self, world_cfg) -> None:
        o, sched, tm = self.opts, self.sched, self.opts.timing
        name = f"{self.run_id}-base"
        base_log = self._logger(self.net.session("simbase-log", self.p_base), "simbase")
        self.base_ticker: _Ticker | None = None
        if o.base == "pioneer":
            from sim_hw.fake_pioneer import FakePioneer

            line = Line(sched, name, latency_s=tm.serial_latency_s, baud=tm.serial_baud,
                        on_arrival=lambda: self.base_ticker.kick() if self.base_ticker else None,
                        base_process=self.p_base, description=f"lockstep serial line {name}")
            register(name, line)
            self.line = line
            from sim_hw.scene import Scene
            from sim_hw.sonar import Obstacles

            sc = self.scenario
            floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
            fake = FakePioneer(self.world, sc.base, links=[line.base], watchdog=WATCHDOG["pioneer"],
                               clock=sched, log=lambda m: base_log(f"fake pioneer: {m}"),
                               obstacles=Obstacles.from_scene(floor, sc.obstacles), seed=world_cfg.seed)
            fake.begin()
            self.fake = fake
            self.base_ticker = _Ticker(self.p_base, tm.base_period_s, fake.tick,
                                       next_wake=lambda now: math.ceil(fake._next_sip * NS))
            self.base_ticker.start()
            self.port = f"lockstep://{name}"
        else:
            from sim_hw.fake_rover import FakeRover

            line = Line(sched, name, latency_s=tm.udp_latency_s, datagrams=True,
                        on_arrival=lambda: self.base_ticker.kick() if self.base_ticker else None,
                        base_process=self.p_base, description=f"lockstep datagram link {name}")
            register(name, line)
            self.line = line
            sc = self.scenario
            # as the SIL's simbase: the scenario's rover_boot, else the rover arms 0.2 s after power-on
            boot = {"boot": sc.rover_boot} if sc.rover_boot is not None else {"ready_delay": 0.2}
            from sim_hw.scene import Scene
            from sim_hw.sonar import Obstacles

            floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
            fake = FakeRover(self.world, links=[line.base], clock=sched,
                             log=lambda m: base_log(f"fake rover: {m}"), **boot,
                             obstacles=Obstacles.from_scene(floor, sc.obstacles), seed=world_cfg.seed)
            fake.begin()
            self.fake = fake
            self.base_ticker = _Ticker(self.p_base, tm.base_period_s, fake.tick)
            self.base_ticker.start()
            self.port = f"lockstep://{name}"

    # -- the processes' events --------------------------------------------------------------------
    def _publish_gt(self) -> None:
        if hasattr(self.fake, "_advance"):
            self.fake._advance()  # the world at this instant
        w = self.world
        x, y, th = w.true_pose
        v, om = w.true_velocity
        vt, wt = w.target_velocity
        self.gt_bus.send("sim/ground_truth", M.GroundTruth, stamp=self.sched.time_ns(), x=x, y=y, theta=th,
                         v=v, w=om, v_target=vt, w_target=wt)
        self._gt_n += 1

    def _expose(self) -> None:
        if hasattr(self.fake, "_advance"):
            self.fake._advance()
        x, y, th = self.world.true_pose
        stamp = self.sched.time_ns()
        data = self.camera.frame((x, y, th), stamp, self._logger(self.cam_bus, "camera"))
        if data is not None:
            fmt = self.camera.format
            self.p_cam.after(self.opts.timing.camera_delay_s, lambda: self.cam_bus.send(
                "camera/image", M.Frame, stamp=stamp, format=fmt, data=data), timer=False)

    def _on_frame(self, _t: str, msg: M.Message) -> None:
        self.vision.on_frame(msg)
        if not self._vis_busy:
            self.sched.at(self.sched.t_ns, self._vision_start, process=self.p_vis)

    def _vision_start(self) -> None:
        if self._vis_busy:
            return
        frame = self.vision.take()
        if frame is None:
            return
        core = self.vision
        if not core.admit(frame):
            return self._vision_next()
        age = (self.sched.time_ns() - frame.stamp) * 1e-9
        img = core.decode(frame)
        if img is None:
            return self._vision_next()
        meas, cpu, wall = core.process(img, frame.stamp)
        took = self.opts.timing.vision_s
        if took is None:
            took = cpu
        self._vis_busy = True

        def done() -> None:
            self._vis_busy = False
            core.publish(meas, frame.stamp, age, 0.0, cpu, took)
            self._trace_measurement(meas.quality)
            self._vision_next()

        self.p_vis.after(took, done, timer=False)

    def _vision_next(self) -> None:
        if self.vision.slot is not None and not self._vis_busy:
            self.sched.at(self.sched.t_ns, self._vision_start, process=self.p_vis)

    def _on_measurement(self, _t: str, msg: M.Message) -> None:
        self.controller.on_measurement(msg)  # type: ignore[arg-type]
        self.ctl_ticker.kick()

    def _on_restart(self, _t: str, msg: M.Message) -> None:
        if isinstance(msg, M.ServoRestart):
            self.controller.on_restart(msg)
            self.ctl_ticker.kick()

    def _on_guard(self, _t: str, msg: M.Message) -> None:
        if isinstance(msg, M.GuardState):
            self.controller.on_guard(msg)

    def _on_cmd(self, _t: str, msg: M.Message) -> None:
        if self.driver_core is not None:
            self.driver_core.cmd_slot = msg  # type: ignore[assignment]
            self.drv_ticker.kick()

    def _on_estop(self, _t: str, msg: M.Message) -> None:
        if self.driver_core is not None:
            self.driver_core.estop_slot = msg  # type: ignore[assignment]
            self.drv_ticker.kick()

    def _driver_connect(self) -> None:
        from omniservo.nodes.driver_node import DriverCore, make_loop, open_base

        log = self._logger(self.drv_bus, "driver")
        cfg, base = open_base(str(self.files["base"]), self.port, None, clock=self.sched)
        self.base_cfg = cfg
        self.driver_base = base
        info = base.connect(timeout=10.0)
        log(f"connected: {info.protocol} {info.name} {info.robot_class} {info.subclass}; limits {cfg.limits}")
        loop = make_loop(base, cfg, 0.5, not self.opts.guard, log, clock=self.sched)
        self.driver_loop = loop
        core = DriverCore(loop, info, self.drv_bus.send, log, clock=self.sched, sensors=cfg.sensors)
        self._counters["driver"] = core.counters
        self.drv_ticker = _Ticker(self.p_drv, self.opts.timing.driver_period_s, core.take_and_step)
        self.driver_core = core
        self.drv_ticker.start()

    # -- following the run (SilRun's callbacks, on simulated time) ---------------------------------
    def _on_state(self, t: str, m: M.Message) -> None:
        was = self.state.phase
        super()._on_state(t, m)
        assert isinstance(m, M.ControllerState)
        if m.phase != was:
            self.trace["phases"].append((round(self.sched.t, 3), m.phase, round(self.state.distance, 4)))

    def _trace_measurement(self, quality: str) -> None:
        self.trace["qualities"].append((round(self.sched.t, 3), quality))

    def _trace_driver(self) -> None:
        core = self.driver_core
        if core is not None:
            self.trace["driver"].append((round(self.sched.t, 3), core.state))

    def _emit_progress(self) -> None:
        if self.progress_cb is None:
            return
        with self._lock:
            self.state.t = self.sched.t
            from omniservo.sil import format_progress

            line = format_progress(self.state)
        self.progress_cb(line)

    # -- the run --------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        if not hasattr(self, "files"):
            self.prepare()
        o, sched = self.opts, self.sched
        self.log_lines: list[str] = []
        failure: Failure | None = None
        outcome = ""
        self._build()
        self.p_drv.at(0, self._driver_connect, timer=False)
        self.ctl_ticker.start()
        self.sched.process("monitor").every(0.5, self._trace_driver, first_s=0.5)
        t_run = 0.0
        end_ns = to_ns(o.timeout)
        step_ns = to_ns(0.02)
        next_progress = 0
        try:
            while True:
                t = min(sched.t_ns + step_ns, end_ns)
                sched.run_until(t)
                if sched.failures:
                    proc, err, tb = sched.failures[0]
                    failure = Failure(proc, f"raised {err}", tb)
                    break
                if self.done_at is not None and sched.t - self.done_at >= o.settle_s:
                    outcome = "done"
                    break
                if self.state.phase == "blocked":  # the obstacle guard held it too long
                    outcome = "blocked"
                    break
                if sched.t_ns >= end_ns:
                    outcome = f"timeout after {o.timeout:g} s in phase {self.state.phase}"
                    break
                if sched.t_ns >= next_progress:
                    self._emit_progress()
                    next_progress = sched.t_ns + to_ns(0.2)
            self._emit_progress()
        except KeyboardInterrupt:
            outcome = "interrupted (Ctrl-C)"
            self.interrupted = True
        finally:
            self.stop_lines = self._stop(failure)
            self.final_gt = self.gt
        self.failure = failure
        self.outcome = outcome if failure is None else str(failure)
        self.interrupted = getattr(self, "interrupted", False)
        summary = self.summary(t_run)
        summary["clock"] = "simulated"
        summary["sim_time_s"] = sched.t
        summary["seed"] = o.seed
        summary["timing"] = o.timing.to_dict()
        (self.out / "run.log").write_text("\n".join(self.log_lines) + "\n")
        return self.write_summary(summary)

    def _stop(self, failure: Failure | None) -> list[str]:
        """Stop as the launcher does: the driver first (zero, then close the base), then the rest; the log
        goes on until the robot stands still (or 3 s), and is finished last."""
        sched = self.sched
        lines: list[str] = []
        sched.stopped = False
        self.ctl_ticker.stop()
        if failure is not None and failure.process == "driver":
            # the base is on its own: its watchdog stops it, and the log shows it
            sched.run_until(sched.t_ns + to_ns(WATCHDOG[self.opts.base] + 1.0))
        core = self.driver_core
        if core is not None and not self.p_drv.failed:
            self.drv_ticker.stop()

            def shutdown() -> None:
                self.driver_loop.shutdown()
                core.state = "stopped"

            self.p_drv.at(sched.t_ns, shutdown, timer=False)
            lines.append(f"driver: base stopped and closed after {core.sends} sends, "
                         f"{core.commands} commands")
        t_stop = sched.t_ns
        limit = t_stop + to_ns(3.0)
        while sched.t_ns < limit:
            sched.run_until(sched.t_ns + to_ns(0.05))
            v, w = self.world.true_velocity
            if sched.t_ns - t_stop >= to_ns(0.2) and abs(v) < 1e-4 and abs(w) < 1e-4:
                break
        v, w = self.world.true_velocity
        if abs(v) < 1e-4 and abs(w) < 1e-4:
            self.standstill_s = (sched.t_ns - t_stop) / NS
            lines.append(f"base: stood still {self.standstill_s:.2f} s after the driver stopped")
        else:
            self.standstill_s = None
            lines.append(f"base: still moving {(sched.t_ns - t_stop) / NS:.2f} s after the driver stopped")
        self.writer.close()
        unregister(f"{self.run_id}-base")
        lines.append(f"recorder: log closed: {self.writer.count} messages")
        return lines


def run_lockstep(opts: LockstepOptions, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Prepare and run one lockstep run; the summary (see :meth:`omniservo.sil.SilRun.summary`)."""
    run = LockstepRun(opts, progress)
    run.prepare()
    return run.run()


__all__ += ["GOAL"]
