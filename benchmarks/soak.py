"""Soak: one long software-in-the-loop run with the real processes and repeated goals, watched for growth.

The run servoes from the scenario's start to the goal, holds there ``--hold`` s, is carried to the next
start (a ``sim/teleport`` to the simulated base: the true pose jumps, the wheels and the odometry do
not move) and sent off again (``controller/restart``: the controller's phase machine starts afresh),
over and over for ``--minutes``, with the same processes throughout: camera, vision, controller, driver
(its 50 Hz loop on the pty), recorder and the simulated base. The starts go round a list around the goal
(``--starts``: scenario names, whose start poses are used in the soak's scene; by default the paper's
Section VI start and the starts of ``config/scenarios``). A goal that is not done within
``--goal-timeout`` s is counted as not reached and the soak goes on to the next start.

Every ``--every`` seconds it samples, per process: resident memory (RSS, MB), open file descriptors and
threads; and for the run: frames dropped by the camera and by vision, the controller's command rate and
its jitter (intervals between received ``controller/cmd_vel`` messages), the machine's load average
(other work included). At the end it prints the table over time, the growth of each process's RSS
(end of the warm-up to the end, and peak to peak: the highest RSS of the first half after the warm-up
to that of the second half), descriptors and threads (target: no growth beyond 5 %), one line per goal
(time, path, final position and heading error from the ground truth at the end of the hold), and reads
the whole log back (every part).

The simulation runs on the wall clock (camera rate, driver timeouts, base watchdog), so the soak is not
time-accelerated; the repeated goals keep every process busy (matching, tracking, servoing, rotations)
instead of idling at the goal. ``--writer`` measures the recorder's log writer alone, accelerated: the
soak's messages (rates and sizes of a SIL run) written as fast as it can, with ``log_time`` advancing as
in the run, under tracemalloc: Python memory per simulated minute and the sites that grew.
``--recorder`` runs the recorder itself on a real bus, fed by a publisher process with those messages at
``--speed`` times their rates, and prints its RSS every 15 s.

    python benchmarks/soak.py --minutes 30 --json soak.json --plot soak.png
    python benchmarks/soak.py --minutes 4 --every 10 --warmup 60
    python benchmarks/soak.py --writer --minutes 30 [--split-minutes 0]
    python benchmarks/soak.py --recorder --minutes 8 --speed 3 [--split-minutes 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import psutil  # noqa: E402

from omniservo import messages as M  # noqa: E402
from omniservo.sil import SilOptions, SilRun, wrap  # noqa: E402

PROCS = ("camera", "vision", "controller", "driver", "recorder", "simbase")
#: The starts the soak goes round (scenario names: their start poses, in the soak's scene).
STARTS = ("paper_section6", "close_start", "behind_goal", "far_corner")
TELEPORT_TOL = 0.01  #: m, the ground truth is at the new start


def load_starts(names: list[str], scenario: str) -> list[tuple[str, tuple[float, float, float]]]:
    """(name, start pose) of each scenario name; each must be free floor in the soak's scene."""
    from sim_hw.scenario import load_scenario
    from sim_hw.scene import Scene

    sc = load_scenario(scenario)
    floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
    out = []
    for n in names:
        pose = tuple(float(v) for v in load_scenario(n).start)
        if not floor.contains_free(pose[0], pose[1], 0.3):
            raise ValueError(f"--starts {n}: its start {pose} is not free floor in the scene of {scenario}")
        out.append((n, pose))
    return out


class SoakRun(SilRun):
    """A SIL run with repeated goals that samples its processes every ``every`` s until it ends."""

    def __init__(
        self,
        opts: SilOptions,
        every: float,
        starts: list[tuple[str, tuple[float, float, float]]],
        minutes: float,
        hold: float = 5.0,
        goal_timeout: float = 120.0,
        max_goals: int = 0,
        split_minutes: float | None = None,
        say=None,
    ) -> None:
        super().__init__(opts, None)
        self.every = every
        self.starts = starts
        self.minutes = minutes
        self.hold = hold
        self.goal_timeout = goal_timeout
        self.max_goals = max_goals
        self.split_minutes = split_minutes
        self.say = say
        self.samples: list[dict[str, Any]] = []
        self.goals: list[dict[str, Any]] = []
        self._cmd_times: list[int] = []
        self._lock2 = threading.Lock()
        self._done = threading.Event()
        self._finished = False
        self._states: list[tuple[float, str]] = []  #: (monotonic, phase) of the latest states
        self._state_seen = threading.Event()
        self._t0: float | None = None
        self.goal_index = 0

    # -- the processes: the recorder's split, if asked
    def specs(self):
        specs = super().specs()
        if self.split_minutes is None:
            return specs
        extra = ["--split-minutes", f"{self.split_minutes:g}"]
        if self.split_minutes == 0:
            extra += ["--split-mb", "0"]  # one file
        return [dataclasses.replace(s, args=[*s.args, *extra]) if s.name == "recorder" else s for s in specs]

    # -- following the run: "done" is the soak's, not the first goal's
    def _on_state(self, t: str, m: M.Message) -> None:
        super()._on_state(t, m)
        assert isinstance(m, M.ControllerState)
        with self._lock:
            if not self._finished:
                self.done_at = None
            self._states = [*self._states[-50:], (time.monotonic(), m.phase)]
        self._state_seen.set()

    def _on_gt(self, t: str, m: M.Message) -> None:
        prev = self.gt
        super()._on_gt(t, m)
        assert isinstance(m, M.GroundTruth)
        if prev is not None:
            jump = math.hypot(m.x - prev.x, m.y - prev.y)
            if jump > 0.1:  # a teleport (at 100 Hz the robot moves < 1.5 cm): not a path travelled
                with self._lock:
                    self.path_m -= jump

    def _on_cmd(self, _t: str, _m: M.Message) -> None:
        with self._lock2:
            self._cmd_times.append(time.monotonic_ns())

    def _phase_since(self, t: float, pred) -> bool:
        with self._lock:
            return any(ts >= t and pred(ph) for ts, ph in self._states)

    def _wait(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self._done.is_set():
            if cond():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return False

    def _pose(self) -> tuple[float, float, float] | None:
        with self._lock:
            g = self.gt
        return (g.x, g.y, g.theta) if g is not None else None

    # -- the soak's loop
    def _goals_loop(self) -> None:
        while self.launcher is None or self._t0 is None:
            if self._done.wait(0.05):
                return
        la = self.launcher
        if not self._wait(self._state_seen.is_set, 600.0):
            return
        t_end = time.monotonic() + self.minutes * 60.0
        k, name, start = 0, self.starts[0][0], self.start
        t_go = time.monotonic()
        path0 = self.path_m
        while not self._done.is_set():
            self.goal_index = k
            reached_done = self._wait(
                lambda t=t_go: self._phase_since(t, lambda p: p == "done"), self.goal_timeout
            )
            if self._done.is_set():
                break
            t_done = time.monotonic()
            self._done.wait(self.hold)
            pose = self._pose()
            if pose is None:
                break
            pos = math.hypot(pose[0], pose[1])
            head = abs(wrap(pose[2] - math.pi / 2))
            rec = {
                "goal": k,
                "start_name": name,
                "start": list(start),
                "t_start": t_go - self._t0,
                "done": reached_done,
                "time_s": (t_done - t_go) if reached_done else math.nan,
                "path_m": self.path_m - path0,
                "final_pose": list(pose),
                "pos_err_m": pos,
                "head_err_deg": math.degrees(head),
                "reached": bool(
                    reached_done
                    and pos <= self.opts.pos_tol
                    and head <= math.radians(self.opts.heading_tol_deg)
                ),
            }
            self.goals.append(rec)
            if self.say is not None:
                what = (
                    f"done in {rec['time_s']:.1f} s"
                    if reached_done
                    else f"not done after {self.goal_timeout:g} s"
                )
                self.say(
                    f"[{t_done - self._t0:7.0f} s] goal {k} from {name}: {what}, path {rec['path_m']:.2f} m, "
                    f"error {pos * 1e3:.1f} mm {math.degrees(head):.2f} deg"
                    + ("" if rec["reached"] else "  NOT REACHED")
                )
            k += 1
            if time.monotonic() >= t_end or (self.max_goals and k >= self.max_goals):
                break
            name, start = self.starts[k % len(self.starts)]
            if not self._teleport(la, start, f"goal {k} from {name}"):
                break
            self._done.wait(1.0)  # the camera renders the new place, the vision process re-matches
            if not self._restart(la, f"goal {k} from {name}"):
                break
            t_go = time.monotonic()
            path0 = self.path_m
        with self._lock:
            self._finished = True
            self.done_at = time.monotonic() - self.opts.settle_s  # ends SilRun's loop

    def _teleport(self, la, start, why: str) -> bool:
        for _ in range(3):
            la.bus.send(
                "sim/teleport",
                M.SimTeleport,
                x=start[0],
                y=start[1],
                theta=start[2],
                source="soak",
                reason=why,
            )
            ok = self._wait(
                lambda: (
                    (p := self._pose()) is not None
                    and math.hypot(p[0] - start[0], p[1] - start[1]) < TELEPORT_TOL
                ),
                2.0,
            )
            if ok:
                return True
        if self.say is not None:
            self.say(f"teleport to {start} not seen in the ground truth: ending the soak")
        return False

    def _restart(self, la, why: str) -> bool:
        for _ in range(3):
            t = time.monotonic()
            la.bus.send("controller/restart", M.ServoRestart, source="soak", reason=why)
            if self._wait(lambda t=t: self._phase_since(t, lambda p: p != "done"), 2.0):
                return True
        if self.say is not None:
            self.say("the controller did not leave 'done' after a restart: ending the soak")
        return False

    def _sample_loop(self) -> None:
        while self.launcher is None:
            if self._done.is_set():
                return
            time.sleep(0.05)
        la = self.launcher
        la.bus.subscribe_messages("controller/cmd_vel", self._on_cmd)
        self._t0 = t0 = time.monotonic()
        handles: dict[str, psutil.Process] = {}
        while not self._done.wait(self.every):
            row: dict[str, Any] = {
                "t": time.monotonic() - t0,
                "phase": self.state.phase,
                "goal": self.goal_index,
            }
            for name in PROCS:
                st = la.procs.get(name)
                if st is None or st.popen.poll() is not None:
                    continue
                try:
                    p = handles.setdefault(name, psutil.Process(st.popen.pid))
                    row[f"{name}.rss_mb"] = p.memory_info().rss / 1e6
                    row[f"{name}.fds"] = p.num_fds()
                    row[f"{name}.threads"] = p.num_threads()
                except psutil.Error:
                    pass
            row["frames"] = la.counter("camera", "frames")
            row["dropped"] = la.counter("camera", "dropped")  # frames the camera could not deliver
            row["vis_dropped"] = la.counter("vision", "frames_dropped")  # replaced before vision got to them
            row["log_parts"] = la.counter("recorder", "parts", 1.0)
            with self._lock2:
                ts, self._cmd_times = self._cmd_times, self._cmd_times[-1:]
            dts = [(b - a) * 1e-9 for a, b in zip(ts, ts[1:], strict=False)]
            row["load"] = os.getloadavg()[0]  # the machine's 1-min load average (other work included)
            row["cmd_hz"] = 1.0 / statistics.mean(dts) if dts else float("nan")
            row["cmd_dt_p50_ms"] = statistics.median(dts) * 1e3 if dts else float("nan")
            row["cmd_dt_p99_ms"] = sorted(dts)[int(0.99 * (len(dts) - 1))] * 1e3 if dts else float("nan")
            row["cmd_dt_std_ms"] = statistics.pstdev(dts) * 1e3 if len(dts) > 1 else float("nan")
            self.samples.append(row)
            if self.say is not None:
                mem = " ".join(f"{n[:4]} {row.get(n + '.rss_mb', float('nan')):.0f}" for n in PROCS)
                self.say(
                    f"[{row['t']:7.0f} s] goal {row['goal']} {row['phase']:<6} RSS MB: {mem}; "
                    f"cmd {row['cmd_hz']:.1f} Hz (p99 {row['cmd_dt_p99_ms']:.0f} ms); dropped: camera "
                    f"{row['dropped']:.0f}, vision {row['vis_dropped']:.0f}; log part {row['log_parts']:.0f}"
                )

    def run(self) -> dict[str, Any]:
        threads = [
            threading.Thread(target=self._sample_loop, daemon=True),
            threading.Thread(target=self._goals_loop, daemon=True),
        ]
        for th in threads:
            th.start()
        try:
            return super().run()
        finally:
            self._done.set()
            for th in threads:
                th.join(2.0)


def growth(samples: list[dict[str, Any]], key: str, warmup: float) -> tuple[float, float, float] | None:
    """(value after warm-up, value at the end, growth %) of a sampled quantity."""
    xs = [(s["t"], s[key]) for s in samples if key in s and s["t"] >= warmup]
    if len(xs) < 2:
        return None
    a, b = xs[0][1], xs[-1][1]
    return a, b, (b - a) / a * 100.0 if a else float("nan")


def peak_growth(samples: list[dict[str, Any]], key: str, warmup: float) -> float | None:
    """% from the peak of the first half after warm-up to the peak of the second half: a process whose
    memory goes up and down with the work (re-matching after each new start) shows growth only if its
    peaks rise."""
    xs = [s[key] for s in samples if key in s and s["t"] >= warmup]
    if len(xs) < 4:
        return None
    h = len(xs) // 2
    a, b = max(xs[:h]), max(xs[h:])
    return (b - a) / a * 100.0 if a else float("nan")


def goals_table(goals: list[dict[str, Any]], pos_tol: float = 0.02, heading_tol_deg: float = 1.0) -> str:
    if not goals:
        return "no goal completed"
    head = ["goal", "start", "x y θ", "t start s", "time s", "path m", "pos err mm", "head err °", "reached"]
    rows = [head]
    for g in goals:
        x, y, th = g["start"]
        rows.append(
            [
                str(g["goal"]),
                g["start_name"],
                f"{x:+.2f} {y:+.2f} {th:+.2f}",
                f"{g['t_start']:.0f}",
                f"{g['time_s']:.1f}" if g["done"] else "-",
                f"{g['path_m']:.2f}",
                f"{g['pos_err_m'] * 1e3:.1f}",
                f"{g['head_err_deg']:.2f}",
                "yes" if g["reached"] else "NO",
            ]
        )
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(x) for c, x in zip(r, w, strict=True)) for r in rows]
    n_ok = sum(g["reached"] for g in goals)
    errs = [g["pos_err_m"] * 1e3 for g in goals if g["done"]]
    hds = [g["head_err_deg"] for g in goals if g["done"]]
    lines.append(
        f"goals: {len(goals)}, reached {n_ok} ({pos_tol * 100:g} cm, {heading_tol_deg:g}°)"
        + (
            f"; position error median {statistics.median(errs):.1f} mm, max {max(errs):.1f} mm; "
            f"heading error median {statistics.median(hds):.2f}°, max {max(hds):.2f}°"
            if errs
            else ""
        )
    )
    return "\n".join(lines)


def report(samples: list[dict[str, Any]], warmup: float, goals: list[dict[str, Any]], pos_tol: float = 0.02,
           heading_tol_deg: float = 1.0) -> str:
    lines = []
    head = [
        "t s",
        "goal",
        "phase",
        *(f"{n} MB" for n in PROCS),
        "fds tot",
        "cmd Hz",
        "p99 ms",
        "std ms",
        "cam drop",
        "vis drop",
        "load",
    ]
    rows = [head]
    step = max(1, len(samples) // 15)
    for s in samples[::step] + ([samples[-1]] if samples and (len(samples) - 1) % step else []):
        mem = [f"{s.get(n + '.rss_mb', float('nan')):.1f}" for n in PROCS]
        fds = str(sum(int(s.get(n + ".fds", 0)) for n in PROCS))
        rows.append(
            [
                f"{s['t']:.0f}",
                str(s.get("goal", "-")),
                str(s["phase"]),
                *mem,
                fds,
                f"{s['cmd_hz']:.1f}",
                f"{s['cmd_dt_p99_ms']:.0f}",
                f"{s['cmd_dt_std_ms']:.1f}",
                f"{s['dropped']:.0f}",
                f"{s.get('vis_dropped', 0):.0f}",
                f"{s.get('load', math.nan):.1f}",
            ]
        )
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines += ["  ".join(c.rjust(x) for c, x in zip(r, w, strict=True)) for r in rows]
    lines.append("")
    lines.append(f"growth from t = {warmup:.0f} s (end of warm-up) to the end:")
    lines.append(
        f"{'process':<11} {'RSS MB':>15} {'RSS %':>7} {'max MB':>7} {'peaks %':>8} {'fds':>9} {'threads':>9}"
    )
    for n in PROCS:
        g = growth(samples, f"{n}.rss_mb", warmup)
        f = growth(samples, f"{n}.fds", warmup)
        t = growth(samples, f"{n}.threads", warmup)
        if g is None or f is None or t is None:
            continue
        peak = max(s[f"{n}.rss_mb"] for s in samples if f"{n}.rss_mb" in s and s["t"] >= warmup)
        pg = peak_growth(samples, f"{n}.rss_mb", warmup)
        pgs = f"{pg:+7.1f}%" if pg is not None else f"{'-':>8}"
        lines.append(
            f"{n:<11} {g[0]:6.1f} -> {g[1]:6.1f} {g[2]:+6.1f}% {peak:7.1f} {pgs} {f[0]:3.0f} -> {f[1]:3.0f} "
            f"{t[0]:3.0f} -> {t[1]:3.0f}"
        )
    lines.append("(peaks %: from the highest RSS of the first half after warm-up to that of the second half)")
    fr = [s["frames"] for s in samples]
    dr = [s["dropped"] for s in samples]
    vd = [s.get("vis_dropped", 0) for s in samples]
    if fr:
        n = max(fr[-1], 1)
        lines.append(
            f"frames rendered {fr[-1]:.0f}; dropped by the camera {dr[-1]:.0f} ({100 * dr[-1] / n:.2f} %), "
            f"by vision (a newer frame came first) {vd[-1]:.0f} ({100 * vd[-1] / n:.2f} %)"
        )
    hz = [s["cmd_hz"] for s in samples if s["t"] >= warmup and math.isfinite(s["cmd_hz"])]
    p99 = [s["cmd_dt_p99_ms"] for s in samples if s["t"] >= warmup and math.isfinite(s["cmd_dt_p99_ms"])]
    if hz and p99:
        lines.append(
            f"command rate {min(hz):.1f}-{max(hz):.1f} Hz per window, interval p99 {min(p99):.0f}-"
            f"{max(p99):.0f} ms"
        )
    lines.append("")
    lines.append(goals_table(goals, pos_tol, heading_tol_deg))
    return "\n".join(lines)


def check_log(path: str) -> str:
    """Stream the whole log back (every part): parts, messages, MB, whether it ends with its footer."""
    from mcap.records import Footer
    from mcap.records import Message as McapMessage

    from omniservo.recorder import LogReader

    t = time.monotonic()
    reader = LogReader(path)
    n, footer, err = 0, False, ""
    try:
        for rec in reader.records():
            if isinstance(rec, McapMessage):
                n += 1
            elif isinstance(rec, Footer):
                footer = True
    except Exception as e:  # a truncated tail: say so
        err = f" ({type(e).__name__}: {e})"
    mb = sum(p.stat().st_size for p in reader.parts) / 1e6
    return (
        f"log: {len(reader.parts)} part(s), {n} messages, {mb:.0f} MB, "
        f"{'complete' if footer and not err else 'TRUNCATED' + err}, "
        f"read back in {time.monotonic() - t:.1f} s"
    )


def plot(samples: list[dict[str, Any]], goals: list[dict[str, Any]], path: str, warmup: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    t = [s["t"] / 60 for s in samples]
    for n in PROCS:
        ref = next((s[f"{n}.rss_mb"] for s in samples if s["t"] >= warmup and f"{n}.rss_mb" in s), None)
        if ref is None:
            continue
        pct = [
            100.0 * (s[f"{n}.rss_mb"] / ref - 1.0) if f"{n}.rss_mb" in s else float("nan") for s in samples
        ]
        a.plot(t, pct, label=f"{n} ({ref:.0f} MB)")
    for y in (-5.0, 5.0):
        a.axhline(y, color="k", ls="--", lw=0.8)
    a.axvline(warmup / 60, color="k", lw=0.8)
    a.set_ylabel(f"RSS change from t = {warmup:.0f} s (%)")
    a.legend(ncol=3, fontsize=8)
    a.grid(alpha=0.3)
    b.plot(t, [s["cmd_dt_p50_ms"] for s in samples], label="cmd interval p50")
    b.plot(t, [s["cmd_dt_p99_ms"] for s in samples], label="cmd interval p99")
    for g in goals:
        for ax in (a, b):
            ax.axvline(g["t_start"] / 60, color="0.8", lw=0.6, zorder=0)
    b.set_ylabel("ms")
    b.set_xlabel("minutes since the processes started (grey: a goal starts)")
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


# ----------------------------------------------------------------------------------------------------
# --writer: the recorder's log writer alone, accelerated, under tracemalloc
# ----------------------------------------------------------------------------------------------------

#: topic: (type, Hz, payload bytes) of a SIL run at the goal (Pioneer, 640x480 JPEG frames at 15 Hz)
WRITER_RATES: dict[str, tuple[str, int, int]] = {
    "camera/image": ("Frame", 15, 75_000),
    "vision/measurement": ("EpipolarMeasurement", 15, 4_700),
    "controller/cmd_vel": ("VelocityCommand", 15, 76),
    "controller/state": ("ControllerState", 15, 115),
    "base/odom": ("Odometry", 10, 724),
    "base/status": ("BaseStatus", 15, 136),
    "sim/ground_truth": ("GroundTruth", 100, 92),
    **{f"heartbeat/{n}": ("Heartbeat", 5, 200) for n in PROCS},
    "log": ("Log", 1, 107),
}


def writer_soak(minutes: float, split_minutes: float, out: Path, frame_bytes: int, say=print) -> list[dict]:
    """The soak's messages through :class:`McapLogWriter` as fast as it can (``log_time`` advancing as in
    the run, a chunk closed every simulated second as the recorder's flush period does), with tracemalloc;
    prints a line per simulated minute and the allocation sites that grew after the second minute."""
    import gc
    import tracemalloc

    from omniservo.recorder import McapLogWriter

    rates = dict(WRITER_RATES)
    rates["camera/image"] = ("Frame", 15, frame_bytes)
    tracemalloc.start(10)
    w = McapLogWriter(out, flush_period=math.inf, split_s=split_minutes * 60.0)
    payloads = {t: os.urandom(n) for t, (_, _, n) in rates.items()}
    seqs = dict.fromkeys(rates, 0)
    proc = psutil.Process()
    t0 = M.now_ns()
    tick = 10_000_000  # 10 ms
    rows, snap2 = [], None
    wall = time.monotonic()
    for k in range(int(minutes * 6000)):
        now = t0 + k * tick
        for topic, (tname, hz, _) in rates.items():
            if k % (100 // hz) == 0:
                w.write(topic, payloads[topic], tname, seqs[topic], now, now)
                seqs[topic] += 1
        if k % 100 == 99:
            w.maybe_flush(force=True)
        if k % 6000 == 5999:
            gc.collect()
            m = (k + 1) // 6000
            row = {
                "minute": m,
                "traced_mb": tracemalloc.get_traced_memory()[0] / 1e6,
                "rss_mb": proc.memory_info().rss / 1e6,
                "parts": len(w.parts),
                "messages_mb": w.bytes / 1e6,
            }
            rows.append(row)
            say(
                f"{m:4d} min of log: Python heap {row['traced_mb']:6.3f} MB, RSS {row['rss_mb']:6.1f} MB, "
                f"{row['parts']} part(s), {row['messages_mb']:6.0f} MB of messages"
            )
            if m == 2:
                snap2 = tracemalloc.take_snapshot()
    snap = tracemalloc.take_snapshot()
    w.close()
    say(
        f"{minutes:g} simulated minutes in {time.monotonic() - wall:.0f} s (the payloads repeat, so the file "
        "is much smaller than a run's; RSS includes tracemalloc's own records)"
    )
    if snap2 is not None and len(rows) > 2:
        after = [r["traced_mb"] for r in rows[2:]]
        say(
            f"Python heap: {rows[1]['traced_mb']:.3f} MB at minute 2, at most {max(after):.3f} MB after it, "
            f"{rows[-1]['traced_mb']:.3f} MB at the end; the sites that grew from minute 2 to the end:"
        )
        for st in snap.compare_to(snap2, "lineno")[:6]:
            fr = st.traceback[0]
            say(
                f"  {st.size_diff / 1e3:+9.1f} kB {st.count_diff:+7d} blocks  "
                f"{Path(fr.filename).parent.name}/{Path(fr.filename).name}:{fr.lineno}"
            )
    for p in w.parts:
        p.unlink()
    tracemalloc.stop()
    return rows


def publish_synthetic(port: int, minutes: float, speed: float, frame_bytes: int) -> None:
    """``--publish-to``: the soak's messages on a bus at ``speed`` times their rates (for ``--recorder``)."""
    from omniservo.bus import open_bus

    rates = dict(WRITER_RATES)
    rates["camera/image"] = ("Frame", 15, frame_bytes)
    bus = open_bus("soak-recorder", connect=[f"tcp/127.0.0.1:{port}"])
    try:
        bus.wait_for_peers(1)
        payloads = {t: [os.urandom(n) for _ in range(4)] for t, (_, _, n) in rates.items()}
        seqs = dict.fromkeys(rates, 0)
        t0, k = time.monotonic(), 0
        while time.monotonic() - t0 < minutes * 60.0:
            for topic, (tname, hz, _) in rates.items():
                if k % (100 // hz) == 0:
                    bus.publish_raw(topic, payloads[topic][seqs[topic] % 4], seqs[topic], M.now_ns(), tname)
                    seqs[topic] += 1
            k += 1
            delay = t0 + k * 0.01 / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        bus.close()


def recorder_soak(
    minutes: float,
    speed: float,
    split_minutes: float,
    out: Path,
    frame_bytes: int,
    every: float = 15.0,
    say=print,
) -> list[dict]:
    """The recorder itself (:class:`omniservo.recorder.Recorder` on a real bus, in this process) fed by a
    publisher process with the soak's messages at ``speed`` times their rates; its RSS every ``every`` s.
    ``split_minutes`` 0: one file."""
    import subprocess

    from omniservo.bus import free_port, open_bus
    from omniservo.recorder import SPLIT_BYTES, Recorder

    port = free_port()
    bus = open_bus("soak-recorder", listen=[f"tcp/127.0.0.1:{port}"])
    split_bytes = SPLIT_BYTES if split_minutes else 0
    rec = Recorder(bus, out, split_s=split_minutes * 60.0, split_bytes=split_bytes)
    child = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--publish-to",
            str(port),
            "--minutes",
            f"{minutes:g}",
            "--speed",
            f"{speed:g}",
            "--frame-kb",
            f"{frame_bytes / 1000:g}",
        ]
    )
    proc = psutil.Process()
    rows: list[dict] = []
    t0 = time.monotonic()
    try:
        while child.poll() is None:
            time.sleep(every)
            if child.poll() is not None:
                break
            row = {
                "t": time.monotonic() - t0,
                "rss_mb": proc.memory_info().rss / 1e6,
                "messages": rec.count,
                "parts": len(rec.writer.parts),
                "queue": rec._q.qsize(),
            }
            rows.append(row)
            say(
                f"[{row['t']:5.0f} s = {row['t'] * speed / 60:5.1f} min of log] recorder RSS "
                f"{row['rss_mb']:6.1f} MB, "
                f"{row['messages']} messages, {row['parts']} part(s), queue {row['queue']}"
            )
    finally:
        child.wait()
        rec.stop()
        bus.close()
        for p in rec.writer.parts:
            p.unlink(missing_ok=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="minutes of repeated goals (30)")
    ap.add_argument("--every", type=float, default=10.0, help="s between samples (10)")
    ap.add_argument("--warmup", type=float, default=120.0, help="s excluded from the growth figures (120)")
    ap.add_argument("--hold", type=float, default=5.0, help="s held at the goal before the next start (5)")
    ap.add_argument(
        "--goal-timeout",
        type=float,
        default=120.0,
        help="s a goal may take before the soak goes on to the next start (120)",
    )
    ap.add_argument("--goals", type=int, default=0, help="stop after this many goals (0: after --minutes)")
    ap.add_argument(
        "--starts",
        default=",".join(STARTS),
        help=f"scenario names whose starts the soak goes round ({','.join(STARTS)})",
    )
    ap.add_argument(
        "--split-minutes",
        type=float,
        default=None,
        help="the recorder's log parts, minutes (default: the recorder's; 0: one file)",
    )
    ap.add_argument("--pos-tol", type=float, default=0.02, help="m from the goal counted as reached (0.02)")
    ap.add_argument("--heading-tol-deg", type=float, default=1.0, help="deg counted as reached (1)")
    ap.add_argument("--base", choices=("pioneer", "mavlink"), default="pioneer")
    ap.add_argument("--out", default="runs/soak", help="run folder (runs/soak)")
    ap.add_argument("--json", help="write the samples and goals to this JSON file")
    ap.add_argument("--plot", help="write a PNG of memory and command intervals over time")
    ap.add_argument(
        "--writer",
        action="store_true",
        help="only the recorder's log writer, accelerated, under tracemalloc (see above)",
    )
    ap.add_argument(
        "--recorder",
        action="store_true",
        help="only the recorder, on a real bus, fed by a publisher process at --speed times the soak's rates",
    )
    ap.add_argument("--speed", type=float, default=3.0, help="--recorder: times the soak's message rates (3)")
    ap.add_argument("--frame-kb", type=float, default=75.0, help="--writer, --recorder: frame size, kB (75)")
    ap.add_argument("--publish-to", type=int, help=argparse.SUPPRESS)  # --recorder's publisher process
    a = ap.parse_args(argv)
    if a.publish_to:
        publish_synthetic(a.publish_to, a.minutes, a.speed, int(a.frame_kb * 1000))
        return 0
    if a.recorder:
        from omniservo.recorder import SPLIT_S

        split = SPLIT_S / 60.0 if a.split_minutes is None else a.split_minutes
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        print(
            f"recorder alone: {a.minutes:g} min at {a.speed:g} x the soak's rates, parts of {split:g} min "
            "(0: one file)"
        )
        rows = recorder_soak(a.minutes, a.speed, split, out / "recorder.mcap", int(a.frame_kb * 1000))
        if a.json:
            Path(a.json).write_text(json.dumps({"recorder": rows}, indent=1))
        return 0
    if a.writer:
        from omniservo.recorder import SPLIT_S

        split = SPLIT_S / 60.0 if a.split_minutes is None else a.split_minutes
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        print(
            f"log writer alone: {a.minutes:g} min of the soak's messages, "
            f"parts of {split:g} min (0: one file)"
        )
        rows = writer_soak(a.minutes, split, out / "writer.mcap", int(a.frame_kb * 1000))
        if a.json:
            Path(a.json).write_text(json.dumps({"writer": rows}, indent=1))
        return 0
    names = [n.strip() for n in a.starts.split(",") if n.strip()]
    starts = load_starts(names, "paper_section6")
    opts = SilOptions(
        base=a.base,
        out_dir=a.out,
        report=False,
        start=starts[0][1],
        timeout=a.minutes * 60.0 + a.goal_timeout + 600.0,
        settle_s=0.0,
        pos_tol=a.pos_tol,
        heading_tol_deg=a.heading_tol_deg,
    )
    run = SoakRun(
        opts,
        a.every,
        starts,
        a.minutes,
        hold=a.hold,
        goal_timeout=a.goal_timeout,
        max_goals=a.goals,
        split_minutes=a.split_minutes,
        say=lambda line: print(line, flush=True),
    )
    print(
        f"soak: {a.minutes:g} min of repeated goals from {', '.join(names)}; run folder {run.out}", flush=True
    )
    summary = run.run()
    print()
    print(report(run.samples, a.warmup, run.goals, a.pos_tol, a.heading_tol_deg))
    if summary.get("failure"):
        f = summary["failure"]
        print(f"FAILED: process {f['process']!r} {f['reason']}")
    else:
        print(f"run: {summary.get('outcome')}")
    log = check_log(summary["log"])
    print(log)
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                {"samples": run.samples, "goals": run.goals, "log": log, "summary": summary},
                indent=1,
                default=str,
            )
        )
    if a.plot:
        plot(run.samples, run.goals, a.plot, a.warmup)
        print(f"plot: {a.plot}")
    ok = summary.get("failure") is None and bool(run.goals) and all(g["reached"] for g in run.goals)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
