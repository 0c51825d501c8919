"""Obstacle guard benchmark: approaches to a box at speeds up to the base's maximum, on the fake Pioneer.

Each approach: the fake Pioneer (its sonar ring cast against a box, bumpers on contact) on a real pseudo-
terminal, the driver's ArcosBase + DriverLoop + guard, and a "controller" that asks a constant forward
speed (drawn in [0.1 m/s, max_v]) whatever is ahead: nothing but the guard stands between it and the box,
placed 1.0-3.0 m ahead. The run ends when the robot stands still. Measured per approach: contact (the
fake's bumper contact count), the distance left between the front edge and the box (ground truth),
whether it is >= the stop zone's margin, and the latency from the SIP whose reading put the box inside
the stop zone (its receive time) to the zero command written on the wire.

    nice -n 10 python benchmarks/obstacles.py --n 50 [--base pioneer3dx] [--seed 0]

Prints one line per approach and a summary table (distance left: min, percentiles, max; latency).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from robot_driver.arcos_base import ArcosBase
from robot_driver.collision import STOPPED, CollisionMonitor
from robot_driver.driver import DriverLoop
from robot_driver.models import load_base_config
from sim_hw import sonar as sn
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.world import DiffDriveWorld, WorldConfig


def approach(cfg, speed: float, gap: float, seed: int) -> dict:
    world = DiffDriveWorld(WorldConfig(seed=seed, max_v=max(1.2, speed)))
    front = cfg.sensors.footprint.front
    x0 = front + gap
    obs = sn.Obstacles(room=(-6, 6, -6, 6), boxes=[(x0, x0 + 0.4, -0.6, 0.6)])
    sub = cfg.arcos.subclass
    with FakePioneer(world, sub, pty=True, log=lambda m: None, obstacles=obs, seed=seed) as fp:
        base = ArcosBase(fp.pty_path, cfg)
        base.connect(timeout=10)
        loop = DriverLoop(base, cfg.limits, guard=CollisionMonitor.for_base(cfg))
        t0 = time.monotonic()
        latency = math.nan
        peak = 0.0
        stopped_at = None
        while time.monotonic() - t0 < 60.0:
            loop.command(speed, 0.0)
            r = loop.step()
            peak = max(peak, world.true_velocity[0])
            d = r.guard
            if d is not None and d.state == STOPPED and math.isnan(latency) and r.sent and r.ranges \
                    and "stop zone" in d.reason:
                latency = time.monotonic() - min(x.mono for x in r.ranges)
            if d is not None and d.state == STOPPED and abs(world.true_velocity[0]) < 1e-4 and peak > 0.05:
                stopped_at = stopped_at or time.monotonic()
                if time.monotonic() - stopped_at > 0.5:
                    break
            else:
                stopped_at = None
            time.sleep(0.02)
        left = x0 - (world.true_pose.x + front)
        contacts = fp.contacts
        loop.shutdown()
    return {"speed": speed, "peak": peak, "gap": gap, "left": left, "contacts": contacts, "latency": latency,
            "time": time.monotonic() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--base", default="pioneer3dx")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cfg = load_base_config(a.base)
    g = cfg.sensors.guard
    rng = np.random.default_rng(a.seed)
    rows = []
    for i in range(a.n):
        speed = float(rng.uniform(0.1, cfg.limits.max_v)) if i else cfg.limits.max_v
        gap = float(rng.uniform(1.0, 3.0))
        r = approach(cfg, speed, gap, a.seed + i)
        rows.append(r)
        print(f"{i + 1:3d}/{a.n} asked {speed:.2f} m/s (peak {r['peak']:.2f}) box {gap:.2f} m: left "
              f"{r['left']:.3f} m, contacts {r['contacts']}, latency {r['latency'] * 1000:.1f} ms "
              f"({r['time']:.1f} s)", file=sys.stderr, flush=True)
    left = np.array([r["left"] for r in rows])
    lat = np.array([r["latency"] for r in rows if math.isfinite(r["latency"])]) * 1000
    print(f"\n{a.base}: {a.n} approaches, guard stop margin {g.stop_margin} m, approach {g.approach_time} s "
          f"at {g.deceleration} m/s^2, SIP period 100 ms")
    print(f"{'contacts':<28} {sum(r['contacts'] for r in rows)}")
    print(f"{'left >= stop margin':<28} {int((left >= g.stop_margin).sum())} / {a.n}")
    print(f"{'distance left (m)':<28} min {left.min():.3f}  p5 {np.percentile(left, 5):.3f}  median "
          f"{np.median(left):.3f}  p95 {np.percentile(left, 95):.3f}  max {left.max():.3f}")
    if lat.size:
        print(f"{'reading -> zero on wire (ms)':<28} median {np.median(lat):.1f}  "
              f"p95 {np.percentile(lat, 95):.1f}  max {lat.max():.1f}  ({lat.size} approaches)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
