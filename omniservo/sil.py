"""One software-in-the-loop run end to end: fake base + fake camera + vision + controller + driver + recorder.

:class:`SilRun` prepares the run folder (goal folder rendered at the goal pose, the configuration files),
starts the processes through the :class:`~omniservo.launcher.Launcher`, follows the run on the bus
(controller phase, outputs, ground truth) until the controller is done, a process fails, or the time
runs out, stops everything in order, and sums up from the ground truth. Everything runs in real time on
the wall clock (the paper's Section VI start takes about 12 s of servoing with the Pioneer limits).

Run folder (``out_dir``)::

    run.mcap           the log (every topic, attachments: scenario, camera, controller, base, goal image,
                       the run's settings, the vision settings)
    goal/              the goal folder the vision process used
    <process>.log      each process's stdout and stderr
    summary.json       the summary
    report/            the report (PNG figures + index.html), when made
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omniservo import messages as M
from omniservo.bus import new_run_id
from omniservo.launcher import Failure, Launcher, ProcSpec
from omniservo.paths import resolve_config
from robot_driver.clock import WALL, Clock

GOAL = (0.0, 0.0, math.pi / 2)
BASES = {"pioneer": None, "mavlink": "ardurover"}  #: base kind -> base configuration (pioneer: scenario's)
_PIONEER_CONFIGS = {
    "p3dx": "pioneer3dx",
    "p3at": "pioneer3at",
    "p2dx": "pioneer2dx",
    "p2de": "pioneer2de",
    "p2df": "pioneer2df",
    "p2ce": "pioneer2ce",
    "p2d8": "pioneer2d8",
}
#: Controller overrides for every SIL run (``--set KEY=VALUE`` of the controller process). Empty: SIL runs
#: the controller configuration as it ships; the controller takes the base's speed, acceleration and
#: command-resolution limits from the base configuration itself.
SIL_CONTROLLER_SET: tuple[str, ...] = ()
WATCHDOG = {"pioneer": 2.0, "mavlink": 3.0}  #: s, the fake bases' own watchdogs
STANDSTILL_WAIT = 5.0  #: s: after the driver stopped, record until the robot stands still, at most this long


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class SilOptions:
    """What to run. Tolerances decide ``reached``: position (m) and heading (deg) error at the end."""

    scenario: str = "paper_section6"
    base: str = "pioneer"  #: "pioneer" (ARCOS on a pty) or "mavlink" (UDP)
    start: tuple[float, float, float] | None = None  #: m, m, rad; None = the scenario's
    out_dir: str | None = None  #: None = runs/<run_id>
    controller: str = "robust"
    #: Controller overrides (KEY=VALUE), none by default.
    controller_set: list[str] = field(default_factory=lambda: list(SIL_CONTROLLER_SET))
    vision_config: str | None = None
    vision_set: list[str] = field(default_factory=list)
    timeout: float = 120.0  #: s of running before the run counts as failed
    pos_tol: float = 0.02  #: m
    heading_tol_deg: float = 1.0  #: deg
    settle_s: float = 1.0  #: s after "done" before stopping (the robot comes to rest)
    report: bool = True
    frame_rate: float | None = None  #: Hz; None = the scenario's
    frame_format: str = "jpeg"  #: camera frames on the bus and in the log: "jpeg" or "png" (lossless)
    jpeg_quality: int = 90  #: 1-100, for frame_format "jpeg"
    viz: bool = False  #: a Foxglove WebSocket live view while it runs (omniservo.viz)
    viz_port: int = 8765
    kill_after: tuple[str, float] | None = None  #: (process, s after running): SIGKILL it (fault tests)
    guard: bool = True  #: the driver's obstacle guard; False passes --no-guard (the driver warns)


@dataclass
class Progress:
    """What the run looks like now (for the live line)."""

    t: float = 0.0  #: s since running
    phase: str = "-"
    y1: float = math.nan
    y2: float = math.nan
    s: float = math.nan
    d_hat: float = math.nan
    distance: float = math.nan  #: m, true distance to the goal


def format_progress(p: Progress) -> str:
    def f(v: float, fmt: str) -> str:
        return format(v, fmt) if math.isfinite(v) else "   -  "

    return (
        f"[{p.t:6.1f} s] {p.phase:<7} y1 {f(p.y1, '+.3f')}  y2 {f(p.y2, '+.3f')}  s {f(p.s, '+.4f')}  "
        f"d̂ {f(p.d_hat, '.2f')} m  goal {f(p.distance, '.3f')} m"
    )


class SilRun:
    """One SIL run (see the module docstring). ``progress(line)`` is called about 5 times a second."""

    clock: Clock = WALL  #: the time the run is followed by (a lockstep run's is simulated)

    def __init__(self, opts: SilOptions, progress: Callable[[str], None] | None = None):
        self.opts = opts
        self.progress_cb = progress
        self.run_id = self.make_run_id()
        self.out = Path(opts.out_dir) if opts.out_dir else Path("runs") / self.run_id
        self.state = Progress()
        self._lock = threading.Lock()
        self.gt: M.GroundTruth | None = None
        self.gt_first: M.GroundTruth | None = None
        self.path_m = 0.0
        self.done_at: float | None = None
        self.first_motion: float | None = None
        self.kill_ns: int | None = None
        self.launcher: Launcher | None = None

    def make_run_id(self) -> str:
        return new_run_id() + f"-{os.urandom(2).hex()}"

    def counter(self, process: str, key: str) -> float:
        """A process's heartbeat counter (0 when it never reported it)."""
        assert self.launcher is not None
        return self.launcher.counter(process, key)

    # -- preparation ------------------------------------------------------------------------------
    def prepare(self) -> dict[str, Path]:
        """Run folder, goal folder (rendered at the goal pose), the configuration files; returns them."""
        import yaml

        from sim_hw.omnicam import OmniRenderer
        from sim_hw.scenario import load_scenario
        from vision.camera import load_calibration
        from vision.goal import save_goal

        o = self.opts
        if o.base not in BASES:
            raise ValueError(f"--base {o.base!r}: expected one of {', '.join(BASES)}")
        sc = load_scenario(o.scenario)
        self.scenario = sc
        self.out.mkdir(parents=True, exist_ok=True)
        start = tuple(float(v) for v in (o.start if o.start is not None else sc.start))
        if o.start is not None:
            probe = sc.scene()
            if not probe.contains_free(start[0], start[1], 0.3):
                raise ValueError(f"--start {start}: not free floor at least 0.3 m from the walls and objects")
        self.start = start
        cam_path = sc.camera_path()
        renderer = OmniRenderer(cam_path, sc.scene())
        goal_img = renderer.render(GOAL)
        goal_dir = save_goal(
            self.out / "goal",
            goal_img,
            load_calibration(cam_path),
            pose=GOAL,
            source=f"sim: {sc.name} rendered at the goal pose",
            overwrite=True,
        )
        base_cfg = BASES[o.base] or _PIONEER_CONFIGS.get(sc.base, "pioneer3dx")
        files = {
            "scenario": Path(sc.source),
            "camera": cam_path,
            "controller": resolve_config(o.controller, "controller"),
            "base": resolve_config(base_cfg, "bases"),
            "goal_dir": goal_dir,
            "goal_image": goal_dir / "image.png",
        }
        run_yaml = self.out / "run.yaml"
        run_yaml.write_text(
            yaml.safe_dump(
                {
                    "run_id": self.run_id,
                    "scenario": sc.name,
                    "base": o.base,
                    "start": list(start),
                    "controller": str(files["controller"].name),
                    "base_config": str(files["base"].name),
                    "pos_tol_m": o.pos_tol,
                    "heading_tol_deg": o.heading_tol_deg,
                },
                sort_keys=False,
            )
        )
        files["run"] = run_yaml
        # the vision settings as the vision process reads them (its --config and --set), attached to the
        # log so that ``omniservo replay LOG --rerun vision`` runs the pipeline as it ran live
        from omniservo.nodes.vision_node import pipeline_settings

        vision_yaml = self.out / "vision.yaml"
        settings = pipeline_settings(o.vision_config, o.vision_set)
        vision_yaml.write_text(yaml.safe_dump(settings, sort_keys=False))
        files["vision"] = vision_yaml
        self.files = files
        return files

    def specs(self) -> list[ProcSpec]:
        o, f, out = self.opts, self.files, self.out
        scen = str(f["scenario"])
        start = [repr(v) for v in self.start]
        if o.base == "pioneer":
            link = str(out / "pioneer.tty")
            base_args = ["--pioneer-link", link]
            port = link
        else:
            import socket

            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                udp = s.getsockname()[1]
            base_args = ["--udp-port", str(udp)]
            port = f"udpout:127.0.0.1:{udp}"
        rec = [
            "--out",
            str(out / "run.mcap"),
            "--meta",
            f"scenario={self.scenario.name}",
            "--meta",
            f"base={o.base}",
            "--meta",
            f"start={json.dumps(list(self.start))}",
        ]
        for name, key in (
            ("scenario.yaml", "scenario"),
            ("camera.yaml", "camera"),
            ("controller.yaml", "controller"),
            ("base.yaml", "base"),
            ("goal.png", "goal_image"),
            ("run.yaml", "run"),
            ("vision.yaml", "vision"),
        ):
            rec += ["--attach", f"{name}={f[key]}"]
        vision = ["--goal", str(f["goal_dir"])]
        if o.vision_config:
            vision += ["--config", o.vision_config]
        for s_ in o.vision_set:
            vision += ["--set", s_]
        return [
            ProcSpec("recorder", "omniservo.nodes.recorder_node", rec),
            ProcSpec(
                "simbase",
                "omniservo.nodes.simbase_node",
                ["--scenario", scen, "--base", o.base, "--start", *start, *base_args],
            ),
            ProcSpec("camera", "omniservo.nodes.camera_node",
                     ["--scenario", scen, "--format", o.frame_format, "--jpeg-quality", str(o.jpeg_quality)]
                     + (["--rate", str(o.frame_rate)] if o.frame_rate else [])),
            ProcSpec("vision", "omniservo.nodes.vision_node", vision),
            ProcSpec(
                "controller",
                "omniservo.nodes.controller_node",
                [
                    "--config",
                    str(f["controller"]),
                    "--base-config",
                    str(f["base"]),
                    *[a for kv in o.controller_set for a in ("--set", kv)],
                ],
            ),
            ProcSpec("driver", "omniservo.nodes.driver_node", ["--base", str(f["base"]), "--port", port]
                     + ([] if o.guard else ["--no-guard"])),
        ]

    # -- following the run ----------------------------------------------------------------------
    def _on_state(self, _t: str, m: M.Message) -> None:
        assert isinstance(m, M.ControllerState)
        with self._lock:
            st = self.state
            st.phase, st.d_hat = m.phase, m.d_hat
            if math.isfinite(m.y1):
                st.y1, st.y2, st.s = m.y1, m.y2, m.s
            if m.phase == "done" and self.done_at is None:
                self.done_at = self.clock.monotonic()
            if self.first_motion is None and (m.u1 != 0.0 or m.u2 != 0.0):
                self.first_motion = self.clock.monotonic()

    def _on_gt(self, _t: str, m: M.Message) -> None:
        assert isinstance(m, M.GroundTruth)
        with self._lock:
            if self.gt is not None:
                self.path_m += math.hypot(m.x - self.gt.x, m.y - self.gt.y)
            else:
                self.gt_first = m
            self.gt = m
            self.state.distance = math.hypot(m.x, m.y)

    def _emit(self, t0: float | None) -> None:
        if self.progress_cb is None:
            return
        with self._lock:
            if t0 is not None:
                self.state.t = self.clock.monotonic() - t0
            line = format_progress(self.state)
        self.progress_cb(line)

    def _wait_standstill(self) -> str:
        """After the driver has stopped: keep the rest (and the recorder) running until the fake base's
        ground truth stands still (the driver, publisher of the odometry, is gone by then), at most
        STANDSTILL_WAIT s, so the log shows the robot decelerating. Sets ``standstill_s``."""
        t0 = time.monotonic()
        self.standstill_s: float | None = None
        while time.monotonic() - t0 < STANDSTILL_WAIT:
            with self._lock:
                g = self.gt
            if g is not None and abs(g.v) < 1e-3 and abs(g.w) < 1e-3 and g.stamp > M.now_ns() - 300_000_000:
                self.standstill_s = time.monotonic() - t0
                return f"base: stood still {self.standstill_s:.2f} s after the driver stopped"
            time.sleep(0.02)
        return f"base: still moving {STANDSTILL_WAIT:g} s after the driver stopped"

    # -- the run --------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Prepare, launch, follow, stop, sum up (and report). Returns the summary (see :meth:`summary`)."""
        if not hasattr(self, "files"):
            self.prepare()
        o = self.opts
        failure: Failure | None = None
        outcome = ""
        interrupted = False
        t_run = None
        lines: list[str] = []
        with Launcher(self.run_id, self.out) as la:
            self.launcher = la
            la.bus.subscribe_messages("controller/state", self._on_state)
            la.bus.subscribe_messages("sim/ground_truth", self._on_gt)
            viz = None
            if o.viz:
                from omniservo.viz import LiveView

                viz = LiveView(self.run_id, la.endpoint, port=o.viz_port, base=str(self.files["base"]))
                if self.progress_cb is not None:
                    self.progress_cb(f"live view: connect Foxglove to {viz.url}")
            try:
                # the rendered camera shows the pose of the moment: a frame before the vision process
                # runs loses nothing, so it starts with the others (camera last is for real sources)
                failure = la.start_all(self.specs(), last=())
                if failure is None:
                    t_run = time.monotonic()
                    last_emit = 0.0
                    while True:
                        now = time.monotonic()
                        failure = la.check()
                        if failure is not None:
                            break
                        if self.done_at is not None and now - self.done_at >= o.settle_s:
                            outcome = "done"
                            break
                        if self.state.phase == "blocked":  # the obstacle guard held it too long
                            outcome = "blocked"
                            break
                        if now - t_run > o.timeout:
                            outcome = f"timeout after {o.timeout:g} s in phase {self.state.phase}"
                            break
                        if o.kill_after and self.kill_ns is None and now - t_run >= o.kill_after[1]:
                            victim = la.procs[o.kill_after[0]]
                            self.kill_ns = M.now_ns()
                            os.kill(victim.popen.pid, signal.SIGKILL)
                        if now - last_emit >= 0.2:
                            self._emit(t_run)
                            last_emit = now
                        time.sleep(0.02)
                    self._emit(t_run)
            except KeyboardInterrupt:
                interrupted = True
                outcome = "interrupted (Ctrl-C)"
            finally:
                if failure is not None and failure.process == "driver":
                    # The base is on its own now: leave the fake base running for its watchdog, as a
                    # real robot would be, so the log shows the watchdog stopping it.
                    time.sleep(WATCHDOG[o.base] + 1.0)
                lines = la.stop(str(failure) if failure else outcome, after_driver=self._wait_standstill)
                self.final_gt = self.gt
                if viz is not None:
                    viz.close()
        self.failure = failure
        self.outcome = outcome if failure is None else str(failure)
        self.interrupted = interrupted
        self.stop_lines = lines
        summary = self.summary(t_run)
        return self.write_summary(summary)

    def write_summary(self, summary: dict[str, Any]) -> dict[str, Any]:
        """``summary.json`` written before the report (which shows it) and again after, with the report's
        path (or why there is none); returns ``summary``."""
        (self.out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
        if self.opts.report and (self.out / "run.mcap").exists():
            try:
                from omniservo.report import make_report

                summary["report"] = str(make_report(self.out / "run.mcap", self.out / "report"))
            except Exception as e:  # the summary stands without the pictures; say why
                summary["report"] = None
                summary["report_error"] = f"{type(e).__name__}: {e}"
        (self.out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
        return summary

    def summary(self, t_run: float | None) -> dict[str, Any]:
        c = self.counter
        gt = self.final_gt
        pos_err = math.hypot(gt.x, gt.y) if gt else math.nan
        head_err = abs(wrap(gt.theta - math.pi / 2)) if gt else math.nan
        done = self.done_at is not None
        end = self.done_at if done else self.clock.monotonic()
        t0 = self.first_motion if self.first_motion is not None else t_run
        reached = bool(
            done
            and self.failure is None
            and pos_err <= self.opts.pos_tol
            and head_err <= math.radians(self.opts.heading_tol_deg)
        )
        out: dict[str, Any] = {
            "reached": reached,
            "final_position_error_m": pos_err,
            "final_heading_error_rad": head_err,
            "final_heading_error_deg": math.degrees(head_err) if gt else math.nan,
            "time_s": (end - t0) if t0 is not None else math.nan,
            "path_length_m": self.path_m,
            "frames_processed": int(c("vision", "frames_processed")),
            "frames_dropped": int(c("vision", "frames_dropped") + c("camera", "dropped")),
            "frames_rendered": int(c("camera", "frames")),
            "commands_sent": int(c("driver", "commands_sent")),
            "controller_updates": int(c("controller", "updates")),
            "final_pose": [gt.x, gt.y, gt.theta] if gt else None,
            "start": list(self.start),
            "phase": self.state.phase,
            "outcome": self.outcome,
            "blocked": self.outcome == "blocked",
            "standstill_s": getattr(self, "standstill_s", None),
            "failure": None
            if self.failure is None
            else {
                "process": self.failure.process,
                "reason": self.failure.reason,
                "log_tail": self.failure.log_tail,
            },
            "stop": self.stop_lines,
            "kill_ns": self.kill_ns,
            "scenario": self.scenario.name,
            "base": self.opts.base,
            "run_id": self.run_id,
            "run_dir": str(self.out),
            "log": str(self.out / "run.mcap"),
            "report": None,
        }
        return out


def summary_table(s: dict[str, Any]) -> str:
    """The summary as an aligned text table."""

    def num(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    fp = s.get("final_pose")
    pe = s["final_position_error_m"]
    cm = pe * 100 if pe is not None else None
    rows = [
        ("result", ("REACHED" if s["reached"] else "NOT REACHED") + f" ({s['outcome'] or s['phase']})"),
        ("scenario / base", f"{s['scenario']} / {s['base']}"),
        ("start", "x {:+.3f} m  y {:+.3f} m  θ {:+.3f} rad".format(*s["start"])),
        ("final pose", "-" if fp is None else "x {:+.4f} m  y {:+.4f} m  θ {:+.4f} rad".format(*fp)),
        ("position error", f"{num(cm, '.2f')} cm"),
        ("heading error", f"{num(s['final_heading_error_deg'], '.3f')}°"),
        ("time", f"{num(s['time_s'], '.1f')} s"),
        ("path length", f"{num(s['path_length_m'], '.3f')} m"),
        (
            "frames",
            f"{s['frames_processed']} processed, {s['frames_dropped']} dropped "
            f"({s['frames_rendered']} rendered)",
        ),
        ("commands sent", str(s["commands_sent"])),
        ("clock", "wall (real time)" if s.get("clock") != "simulated" else
         f"simulated (lockstep): {num(s.get('sim_time_s'), '.1f')} s simulated"
         + (f" in {s['wall_s']:.1f} s" if s.get("wall_s") else "")),
        ("stood still", "-" if s.get("standstill_s") is None
         else f"{s['standstill_s']:.2f} s after the driver stopped"),
        ("log", s["log"]),
        ("report", str(s.get("report") or s.get("report_error") or "-")),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def options_with(opts: SilOptions, **kw: Any) -> SilOptions:
    return dataclasses.replace(opts, **kw)


# ----------------------------------------------------------------------------------------------------
# ``omniservo sim`` with no sub-command
# ----------------------------------------------------------------------------------------------------


def add_run_arguments(p) -> None:
    """The options of the main SIL run (``omniservo sim [...]``)."""
    p.add_argument(
        "--scenario",
        default="paper_section6",
        help="scenario name (config/scenarios/) or file (default paper_section6)",
    )
    p.add_argument(
        "--base",
        choices=tuple(BASES),
        default="pioneer",
        help="fake base: pioneer (ARCOS on a pseudo-terminal) or mavlink (UDP); default pioneer",
    )
    p.add_argument(
        "--start",
        type=float,
        nargs=3,
        metavar=("X", "Y", "THETA"),
        help="start pose in the paper's frame (m, m, rad), overriding the scenario's",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--viz", action="store_true", help="live view: a Foxglove WebSocket server while it runs")
    p.add_argument("--viz-port", type=int, default=8765, help="the live view's port (8765; 0: any free)")
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/<run id>)")
    p.add_argument("--timeout", type=float, default=120.0, help="s of servoing before giving up (120)")
    p.add_argument("--pos-tol", type=float, default=0.02, help="m, final position error counted as reached")
    p.add_argument(
        "--heading-tol-deg", type=float, default=1.0, help="deg, final heading error counted as reached"
    )
    p.add_argument("--controller", default="robust", help="controller configuration (default robust)")
    p.add_argument(
        "--controller-set",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="override a controller setting (repeatable; default none: the configuration as it ships)",
    )
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.add_argument("--no-guard", action="store_true",
                   help="switch the driver's obstacle guard off (it warns: nothing stops the robot before an "
                        "obstacle)")
    p.add_argument("--lockstep", action="store_true",
                   help="run the whole loop in one process on a simulated clock: deterministic, faster than "
                        "real time (omniservo.lockstep); the same summary, log and report")
    p.add_argument("--seed", type=int, default=None,
                   help="--lockstep: seed of the world's wheel slip and the camera's noise (default: the "
                        "scenario's)")
    p.add_argument("--timing", action="append", default=[], metavar="KEY=VALUE",
                   help="--lockstep: change the timing model (e.g. vision_s=0.03, vision_s=cpu, "
                        "serial_baud=9600, camera_delay_s=0.02; see omniservo.lockstep.run.Timing)")


def run_command(args) -> int:
    """``omniservo sim``: one SIL run with a live progress line, a summary table, the log and the report."""
    import sys

    fields = dict(
        scenario=args.scenario,
        base=args.base,
        start=tuple(args.start) if args.start else None,
        out_dir=args.out,
        controller=args.controller,
        timeout=args.timeout,
        pos_tol=args.pos_tol,
        heading_tol_deg=args.heading_tol_deg,
        report=not args.no_report,
        guard=not args.no_guard,
        viz=args.viz,
        viz_port=args.viz_port,
    )
    if args.controller_set is not None:
        fields["controller_set"] = list(args.controller_set)
    if args.lockstep:
        from omniservo.lockstep.run import LockstepOptions, LockstepRun, Timing

        if args.viz:
            print("omniservo sim: --viz needs the live processes; a --lockstep run has no bus to watch "
                  "(open its log in Foxglove afterwards)", file=sys.stderr)
            return 2
        try:
            timing = Timing.from_overrides(args.timing)
        except ValueError as e:
            print(f"omniservo sim: {e}", file=sys.stderr)
            return 2
        opts: SilOptions = LockstepOptions(**fields, seed=args.seed, timing=timing)
        runner = LockstepRun
    else:
        for flag, given in (("--seed", args.seed is not None), ("--timing", bool(args.timing))):
            if given:
                print(f"omniservo sim: {flag} is for --lockstep runs (a real-time run's timing is the "
                      "machine's)", file=sys.stderr)
                return 2
        opts = SilOptions(**fields)
        runner = SilRun
    tty = sys.stderr.isatty()
    last = [0.0]

    def progress(line: str) -> None:
        if line.startswith("live view"):  # a line of its own, never overwritten by the progress line
            print(f"omniservo sim: {line}", file=sys.stderr, flush=True)
            return
        if tty:
            sys.stderr.write("\r" + line + "\x1b[K")
            sys.stderr.flush()
        elif time.monotonic() - last[0] >= 2.0:
            last[0] = time.monotonic()
            print(line, file=sys.stderr, flush=True)

    try:
        run = runner(opts, progress=progress)
        how = "lockstep, simulated clock" if args.lockstep else "real time"
        print(
            f"omniservo sim: {opts.scenario} on the {opts.base} fake ({how}), run folder {run.out}",
            file=sys.stderr,
        )
        t_wall = time.monotonic()
        run.prepare()
        summary = run.run()
        summary["wall_s"] = time.monotonic() - t_wall
    except (FileNotFoundError, ValueError) as e:
        print(f"omniservo sim: {e}", file=sys.stderr)
        return 2
    if tty:
        sys.stderr.write("\n")
    if summary.get("failure"):
        f = summary["failure"]
        print(f"omniservo sim: FAILED: process {f['process']!r} {f['reason']}", file=sys.stderr)
        if f.get("log_tail"):
            print("  " + f["log_tail"].replace("\n", "\n  "), file=sys.stderr)
    if args.json:
        print(json.dumps(_jsonable(summary)))
    else:
        print(summary_table(summary))
    return 0 if summary["reached"] else 1


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v
