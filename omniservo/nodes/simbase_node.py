"""SIL hardware: the world (ground truth) with a fake Pioneer on a pseudo-terminal or a fake rover on UDP.

The fake base advances the world in real time from its own thread and speaks its protocol to the driver
process exactly like the real robot would. This process publishes ``sim/ground_truth`` (the true pose
in the goal frame, the true and the commanded velocities) at ``--rate`` Hz; nothing of the world reaches
the vision, controller or driver processes except through the camera node's images and the base's wire.

``--pioneer-link PATH``: the fake Pioneer serves a pty and makes PATH a symlink to its slave device (the
driver opens PATH like /dev/ttyUSB0). ``--udp-port P``: the fake rover listens on UDP 127.0.0.1:P (the
driver uses ``udpout:127.0.0.1:P``).

``sim/teleport`` (:class:`~omniservo.messages.SimTeleport`) puts the robot at a new true pose, the
simulator's equivalent of carrying it to a new start (a soak's next goal in the same processes): the
wheels do not turn, so the encoders and the odometry the base reports do not move: the driver sees
nothing of it. A pose that is not free floor at least ``TELEPORT_MARGIN`` from the walls
and objects, a non-finite one, or a request stamped more than ``REQUEST_MAX_AGE_S`` away from this
process's clock is refused with a log line; the ``teleports`` counter counts the accepted ones.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

from omniservo import messages as M
from omniservo.nodes._node import Node, main_guard, parser

NAME = "simbase"
TELEPORT_MARGIN = 0.3  #: m, free floor a teleport needs around the robot (as a scenario's start)


def build_parser():
    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help="scenario name or file (config/scenarios/)")
    p.add_argument("--base", choices=("pioneer", "mavlink"), default="pioneer")
    p.add_argument(
        "--start", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="override the start (m, m, rad)"
    )
    p.add_argument("--pioneer-link", help="pioneer: symlink path for the fake's pseudo-terminal")
    p.add_argument("--udp-port", type=int, help="mavlink: UDP port the fake rover listens on")
    p.add_argument("--rate", type=float, default=100.0, help="ground-truth rate, Hz (default 100)")
    p.add_argument("--watchdog", type=float, default=2.0, help="fake Pioneer watchdog, s (default 2)")
    p.add_argument(
        "--faults",
        help="fault injection on the fake base's wire: a sim_hw.faults.FaultConfig mapping in YAML/JSON, "
        "e.g. '{corrupt_rate: 0.001}' or '{events: [{at: 8, action: mute, duration: 1}]}' (at: s after "
        "the fake starts)",
    )
    return p


def run(args) -> int:
    from sim_hw.scenario import load_scenario
    from sim_hw.world import DiffDriveWorld

    sc = load_scenario(args.scenario)
    wcfg = sc.world
    if args.start is not None:
        wcfg = dataclasses.replace(wcfg, start_pose=tuple(args.start))
    world = DiffDriveWorld(wcfg)
    faults = None
    if args.faults:
        from robot_driver.safe_yaml import load_yaml

        faults = load_yaml("--faults", text=args.faults)
    node = Node(NAME, args)
    log = node.log
    teleports: list[M.SimTeleport] = []

    def on_teleport(_topic: str, msg: M.Message) -> None:
        if isinstance(msg, M.SimTeleport):
            with world.lock:
                teleports.append(msg)

    node.bus.subscribe_messages("sim/teleport", on_teleport)
    from sim_hw.scene import Scene

    floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
    accepted = 0
    if args.base == "pioneer":
        from sim_hw.fake_pioneer import FakePioneer

        if not args.pioneer_link:
            raise SystemExit(f"{NAME}: --pioneer-link PATH is required with --base pioneer")
        from sim_hw.sonar import Obstacles

        fake = FakePioneer(
            world,
            sc.base,
            symlink=args.pioneer_link,
            watchdog=args.watchdog,
            faults=faults,
            log=lambda m: log(f"fake pioneer: {m}"),
            obstacles=Obstacles.from_scene(floor, sc.obstacles),  # its sonar ring and bumpers
            seed=wcfg.seed,
        )
    else:
        from sim_hw.fake_rover import FakeRover

        if args.udp_port is None:
            raise SystemExit(f"{NAME}: --udp-port P is required with --base mavlink")
        # the scenario's rover_boot models a vehicle switched on with the run; without it the rover
        # arms 0.2 s after power-on, so SIL runs stay fast
        boot = {"boot": sc.rover_boot} if sc.rover_boot is not None else {"ready_delay": 0.2}
        from sim_hw.sonar import Obstacles

        fake = FakeRover(
            world, udp_port=args.udp_port, faults=faults, log=lambda m: log(f"fake rover: {m}"), **boot,
            obstacles=Obstacles.from_scene(floor, sc.obstacles), seed=wcfg.seed,  # its rangefinder and scan
        )
    fake.start()
    log(
        f"{args.base} fake base serving {fake.where() if hasattr(fake, 'where') else args.pioneer_link}; "
        f"start {tuple(round(v, 4) for v in wcfg.start_pose)}"
    )
    period = 1.0 / args.rate
    n = 0
    path = 0.0
    last = None
    try:
        next_t = time.monotonic()
        node.heartbeat("running", force=True)
        while not node.stop.is_set():
            if teleports:
                with world.lock:
                    asked, teleports[:] = list(teleports), []
                for req in asked:
                    why = teleport(world, floor, req, M.now_ns())
                    who = req.source or "?"
                    if why:
                        log(f"teleport from {who} to ({req.x:+.3f}, {req.y:+.3f}, {req.theta:+.3f}) refused: "
                            f"{why}", level=30)
                    else:
                        accepted += 1
                        log(f"teleport from {who}" + (f" ({req.reason})" if req.reason else "")
                            + f": true pose now ({req.x:+.3f}, {req.y:+.3f}, {req.theta:+.3f}); odometry "
                            "unchanged")
                        last = None  # not a path travelled
                node.counters.update(teleports=accepted)
            with world.lock:
                x, y, th = world.true_pose
                v, w = world.true_velocity
                vt, wt = world.target_velocity
            stamp = M.now_ns()
            node.bus.send(
                "sim/ground_truth",
                M.GroundTruth,
                stamp=stamp,
                x=x,
                y=y,
                theta=th,
                v=v,
                w=w,
                v_target=vt,
                w_target=wt,
            )
            if last is not None:
                path += math.hypot(x - last[0], y - last[1])
            last = (x, y)
            n += 1
            node.counters.update(ground_truth=n, x=x, y=y, theta=th, path_m=path)
            node.heartbeat()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                node.stop.wait(delay)
            else:
                next_t = time.monotonic()
    finally:
        fx, fy = last if last else (math.nan, math.nan)
        log(f"stopping ({node.stop_reason or 'end'}): final true pose x {fx:+.4f} m, y {fy:+.4f} m")
        fake.stop()
        node.close()
    return 0


def teleport(world, floor, req: M.SimTeleport, now: int) -> str:
    """Put the world's robot at the requested pose; "" when done, else why it was refused."""
    age = M.request_age_s(req, now)
    if abs(age) > M.REQUEST_MAX_AGE_S:
        return f"stamped {age:+.1f} s from now (more than {M.REQUEST_MAX_AGE_S:g} s)"
    if not all(math.isfinite(v) for v in (req.x, req.y, req.theta)):
        return "the pose is not finite"
    if not floor.contains_free(req.x, req.y, TELEPORT_MARGIN):
        return f"not free floor at least {TELEPORT_MARGIN} m from the walls and objects"
    with world.lock:
        world.set_true_pose(req.x, req.y, req.theta)
    return ""


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
