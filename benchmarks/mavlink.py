"""MAVLink driver benchmark over sim_hw's fake ArduPilot Rover: command-to-wire latency, command rate,
odometry rate, connect time.

    python benchmarks/mavlink.py [--seconds 5] [--rate 100] [--transport udp,tcp,pty,udp+signing]

Same method as ``benchmarks/driver.py``: a command enters the driver loop (``DriverLoop.command`` then
``step``) and is timed to two points:

* ``write``: ``MavlinkBase.send_velocity`` returned (the SET_POSITION_TARGET_LOCAL_NED frame is in
  the kernel's socket / pty buffer);
* ``wire``: the fake rover's thread has parsed the frame (the far end of the link).

Commands alternate between two speeds less than one acceleration step apart, so every one changes
the output and goes out at once. The command rate is setpoints per second the fake received with the
loop running flat out; the odometry rate is new odometry samples per second the base decoded with
LOCAL_POSITION_NED and ATTITUDE each asked for at 10 Hz (each message updates the pose). ``connect``
is the time of ``MavlinkBase.connect`` (heartbeat, four intervals, GUIDED, arming) against a fake
that is ready at once. Target: p99 of ``wire`` < 5 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_driver.driver import DriverLoop  # noqa: E402
from robot_driver.mavlink import MavlinkBase  # noqa: E402
from robot_driver.models import load_base_config  # noqa: E402

KEY = bytes(range(32))  # a benchmark key (signing cost only)


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def bench(transport: str, seconds: float, rate: float) -> dict:
    from sim_hw.fake_rover import FakeRover
    from sim_hw.world import DiffDriveWorld, WorldConfig

    cfg = load_base_config("ardurover")
    link, _, extra = transport.partition("+")
    key = KEY if extra == "signing" else None
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    kw = {"udp_port": 0} if link == "udp" else {"tcp_port": 0} if link == "tcp" else {"pty": True}
    rover = FakeRover(world, ready_delay=0.0, signing_key=key, log=lambda m: None, **kw)
    rx: list[tuple[int, float]] = []
    orig = rover._setpoint

    def tap(m, t):  # record when the fake parsed each setpoint, then let it act
        rx.append((time.perf_counter_ns(), m.vx))
        orig(m, t)

    rover._setpoint = tap
    with rover:
        url = {"udp": f"udpout:127.0.0.1:{rover.udp_port}", "tcp": f"tcp:127.0.0.1:{rover.tcp_port}"}.get(
            link, rover.pty_path
        )
        base = MavlinkBase(url, signing_key=key, arm_retry_period=0.2)
        t0 = time.perf_counter()
        base.connect(timeout=10)
        t_connect = time.perf_counter() - t0
        loop = DriverLoop(base, cfg.limits, cmd_timeout=0.5, reconnect=False)
        loop.step()
        time.sleep(0.1)

        # ---- latency at `rate` Hz
        rx.clear()
        sent: list[tuple[int, int, float]] = []  # (t_in, t_written, u1)
        period = 1.0 / rate
        n = int(seconds * rate)
        speeds = (0.001, 0.002)  # m/s, < one acceleration step apart
        t_next = time.monotonic()
        for i in range(n):
            t_in = time.perf_counter_ns()
            loop.command(speeds[i % 2], 0.0)
            r = loop.step()
            t_w = time.perf_counter_ns()
            if r.sent:
                sent.append((t_in, t_w, r.u1))
            if i % max(1, int(rate)) == 0:
                print(f"  [{transport}] latency run {i / rate:4.1f}/{seconds:.0f} s", file=sys.stderr)
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.2)
        got = [g for g in rx if g[1] != 0.0]
        k = min(len(sent), len(got))
        write_ms = [(w - t) / 1e6 for t, w, _ in sent]
        wire_ms = [(got[j][0] - sent[j][0]) / 1e6 for j in range(k)]
        matched = sum(1 for j in range(k) if abs(got[j][1] - sent[j][2]) < 1e-6)

        # ---- command rate, flat out
        rx.clear()
        t0 = time.monotonic()
        steps = 0
        while time.monotonic() - t0 < min(2.0, seconds):
            loop.command(speeds[steps % 2], 0.0)
            loop.step()
            steps += 1
        dt_flat = time.monotonic() - t0
        time.sleep(0.2)
        cmd_rate = len(rx) / dt_flat

        # ---- odometry rate at a 100 Hz loop
        odo = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < min(3.0, seconds):
            odo += loop.step().new_odometry
            time.sleep(0.01)
        odo_rate = odo / (time.monotonic() - t0)
        loop.shutdown()
    return {
        "transport": transport,
        "samples": k,
        "matched": matched,
        "connect": t_connect,
        "write_med": statistics.median(write_ms),
        "write_p99": _pct(write_ms, 0.99),
        "wire_med": statistics.median(wire_ms),
        "wire_p99": _pct(wire_ms, 0.99),
        "wire_max": max(wire_ms),
        "cmd_rate": cmd_rate,
        "loop_rate": steps / dt_flat,
        "odo_rate": odo_rate,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the latency run, s")
    ap.add_argument("--rate", type=float, default=100.0, help="command rate of the latency run, Hz")
    ap.add_argument("--transport", default="udp,tcp,pty,udp+signing", help="comma-separated")
    args = ap.parse_args(argv)
    results = [bench(t.strip(), args.seconds, args.rate) for t in args.transport.split(",") if t.strip()]
    print()
    print(
        f"{'transport':<12} {'n':>5} {'connect':>8} {'write med':>10} {'write p99':>10} {'wire med':>9} "
        f"{'wire p99':>9} {'wire max':>9} {'cmd/s':>7} {'loop/s':>7} {'odom/s':>7}  p99<5ms"
    )
    for r in results:
        ok = "yes" if r["wire_p99"] < 5.0 else "NO"
        print(
            f"{r['transport']:<12} {r['samples']:>5} {r['connect']:>7.2f}s {r['write_med']:>8.3f}ms "
            f"{r['write_p99']:>8.3f}ms {r['wire_med']:>7.3f}ms {r['wire_p99']:>7.3f}ms "
            f"{r['wire_max']:>7.3f}ms "
            f"{r['cmd_rate']:>7.0f} {r['loop_rate']:>7.0f} {r['odo_rate']:>7.1f}  {ok}"
        )
        if r["matched"] != r["samples"]:
            print(
                f"  warning: {r['samples'] - r['matched']} setpoints did not match in order", file=sys.stderr
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
