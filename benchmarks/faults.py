"""Fault campaign: each fault injected into a software-in-the-loop run with the real processes (fake base
on a pty or UDP, rendered camera, vision, controller, driver, recorder), measured from the ground truth.

For every run of every fault:

* **zero cmd**: time from the fault until the drives are commanded to zero (the fake base's target
  velocity is 0, 0: the stop has been decided, the base decelerates at its own limit);
* **stopped**: time from the fault until the true speed of both wheels is below 1 cm/s;
* **bound**: the documented bound on *zero cmd* (0.5 s driver ``cmd_timeout`` for a lost command stream
  or a driver cut off the bus, the base's watchdog for a lost driver, ...), and whether every run kept it;
* **recovered**: the run still reached the goal after the fault cleared (only for faults that clear;
  a killed process stops the run by design);
* **log intact**: the MCAP log reads, holds messages before and after the fault (up to the fault when the
  recorder itself is the victim);
* **limits**: no velocity sent to the base and no true velocity above the base's limits;
* **others**: processes other than the victim that exited with an error;
* for the bus faults, also **rejoin** (in the JSON and the progress line): from the bus being back until
  the launcher heard every process it had lost again;
* for a bumper hit (``bump``), also **latched** (in the JSON and the progress line): the robot stayed
  stopped after the bumper was released until the campaign cleared the guard's latch with
  ``omniservo stop --clear --run-dir RUN`` (``clear_after`` s after the hit), and moved again after it.

Usage::

    python benchmarks/faults.py --list
    python benchmarks/faults.py --runs 10                        # the whole campaign (hours)
    python benchmarks/faults.py --runs 3 --only "controller killed,camera frozen 2 s"
    python benchmarks/faults.py --runs 2 --recover-runs 1 --json faults.json --plot faults.png

A run normally ends a few seconds after the fault (enough to see the stop); ``--recover-runs K`` lets the
first K runs of each fault that clears go on until the goal is reached or ``--timeout`` passes.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from omniservo import messages as M  # noqa: E402
from omniservo.recorder import LogError, read_log  # noqa: E402
from omniservo.sil import SilOptions, SilRun  # noqa: E402

WHEEL_HALF_BASE = 0.18  #: m, half the Pioneer's wheel base: |v| + this*|w| is the faster wheel's speed
STOPPED = 0.01  #: m/s, "stopped" = both wheels below 1 cm/s
MOVING = 0.02  #: m/s, "moving at the fault"
CMD_TIMEOUT = 0.5  #: s, the driver's default
SIP_PERIOD = 0.1  #: s, the fake Pioneer's SIP and command cycle
WATCHDOG = {"pioneer": 2.0, "mavlink": 3.0}  #: s, the fake bases' watchdogs
DELAY = 3.0  #: s after the first motion at which timed faults are injected
#: s from the fake base's start to the first motion (measured); the fake's own events are timed from its start
FAKE_TO_MOTION = 1.0


@dataclass(frozen=True)
class Fault:
    """One fault of the campaign. ``kind``: none | signal | pause | camera | wire | wire_event | hold |
    disk_full | bus_restart (the launcher's session, the peer every node dials, closed for ``duration``
    s and opened again on the same endpoint) | bus_link (process ``link`` reaches the bus through one TCP
    link, a relay the run owns: ``link_action`` "cut" closes it for ``duration`` s, "stall" holds its
    bytes for ``duration`` s)."""

    name: str
    kind: str
    proc: str = ""  #: victim process (signal, pause)
    sig: int = 0
    duration: float = 0.0  #: s (pause, camera window, wire event)
    camera: str = ""  #: freeze | black | drop
    wire: dict = field(default_factory=dict)  #: sim_hw.faults.FaultConfig fields
    base: str = "pioneer"
    bound: float | None = None  #: s, bound on "zero cmd" (or "ctrl zero"); None = the robot need not stop
    bound_text: str = "-"
    bound_on: str = "drive"  #: "drive": the drives' target is zero; "ctrl": the controller commands zero
    link: str = ""  #: bus_link: the process whose only link to the bus goes through the relay
    link_action: str = "cut"  #: bus_link: "cut" | "stall"
    clears: bool = False  #: the fault ends and the run is expected to go on to the goal
    #: s after the fault at which the campaign runs ``omniservo stop --clear`` (a bumper latch); None: never
    clear_after: float | None = None


def _faults() -> list[Fault]:
    cmd_bound = CMD_TIMEOUT + SIP_PERIOD
    out = [
        Fault("no fault (baseline)", "none", clears=True),
        Fault("controller killed", "signal", proc="controller", sig=signal.SIGKILL, bound=cmd_bound,
              bound_text="cmd_timeout 0.5 s"),
        Fault("controller hung (SIGSTOP)", "signal", proc="controller", sig=signal.SIGSTOP, bound=cmd_bound,
              bound_text="cmd_timeout 0.5 s"),
        Fault("vision killed", "signal", proc="vision", sig=signal.SIGKILL, bound=0.5 + cmd_bound,
              bound_text="meas. age 0.5 s", bound_on="ctrl"),
        Fault("vision hung (SIGSTOP)", "signal", proc="vision", sig=signal.SIGSTOP, bound=0.5 + cmd_bound,
              bound_text="meas. age 0.5 s", bound_on="ctrl"),
        Fault("camera killed", "signal", proc="camera", sig=signal.SIGKILL, bound=0.5 + cmd_bound,
              bound_text="meas. age 0.5 s", bound_on="ctrl"),
        Fault("camera hung (SIGSTOP)", "signal", proc="camera", sig=signal.SIGSTOP, bound=0.5 + cmd_bound,
              bound_text="meas. age 0.5 s", bound_on="ctrl"),
        Fault("driver killed", "signal", proc="driver", sig=signal.SIGKILL,
              bound=WATCHDOG["pioneer"] + SIP_PERIOD,
              bound_text="ARCOS watchdog 2 s"),
        Fault("driver hung (SIGSTOP)", "signal", proc="driver", sig=signal.SIGSTOP,
              bound=WATCHDOG["pioneer"] + SIP_PERIOD, bound_text="ARCOS watchdog 2 s"),
        Fault("recorder killed", "signal", proc="recorder", sig=signal.SIGKILL, bound=None,
              bound_text="launcher stops run"),
        Fault("recorder hung (SIGSTOP)", "signal", proc="recorder", sig=signal.SIGSTOP, bound=None,
              bound_text="launcher stops run"),
        Fault("sim base killed", "signal", proc="simbase", sig=signal.SIGKILL, bound=None,
              bound_text="(the robot itself)"),
        Fault("camera frozen 2 s", "camera", camera="freeze", duration=2.0, bound=0.5 + cmd_bound,
              bound_text="repeated frame: no meas.", bound_on="ctrl", clears=True),
        Fault("camera black 2 s", "camera", camera="black", duration=2.0, bound=0.5 + cmd_bound,
              bound_text="quality lost", bound_on="ctrl", clears=True),
        Fault("camera stopped 2 s", "camera", camera="drop", duration=2.0, bound=0.5 + cmd_bound,
              bound_text="meas. age 0.5 s", bound_on="ctrl", clears=True),
        Fault("bus latency spike 300 ms", "pause", proc="controller", duration=0.3, bound=None,
              bound_text="< cmd_timeout: no stop", clears=True),
        Fault("serial corruption 1e-4", "wire", wire={"corrupt_rate": 1e-4, "seed": 1}, clears=True),
        Fault("serial corruption 1e-3", "wire", wire={"corrupt_rate": 1e-3, "seed": 1}, clears=True),
        Fault("serial corruption 1e-2", "wire", wire={"corrupt_rate": 1e-2, "seed": 1}, clears=True),
        Fault("serial byte drops 1e-3", "wire", wire={"drop_rate": 1e-3, "seed": 1}, clears=True),
        Fault("serial port closed+reopened", "wire_event", wire={"action": "reopen_link"},
              bound=0.6 + SIP_PERIOD,
              bound_text="sip_timeout 0.6 s", clears=True),
        Fault("base stops sending 1 s", "wire_event", wire={"action": "mute"}, duration=1.0,
              bound=0.6 + SIP_PERIOD, bound_text="sip_timeout 0.6 s", clears=True),
        # A bumper hit latches the obstacle guard: zero within the next SIP and the loop step after it, and
        # the robot stays stopped after the bumper is released, until the user clears the latch; then the
        # run goes on to the goal (the controller's blocked_timeout, 15 s, is longer than the wait).
        Fault("bumper pressed 0.3 s (latched; cleared after 3 s)", "wire_event",
              wire={"action": "bump", "front": 4}, duration=0.3, bound=SIP_PERIOD + 0.1,
              bound_text="bumper latch", clears=True, clear_after=3.0),
        Fault("MAVLink vehicle to HOLD", "hold", base="mavlink", bound=0.2, bound_text="vehicle HOLD"),
        Fault("MAVLink driver killed", "signal", proc="driver", sig=signal.SIGKILL, base="mavlink",
              bound=WATCHDOG["mavlink"] + 0.2, bound_text="guided timeout 3 s"),
        Fault("disk full under the recorder", "disk_full", proc="recorder", bound=None,
              bound_text="launcher stops run"),
        # The bus peer restarted: the hub every node dials goes away and comes back on its endpoint. The
        # nodes are meshed (gossip), so commands still reach the driver: no stop is needed, none may
        # happen, and the run goes on to the goal.
        Fault("bus peer restarted (launcher 1 s)", "bus_restart", duration=1.0, bound=None,
              bound_text="no stop: peers meshed", clears=True),
        # ... and the driver's own link to the bus breaks: no command can reach it, so the driver's
        # command timeout stops the base; when the link is back the run goes on.
        Fault("bus peer restarted (driver link cut 1 s)", "bus_link", link="driver", duration=1.0,
              bound=cmd_bound, bound_text="cmd_timeout 0.5 s", clears=True),
        Fault("bus peer restarted (driver link stalled 1 s)", "bus_link", link="driver",
              link_action="stall", duration=1.0, bound=cmd_bound, bound_text="cmd_timeout 0.5 s",
              clears=True),
    ]
    return out


FAULTS = {f.name: f for f in _faults()}
#: the fake base's log line when one of its wire events starts (sim_hw.faults: "fault <action> start")
_FAKE_FAULT = re.compile(r"(^|: )fault [a-z_]+ start$")


# ------------------------------------------------------------------------------------------ the run


class FaultRun(SilRun):
    """A :class:`omniservo.sil.SilRun` with one fault injected ``delay`` s after the robot first moves."""

    def __init__(self, opts: SilOptions, fault: Fault, delay: float = DELAY, after: float = 6.0,
                 progress=None) -> None:
        super().__init__(opts, progress)
        self.fault = fault
        self.delay = delay
        self.after = after  #: s after the fault the run goes on (when it is not run to the goal)
        self.to_goal = False
        self.fault_ns: int | None = None
        self.samples: list[tuple[int, float, float, float, float]] = []  #: stamp, v, w, v_target, w_target
        self.sent: list[tuple[int, float, float]] = []  #: stamp, u1_sent, u2_sent
        self.ctrl: list[tuple[int, float, float]] = []  #: receive time, u1, u2 the controller asked
        self.fake_log: list[tuple[int, str]] = []
        self.udp_port: int | None = None
        self.relay = None  #: sim_hw.tcp_relay.TcpRelay of a bus_link fault
        self.bus_down_s: float | None = None  #: bus_restart: how long the launcher's session was down
        self.heard: dict[str, list[float]] = {}  #: process -> monotonic times of its heartbeats
        self.cut_off: list[str] = []  #: bus faults: the processes the launcher could not hear
        self.back_at: float | None = None  #: bus faults: monotonic, the bus back
        self.error = ""
        self.cleared_ns: int | None = None  #: when ``omniservo stop --clear`` was sent (clear_after faults)
        self.clear_output = ""
        self._sub = False

    # -- what is started
    def prepare(self) -> dict[str, Path]:
        files = super().prepare()
        f = self.fault
        if f.kind == "camera":
            import yaml

            from robot_driver.safe_yaml import load_yaml

            doc = load_yaml(Path(files["scenario"]))
            start = self.delay + 0.2  # the camera's clock starts about 0.2 s before the first motion
            window = {"kind": f.camera, "start": start, "end": start + f.duration}
            doc["camera_faults"] = {"schedule": [window]}
            p = self.out / "scenario_faults.yaml"
            p.write_text(yaml.safe_dump(doc, sort_keys=False))
            files["scenario"] = p
        return files

    def specs(self):
        specs = super().specs()
        f = self.fault
        if f.kind == "bus_link":
            from omniservo.bus import BusConfig
            from sim_hw.tcp_relay import TcpRelay

            la = self.launcher
            assert la is not None, "specs() of a bus_link fault needs the launcher"
            self.relay = TcpRelay(("127.0.0.1", la.port))
            for s in specs:
                if s.name == f.link:  # a client of the launcher's session, through the relay only
                    s.bus = BusConfig(run_id=self.run_id, listen=(), connect=(self.relay.endpoint,),
                                      mode="client")
        for s in specs:
            if s.name == "simbase":
                if "--udp-port" in s.args:
                    self.udp_port = int(s.args[s.args.index("--udp-port") + 1])
                if f.kind == "wire":
                    s.args += ["--faults", json.dumps(f.wire)]
                elif f.kind == "wire_event":
                    ev = {"at": FAKE_TO_MOTION + self.delay, **f.wire}
                    if f.duration:
                        ev["duration"] = f.duration
                    s.args += ["--faults", json.dumps({"events": [ev]})]
        return specs

    # -- following it
    def _on_gt2(self, _t: str, m: M.Message) -> None:
        self.samples.append((m.stamp, m.v, m.w, m.v_target, m.w_target))

    def _on_status(self, _t: str, m: M.Message) -> None:
        self.sent.append((m.stamp, m.u1_sent, m.u2_sent))

    def _on_cmd(self, _t: str, m: M.Message) -> None:
        self.ctrl.append((M.now_ns(), m.u1, m.u2))

    def _on_log(self, _t: str, m: M.Message) -> None:
        # the fake's own line for a wire event ("fake pioneer: fault mute start"); not any line that
        # merely names a path with "fault" in it (the run folder)
        if m.node == "simbase" and _FAKE_FAULT.search(m.text):
            self.fake_log.append((m.stamp, m.text))

    def _inject(self) -> None:
        try:
            self._inject_inner()
        except Exception as e:  # reported in the table's notes, the run goes on
            self.error = f"{type(e).__name__}: {e}"

    def _inject_inner(self) -> None:
        while self.launcher is None:
            time.sleep(0.01)
        la = self.launcher
        la.bus.subscribe_messages("sim/ground_truth", self._on_gt2)
        la.bus.subscribe_messages("base/status", self._on_status)
        la.bus.subscribe_messages("log", self._on_log)
        la.bus.subscribe_messages("controller/cmd_vel", self._on_cmd)
        la.bus.subscribe_messages("heartbeat/**", self._on_hb)
        while self.first_motion is None:
            if self._finished.is_set():
                return
            time.sleep(0.01)
        t_fault = self.first_motion + self.delay
        while time.monotonic() < t_fault:
            time.sleep(0.005)
        f = self.fault
        if f.kind not in ("camera", "wire", "wire_event"):
            # a fault is measured on a robot that is driving: on a loaded machine the vision can fall
            # behind and the controller hold zero for a moment right then, so wait for the drives to be
            # commanded again (the camera's and the fake's faults are scheduled in their own clocks)
            deadline = time.monotonic() + 30.0
            while not self._driving() and time.monotonic() < deadline and not self._finished.is_set():
                time.sleep(0.005)
        if f.kind == "signal":
            pid = la.procs[f.proc].popen.pid
            self.fault_ns = M.now_ns()
            os.kill(pid, f.sig)
        elif f.kind == "pause":
            pid = la.procs[f.proc].popen.pid
            self.fault_ns = M.now_ns()
            os.kill(pid, signal.SIGSTOP)
            time.sleep(f.duration)
            os.kill(pid, signal.SIGCONT)
        elif f.kind == "hold":
            from pymavlink.dialects.v20 import ardupilotmega as mavlink2

            pilot = mavlink2.MAVLink(None, srcSystem=250, srcComponent=1)
            frame = pilot.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(pilot)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                self.fault_ns = M.now_ns()
                s.sendto(frame, ("127.0.0.1", self.udp_port))
        elif f.kind == "disk_full":
            import psutil

            pid = la.procs["recorder"].popen.pid
            size = (self.out / "run.mcap").stat().st_size
            self.fault_ns = M.now_ns()
            psutil.Process(pid).rlimit(psutil.RLIMIT_FSIZE, (size + 4096, size + 4096))
        elif f.kind == "bus_restart":
            self.fault_ns = M.now_ns()
            self.cut_off = list(la.procs)
            self.bus_down_s = la.restart_bus(pause=f.duration)
            self.back_at = la.bus_back
        elif f.kind == "bus_link":
            assert self.relay is not None
            self.fault_ns = M.now_ns()
            if f.link_action == "cut":
                self.relay.cut()
            else:
                self.relay.stall()
            time.sleep(f.duration)
            self.cut_off = [f.link]
            self.back_at = time.monotonic()
            self.relay.restore()
        if f.clear_after is not None:
            self._clear(f.clear_after)
        if not self.to_goal:
            # end the run once the effect has been seen (the run's clock starts before the first motion)
            self.opts.timeout = time.monotonic() - self.first_motion + self.after

    def _clear(self, after: float) -> None:
        """``after`` s after the fault (the fake's own log line of it), release the guard's latch as a user
        does: ``omniservo stop --clear``."""
        import subprocess

        deadline = time.monotonic() + 30.0
        while not self.fake_log and time.monotonic() < deadline and not self._finished.is_set():
            time.sleep(0.01)
        if not self.fake_log:
            self.error = "the fault never started: nothing to clear"
            return
        wait = (self.fake_log[0][0] - M.now_ns()) * 1e-9 + after
        if wait > 0:
            time.sleep(wait)
        self.cleared_ns = M.now_ns()
        p = subprocess.run([sys.executable, "-m", "omniservo", "stop", "--clear", "--run-dir", str(self.out),
                            "--reason", "fault campaign: bumper released"], capture_output=True, text=True,
                           timeout=60, cwd=ROOT)
        self.clear_output = (p.stdout + p.stderr).strip()
        if p.returncode != 0:
            self.error = f"omniservo stop --clear failed ({p.returncode}): {self.clear_output}"

    def _driving(self) -> bool:
        """The newest ground-truth sample has the drives commanded to move and the robot moving (as
        :func:`measure` counts "moving at the fault": a robot that has only just been told to go again,
        after the vision fell behind on a busy machine, is still below that speed)."""
        if not self.samples:
            return False
        _stamp, v, w, vt, wt = self.samples[-1]
        return (vt != 0.0 or wt != 0.0) and abs(v) + WHEEL_HALF_BASE * abs(w) > MOVING

    def _on_hb(self, _t: str, m: M.Message) -> None:
        self.heard.setdefault(m.node, []).append(time.monotonic())

    def rejoin(self) -> float | None:
        """s from the bus being back until the launcher's session had heard every process that the fault
        cut off again (the last of them); None if one was never heard again."""
        if self.back_at is None:
            return None
        firsts = [next((t for t in self.heard.get(n, []) if t > self.back_at), None) for n in self.cut_off]
        if not firsts or any(t is None for t in firsts):
            return None
        return max(firsts) - self.back_at  # type: ignore[type-var, operator]

    def run(self) -> dict[str, Any]:
        self._finished = threading.Event()
        if not self.to_goal:
            self.opts.timeout = 60.0  # until the fault is in; then shortened to fault + after
        th = threading.Thread(target=self._inject, daemon=True)
        th.start()
        try:
            summary = super().run()
        finally:
            self._finished.set()
            if self.relay is not None:
                self.relay.close()
        th.join(2.0)
        return summary


# ------------------------------------------------------------------------------------------ measuring


def _fault_time(run: FaultRun, log) -> int | None:
    f = run.fault
    if run.fault_ns is not None:
        return run.fault_ns
    if f.kind == "wire_event" and run.fake_log:
        return run.fake_log[0][0]
    if f.kind == "camera" and log is not None:
        cam = log.topic("camera/image")
        if cam:
            return cam[0].stamp + int((run.delay + 0.2) * 1e9)
    if f.kind == "wire":
        return None  # the whole run
    return None


POS_TOL = 0.02  #: m, the paper's experiment: about 2 cm
HEADING_TOL_DEG = 1.0


def recovered(summary: dict[str, Any]) -> bool:
    """The robot ended the run at the goal pose (within 2 cm and 1 deg, from the ground truth), whether or
    not the controller had declared itself done by then."""
    e, h = summary.get("final_position_error_m"), summary.get("final_heading_error_deg")
    return e is not None and h is not None and e <= POS_TOL and h <= HEADING_TOL_DEG


def log_intact(f: Fault, log, t_f: int | None, err: str = "") -> tuple[bool, str]:
    """The log reads; it has its footer (unless the recorder was the victim) and messages from before
    the fault to after it (to within 1.5 s of it when the recorder was the victim)."""
    if log is None:
        return False, err or "unreadable"
    if not log.messages:
        return False, "no messages"
    recorder_hit = f.proc == "recorder"
    if log.truncated and not recorder_hit:
        return False, f"truncated: {log.truncation_error}"
    if t_f is None:
        return True, ""
    times = [m.log_time for m in log.messages]
    if min(times) >= t_f:
        return False, "nothing before the fault"
    if max(times) < (t_f - 1.5e9 if recorder_hit else t_f):
        return False, f"ends {(t_f - max(times)) * 1e-9:.2f} s before the fault"
    return True, ""


def measure(run: FaultRun, summary: dict[str, Any], limits) -> dict[str, Any]:
    f = run.fault
    log_path = run.out / "run.mcap"
    log, log_err = None, ""
    try:
        log = read_log(log_path)
    except (LogError, OSError) as e:
        log_err = str(e)
    t_f = _fault_time(run, log)
    res: dict[str, Any] = {"fault": f.name, "run_dir": str(run.out), "error": run.error}
    samples = sorted(run.samples)
    moving = None
    zero = stopped = None
    if t_f is not None:
        before = [s for s in samples if s[0] <= t_f]
        if before:
            _, v, w, _, _ = before[-1]
            moving = abs(v) + WHEEL_HALF_BASE * abs(w) > MOVING
        window = 3.0 if f.bound is None else max(5.0, f.bound + 2.0)
        after = [s for s in samples if t_f <= s[0] <= t_f + window * 1e9]
        z = next((s for s in after if s[3] == 0.0 and s[4] == 0.0), None)
        st = next((s for s in after if abs(s[1]) + WHEEL_HALF_BASE * abs(s[2]) < STOPPED), None)
        zero = (z[0] - t_f) * 1e-9 if z else None
        stopped = (st[0] - t_f) * 1e-9 if st else None
        late = [c for c in sorted(run.ctrl) if t_f <= c[0] <= t_f + window * 1e9]
        c = next((c for c in late if c[1] == 0.0 and c[2] == 0.0), None)
        ctrl_zero = (c[0] - t_f) * 1e-9 if c else None
    else:
        ctrl_zero = None
    res.update(fault_ns=t_f, moving=moving, zero_cmd_s=zero, stopped_s=stopped, ctrl_zero_s=ctrl_zero)
    res["bound_ok"] = bound_ok(f, res)
    res["recovered"] = recovered(summary) if run.to_goal else None
    res["final_error_m"] = summary.get("final_position_error_m")
    res["final_heading_deg"] = summary.get("final_heading_error_deg")
    res["log_intact"], res["log_error"] = log_intact(f, log, t_f, log_err)
    # limits: what was sent, and what the wheels did
    u1 = max((abs(s[1]) for s in run.sent), default=0.0)
    u2 = max((abs(s[2]) for s in run.sent), default=0.0)
    vmax = max((abs(s[1]) for s in samples), default=0.0)
    res["max_u1_sent"], res["max_u2_sent"], res["max_true_v"] = u1, u2, vmax
    res["limits_ok"] = u1 <= limits.max_v + 1e-9 and u2 <= limits.max_w + 1e-9 and vmax <= limits.max_v + 0.02
    # processes other than the victim that failed
    others = []
    la = run.launcher
    if la is not None:
        for name, st in la.procs.items():
            rc = st.popen.poll()
            if name != f.proc and rc not in (0, None):
                others.append(f"{name}({rc})")
    res["others"] = others
    res["bus_down_s"], res["rejoin_s"] = run.bus_down_s, run.rejoin()
    res["outcome"] = summary.get("outcome", "")
    res["cleared_ns"] = run.cleared_ns
    res["latched"] = latched(f, res, samples)
    return res


def latched(f: Fault, r: dict[str, Any], samples) -> bool | None:
    """For a fault cleared by the campaign (``clear_after``): the drives stayed commanded to zero from the
    fault until the clear (the bumper itself was released ``duration`` s after the hit) and were
    commanded again after it (whether or not the robot was moving at the hit: standing between two
    phases, the latch must hold what the controller asks next); None for other faults or when the clear or
    the fault time is missing."""
    t_f, t_c = r.get("fault_ns"), r.get("cleared_ns")
    if f.clear_after is None or t_f is None or t_c is None:
        return None
    z = r["zero_cmd_s"]
    if z is None:
        return False
    t_zero = t_f + int(z * 1e9)
    between = [s for s in samples if t_zero <= s[0] < t_c]
    after = [s for s in samples if s[0] >= t_c]
    still = all(s[3] == 0.0 and s[4] == 0.0 for s in between)
    return still and bool(between) and any(s[3] != 0.0 or s[4] != 0.0 for s in after)


def base_limits(base: str):
    from robot_driver.models import load_base_config

    return load_base_config("pioneer3dx" if base == "pioneer" else "ardurover").limits


def slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-." else "_" for c in name).strip("_")


def run_fault(f: Fault, out: Path, i: int, to_goal: bool, timeout: float) -> dict[str, Any]:
    """One run of ``f`` in ``out/<fault>/runNN``; its numbers (see :func:`measure`)."""
    run_dir = out / slug(f.name) / f"run{i:02d}"
    opts = SilOptions(base=f.base, out_dir=str(run_dir), report=False, timeout=timeout)
    run = FaultRun(opts, f)
    run.to_goal = to_goal
    if to_goal:
        run.opts.timeout = timeout
    summary = run.run()
    return measure(run, summary, base_limits(f.base))


# ------------------------------------------------------------------------------------------ the table


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _stat(vals: list[float | None]) -> tuple[str, str]:
    xs = [v for v in vals if v is not None]
    if not xs:
        return "-", "-"
    return f"{statistics.median(xs):.2f}", f"{max(xs):.2f}"


def _frac(vals: list[bool | None]) -> str:
    xs = [v for v in vals if v is not None]
    return "-" if not xs else f"{sum(xs)}/{len(xs)}"


def bound_ok(f: Fault, r: dict[str, Any]) -> bool | None:
    """Whether run ``r`` kept the fault's bound (None: no bound, or the robot was not moving): the drives
    commanded to zero within it, or (``bound_on`` "ctrl") the controller asking zero within it."""
    if f.bound is None or not r["moving"]:
        return None
    times = [r["zero_cmd_s"]] + ([r["ctrl_zero_s"]] if f.bound_on == "ctrl" else [])
    return any(t is not None and t <= f.bound for t in times)


def table(results: dict[str, list[dict[str, Any]]]) -> str:
    head = ("fault", "runs", "moving", "ctrl zero med/max s", "zero cmd med/max s", "stopped med/max s",
            "bound s (on)", "bound ok", "recovered", "log intact", "limits", "others")
    rows = [head]
    for name, rs in results.items():
        f = FAULTS[name]
        mv = [r for r in rs if r["moving"]]  # stop times only where the robot was moving at the fault
        cm, cx = _stat([r["ctrl_zero_s"] for r in mv])
        zm, zx = _stat([r["zero_cmd_s"] for r in mv])
        sm, sx = _stat([r["stopped_s"] for r in mv])
        others = sorted({o for r in rs for o in r["others"]})
        rows.append((
            name, str(len(rs)), _frac([r["moving"] for r in rs]), f"{cm} / {cx}", f"{zm} / {zx}",
            f"{sm} / {sx}",
            f.bound_text if f.bound is None else f"{f.bound:.2f} {f.bound_on} ({f.bound_text})",
            _frac([bound_ok(f, r) for r in rs]), _frac([r["recovered"] for r in rs]),
            _frac([r["log_intact"] for r in rs]), _frac([r["limits_ok"] for r in rs]),
            ", ".join(others) or "none",
        ))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def plot(results: dict[str, list[dict[str, Any]]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def moving(n: str) -> list[dict[str, Any]]:
        return [r for r in results[n] if r["moving"]]

    names = [n for n in results if n in FAULTS and any(r["zero_cmd_s"] is not None for r in moving(n))]
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(names) + 1.5))
    for i, n in enumerate(names):
        rs = moving(n)
        c = [r["ctrl_zero_s"] for r in rs if r.get("ctrl_zero_s") is not None]
        z = [r["zero_cmd_s"] for r in rs if r["zero_cmd_s"] is not None]
        s = [r["stopped_s"] for r in rs if r["stopped_s"] is not None]
        ax.scatter(c, [i + 0.24] * len(c), marker="^", color="tab:green",
                   label="controller asks zero" if i == 0 else None)
        ax.scatter(z, [i] * len(z), marker="o", color="tab:blue",
                   label="drives commanded zero" if i == 0 else None)
        ax.scatter(s, [i - 0.24] * len(s), marker="x", color="tab:red",
                   label="wheels < 1 cm/s" if i == 0 else None)
        b = FAULTS[n].bound
        if b is not None:
            ax.plot([b, b], [i - 0.4, i + 0.4], color="k", lw=1)
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names)
    ax.set_xlabel("time after the fault (s); black bar: documented bound")
    ax.legend(loc="lower right")
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10, help="runs per fault (10)")
    ap.add_argument("--recover-runs", type=int, default=1,
                    help="of those, how many of a fault that clears run on to the goal (1)")
    ap.add_argument("--only", help="comma-separated fault names (see --list)")
    ap.add_argument("--out", default="runs/faults", help="folder for the runs (runs/faults)")
    ap.add_argument("--timeout", type=float, default=80.0, help="s a run to the goal may take (80)")
    ap.add_argument("--json", help="write every run's numbers to this JSON file")
    ap.add_argument("--plot", help="write a PNG of the stop times")
    ap.add_argument("--list", action="store_true", help="list the faults and exit")
    ap.add_argument("--table", metavar="JSON", help="print the table (and --plot) of a saved --json and exit")
    a = ap.parse_args(argv)
    if a.table:
        saved = json.loads(Path(a.table).read_text())
        for n, rs in saved.items():  # the log check again, from the run folders when they are still there
            for r in rs:
                p = Path(r["run_dir"]) / "run.mcap"
                if n in FAULTS and p.exists():
                    try:
                        lg, err = read_log(p), ""
                    except (LogError, OSError) as e:
                        lg, err = None, str(e)
                    r["log_intact"], r["log_error"] = log_intact(FAULTS[n], lg, r["fault_ns"], err)
                sp = Path(r["run_dir"]) / "summary.json"
                if r.get("recovered") is not None and sp.exists():
                    r["recovered"] = recovered(json.loads(sp.read_text()))
        print(table({n: rs for n, rs in saved.items() if n in FAULTS}))
        if a.plot:
            plot(saved, a.plot)
        return 0
    if a.list:
        for f in FAULTS.values():
            print(f"{f.name:44s} {f.kind:11s} bound {f.bound_text}")
        return 0
    names = [n.strip() for n in a.only.split(",")] if a.only else list(FAULTS)
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        print(f"unknown fault(s): {', '.join(unknown)}; see --list", file=sys.stderr)
        return 2
    out = Path(a.out)
    results: dict[str, list[dict[str, Any]]] = {}
    t0 = time.monotonic()
    total = len(names) * a.runs
    k = 0
    for n in names:
        f = FAULTS[n]
        results[n] = []
        for i in range(a.runs):
            k += 1
            to_goal = f.clears and i < a.recover_runs
            t = time.monotonic()
            r = run_fault(f, out, i, to_goal, a.timeout)
            results[n].append(r)
            note = f"; {r['error']}" if r["error"] else ""
            if f.kind.startswith("bus"):
                note = f"; heard again {_fmt(r['rejoin_s'])} s after the bus was back" + note
            if f.clear_after is not None:
                note = f"; stayed stopped until cleared, then moved: {r['latched']}" + note
            print(f"[{k}/{total}, {time.monotonic() - t0:6.0f} s] {n}: run {i + 1}: moving {r['moving']}, "
                  f"zero cmd {_fmt(r['zero_cmd_s'])} s, stopped {_fmt(r['stopped_s'])} s, "
                  f"recovered {r['recovered']}, log intact {r['log_intact']}, limits {r['limits_ok']}, "
                  f"others {r['others'] or 'none'} ({time.monotonic() - t:.0f} s){note}", flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(results, indent=1, default=str))
    print()
    print(table(results))
    if a.plot:
        plot(results, a.plot)
        print(f"\nplot: {a.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
