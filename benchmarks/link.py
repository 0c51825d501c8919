"""Across machines: frame-to-wire latency with the controller on the far side of a slow link, and the stop
after lost links. Needs root and iproute2 (hosts are network namespaces, like tests/test_netns.py).

The robot (fake base, driver, camera, vision, a recorder) and the station (controller, recorder) are
namespaces joined through a third one running ``sim_hw.tcp_relay`` (``--delay`` one way, ``--jitter``,
``--loss``). One SIL run of the paper's scenario (``--scenario``); every ``--every`` s the link is cut for
``--cut`` s, ``--cuts`` times. From the robot's own log:

* frame to wire: for every new command the driver wrote, ``cmd_sent - cmd_stamp`` (the command's stamp
  is its frame's time), outside the cuts: the frame crossed robot → station as a measurement, the command
  station → robot; target p99 <= 50 ms + the round trip;
* lost-link stop: from each cut to the first ground-truth sample with the drives at zero, for the cuts
  where the base was driving; target <= cmd_timeout + one base period (0.6 s) in every one.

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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper_section6")
    p.add_argument("--delay", type=float, default=0.02, help="s one way (0.02)")
    p.add_argument("--jitter", type=float, default=0.005, help="s (0.005)")
    p.add_argument("--loss", type=float, default=0.01, help="segment loss (0.01)")
    p.add_argument("--cuts", type=int, default=10)
    p.add_argument("--cut", type=float, default=1.0, help="s each cut lasts (1)")
    p.add_argument("--every", type=float, default=3.0, help="s between cuts (3)")
    p.add_argument("--cmd-timeout", type=float, default=0.5)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as td, Hosts(["robot", "wan", "station"]) as h:
        tmp = Path(td)
        h.link("robot", "10.62.1.2", "wan", "10.62.1.1")
        h.link("wan", "10.62.2.1", "station", "10.62.2.2")
        make_certs(tmp / "certs", [("robot", ["10.62.2.1", "10.62.1.2"]), ("station", ["10.62.2.2"])])
        launch = tmp / "l.yaml"
        launch.write_text(
            f"sim: {a.scenario}\ncmd_timeout: {a.cmd_timeout}\ntimeout: 120\nout: runs\n"
            "hosts:\n  robot: {address: 10.62.2.1, listen: 10.62.1.2}\n  station: 10.62.2.2\n"
            "nodes: {driver: robot, camera: robot, vision: robot, recorder.robot: robot, "
            "controller: station, "
            f"recorder: station}}\nbus: {{certs: {tmp / 'certs'}, wait: 90, link_timeout: {a.cut + 4}}}\n")
        relay = h.popen("wan", [PY, "-m", "sim_hw.tcp_relay", "--listen", "10.62.2.1:7447", "--target",
                                "10.62.1.2:7447", "--delay", str(a.delay), "--jitter", str(a.jitter),
                                "--loss", str(a.loss)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                        text=True, cwd=ROOT)
        relay.stdout.readline()

        def cmd(c: str) -> int:
            relay.stdin.write(c + "\n")
            relay.stdin.flush()
            return int(relay.stdout.readline().split()[1])

        runs = []
        lines: list[str] = []
        for host in ("robot", "station"):
            q = h.popen(host, [PY, "-m", "omniservo", "run", "--config", str(launch), "--host", host,
                               "--run-id", "bench", "--no-report"], stdout=subprocess.DEVNULL,
                        stderr=subprocess.PIPE, text=True, cwd=tmp)
            runs.append(q)
        def follow():
            for x in iter(runs[1].stderr.readline, ""):
                lines.extend(x.split("\r"))

        threading.Thread(target=follow, daemon=True).start()
        deadline = time.monotonic() + 180
        while not any("] rotate" in x or "] step1" in x for x in lines) and time.monotonic() < deadline:
            time.sleep(0.1)
        print(f"# link {a.delay * 1e3:g} ms ± {a.jitter * 1e3:g} ms one way, loss {a.loss:g}; "
              f"{a.cuts} cuts of {a.cut:g} s every {a.every:g} s (load {os.getloadavg()[0]:.1f})", flush=True)
        cuts = []
        for _ in range(a.cuts):
            time.sleep(a.every)
            if any(q.poll() is not None for q in runs):
                break
            t = cmd("cut")
            time.sleep(a.cut)
            cuts.append((t, cmd("restore")))
        for q in runs:
            q.send_signal(2)
        for q in runs:
            q.wait(timeout=90)
        log = read_log(tmp / "runs" / "bench" / "robot" / "run.robot.mcap")
    gt = log.decoded("sim/ground_truth")
    seen: dict[int, int] = {}
    for st in log.decoded("base/status"):
        if st.cmd_stamp and st.cmd_sent and st.cmd_stamp not in seen:
            seen[st.cmd_stamp] = st.cmd_sent
    inside = [(t0, t1 + int(1e9)) for t0, t1 in cuts]
    e2e = np.array([(s - f) * 1e-6 for f, s in seen.items() if not any(t0 <= f <= t1 for t0, t1 in inside)])
    rt = 2 * a.delay * 1e3
    print(f"\nframe to wire (command bytes on the robot's serial line), n = {len(e2e)}: median "
          f"{np.median(e2e):.1f} ms, p99 {np.percentile(e2e, 99):.1f} ms; target <= 50 ms + round trip "
          f"{rt:.0f} ms = {50 + rt:.0f} ms: {'met' if np.percentile(e2e, 99) <= 50 + rt else 'NOT met'}")
    bound = a.cmd_timeout + 0.1
    print(f"\n{'cut':>4} {'driving':>8} {'zero after s':>13}  (bound {bound:.2f} s)")
    ok = n = 0
    for i, (t0, _t1) in enumerate(cuts, 1):
        before = [g for g in gt if g.stamp <= t0]
        driving = bool(before) and (before[-1].v_target != 0 or before[-1].w_target != 0)
        z = next((g for g in gt if g.stamp > t0 and g.v_target == 0 and g.w_target == 0), None)
        dt = (z.stamp - t0) * 1e-9 if z is not None else float("nan")
        if driving:
            n += 1
            ok += dt <= bound
        print(f"{i:>4} {'yes' if driving else 'no':>8} {dt:>13.3f}")
    print(f"\nlost-link stop within {bound:.2f} s: {ok} of {n} cuts made while driving")
    return 0


if __name__ == "__main__":
    sys.exit(main())
