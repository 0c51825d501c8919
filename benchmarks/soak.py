"""Soak: one long software-in-the-loop run with the real processes, watched for growth.

The run servoes to the goal (the paper's Section VI start) and is then held there for ``--minutes``: the
camera keeps rendering, vision keeps matching every frame against the goal, the controller keeps
answering each measurement, the driver keeps its 50 Hz loop on the pty, the recorder keeps writing. Every
``--every`` seconds it samples, per process: resident memory (RSS, MB), open file descriptors and
threads; and for the run: frames dropped by the camera, the controller's command rate and its jitter
(intervals between received ``controller/cmd_vel`` messages). At the end it prints one table over time
and the growth of each process's RSS and descriptors from the end of the warm-up to the end (target:
no growth beyond 5 %).

    python benchmarks/soak.py --minutes 30
    python benchmarks/soak.py --minutes 5 --every 15 --warmup 60 --json soak.json --plot soak.png

Repeated goals within the same processes would need the simulator to move the robot back to the start,
which the SIL nodes do not offer; a new run per goal would restart the processes and hide their growth.
"""

from __future__ import annotations

import argparse
import json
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
from omniservo.sil import SilOptions, SilRun  # noqa: E402

PROCS = ("camera", "vision", "controller", "driver", "recorder", "simbase")


class SoakRun(SilRun):
    """A SIL run that samples its processes every ``every`` s until it ends."""

    def __init__(self, opts: SilOptions, every: float, say=None) -> None:
        super().__init__(opts, None)
        self.every = every
        self.say = say
        self.samples: list[dict[str, Any]] = []
        self._cmd_times: list[int] = []
        self._lock2 = threading.Lock()
        self._done = threading.Event()

    def _on_cmd(self, _t: str, _m: M.Message) -> None:
        with self._lock2:
            self._cmd_times.append(time.monotonic_ns())

    def _sample_loop(self) -> None:
        while self.launcher is None:
            if self._done.is_set():
                return
            time.sleep(0.05)
        la = self.launcher
        la.bus.subscribe_messages("controller/cmd_vel", self._on_cmd)
        t0 = time.monotonic()
        handles: dict[str, psutil.Process] = {}
        while not self._done.wait(self.every):
            row: dict[str, Any] = {"t": time.monotonic() - t0, "phase": self.state.phase}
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
            row["dropped"] = la.counter("camera", "dropped")
            with self._lock2:
                ts, self._cmd_times = self._cmd_times, self._cmd_times[-1:]
            dts = [(b - a) * 1e-9 for a, b in zip(ts, ts[1:], strict=False)]
            row["cmd_hz"] = 1.0 / statistics.mean(dts) if dts else float("nan")
            row["cmd_dt_p50_ms"] = statistics.median(dts) * 1e3 if dts else float("nan")
            row["cmd_dt_p99_ms"] = sorted(dts)[int(0.99 * (len(dts) - 1))] * 1e3 if dts else float("nan")
            row["cmd_dt_std_ms"] = statistics.pstdev(dts) * 1e3 if len(dts) > 1 else float("nan")
            self.samples.append(row)
            if self.say is not None:
                mem = " ".join(f"{n[:4]} {row.get(n + '.rss_mb', float('nan')):.0f}" for n in PROCS)
                self.say(f"[{row['t']:7.0f} s] {row['phase']:<6} RSS MB: {mem}; cmd {row['cmd_hz']:.1f} Hz "
                         f"(p99 {row['cmd_dt_p99_ms']:.0f} ms); dropped {row['dropped']:.0f}")

    def run(self) -> dict[str, Any]:
        th = threading.Thread(target=self._sample_loop, daemon=True)
        th.start()
        try:
            return super().run()
        finally:
            self._done.set()
            th.join(2.0)


def growth(samples: list[dict[str, Any]], key: str, warmup: float) -> tuple[float, float, float] | None:
    """(value after warm-up, value at the end, growth %) of a sampled quantity."""
    xs = [(s["t"], s[key]) for s in samples if key in s and s["t"] >= warmup]
    if len(xs) < 2:
        return None
    a, b = xs[0][1], xs[-1][1]
    return a, b, (b - a) / a * 100.0 if a else float("nan")


def report(samples: list[dict[str, Any]], warmup: float, summary: dict[str, Any]) -> str:
    lines = []
    head = ["t s", "phase", *(f"{n} MB" for n in PROCS), "fds tot", "cmd Hz", "p99 ms", "std ms", "dropped"]
    rows = [head]
    step = max(1, len(samples) // 15)
    for s in samples[::step] + ([samples[-1]] if samples and (len(samples) - 1) % step else []):
        mem = [f"{s.get(n + '.rss_mb', float('nan')):.0f}" for n in PROCS]
        fds = str(sum(int(s.get(n + ".fds", 0)) for n in PROCS))
        rows.append([f"{s['t']:.0f}", str(s["phase"]), *mem, fds, f"{s['cmd_hz']:.1f}",
                     f"{s['cmd_dt_p99_ms']:.0f}", f"{s['cmd_dt_std_ms']:.1f}", f"{s['dropped']:.0f}"])
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines += ["  ".join(c.rjust(x) for c, x in zip(r, w, strict=True)) for r in rows]
    lines.append("")
    lines.append(f"growth from t = {warmup:.0f} s (end of warm-up) to the end:")
    lines.append(f"{'process':<11} {'RSS MB':>15} {'RSS %':>7} {'fds':>9} {'threads':>9}")
    for n in PROCS:
        g = growth(samples, f"{n}.rss_mb", warmup)
        f = growth(samples, f"{n}.fds", warmup)
        t = growth(samples, f"{n}.threads", warmup)
        if g is None:
            continue
        lines.append(f"{n:<11} {g[0]:6.1f} -> {g[1]:6.1f} {g[2]:+6.1f}% {f[0]:3.0f} -> {f[1]:3.0f} "
                     f"{t[0]:3.0f} -> {t[1]:3.0f}")
    fr = [s["frames"] for s in samples]
    dr = [s["dropped"] for s in samples]
    if fr:
        pct = 100 * dr[-1] / max(fr[-1], 1)
        lines.append(f"frames rendered {fr[-1]:.0f}, dropped {dr[-1]:.0f} ({pct:.2f} %)")
    lines.append(f"run: outcome {summary.get('outcome')}, reached {summary.get('reached')}, "
                 f"final error {summary.get('final_position_error_m', float('nan')):.3f} m")
    return "\n".join(lines)


def plot(samples: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = [s["t"] / 60 for s in samples]
    for n in PROCS:
        a.plot(t, [s.get(f"{n}.rss_mb", float("nan")) for s in samples], label=n)
    a.set_ylabel("RSS (MB)")
    a.legend(ncol=3, fontsize=8)
    a.grid(alpha=0.3)
    b.plot(t, [s["cmd_dt_p50_ms"] for s in samples], label="cmd interval p50")
    b.plot(t, [s["cmd_dt_p99_ms"] for s in samples], label="cmd interval p99")
    b.set_ylabel("ms")
    b.set_xlabel("minutes since the processes started")
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="minutes held at the goal after it (30)")
    ap.add_argument("--every", type=float, default=10.0, help="s between samples (10)")
    ap.add_argument("--warmup", type=float, default=120.0, help="s excluded from the growth figures (120)")
    ap.add_argument("--base", choices=("pioneer", "mavlink"), default="pioneer")
    ap.add_argument("--out", default="runs/soak", help="run folder (runs/soak)")
    ap.add_argument("--json", help="write the samples to this JSON file")
    ap.add_argument("--plot", help="write a PNG of memory and command intervals over time")
    a = ap.parse_args(argv)
    opts = SilOptions(base=a.base, out_dir=a.out, report=False, timeout=600.0 + a.minutes * 60.0,
                      settle_s=a.minutes * 60.0)
    run = SoakRun(opts, a.every, say=lambda line: print(line, flush=True))
    summary = run.run()
    print()
    print(report(run.samples, a.warmup, summary))
    if a.json:
        Path(a.json).write_text(json.dumps({"samples": run.samples, "summary": summary}, indent=1,
                                           default=str))
    if a.plot:
        plot(run.samples, a.plot)
        print(f"plot: {a.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
