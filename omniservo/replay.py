"""``omniservo replay LOG``: a log published again, or its frames re-run through the vision pipeline.

Publishing (default): every recorded message goes out on the bus again **as the same bytes**, with its
seq and stamp, spaced as they were recorded (receive times) divided by ``--speed``. The replay's bus
session listens on ``--listen`` (default ``tcp/127.0.0.1:7447``) so other processes (a vision process,
the controller, a viewer) connect to it, under ``--run-id`` (default: the log's run id, or ``replay``).

Re-running (``--rerun vision``): the logged frames go through a fresh :class:`vision.pipeline.VisionPipeline`
built from the goal image and calibration attached to the log, with ``--set key=value`` overrides, as fast as
it can, in order, deterministically (the estimator's seed is fixed); the new measurements are compared with
the logged ones and the differences printed.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omniservo import messages as M
from omniservo.recorder import LogContents, read_log


def publish(log: LogContents, bus, speed: float = 1.0, topics: list[str] | None = None, progress=None) -> int:
    """Publish the log's messages (bytes unchanged) with their recorded spacing / ``speed``; returns the
    count. ``speed`` <= 0 publishes as fast as possible."""
    msgs = [
        m
        for m in log.messages
        if topics is None or any(m.topic == t or m.topic.startswith(t + "/") for t in topics)
    ]
    if not msgs:
        return 0
    t_log0 = msgs[0].log_time
    t_wall0 = time.monotonic()
    last_report = t_wall0
    for i, m in enumerate(msgs):
        if speed > 0:
            due = t_wall0 + (m.log_time - t_log0) * 1e-9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        bus.publish_raw(m.topic, m.data, m.seq, m.stamp, m.type_name)
        if progress is not None and time.monotonic() - last_report > 1.0:
            last_report = time.monotonic()
            progress(i + 1, len(msgs), (m.log_time - t_log0) * 1e-9)
    return len(msgs)


@dataclass
class RerunResult:
    frames: int
    old_qualities: dict[str, int]
    new_qualities: dict[str, int]
    diffs: dict[str, dict[str, float]]  #: field -> {"mean_abs", "max_abs", "n"}
    seconds: float
    measurements: list[M.EpipolarMeasurement]


def rerun_vision(log: LogContents, overrides: list[str] | None = None) -> RerunResult:
    """Re-run the vision pipeline on the logged frames (see the module docstring)."""
    import cv2

    from omniservo.nodes.vision_node import decode_image, pipeline_settings, to_message
    from vision.camera import load_calibration
    from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline

    if "goal.png" not in log.attachments or "camera.yaml" not in log.attachments:
        raise ValueError(
            f"{log.path}: the log has no goal.png / camera.yaml attachments; cannot re-run vision "
            f"(attachments: {', '.join(sorted(log.attachments)) or 'none'})"
        )
    with tempfile.TemporaryDirectory() as td:
        cam_file = Path(td) / "camera.yaml"
        cam_file.write_bytes(log.attachments["camera.yaml"])
        camera = load_calibration(cam_file)
    goal_img = cv2.imdecode(np.frombuffer(log.attachments["goal.png"], np.uint8), cv2.IMREAD_UNCHANGED)
    try:
        cfg = PipelineConfig.from_dict(pipeline_settings(None, overrides or []))
    except (TypeError, ValueError) as e:
        raise ValueError(f"vision settings: {e}") from e
    pipeline = VisionPipeline(camera, GoalImage.from_image(goal_img, camera, cfg), cfg)
    old = {m.stamp: m for m in log.decoded("vision/measurement")}  # type: ignore[misc]
    frames = [m.decode() for m in log.messages if m.topic == "camera/image"]
    t0 = time.perf_counter()
    new: list[M.EpipolarMeasurement] = []
    with pipeline:
        for i, f in enumerate(frames):
            meas = pipeline.process(decode_image(f), f.stamp)  # type: ignore[arg-type]
            new.append(to_message(meas, i))
            pipeline.start_background()
    secs = time.perf_counter() - t0
    diffs: dict[str, list[float]] = {k: [] for k in ("y1", "y2", "s", "s_px", "inliers")}
    for n in new:
        o = old.get(n.stamp)
        if o is None:
            continue
        for k in diffs:
            a, b = float(getattr(n, k)), float(getattr(o, k))
            if math.isfinite(a) and math.isfinite(b):
                d = a - b
                if k in ("y1", "y2"):
                    d = math.atan2(math.sin(d), math.cos(d))
                diffs[k].append(abs(d))

    def count(ms) -> dict[str, int]:
        q: dict[str, int] = {}
        for m in ms:
            q[m.quality] = q.get(m.quality, 0) + 1
        return q

    stats = {
        k: {
            "mean_abs": float(np.mean(v)) if v else math.nan,
            "max_abs": float(np.max(v)) if v else math.nan,
            "n": float(len(v)),
        }
        for k, v in diffs.items()
    }
    return RerunResult(
        frames=len(frames),
        old_qualities=count(old.values()),
        new_qualities=count(new),
        diffs=stats,
        seconds=secs,
        measurements=new,
    )


def format_rerun(r: RerunResult) -> str:
    lines = [
        f"re-ran vision on {r.frames} frames in {r.seconds:.1f} s "
        f"({r.frames / r.seconds if r.seconds > 0 else math.inf:.1f} frames/s)",
        f"qualities logged: {r.old_qualities}",
        f"qualities now:    {r.new_qualities}",
        f"{'field':<8} {'mean |Δ|':>12} {'max |Δ|':>12} {'frames':>7}",
    ]
    units = {"y1": "rad", "y2": "rad", "s": "rad", "s_px": "px", "inliers": ""}
    for k, d in r.diffs.items():
        lines.append(f"{k:<8} {d['mean_abs']:>12.3g} {d['max_abs']:>12.3g} {int(d['n']):>7} {units[k]}")
    return "\n".join(lines)


def register_arguments(p) -> None:
    p.add_argument("log", help="an MCAP log of a run")
    p.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice as fast; 0 = no waiting)")
    p.add_argument("--rerun", choices=("vision",), help="re-run a stage offline on the logged inputs")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="pipeline overrides for --rerun"
    )
    p.add_argument("--topics", nargs="*", help="only these topics (and their sub-topics)")
    p.add_argument("--run-id", help="run id to publish under (default: the log's)")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="zenoh endpoint to listen on")
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to")
    p.add_argument("--wait", type=float, default=1.0, help="s to wait for subscribers before publishing")
    p.add_argument("--bus-certs", metavar="DIR", help="to another host: the run's certificates folder "
                   "(omniservo bus certs), for tls/ endpoints")
    p.add_argument("--as", dest="as_host", metavar="NAME", help="with --bus-certs: this host's certificate "
                   "name (NAME.crt, NAME.key)")
    p.add_argument("--viz", action="store_true", help="also serve it to Foxglove (WebSocket, port 8765)")


def run_command(args) -> int:
    from omniservo.bus import Bus, BusConfig, BusError
    from omniservo.recorder import LogError

    try:
        log = read_log(args.log)
    except LogError as e:
        print(f"omniservo replay: {e}", file=sys.stderr)
        return 2
    if log.truncated:
        print(
            f"omniservo replay: note: {args.log} ends early ({log.truncation_error}); "
            f"replaying its {len(log.messages)} complete messages",
            file=sys.stderr,
        )
    if args.rerun == "vision":
        try:
            r = rerun_vision(log, args.set)
        except ValueError as e:
            print(f"omniservo replay: {e}", file=sys.stderr)
            return 2
        print(format_rerun(r))
        return 0
    run_id = args.run_id or log.metadata.get("run", {}).get("run_id") or "replay"
    try:
        tls = None
        if getattr(args, "bus_certs", None):  # replay to another host: over the authenticated bus
            from omniservo.certs import TlsFiles

            if not args.as_host:
                raise BusError("--bus-certs needs --as NAME (this host's certificate in the folder)")
            tls = TlsFiles.in_dir(args.bus_certs, args.as_host)
        bus = Bus(BusConfig(run_id=run_id, listen=(args.listen,), connect=tuple(args.connect), tls=tls))
    except BusError as e:
        print(f"omniservo replay: {e}", file=sys.stderr)
        return 2
    viz = None
    if args.viz:
        from omniservo.viz import LiveView

        viz = LiveView(run_id, args.listen)
        print(f"omniservo replay: live view at {viz.url}", file=sys.stderr)
    try:
        print(
            f"omniservo replay: {len(log.messages)} messages of run {run_id} on {args.listen} "
            f"at {args.speed:g}x",
            file=sys.stderr,
        )
        time.sleep(max(0.0, args.wait))

        def progress(i: int, n: int, t: float) -> None:
            print(f"  {i}/{n} messages, t = {t:.1f} s", file=sys.stderr)

        n = publish(log, bus, args.speed, args.topics, progress)
        print(f"omniservo replay: published {n} messages", file=sys.stderr)
    except KeyboardInterrupt:
        print("omniservo replay: interrupted", file=sys.stderr)
        return 130
    finally:
        if viz is not None:
            viz.close()
        bus.close()
    return 0
