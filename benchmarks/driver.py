"""Driver benchmark over sim_hw's fake Pioneer: command-to-wire latency, command rate, odometry rate.

    python benchmarks/driver.py [--seconds 5] [--rate 100] [--transport pty,tcp] [--plot latency.png]

Latency is measured from the moment a velocity command enters the driver loop (``DriverLoop.command``
then ``step``, as the driver process does on each bus message) to two points:

* ``write``: the driver's write to the port returned (the bytes are in the kernel's pty / socket);
* ``wire``: the fake Pioneer's thread has read and framed the VEL packet (the far end of the line).

Commands alternate between two speeds that differ by less than one acceleration step, so every
command changes the output and goes out at once. The command rate is the VEL packets per second the
fake received with the loop running flat out; the odometry rate is the SIPs per second the driver
decoded (the fake's SIP cycle is 50 ms here). Target: p99 of ``wire`` < 5 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_driver.arcos_base import ArcosBase  # noqa: E402
from robot_driver.driver import DriverLoop  # noqa: E402
from robot_driver.models import load_base_config  # noqa: E402


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def bench(transport: str, seconds: float, rate: float) -> dict:
    from sim_hw.fake_pioneer import FakePioneer
    from sim_hw.world import DiffDriveWorld, WorldConfig

    cfg = load_base_config("pioneer3dx")
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    kw = {"pty": True} if transport == "pty" else {"tcp_port": 0}
    fp = FakePioneer(world, "p3dx", sip_period=0.05, log=lambda m: None, **kw)
    rx: list[tuple[int, bytes]] = []
    orig = fp._packet

    def tap(s, data, now):  # record when the fake got each VEL packet, then let it act
        if data and data[0] == 11:
            rx.append((time.perf_counter_ns(), bytes(data)))
        orig(s, data, now)

    fp._packet = tap
    with fp:
        url = fp.pty_path if transport == "pty" else f"socket://127.0.0.1:{fp.tcp_port}"
        base = ArcosBase(url, cfg)
        base.connect(timeout=10)
        loop = DriverLoop(base, cfg.limits, cmd_timeout=0.5, reconnect=False)
        loop.step()
        time.sleep(0.1)

        # ---- latency at `rate` Hz
        rx.clear()
        sent: list[tuple[int, int, int]] = []  # (t_in, t_written, VEL mm/s)
        period = 1.0 / rate
        n = int(seconds * rate)
        speeds = (0.001, 0.002)  # m/s: 1 and 2 mm/s, < one acceleration step apart
        t_next = time.monotonic()
        for i in range(n):
            t_in = time.perf_counter_ns()
            loop.command(speeds[i % 2], 0.0)
            r = loop.step()
            t_w = time.perf_counter_ns()
            if r.sent:
                sent.append((t_in, t_w, base.last_command[0]))
            if i % max(1, int(rate)) == 0:
                print(f"  [{transport}] latency run {i / rate:4.1f}/{seconds:.0f} s", file=sys.stderr)
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.2)
        got = list(rx)
        k = min(len(sent), len(got))
        write_ms = [(w - t) / 1e6 for t, w, _ in sent]
        wire_ms = [(got[j][0] - sent[j][0]) / 1e6 for j in range(k)]
        matched = sum(
            1 for j in range(k) if int.from_bytes(got[j][1][2:4], "little") == abs(sent[j][2])
        )

        # ---- command rate, flat out
        rx.clear()
        t0 = time.monotonic()
        steps = 0
        sips0 = base.sips
        while time.monotonic() - t0 < min(2.0, seconds):
            loop.command(speeds[steps % 2], 0.0)
            loop.step()
            steps += 1
        dt_flat = time.monotonic() - t0
        time.sleep(0.2)
        cmd_rate = len(rx) / dt_flat

        # ---- odometry rate at the normal loop rate
        sips0 = base.sips
        t0 = time.monotonic()
        while time.monotonic() - t0 < min(3.0, seconds):
            loop.step()
            time.sleep(0.01)
        odo_rate = (base.sips - sips0) / (time.monotonic() - t0)
        loop.shutdown()
    return {
        "transport": transport, "samples": k, "matched": matched,
        "write_med": statistics.median(write_ms), "write_p99": _pct(write_ms, 0.99),
        "wire_med": statistics.median(wire_ms), "wire_p99": _pct(wire_ms, 0.99),
        "wire_max": max(wire_ms), "cmd_rate": cmd_rate, "loop_rate": steps / dt_flat,
        "odo_rate": odo_rate, "wire_all": wire_ms,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the latency run, s")
    ap.add_argument("--rate", type=float, default=100.0, help="command rate of the latency run, Hz")
    ap.add_argument("--transport", default="pty,tcp", help="pty, tcp or both (comma-separated)")
    ap.add_argument("--plot", type=Path, help="write a latency histogram PNG here")
    args = ap.parse_args(argv)
    try:
        import sim_hw.fake_pioneer  # noqa: F401
    except ImportError as e:
        print(f"benchmarks/driver.py: the fake Pioneer (sim_hw.fake_pioneer) is needed: {e}", file=sys.stderr)
        return 1
    results = [bench(t.strip(), args.seconds, args.rate) for t in args.transport.split(",") if t.strip()]
    print()
    print(f"{'transport':<9} {'n':>5} {'write med':>10} {'write p99':>10} {'wire med':>9} {'wire p99':>9} "
          f"{'wire max':>9} {'cmd/s':>8} {'loop/s':>8} {'odom/s':>7}  p99<5ms")
    for r in results:
        ok = "yes" if r["wire_p99"] < 5.0 else "NO"
        print(f"{r['transport']:<9} {r['samples']:>5} {r['write_med']:>8.3f}ms {r['write_p99']:>8.3f}ms "
              f"{r['wire_med']:>7.3f}ms {r['wire_p99']:>7.3f}ms {r['wire_max']:>7.3f}ms "
              f"{r['cmd_rate']:>8.0f} {r['loop_rate']:>8.0f} {r['odo_rate']:>7.1f}  {ok}")
        if r["matched"] != r["samples"]:
            print(f"  warning: {r['samples'] - r['matched']} VEL packets did not match the command sent")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        for r in results:
            ax.hist(r["wire_all"], bins=60, alpha=0.6, label=f"{r['transport']} (p99 {r['wire_p99']:.2f} ms)")
        ax.axvline(5.0, color="k", ls="--", lw=1, label="target p99 5 ms")
        ax.set_xlabel("command → VEL packet at the fake Pioneer (ms)")
        ax.set_ylabel("commands")
        ax.set_title("Driver command-to-wire latency")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
