"""Across machines: frame-to-wire latency with the controller on the far side of a slow link, where the time
goes hop by hop, and the stop after lost links. Needs root and iproute2 (hosts are network namespaces, like
tests/test_netns.py).

The robot (fake base, driver, camera, vision, a recorder) and the station (controller, recorder) are
namespaces joined through a third one running ``sim_hw.tcp_relay`` (``--delay`` one way, ``--jitter``,
``--loss``). One SIL run of the paper's scenario (``--scenario``); ``--cuts`` times the link is cut for
``--cut`` s, each cut made while the base is driving (a watcher on the robot's bus says when it has been
moving for 0.3 s) and at least ``--every`` s after the link came back. From the two hosts' logs (one
machine, so one clock for every namespace):

* frame to wire: for every new command the driver wrote, ``cmd_sent - cmd_stamp`` (the command's stamp
  is its frame's time), outside the cuts; target p99 <= 50 ms + the round trip. The same split into
  hops, cumulative from the frame's stamp: the measurement published on the robot, received on the
  station, the command computed there, received on the robot, on the wire;
* lost-link stop: from each cut to the first ground-truth sample with the drives at zero; target <=
  cmd_timeout + one base period (0.6 s) in every cut.

To take the path apart: ``--delay 0 --jitter 0 --loss 0`` (the relay at zero delay), ``--link direct``
(a veth between the two hosts, no relay, no cuts), ``--topology loopback`` (both hosts on this
namespace's loopback addresses, no relay; ``--no-tls`` there for plain TCP), ``--station-frames N``
(``bus.frames``: the camera frames per second the robot sends to the station; 0: none; "all": every
frame).

    sudo python benchmarks/link.py [--delay 0.02] [--jitter 0.005] [--loss 0.01] [--cuts 10]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from omniservo.certs import make_certs  # noqa: E402
from omniservo.recorder import read_log  # noqa: E402
from sim_hw.netns import Hosts  # noqa: E402

PY = sys.executable

#: Runs on the robot's side: says "driving" once the base has been driving for 0.3 s, "still" when it
#: stops (the cuts are placed on the first).
WATCH = r"""
import sys, time
from pathlib import Path
sys.path.insert(0, ".")
from omniservo.bus import Bus, BusConfig
folder = Path(sys.argv[1])
while not (folder / "bus.txt").exists():
    time.sleep(0.1)
endpoint, run = (folder / "bus.txt").read_text().split()
bus = Bus(BusConfig(run_id=run, mode="client", connect=(endpoint,)))
st = {"since": None, "said": ""}
def say(w):
    if st["said"] != w:
        st["said"] = w
        print(w, flush=True)
def on_gt(_t, g):
    if abs(g.v_target) < 0.01 and abs(g.w_target) < 0.02:
        st["since"] = None
        say("still")
    elif st["since"] is None:
        st["since"] = time.monotonic()
    elif time.monotonic() - st["since"] > 0.3:
        say("driving")
bus.subscribe_messages("sim/ground_truth", on_gt)
while True:
    time.sleep(1)
"""


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def first_by_stamp(msgs) -> dict[int, int]:
    """stamp -> the first log time of a topic's messages with that stamp."""
    out: dict[int, int] = {}
    for m in msgs:
        out.setdefault(m.stamp, m.log_time)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper_section6")
    p.add_argument("--delay", type=float, default=0.02, help="s one way (0.02)")
    p.add_argument("--jitter", type=float, default=0.005, help="s (0.005)")
    p.add_argument("--loss", type=float, default=0.01, help="segment loss (0.01)")
    p.add_argument("--rto", type=float, default=0.2,
                   help="s a lost segment arrives late (0.2: TCP's minimum retransmission timeout)")
    p.add_argument("--cuts", type=int, default=10)
    p.add_argument("--cut", type=float, default=1.0, help="s each cut lasts (1)")
    p.add_argument("--every", type=float, default=2.0,
                   help="s at least between a restore and the next cut (2)")
    p.add_argument("--cmd-timeout", type=float, default=0.5)
    p.add_argument("--topology", choices=("netns", "loopback", "single"), default="netns",
                   help="netns (default), loopback (two hosts on 127.0.0.2/3), single (one host, no hosts:)")
    p.add_argument("--link", choices=("relay", "direct"), default="relay",
                   help="netns: through the relay's namespace (default) or a veth between the hosts")
    p.add_argument("--no-tls", action="store_true", help="loopback only: plain TCP between the routers")
    p.add_argument("--frames", default=None,
                   help="bus.frames: camera frames/s sent to the station (0: none, all: every frame; "
                   "default: the launch file's default)")
    a = p.parse_args()
    if a.topology in ("loopback", "single") or a.link == "direct":
        a.cuts = 0
    if a.topology == "single":
        a.no_tls = True
    elif a.no_tls and a.topology != "loopback":
        p.error("--no-tls: only on loopback (off loopback the bus is TLS or nothing)")
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        names = ["robot", "wan", "station"] if a.topology == "netns" else []
        with Hosts(names) as h:
            return bench(a, h, tmp, env)


def bench(a, h: Hosts, tmp: Path, env: dict) -> int:
    import psutil

    netns = a.topology == "netns"
    relay = None
    if netns and a.link == "relay":
        h.link("robot", "10.62.1.2", "wan", "10.62.1.1")
        h.link("wan", "10.62.2.1", "station", "10.62.2.2")
        robot_addr, robot_listen, station_addr = "10.62.2.1", "10.62.1.2", "10.62.2.2"
    elif netns:
        h.link("robot", "10.62.2.1", "station", "10.62.2.2")
        robot_addr, robot_listen, station_addr = "10.62.2.1", "10.62.2.1", "10.62.2.2"
    else:
        robot_addr = robot_listen = "127.0.0.2"
        station_addr = "127.0.0.3"
    tls = not a.no_tls
    if tls:
        make_certs(tmp / "certs", [("robot", sorted({robot_addr, robot_listen})),
                                   ("station", [station_addr])])
    launch = tmp / "l.yaml"
    frames = "" if a.frames is None else f"  frames: {a.frames}\n"
    single = a.topology == "single"
    launch.write_text(
        f"sim: {a.scenario}\ncmd_timeout: {a.cmd_timeout}\ntimeout: 150\nout: runs\n" + ("" if single else
        f"hosts:\n  robot: {{address: {robot_addr}, listen: {robot_listen}}}\n  station: {station_addr}\n"
        "nodes:\n  driver: robot\n  camera: robot\n  vision: robot\n  recorder.robot: robot\n"
        "  controller: station\n  recorder: station\n"
        f"bus:\n{frames}" + (f"  certs: {tmp / 'certs'}\n" if tls else "")
        + f"  wait: 90\n  link_timeout: {a.cut + 4}\n"))

    def popen(host, argv, **kw):
        kw.setdefault("cwd", ROOT)
        kw.setdefault("env", env)
        if netns:
            return h.popen(host, argv, **kw)
        q = subprocess.Popen(argv, **kw)
        h.procs.append(q)
        return q

    if relay is None and netns and a.link == "relay":
        relay = popen("wan", [PY, "-m", "sim_hw.tcp_relay", "--listen", "10.62.2.1:7447", "--target",
                              "10.62.1.2:7447", "--delay", str(a.delay), "--jitter", str(a.jitter),
                              "--loss", str(a.loss), "--rto", str(a.rto)],
                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        relay.stdout.readline()

    def cmd(c: str) -> str:
        relay.stdin.write(c + "\n")
        relay.stdin.flush()
        return relay.stdout.readline()

    runs = []
    lines: list[str] = []
    for host in ("station",) if single else ("robot", "station"):
        where = [] if single else ["--host", host, "--run-id", "bench"]
        argv = [PY, "-m", "omniservo", "run", "--config", str(launch), *where, "--no-report"]
        runs.append(popen(host, argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp))

    def follow():
        for x in iter(runs[-1].stderr.readline, ""):
            lines.extend(x.split("\r"))

    threading.Thread(target=follow, daemon=True).start()
    watch = popen("robot", [PY, "-c", WATCH, str(tmp / "runs" / "bench" / "robot")], stdout=subprocess.PIPE,
                  text=True) if not single else None
    state = {"now": "", "at": 0.0}

    def watched():
        for x in iter(watch.stdout.readline, ""):
            state.update(now=x.strip(), at=time.monotonic())

    if watch is not None:
        threading.Thread(target=watched, daemon=True).start()
    deadline = time.monotonic() + 180
    while not any("] rotate" in x or "] step1" in x for x in lines) and time.monotonic() < deadline:
        time.sleep(0.1)
    load0 = os.getloadavg()[0]
    print(f"# {a.topology}" + (f", {a.link}" if netns else "") + (", TLS" if tls else ", plain TCP")
          + (f"; link {a.delay * 1e3:g} ms ± {a.jitter * 1e3:g} ms one way, loss {a.loss:g} "
             f"(rto {a.rto:g} s); "
             f"{a.cuts} cuts of {a.cut:g} s while driving, >= {a.every:g} s apart" if relay else "")
          + f"; bus.frames {a.frames or 'default'}"
          + f" (load {load0:.1f})", flush=True)
    cpu0 = {}
    watched_procs = {"relay": relay, "robot run": runs[0], "station run": runs[-1]}
    if single:
        watched_procs = {"run": runs[0]}
    for k, q in watched_procs.items():
        try:
            if q is not None:
                pr = psutil.Process(q.pid)
                cpu0[k] = (pr, sum(pr.cpu_times()[:2]), time.monotonic())
        except psutil.Error:
            pass
    cuts = []
    last = time.monotonic()
    while len(cuts) < a.cuts and all(q.poll() is None for q in runs):
        if state["now"] != "driving" or time.monotonic() - last < a.every:
            time.sleep(0.02)
            continue
        t = int(cmd("cut").split()[1])
        time.sleep(a.cut)
        cuts.append((t, int(cmd("restore").split()[1])))
        last = time.monotonic()
        print(f"  cut {len(cuts)} of {a.cuts}", flush=True)
    if not a.cuts:
        while all(q.poll() is None for q in runs) and not any("done" in x for x in lines[-3:]):
            time.sleep(0.2)
    cpu = {k: 100 * (sum(pr.cpu_times()[:2]) - c0) / (time.monotonic() - t0)
           for k, (pr, c0, t0) in cpu0.items() if pr.is_running()}
    stats = cmd("stats").strip() if relay is not None else ""
    for q in runs:
        if q.poll() is None:
            q.send_signal(2)
    for q in runs:
        q.wait(timeout=90)
    if watch is not None:
        watch.kill()
    load1 = os.getloadavg()[0]
    rdir = next((tmp / "runs").iterdir()) if single else tmp / "runs" / "bench" / "robot"
    rlog = read_log(rdir / "run.robot.mcap" if (rdir / "run.robot.mcap").exists() else rdir / "run.mcap")
    sfile = tmp / "runs" / "bench" / "station" / "run.mcap"
    slog = rlog if single else read_log(sfile) if sfile.exists() else None
    if slog is None:
        from omniservo.recorder import LogContents

        slog = LogContents(path=sfile)
    report(a, cuts, rlog, slog, cpu, stats, load0, load1)
    return 0


def report(a, cuts, rlog, slog, cpu, stats, load0, load1) -> None:
    gt = rlog.decoded("sim/ground_truth")
    sent: dict[int, int] = {}
    for st in rlog.decoded("base/status"):
        if st.cmd_stamp and st.cmd_sent and st.cmd_stamp not in sent:
            sent[st.cmd_stamp] = st.cmd_sent
    inside = [(t0, t1 + int(1e9)) for t0, t1 in cuts]

    def outside(f: int) -> bool:
        return not any(t0 <= f <= t1 for t0, t1 in inside)

    meas_pub = {m.stamp: m.stamp + int(m.decode().latency_s * 1e9) for m in rlog.topic("vision/measurement")}
    meas_station = first_by_stamp(slog.topic("vision/measurement"))
    computed: dict[int, int] = {}
    for c in rlog.decoded("controller/state"):
        if c.measurement_stamp:
            computed.setdefault(c.measurement_stamp, c.stamp)
    cmd_robot = first_by_stamp(rlog.topic("controller/cmd_vel"))
    frame_station = first_by_stamp(slog.topic("camera/image"))
    frame_robot = first_by_stamp(rlog.topic("camera/image"))
    keys = sorted(f for f in sent if outside(f))
    rt = 2 * a.delay * 1e3

    def stage(d: dict[int, int], ks=keys) -> np.ndarray:
        return np.array([(d[f] - f) * 1e-6 for f in ks if f in d])

    print(f"\n{'stage (cumulative from the frame stamp), ms':<46} {'median':>7} {'p90':>7} {'p99':>7} "
          f"{'n':>5}")
    rows = [
        ("frame on the robot's bus (recorder.robot)", stage(frame_robot, sorted(f for f in frame_robot
                                                                               if outside(f)))),
        ("measurement published (robot)", stage(meas_pub)),
        ("measurement received (station's recorder)", stage(meas_station)),
        ("command computed (controller, on its stamp)", stage(computed)),
        ("command received (robot's recorder)", stage(cmd_robot)),
        ("command bytes on the serial line (driver)", stage(sent)),
        ("frame received by the station's recorder", stage(frame_station, sorted(f for f in frame_station
                                                                               if outside(f)))),
    ]
    for name, v in rows:
        print(f"{name:<46} {pct(v, 50):>7.1f} {pct(v, 90):>7.1f} {pct(v, 99):>7.1f} {len(v):>5}")

    def hop(a_: dict[int, int], b_: dict[int, int]) -> np.ndarray:
        return np.array([(b_[f] - a_[f]) * 1e-6 for f in keys if f in a_ and f in b_])

    print(f"\n{'hop, per command, ms':<46} {'median':>7} {'p90':>7} {'p99':>7} {'n':>5}")
    for name, v in (
        ("frame stamp -> measurement published (robot)", stage(meas_pub)),
        ("measurement: robot -> controller computed", hop(meas_pub, computed)),
        ("command: computed -> robot's recorder", hop(computed, cmd_robot)),
        ("command: robot's recorder -> serial line", hop(cmd_robot, sent)),
        ("measurement published -> serial line (link)", hop(meas_pub, sent)),
    ):
        print(f"{name:<46} {pct(v, 50):>7.1f} {pct(v, 90):>7.1f} {pct(v, 99):>7.1f} {len(v):>5}")
    e2e = rows[5][1]
    target = 50 + rt
    print(f"\nframe to wire p99 {pct(e2e, 99):.1f} ms; target <= 50 ms + round trip {rt:.0f} ms = "
          f"{target:.0f} ms: {'met' if pct(e2e, 99) <= target else 'NOT met'}")
    hb = [x for x in rlog.decoded("heartbeat/vision") if "mean_process_s" in x.counters]
    if hb:
        c = dict(zip(hb[-1].counters, hb[-1].values, strict=True))
        keys = ("mean_age_at_start_s", "mean_decode_s", "mean_process_s", "mean_process_cpu_s")
        print("vision, means (ms): "
              + ", ".join(f"{k[5:-2]} {c[k] * 1e3:.1f}" for k in keys if k in c)
              + f"; frames processed {c.get('frames_processed', 0):.0f}, "
              f"dropped {c.get('frames_dropped', 0):.0f}")
    span = (max(frame_station) - min(frame_station)) * 1e-9 if len(frame_station) > 1 else float("nan")
    print(f"frames in the station's log: {len(frame_station)} ({len(frame_station) / span:.1f}/s); "
          f"in the robot's: {len(frame_robot)}")
    sizes = {t: [len(m.data) for m in rlog.messages if m.topic == t]
             for t in ("vision/measurement", "controller/cmd_vel", "camera/image")}
    print("bytes a message, median: " + ", ".join(f"{t} {int(np.median(v)) if v else 0}"
                                                   for t, v in sizes.items()))
    print("CPU % of one core: " + ", ".join(f"{k} {v:.0f}" for k, v in cpu.items())
          + f"; load {load0:.1f} -> {load1:.1f}")
    if stats:
        print(f"relay: {stats}")
    if not cuts:
        return
    bound = a.cmd_timeout + 0.1
    print(f"\n{'cut':>4} {'driving':>8} {'zero after s':>13}  (bound {bound:.2f} s)")
    ok = n = 0
    for i, (t0, _t1) in enumerate(cuts, 1):
        before = [g for g in gt if g.stamp <= t0]
        driving = bool(before) and (before[-1].v_target != 0 or before[-1].w_target != 0)
        z = next((g for g in gt if g.stamp > t0 and g.v_target == 0 and g.w_target == 0), None)
        dt = (z.stamp - t0) * 1e-9 if z is not None else float("nan")
        n += driving
        ok += driving and dt <= bound
        print(f"{i:>4} {'yes' if driving else 'no':>8} {dt:>13.3f}")
    print(f"\nlost-link stop within {bound:.2f} s: {ok} of {len(cuts)} cuts ({n} made while driving)")
    if len(cuts) < a.cuts:
        print(f"(the run ended after {len(cuts)} of the {a.cuts} cuts asked for: fewer --every s, or --cuts)")


if __name__ == "__main__":
    sys.exit(main())
