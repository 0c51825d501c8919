"""A MAVLink vehicle from power-on, and the pilot taking it: sim_hw's fake ArduPilot Rover with its
boot modelled, driven by the real driver over UDP.

    python benchmarks/mavlink_boot.py [--models first,fast,sil,sitl] [--switches 20] [--latency 0,0.05]

Boot: the fake is switched on and ``MavlinkBase.connect`` starts at once, with the base file's timing
(``config/bases/ardurover.yaml``: ARM every 2 s, GUIDED asked every 1 s, ``arm_timeout`` 90 s). Per boot
model: the fake's own time of arming (s after power-on; from ``FakeRover.arm_events``) and the mode it
armed in, the time ``connect`` returned, the ARM and GUIDED requests sent. Models: ``first`` (no boot
model, no arming for ``ready_delay`` 3 s: the fake's default), ``fast`` (``RoverBoot()``: 0.5 s
INITIALISING, MANUAL arms at 1 s, GUIDED at 2 s), ``sil`` (what a SIL run uses: ready after 0.2 s),
``sitl`` (``SITL_BOOT``, as ArduPilot Rover SITL from power-on: 1.3 s, 25 s, 41 s; takes ~45 s).

Switch: the driver loop of the driver process (``DriverLoop`` stepped at 50 Hz, a setpoint at least
every half keep-alive period) drives the armed vehicle; a thread flips it to MANUAL at a random moment,
as a pilot's switch; measured on the fake's side: the time from the switch to the last setpoint it
received, and how many arrived after the switch. Repeated ``--switches`` times per one-way link
latency of ``--latency`` (the fake's fault injection delays both directions: a telemetry radio).
"""

from __future__ import annotations

import argparse
import logging
import random
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_driver.driver import DriverLoop  # noqa: E402
from robot_driver.mavlink import MavlinkBase  # noqa: E402
from robot_driver.models import load_base_config  # noqa: E402
from sim_hw.fake_rover import SITL_BOOT, FakeRover, RoverBoot  # noqa: E402
from sim_hw.world import DiffDriveWorld, WorldConfig  # noqa: E402

MODELS = {
    "first": {"ready_delay": 3.0},
    "fast": {"boot": RoverBoot()},
    "sil": {"ready_delay": 0.2},
    "sitl": {"boot": SITL_BOOT},
}
NAMES = {0: "MANUAL", 15: "GUIDED"}


def _world() -> DiffDriveWorld:
    return DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))


def boot(model: str) -> dict:
    cfg = load_base_config("ardurover")
    with FakeRover(_world(), udp_port=0, log=lambda m: None, **MODELS[model]) as rover:
        base = MavlinkBase.from_config(cfg.path, port=f"udpout:127.0.0.1:{rover.udp_port}")
        try:
            base.connect(timeout=10.0)
            returned = rover._now()
            t_arm, mode = rover.arm_events[0]
            return {"model": model, "armed_s": t_arm, "mode": NAMES.get(mode, str(mode)),
                    "connect_s": returned, "arms": base.arm_requests, "guided": base.mode_requests,
                    "resets": sum(1 for c in rover.mode_changes if c[3] == "boot")}
        finally:
            base.close()


def switches(n: int, latency: float, seed: int = 1) -> dict:
    cfg = load_base_config("ardurover")
    rng = random.Random(seed)
    delays, counts = [], []
    for _ in range(n):
        faults = {"latency": latency} if latency > 0 else None
        with FakeRover(_world(), udp_port=0, ready_delay=0.0, faults=faults, log=lambda m: None) as rover:
            base = MavlinkBase.from_config(cfg.path, port=f"udpout:127.0.0.1:{rover.udp_port}")
            base.connect(timeout=10.0)
            loop = DriverLoop(base, cfg.limits, cmd_timeout=0.5, reconnect=False)
            switched: list[float] = []
            pause = 0.5 + rng.random() * 0.5

            def pilot(pause: float = pause, switched: list[float] = switched) -> None:
                time.sleep(pause)
                switched.append(rover.pilot_set_mode("MANUAL"))

            th = threading.Thread(target=pilot, daemon=True)
            th.start()
            end = time.monotonic() + pause + 1.0
            while time.monotonic() < end:
                loop.command(0.3, 0.0)
                loop.step()
                time.sleep(0.02)
            th.join()
            loop.shutdown()
            t_sw = switched[0]
            after = [sp[0] for sp in rover.setpoints if sp[0] > t_sw]
            counts.append(len(after))
            delays.append((max(after) - t_sw) if after else 0.0)
    keepalive = MavlinkBase.from_config(cfg.path).keepalive_period
    return {"n": n, "latency_ms": 1e3 * latency, "median_ms": 1e3 * statistics.median(delays),
            "max_ms": 1e3 * max(delays), "max_after": max(counts), "keepalive_ms": 1e3 * keepalive}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="first,fast,sil,sitl", help="boot models, comma-separated")
    ap.add_argument("--switches", type=int, default=20, help="mode switches to time (0: none)")
    ap.add_argument("--latency", default="0,0.05", help="one-way link latencies to time them at, s")
    args = ap.parse_args(argv)
    logging.getLogger("robot_driver").setLevel(logging.ERROR)  # the switches' warnings are expected
    print("power-on → armed in GUIDED (driver started at power-on, ardurover.yaml timing)")
    print(f"{'model':8s} {'armed (fake) s':>15s} {'mode':>7s} {'connect() s':>12s} {'ARMs':>5s} "
          f"{'GUIDED reqs':>12s} {'boot resets':>12s}")
    for m in [x for x in args.models.split(",") if x]:
        r = boot(m)
        print(f"{r['model']:8s} {r['armed_s']:15.2f} {r['mode']:>7s} {r['connect_s']:12.2f} {r['arms']:5d} "
              f"{r['guided']:12d} {r['resets']:12d}", flush=True)
    if args.switches > 0:
        print(f"\npilot's switch to MANUAL while armed → last setpoint (fake's side), "
              f"{args.switches} switches each, driver loop at 50 Hz")
        print(f"{'latency ms':>10s} {'median ms':>10s} {'max ms':>8s} {'max setpoints after':>20s} "
              f"{'keep-alive ms':>14s}")
        for lat in [float(x) for x in args.latency.split(",") if x]:
            s = switches(args.switches, lat)
            print(f"{s['latency_ms']:10.0f} {s['median_ms']:10.1f} {s['max_ms']:8.1f} {s['max_after']:20d} "
                  f"{s['keepalive_ms']:14.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
