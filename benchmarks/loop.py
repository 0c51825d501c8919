"""End-to-end loop benchmark in SIL: frame timestamp → command bytes on the serial line.

Runs the whole system (fake Pioneer on a pseudo-terminal, fake camera, vision, controller, driver,
recorder: real processes on the bus) for ``--seconds`` s of servoing at each frame rate, then reads the
log: for every new command the driver wrote, ``cmd_sent − cmd_stamp`` (the command's stamp is the frame
time of the measurement it came from). Also the cumulative stages (frame on the bus: the recorder's
receive time; measurement published; command computed), the loop rate achieved (measurements per
second), the CPU use of every process (psutil, % of one core) and the size of the log. Prints one
table per rate; the machine's load (1-minute average) before and after each run goes with it.

    python benchmarks/loop.py [--rates 15 30] [--seconds 20] [--format jpeg|png] [--jpeg-quality 90]
    python benchmarks/loop.py --accuracy [Q ...]   # vision accuracy through PNG / JPEG frames
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from omniservo.recorder import read_log  # noqa: E402
from omniservo.sil import SilOptions, SilRun  # noqa: E402

#: The first commands of a run come from the first frames, matched to the goal from scratch (no tracks
#: yet): the steady-state row leaves them out (ns after the first command's frame stamp).
WARMUP_NS = 2_000_000_000
MACHINE = "(machine)"


def sample_cpu(run: SilRun, stop: threading.Event, out: dict[str, list[float]]) -> None:
    procs: dict[str, psutil.Process] = {}
    psutil.cpu_percent()
    while not stop.wait(1.0):
        la = run.launcher
        if la is None:
            continue
        # the whole machine, % of one core (all cores: up to 100 x cores)
        out.setdefault(MACHINE, []).append(psutil.cpu_percent() * psutil.cpu_count())
        for name, st in list(la.procs.items()):
            try:
                if name not in procs:
                    procs[name] = psutil.Process(st.popen.pid)
                    procs[name].cpu_percent()
                else:
                    out.setdefault(name, []).append(procs[name].cpu_percent())
            except psutil.Error:
                pass


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def one(rate: float, seconds: float, base: str, fmt: str, quality: int) -> None:
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as td:
        run = SilRun(SilOptions(base=base, out_dir=td, timeout=seconds, report=False, frame_rate=rate,
                                frame_format=fmt, jpeg_quality=quality))
        stop = threading.Event()
        cpu: dict[str, list[float]] = {}
        th = threading.Thread(target=sample_cpu, args=(run, stop, cpu), daemon=True)
        th.start()
        t0 = time.monotonic()
        s = run.run()
        stop.set()
        wall = time.monotonic() - t0
        log = read_log(s["log"])
        log_mb = Path(s["log"]).stat().st_size / 1e6
    load1 = os.getloadavg()[0]
    status = log.decoded("base/status")
    seen: dict[int, int] = {}
    for st in status:
        if st.cmd_stamp and st.cmd_sent and st.cmd_stamp not in seen:
            seen[st.cmd_stamp] = st.cmd_sent
    e2e = np.array([(sent - stamp) * 1e-9 for stamp, sent in seen.items()]) * 1e3
    first = min(seen) if seen else 0
    steady = np.array([(sent - st) * 1e-9 for st, sent in seen.items() if st - first > WARMUP_NS]) * 1e3
    meas = log.decoded("vision/measurement")
    states = log.decoded("controller/state")
    vis = np.array([m.latency_s for m in meas]) * 1e3
    cam = np.array([(m.log_time - m.stamp) * 1e-9 for m in log.messages if m.topic == "camera/image"]) * 1e3
    ctl = np.array([(c.stamp - c.measurement_stamp) * 1e-9 for c in states if c.measurement_stamp]) * 1e3
    span = (meas[-1].stamp - meas[0].stamp) * 1e-9 if len(meas) > 1 else float("nan")
    frames = log.topics.get("camera/image", 0)
    fsize = np.array([len(m.data) for m in log.messages if m.topic == "camera/image"]) / 1e3
    what = fmt + (f" q{quality}" if fmt == "jpeg" else "")
    print(f"\n## {rate:g} Hz frames, 640x480 {what}, {base} fake, {seconds:g} s of servoing "
          f"(wall {wall:.0f} s, load {load0:.1f} -> {load1:.1f})")
    print(f"{'stage (cumulative from the frame stamp)':<42} {'median ms':>10} {'p99 ms':>9} {'n':>6}")
    for name, a in (
        ("frame stamp -> frame received (render+enc)", cam),
        ("frame stamp -> measurement published", vis),
        ("frame stamp -> command computed", ctl),
        ("frame stamp -> command bytes on the wire", e2e),
        (f"  the same after the first {WARMUP_NS * 1e-9:g} s", steady),
    ):
        print(f"{name:<42} {pct(a, 50):>10.1f} {pct(a, 99):>9.1f} {len(a):>6}")
    hb = [h for h in log.decoded("heartbeat/vision") if "mean_process_s" in h.counters]
    if hb:
        c = dict(zip(hb[-1].counters, hb[-1].values, strict=True))
        print(f"{'vision process, mean over the run':<42} {'ms':>10}")
        for key, label in (
            ("mean_age_at_start_s", "  frame stamp -> processing starts"),
            ("mean_decode_s", "  decode"),
            ("mean_process_s", "  pipeline (wall)"),
            ("mean_process_cpu_s", "  pipeline (CPU of its thread)"),
        ):
            if key in c:
                print(f"{label:<42} {c[key] * 1e3:>10.1f}")
    print(f"{'frames rendered / s':<40} {frames / span if span else float('nan'):>10.1f}")
    print(f"{'measurements / s (loop rate)':<40} {len(meas) / span if span else float('nan'):>10.1f}")
    print(f"{'frames dropped (camera + vision)':<40} {s['frames_dropped']:>10d}")
    print(f"{'frame size, median kB':<40} {float(np.median(fsize)) if len(fsize) else float('nan'):>10.0f}")
    logged_s = (log.messages[-1].log_time - log.messages[0].log_time) * 1e-9 if log.messages else float("nan")
    print(f"{'log size MB (MB per 40 s logged)':<40} {log_mb:>10.1f} ({log_mb * 40 / logged_s:.0f})")
    print(f"{'process':<40} {'CPU % (median of 1 s samples)':>30}")
    med = {name: float(np.median(v[2:] or v)) if v else float("nan") for name, v in cpu.items()}
    for name in sorted(med):
        if name != MACHINE:
            print(f"{name:<40} {med[name]:>10.0f}")
    if MACHINE in med:
        ours = sum(v for k, v in med.items() if k != MACHINE)
        print(f"{'this run, all processes':<40} {ours:>10.0f}")
        print(f"{'other work on the machine':<40} {med[MACHINE] - ours:>10.0f}  "
              f"(of {100 * psutil.cpu_count()} for {psutil.cpu_count()} cores)")


def accuracy(qualities: list[int], n_poses: int = 24, seed: int = 3) -> None:
    """The vision pipeline's |y1|, |y2| error (deg, max of the two) on frames through each encoding: lossless
    and JPEG at ``qualities``, at ``n_poses`` random poses 0.3-5 m from the goal, any heading (one
    measurement from scratch per pose, the goal image through the same encoding)."""
    import math

    import cv2

    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import GOAL_POSE, load_scenario
    from vision.camera import load_calibration
    from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline

    cv2.setNumThreads(1)
    sc = load_scenario("paper_section6")
    r = OmniRenderer(sc.camera_path(), sc.scene())
    cam, cfg = load_calibration(sc.camera_path()), PipelineConfig()
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n_poses):
        d, a, th = rng.uniform(0.3, 5.0), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
        poses.append((d * math.cos(a), d * math.sin(a), th))
    goal_img = r.render(tuple(GOAL_POSE))
    imgs = [r.render(q, i) for i, q in enumerate(poses)]

    def through(img, q):
        if q is None:
            return img
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
        return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)

    print(f"\n## vision accuracy through the frame encoding ({n_poses} poses, seed {seed})")
    print(f"{'encoding':<12} {'d>=1 m median':>14} {'max':>6} {'n':>4} "
          f"{'d<1 m median':>13} {'max':>6} {'n':>4} {'not good':>9}")
    for q in [None, *qualities]:
        goal = GoalImage.from_image(through(goal_img, q), cam, cfg)
        far, near, bad = [], [], 0
        for (x, y, th), img in zip(poses, imgs, strict=True):
            m = VisionPipeline(cam, goal, cfg).process(through(img, q), 1)
            if m.quality != "good" or m.y1 is None or not math.isfinite(m.y1):
                bad += 1
                continue
            y2 = math.atan2(x, y)
            y1 = math.remainder(y2 + th - math.pi / 2, 2 * math.pi)
            e = math.degrees(max(abs(math.remainder(m.y1 - y1, 2 * math.pi)),
                                 abs(math.remainder(m.y2 - y2, 2 * math.pi))))
            (far if math.hypot(x, y) >= 1.0 else near).append(e)
        cells = []
        for a in (far, near):
            cells += [pct(np.array(a), 50), float(np.max(a)) if a else float("nan"), len(a)]
        name = "png" if q is None else f"jpeg q{q}"
        print(f"{name:<12} {cells[0]:>14.2f} {cells[1]:>6.2f} {cells[2]:>4d} "
              f"{cells[3]:>13.2f} {cells[4]:>6.2f} {cells[5]:>4d} {bad:>9d}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", type=float, nargs="+", default=[15.0, 30.0], help="frame rates, Hz")
    p.add_argument("--seconds", type=float, default=20.0, help="s of servoing per rate")
    p.add_argument("--base", choices=("pioneer", "mavlink"), default="pioneer")
    p.add_argument("--format", choices=("jpeg", "png"), default="jpeg", help="camera frames (jpeg)")
    p.add_argument("--jpeg-quality", type=int, default=90, help="1-100 (90)")
    p.add_argument("--accuracy", type=int, nargs="*", metavar="Q",
                   help="instead: the vision accuracy on rendered frames, lossless and through JPEG at "
                   "these qualities (default 95 90 80)")
    a = p.parse_args()
    if a.accuracy is not None:
        accuracy(a.accuracy or [95, 90, 80])
        return 0
    print(f"# omniservo loop benchmark ({psutil.cpu_count()} cores, load {psutil.getloadavg()[0]:.1f})")
    for r in a.rates:
        one(r, a.seconds, a.base, a.format, a.jpeg_quality)
    return 0


if __name__ == "__main__":
    sys.exit(main())
