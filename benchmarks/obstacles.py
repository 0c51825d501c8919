"""Obstacle guard benchmark: approaches to a box at speeds up to the base's maximum, on both bases; and the
guard's effect on an unobstructed run.

**Approaches** (real time: the latency on the wire is the point). Each approach: the fake base (the
Pioneer's sonar ring and bumpers on a real pseudo-terminal, or the rover's forward rangefinder and its
proximity bridge's OBSTACLE_DISTANCE over real UDP, contact detected by the fake) with a box placed
1.0-3.0 m ahead, the driver's base (ArcosBase / MavlinkBase from the base file) + DriverLoop + the guard
from the same file, and a "controller" that asks a constant forward speed (the first at the base's
max_v, the others drawn in [0.1 m/s, max_v]) whatever is ahead: nothing but the guard stands between it
and the box. The approach ends when the robot stands still. Measured: contact (the fake's contact
count), the distance left between the front edge and the box (ground truth), whether it is >= the stop
zone's margin, and the latency from the receive time of the reading that put the box inside the stop zone
(the earliest reading of the loop step that first cut the command for the stop zone) to the zero command
written on the wire, against one sensor period + 10 ms (the Pioneer's SIP period, 100 ms; the rover's
rangefinder period, 50 ms at the 20 Hz the driver asks for).

**Unobstructed** (``--unobstructed``): the paper's scenario (paper_section6) in lockstep (simulated clock,
deterministic: the comparison is exact) with the guard on and with ``--no-guard``, on each base: the two
servoing times, their difference, and the time the guard spent in each state.

    nice -n 10 python benchmarks/obstacles.py --n 50 [--base pioneer3dx,ardurover] [--seed 0]
    nice -n 10 python benchmarks/obstacles.py --unobstructed [--base pioneer3dx,ardurover]

Prints one line per approach and a summary table per base (distance left: min, percentiles, max; latency).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from robot_driver.collision import STOPPED, CollisionMonitor  # noqa: E402
from robot_driver.driver import DriverLoop  # noqa: E402
from robot_driver.models import load_base_config  # noqa: E402
from sim_hw import sonar as sn  # noqa: E402
from sim_hw.world import DiffDriveWorld, WorldConfig  # noqa: E402

#: s, one sensor period per base protocol: the Pioneer's SIP, the rover's DISTANCE_SENSOR at 20 Hz
SENSOR_PERIOD = {"arcos": 0.1, "mavlink": 0.05}


def _open(cfg, world, obs, seed: int):
    """(fake base started, connected driver base) for ``cfg``'s protocol."""
    if cfg.protocol == "arcos":
        from robot_driver.arcos_base import ArcosBase
        from sim_hw.fake_pioneer import FakePioneer

        fake = FakePioneer(world, cfg.arcos.subclass, pty=True, log=lambda m: None, obstacles=obs, seed=seed)
        fake.start()
        base = ArcosBase(fake.pty_path, cfg)
    else:
        from robot_driver.mavlink import MavlinkBase
        from sim_hw.fake_rover import FakeRover

        fake = FakeRover(world, udp_port=0, ready_delay=0.0, log=lambda m: None, obstacles=obs, seed=seed)
        fake.start()
        base = MavlinkBase.from_config(cfg.path, port=f"udpout:127.0.0.1:{fake.udp_port}")
        base.arm_retry_period = 0.2
    try:
        base.connect(timeout=10)
    except Exception:
        fake.stop()
        raise
    return fake, base


def approach(cfg, speed: float, gap: float, seed: int) -> dict:
    world = DiffDriveWorld(WorldConfig(seed=seed, max_v=max(1.2, speed)))
    front = cfg.sensors.footprint.front
    x0 = front + gap
    obs = sn.Obstacles(room=(-6, 6, -6, 6), boxes=[(x0, x0 + 0.4, -0.6, 0.6)])
    fake, base = _open(cfg, world, obs, seed)
    try:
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
        contacts = fake.contacts
        loop.shutdown()
    finally:
        fake.stop()
    return {"speed": speed, "peak": peak, "gap": gap, "left": left, "contacts": contacts, "latency": latency,
            "time": time.monotonic() - t0}


def approaches(name: str, n: int, seed: int) -> dict:
    cfg = load_base_config(name)
    g = cfg.sensors.guard
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        speed = float(rng.uniform(0.1, cfg.limits.max_v)) if i else cfg.limits.max_v
        gap = float(rng.uniform(1.0, 3.0))
        r = approach(cfg, speed, gap, seed + i)
        rows.append(r)
        print(f"{name} {i + 1:3d}/{n} asked {speed:.2f} m/s (peak {r['peak']:.2f}) box {gap:.2f} m: left "
              f"{r['left']:.3f} m, contacts {r['contacts']}, latency {r['latency'] * 1000:.1f} ms "
              f"({r['time']:.1f} s)", file=sys.stderr, flush=True)
    left = np.array([r["left"] for r in rows])
    lat = np.array([r["latency"] for r in rows if math.isfinite(r["latency"])]) * 1000
    period = SENSOR_PERIOD[cfg.protocol]
    speeds = [r["speed"] for r in rows]
    lat_stats = [float(np.median(lat)), float(np.percentile(lat, 95)), float(lat.max()), int(lat.size)]
    out = {"base": name, "n": n, "stop_margin": g.stop_margin, "approach_time": g.approach_time,
           "deceleration": g.deceleration, "speeds": [min(speeds), max(speeds)],
           "peak": max(r["peak"] for r in rows), "contacts": sum(r["contacts"] for r in rows),
           "left_ok": int((left >= g.stop_margin).sum()),
           "left": [float(v) for v in (np.min(left), np.percentile(left, 5), np.median(left),
                                       np.percentile(left, 95), np.max(left))],
           "latency_ms": lat_stats if lat.size else None,
           "latency_target_ms": (period + 0.010) * 1000, "rows": rows}
    print(f"\n{name} ({cfg.protocol}): {n} approaches, guard stop margin {g.stop_margin} m, approach "
          f"{g.approach_time} s at {g.deceleration} m/s^2, sensor period {period * 1000:.0f} ms")
    print(f"{'contacts':<28} {out['contacts']}")
    print(f"{'left >= stop margin':<28} {out['left_ok']} / {n}")
    lo, p5, med, p95, hi = out["left"]
    print(f"{'distance left (m)':<28} min {lo:.3f}  p5 {p5:.3f}  median {med:.3f}  p95 {p95:.3f}  "
          f"max {hi:.3f}")
    if lat.size:
        print(f"{'reading -> zero on wire (ms)':<28} median {lat_stats[0]:.1f}  p95 {lat_stats[1]:.1f}  "
              f"max {lat_stats[2]:.1f}  ({lat.size} approaches; target <= {out['latency_target_ms']:.0f})")
    return out


def unobstructed(name: str) -> dict:
    """paper_section6 in lockstep with the guard on and off on ``name``'s base: times, guard states."""
    import tempfile

    from omniservo.lockstep.run import LockstepOptions, LockstepRun
    from omniservo.recorder import read_log
    from omniservo.report import guard_durations

    class _Run(LockstepRun):
        def _build_base(self, world_cfg) -> None:
            super()._build_base(world_cfg)
            # the fake's range sensors see the scene's walls and objects (as the lockstep run gives the
            # fake Pioneer; the same for the fake rover)
            from sim_hw.scene import Scene

            sc = self.scenario
            floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
            self.fake.obstacles = sn.Obstacles.from_scene(floor, sc.obstacles)

    base = "pioneer" if load_base_config(name).protocol == "arcos" else "mavlink"
    out = {"base": name}
    with tempfile.TemporaryDirectory() as tmp:
        for guard in (True, False):
            opts = LockstepOptions(scenario="paper_section6", base=base, out_dir=str(Path(tmp) / str(guard)),
                                   report=False, guard=guard)
            t = time.process_time()
            run = _Run(opts)
            run.prepare()
            s = run.run()
            key = "on" if guard else "off"
            states = read_log(Path(tmp) / str(guard) / "run.mcap").decoded("guard/state")
            out[key] = {"time_s": s["time_s"], "reached": s["reached"],
                        "error_m": s["final_position_error_m"], "cpu_s": time.process_time() - t,
                        "states": {k: round(v, 2) for k, v in guard_durations(states).items()}}
            print(f"{name} guard {key}: {s['outcome']}, servoing {s['time_s']:.3f} s, error "
                  f"{s['final_position_error_m'] * 100:.2f} cm, guard states {out[key]['states'] or '-'}",
                  file=sys.stderr, flush=True)
    on, off = out["on"]["time_s"], out["off"]["time_s"]
    out["difference"] = (on - off) / off
    print(f"{name}: paper_section6 {on:.3f} s with the guard, {off:.3f} s without: "
          f"{100 * out['difference']:+.2f} % (target within 2 %)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=50, help="approaches per base (50)")
    ap.add_argument("--base", default="pioneer3dx,ardurover", help="base files, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--unobstructed", action="store_true",
                    help="instead: paper_section6 in lockstep with the guard on and off")
    ap.add_argument("--json", help="write the numbers to this file")
    a = ap.parse_args(argv)
    results = []
    for name in [b.strip() for b in a.base.split(",") if b.strip()]:
        results.append(unobstructed(name) if a.unobstructed else approaches(name, a.n, a.seed))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
