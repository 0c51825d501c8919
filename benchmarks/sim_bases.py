"""Benchmark of sim_hw's world and fake bases: world step rate, SIP period, heartbeat period,
command-to-world latency.

    python benchmarks/sim_bases.py [--seconds 5]

* world: ``DiffDriveWorld.step(0.01)`` calls per second (default noise on), one core;
* pioneer: SIP period over a pseudo-terminal (mean, std, max) and the time from writing a VEL packet
  to the world's target velocity changing;
* rover: HEARTBEAT period and COMMAND_ACK round trip over UDP on loopback.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def bench_world(seconds: float) -> dict:
    from sim_hw.world import DiffDriveWorld

    w = DiffDriveWorld()
    w.command(0.5, 0.3)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            w.step(0.01)
        n += 100
    dt = time.perf_counter() - t0
    return {"steps/s (dt 10 ms)": n / dt, "sim-time x real-time": n * 0.01 / dt}


def bench_pioneer(seconds: float) -> dict:
    import serial

    from sim_hw import arcos_server as ac
    from sim_hw.fake_pioneer import FakePioneer
    from sim_hw.world import DiffDriveWorld

    world = DiffDriveWorld()
    with FakePioneer(world, pty=True, log=lambda m: None) as fp:
        port = serial.serial_for_url(fp.pty_path, timeout=0)

        def cmd(n: int, arg: int | None = None) -> None:
            data = bytes([n]) if arg is None else bytes([n, 0x3B if arg >= 0 else 0x1B]) + struct.pack(
                "<H", abs(arg))
            port.write(ac.frame(data))

        reader = ac.PacketReader()
        for n in (0, 1, 2):
            cmd(n)
            time.sleep(0.05)
        cmd(1, 1)
        cmd(4, 1)
        stamps: list[float] = []
        lat: list[float] = []
        t0 = time.monotonic()
        speed = 100
        next_cmd = t0
        pending: tuple[float, float] | None = None
        while time.monotonic() - t0 < seconds:
            time.sleep(0.0005)
            for d in reader.feed(port.read(max(1, port.in_waiting))):
                if d[0] in (0x32, 0x33):
                    stamps.append(time.monotonic())
            now = time.monotonic()
            if pending is not None and world.target_velocity[0] == _q(pending[1]):
                lat.append(now - pending[0])
                pending = None
            if pending is None and now >= next_cmd:
                speed = 300 if speed == 100 else 100
                pending = (time.monotonic(), speed / 1000.0)
                cmd(11, speed)
                next_cmd = now + 0.2
        port.close()
    periods = [b - a for a, b in zip(stamps, stamps[1:], strict=False)][2:]
    return {"SIP period mean (ms)": 1000 * statistics.fmean(periods),
            "SIP period std (ms)": 1000 * statistics.pstdev(periods),
            "SIP period max (ms)": 1000 * max(periods),
            "VEL write -> world (ms, median)": 1000 * statistics.median(lat) if lat else float("nan"),
            "VEL write -> world (ms, max)": 1000 * max(lat) if lat else float("nan")}


def _q(v: float) -> float:
    return round(v, 6)


def bench_rover(seconds: float) -> dict:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sim_hw.fake_rover import FakeRover
    from sim_hw.world import DiffDriveWorld

    world = DiffDriveWorld()
    with FakeRover(world, udp_port=0, ready_delay=0.0, log=lambda m: None) as r:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(0.02)
        addr = ("127.0.0.1", r.udp_port)
        mav = mavlink.MAVLink(None, 255, 190)
        mav.robust_parsing = True
        s.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), addr)
        hbs: list[float] = []
        rtt: list[float] = []
        t0 = time.monotonic()
        sent: float | None = None
        while time.monotonic() - t0 < seconds:
            if sent is None:
                sent = time.monotonic()
                s.sendto(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav), addr)
            try:
                data = s.recv(65536)
            except TimeoutError:
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT":
                    hbs.append(time.monotonic())
                elif m.get_type() == "COMMAND_ACK" and sent is not None:
                    rtt.append(time.monotonic() - sent)
                    time.sleep(0.05)
                    sent = None
        s.close()
    periods = [b - a for a, b in zip(hbs, hbs[1:], strict=False)]
    return {"HEARTBEAT period mean (s)": statistics.fmean(periods) if periods else float("nan"),
            "COMMAND_ACK round trip (ms, median)": 1000 * statistics.median(rtt),
            "COMMAND_ACK round trip (ms, max)": 1000 * max(rtt)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    rows: list[tuple[str, str, float]] = []
    for name, fn in (("world", bench_world), ("pioneer", bench_pioneer), ("rover", bench_rover)):
        print(f"running {name} for {a.seconds:.0f} s ...", flush=True)
        for k, v in fn(a.seconds).items():
            rows.append((name, k, v))
    w = max(len(k) for _, k, _ in rows)
    print(f"\n{'part':8s} {'measure':{w}s} {'value':>12s}")
    for name, k, v in rows:
        print(f"{name:8s} {k:{w}s} {v:12.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
