"""``omniservo replay LOG``: a log published again, or its frames re-run through the vision pipeline.

Publishing (default): every recorded message goes out on the bus again **as the same bytes**, with its
seq and stamp, spaced as they were recorded (receive times) divided by ``--speed``. The replay's bus
session listens on ``--listen`` (default ``tcp/127.0.0.1:7447``) so other processes (a vision process,
the controller, a viewer) connect to it, under ``--run-id`` (default: the log's run id, or ``replay``).

Re-running (``--rerun vision``): the logged frames go through a fresh :class:`vision.pipeline.VisionPipeline`
built from the goal image, calibration and vision settings attached to the log, with ``--set key=value``
overrides on top, as fast as it can; the new measurements are compared with the logged ones and the
differences printed. By default it processes exactly the frames the live vision processed, in its order
(:func:`plan_rerun`), so with unchanged settings it repeats every logged measurement bit for bit (all but
``latency_s``, the live timing); ``--all-frames`` processes every logged frame instead, the ones the live
vision dropped too.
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
from omniservo.recorder import LogContents, LoggedMessage, read_log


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


#: Fields of a logged measurement that are the live process's timing, not what the vision measured: a
#: re-run keeps the logged values of these when it compares a measurement bit for bit.
TIMING_FIELDS = ("latency_s",)


@dataclass(frozen=True)
class RerunPlan:
    """The logged frames a re-run processes, in order (see :func:`plan_rerun`)."""

    frames: list[LoggedMessage]  #: the frames to process, in order
    logged: list[LoggedMessage | None]  #: each frame's logged measurement (None: the live vision had none)
    fresh: frozenset[int]  #: positions in ``frames`` where a fresh pipeline starts (vision started again)
    missing: int  #: logged measurements whose frame is not in the log
    frames_logged: int  #: camera frames in the log


def plan_rerun(
    frames: list[LoggedMessage], measurements: list[LoggedMessage], all_frames: bool = False
) -> RerunPlan:
    """Which logged frames to re-run, from the frames' and measurements' stamps and seqs only.

    By default the frames the live vision processed: one per logged measurement (a measurement's stamp is
    its frame's stamp), in the order the measurements were published. The frames it did not process —
    replaced by a newer frame before it got to them (dropped), a frozen camera's repeats, frames that did
    not decode — are left out, as they were live, because the pipeline's state (its tracks, the deferred
    re-match joining at the next frame, its random generator) depends on every frame it processed. A
    measurement whose seq does not go up is the first of a vision process started again: the re-run starts
    a fresh pipeline there, as that process did. ``all_frames``: every logged frame, in log order.
    """
    by_stamp: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        by_stamp.setdefault(f.stamp, []).append(i)
    if all_frames:
        first = {}
        for m in measurements:
            first.setdefault(m.stamp, m)
        return RerunPlan(list(frames), [first.get(f.stamp) for f in frames], frozenset(), 0, len(frames))
    chosen: list[LoggedMessage] = []
    logged: list[LoggedMessage | None] = []
    fresh: set[int] = set()
    missing = 0
    last_seq: int | None = None
    for m in measurements:
        if last_seq is not None and m.seq <= last_seq:
            fresh.add(len(chosen))
        last_seq = m.seq
        candidates = by_stamp.get(m.stamp)
        if not candidates:
            missing += 1
            continue
        chosen.append(frames[candidates.pop(0)])
        logged.append(m)
    fresh = {i for i in fresh if 0 < i < len(chosen)}
    return RerunPlan(chosen, logged, frozenset(fresh), missing, len(frames))


@dataclass
class RerunResult:
    frames: int  #: frames processed
    old_qualities: dict[str, int]
    new_qualities: dict[str, int]
    diffs: dict[str, dict[str, float]]  #: field -> {"mean_abs", "max_abs", "n"}
    seconds: float
    measurements: list[M.EpipolarMeasurement]
    frames_logged: int = 0  #: camera frames in the log
    frames_planned: int = 0  #: the frames chosen to re-run (see plan_rerun), undecodable ones included
    all_frames: bool = False  #: every logged frame (True) or the frames the live vision processed
    compared: int = 0  #: new measurements with a logged one of the same stamp
    identical: int = 0  #: ... equal to it bit for bit (all but TIMING_FIELDS)
    missing: int = 0  #: logged measurements whose frame is not in the log
    restarts: int = 0  #: fresh pipelines started where the live vision process started again
    undecodable: int = 0  #: frames skipped because they do not decode
    settings: str = ""  #: where the settings came from
    overrides: tuple[str, ...] = ()
    first_difference: str = ""  #: the first measurement that differs, said in words ("" if none)


def _vision_settings(log: LogContents, overrides: list[str]) -> tuple[dict, str]:
    """The live vision's pipeline settings (the ``vision.yaml`` attachment; the defaults without one) with
    ``overrides`` on top; and where they came from, in words."""
    import yaml

    from omniservo.nodes.vision_node import pipeline_settings
    from robot_driver.safe_yaml import load_yaml

    base: dict = {}
    source = "the defaults (the log has no vision.yaml attachment)"
    text = log.attachments.get("vision.yaml")
    if text is not None:
        where = f"{log.path}: attachment vision.yaml"
        try:
            loaded = load_yaml(where, text=text) or {}
        except yaml.YAMLError as e:
            raise ValueError(f"{where}: cannot read the vision settings: {e}") from e
        if not isinstance(loaded, dict):
            raise ValueError(f"{where}: expected a mapping of pipeline settings")
        base = dict(loaded.get("pipeline", loaded))
        source = "the log's (vision.yaml attachment)" if base else "the defaults (the log's vision.yaml)"

    def merge(a: dict, b: dict) -> dict:
        out = dict(a)
        for k, v in b.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    return merge(base, pipeline_settings(None, overrides)), source


def rerun_vision(
    log: LogContents, overrides: list[str] | None = None, all_frames: bool = False
) -> RerunResult:
    """Re-run the vision pipeline on the logged frames (see the module docstring and :func:`plan_rerun`)."""
    import dataclasses

    import cv2

    from omniservo.nodes.vision_node import decode_image, to_message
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
    if goal_img is None:
        raise ValueError(f"{log.path}: attachment goal.png is not an image")
    settings, source = _vision_settings(log, list(overrides or []))
    try:
        cfg = PipelineConfig.from_dict(settings)
    except (TypeError, ValueError) as e:
        raise ValueError(f"vision settings: {e}") from e
    goal = GoalImage.from_image(goal_img, camera, cfg)
    plan = plan_rerun(log.topic("camera/image"), log.topic("vision/measurement"), all_frames)
    pairs: list[tuple[M.EpipolarMeasurement, LoggedMessage | None]] = []  #: (new, logged) in order
    undecodable = 0
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as the vision process
    t0 = time.perf_counter()
    pipeline = VisionPipeline(camera, goal, cfg)
    try:
        for i, lm in enumerate(plan.frames):
            if i in plan.fresh:
                pipeline.close()
                pipeline = VisionPipeline(camera, goal, cfg)
            f = lm.decode()
            try:
                img = decode_image(f)  # type: ignore[arg-type]
            except ValueError:
                undecodable += 1  # as live: a frame that does not decode gives no measurement
                continue
            meas = pipeline.process(img, f.stamp)
            logged = plan.logged[i]
            pairs.append((to_message(meas, logged.seq if logged is not None else i), logged))
            pipeline.start_background()  # as live: the deferred re-match runs before the next frame
    finally:
        pipeline.close()
        cv2.setNumThreads(threads)
    secs = time.perf_counter() - t0

    diffs: dict[str, list[float]] = {k: [] for k in ("y1", "y2", "s", "s_px", "inliers")}
    compared = identical = 0
    first_difference = ""
    stamp0 = plan.frames[0].stamp if plan.frames else 0
    for n, logged in pairs:
        if logged is None:
            continue
        o: M.EpipolarMeasurement = logged.decode()  # type: ignore[assignment]
        compared += 1
        same = dataclasses.replace(n, seq=o.seq, **{k: getattr(o, k) for k in TIMING_FIELDS})
        if M.encode(same) == logged.data:
            identical += 1
        elif not first_difference:
            fields = [
                f.name
                for f in dataclasses.fields(same)
                if f.name not in ("stamp", "seq")
                and not _same_value(getattr(same, f.name), getattr(o, f.name))
            ]
            first_difference = (
                f"measurement seq {o.seq} (frame at t = {(n.stamp - stamp0) * 1e-9:.2f} s): "
                f"{', '.join(fields) or 'the encoding'} differ"
            )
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
        frames=len(plan.frames) - undecodable,
        old_qualities=count(log.decoded("vision/measurement")),
        new_qualities=count(n for n, _ in pairs),
        diffs=stats,
        seconds=secs,
        measurements=[n for n, _ in pairs],
        frames_logged=plan.frames_logged,
        all_frames=all_frames,
        compared=compared,
        identical=identical,
        frames_planned=len(plan.frames),
        missing=plan.missing,
        restarts=len(plan.fresh),
        undecodable=undecodable,
        settings=source,
        overrides=tuple(overrides or ()),
        first_difference=first_difference,
    )


def _same_value(a, b) -> bool:
    """Equal, NaN equal to NaN (element-wise for tuples)."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def format_rerun(r: RerunResult) -> str:
    rate = r.frames / r.seconds if r.seconds > 0 else math.inf
    if r.all_frames:
        which = "every logged frame (--all-frames: the frames the live vision did not process too)"
    else:
        which = (
            f"the {r.frames_planned} the live vision processed, in its order "
            f"({r.frames_logged - r.frames_planned} it did not: dropped, frozen or undecodable)"
        )
    lines = [
        f"re-ran vision on {r.frames} of {r.frames_logged} logged frames in {r.seconds:.1f} s "
        f"({rate:.1f} frames/s)",
        f"frames: {which}",
        f"settings: {r.settings}" + (f", with {' '.join(r.overrides)}" if r.overrides else ""),
        f"qualities logged: {r.old_qualities}",
        f"qualities now:    {r.new_qualities}",
        f"{'field':<8} {'mean |Δ|':>12} {'max |Δ|':>12} {'frames':>7}",
    ]
    units = {"y1": "rad", "y2": "rad", "s": "rad", "s_px": "px", "inliers": ""}
    for k, d in r.diffs.items():
        lines.append(f"{k:<8} {d['mean_abs']:>12.3g} {d['max_abs']:>12.3g} {int(d['n']):>7} {units[k]}")
    lines.append(
        f"{r.identical} of {r.compared} measurements identical (bit for bit, every field but "
        f"{', '.join(TIMING_FIELDS)}: the live timing)"
        + (f"; first difference: {r.first_difference}" if r.first_difference else "")
    )
    if r.undecodable:
        lines.append(f"{r.undecodable} frames did not decode: skipped, no measurement")
    if r.restarts:
        lines.append(f"a fresh pipeline {r.restarts} time(s), where the live vision process started again")
    if r.missing:
        lines.append(
            f"note: {r.missing} logged measurements have no frame in the log (the recorder missed them): "
            "the re-run cannot repeat the live tracks after the first of them"
        )
    return "\n".join(lines)


def register_arguments(p) -> None:
    p.add_argument("log", help="an MCAP log of a run")
    p.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice as fast; 0 = no waiting)")
    p.add_argument("--rerun", choices=("vision",), help="re-run a stage offline on the logged inputs")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="pipeline overrides for --rerun"
    )
    p.add_argument(
        "--all-frames",
        action="store_true",
        help="--rerun: every logged frame, also those the live vision dropped (default: exactly the frames "
        "it processed, which repeats its measurements)",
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

    if args.all_frames and args.rerun is None:
        print("omniservo replay: --all-frames goes with --rerun vision", file=sys.stderr)
        return 2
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
            r = rerun_vision(log, args.set, all_frames=args.all_frames)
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
