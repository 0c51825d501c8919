"""The vision process: frames from ``camera/image`` → the vision pipeline → ``vision/measurement``.

Loads the goal folder (goal image + the calibration it was taken with, see :mod:`vision.goal`) and an
optional pipeline configuration (YAML mapping of :class:`vision.pipeline.PipelineConfig` fields, plus
``--set key=value`` overrides). Only the newest frame is processed: a frame replaced by a newer one
before the pipeline got to it counts as dropped. ``latency_s`` of a measurement is from the frame's
stamp to the end of its processing. Frames come from ``camera/image`` or, with ``--source``, straight
from a frame source (a camera, a video, an image folder, a run log ``LOG.mcap[#topic]``).

Heartbeat counters (means over the processed frames, s): ``mean_age_at_start_s`` (frame stamp → its
processing starts: transport and waiting), ``mean_decode_s``, ``mean_process_s`` (the pipeline, wall)
and ``mean_process_cpu_s`` (its CPU time: the difference is time spent waiting for a core).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from omniservo import messages as M
from omniservo.nodes._node import Node, main_guard, parser

NAME = "vision"
#: A frame repeated bit for bit while the base's odometry says the robot moved this much (m, rad) since
#: the picture last changed is a frozen camera: it gives no measurement (the controller then stops on a
#: stale measurement). A repeated frame with the robot still is fine (a noiseless simulated camera).
FROZEN_MOVE_M = 0.02
FROZEN_TURN_RAD = math.radians(2.0)


def build_parser():
    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--goal", required=True, help="goal folder (goal.yaml, image.png, camera.yaml)")
    p.add_argument("--config", help="pipeline configuration YAML (PipelineConfig fields)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a pipeline setting (nested: features.max_features=800)",
    )
    p.add_argument(
        "--source",
        help="read frames from a source instead of camera/image: /dev/videoN, an index, a video file, an "
        "image folder, or the frames of a log (LOG.mcap[#topic], at the recorded rate)",
    )
    p.add_argument("--fps", type=float, default=15.0, help="--source: frame rate for folders (15)")
    return p


def _parse_value(text: str) -> Any:
    from robot_driver.safe_yaml import load_yaml

    return load_yaml("--set value", text=text)


def pipeline_settings(config: str | Path | None, overrides: list[str]) -> dict:
    """The pipeline mapping from a YAML file and ``key=value`` overrides (dots for nested keys)."""
    import yaml

    from robot_driver.safe_yaml import load_yaml

    d: dict = {}
    if config:
        p = Path(config)
        try:
            loaded = load_yaml(p) or {}
        except (OSError, yaml.YAMLError) as e:
            raise ValueError(f"{p}: cannot read the vision configuration: {e}") from e
        if not isinstance(loaded, dict):
            raise ValueError(f"{p}: expected a mapping of pipeline settings")
        d = dict(loaded.get("pipeline", loaded))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        parts = k.strip().split(".")
        cur = d
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
            if not isinstance(cur, dict):
                raise ValueError(f"--set {item!r}: {part} is not a section")
        cur[parts[-1]] = _parse_value(v)
    return d


def build_pipeline(goal_dir: str | Path, settings: dict | None = None):
    """(pipeline, goal record) for a goal folder and pipeline settings."""
    from vision.goal import load_goal
    from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline

    rec = load_goal(goal_dir)
    try:
        cfg = PipelineConfig.from_dict(settings or {})
    except (TypeError, ValueError) as e:
        raise ValueError(f"vision pipeline settings: {e}") from e
    goal = GoalImage.from_image(rec.image, rec.camera, cfg)
    return VisionPipeline(rec.camera, goal, cfg), rec


def decode_image(frame: M.Frame) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"frame seq {frame.seq}: {len(frame.data)} bytes are not a {frame.format} image")
    return img


def _f(x: Any) -> float:
    return float(x) if x is not None else math.nan


def to_message(m, seq: int) -> M.EpipolarMeasurement:
    """A :class:`vision.pipeline.VisionMeasurement` as the bus message (features flattened, px)."""
    g = np.asarray(m.goal_px, np.float64).reshape(-1)
    c = np.asarray(m.current_px, np.float64).reshape(-1)
    n = min(len(g), len(c)) // 2 * 2
    return M.EpipolarMeasurement(
        stamp=int(m.stamp_ns),
        seq=seq,
        y1=_f(m.y1),
        y2=_f(m.y2),
        e_goal=tuple(float(v) for v in np.asarray(m.e_goal, np.float64).reshape(3)),
        e_current=tuple(float(v) for v in np.asarray(m.e_current, np.float64).reshape(3)),
        s=_f(m.s),
        s_px=_f(m.s_px),
        inliers=int(m.inliers),
        quality=str(m.quality),
        latency_s=_f(m.latency_s),
        goal_uv=tuple(g[:n].tolist()),
        current_uv=tuple(c[:n].tolist()),
        inlier_mask=tuple([1] * (n // 2)),
    )


class SourceFrame:
    """A frame from ``--source``: the image (uint8), its stamp (ns) and bytes to compare for repeats."""

    __slots__ = ("image", "stamp", "seq", "data")

    def __init__(self, image: np.ndarray, stamp: int, seq: int, data: bytes):
        self.image, self.stamp, self.seq, self.data = image, stamp, seq, data


def _read_source(args, node: Node, core: VisionCore, lock: threading.Lock, ready: threading.Event) -> None:
    """The --source thread: frames into the core's one-frame slot (a frame not yet taken is replaced and
    counts as dropped); the end of the source or its failure stops the process."""
    from omniservo.logsource import live_options  # registers LOG.mcap[#topic] as a source
    from vision.sources import SourceError, SourceStalled, open_source

    try:
        src = open_source(args.source, fps=args.fps, **live_options(args.source))
    except SourceError as e:
        node.log(f"cannot open the source: {e}", level=40)
        node.stop_reason = node.stop_reason or "source failed"
        node.stop.set()
        return
    node.log(f"frames from {args.source}")
    try:
        while not node.stop.is_set():
            try:
                f = src.read(0.5)
            except SourceStalled as e:
                node.log(f"source stalled: {e}", level=30)
                continue
            except SourceError as e:
                node.log(f"source failed: {e}", level=40)
                node.stop_reason = node.stop_reason or "source failed"
                break
            if f is None:
                node.log("end of the source")
                node.stop_reason = node.stop_reason or "end of the source"
                break
            logged = getattr(src, "last_encoded", None)
            data = logged[1] if logged is not None else f.image.tobytes()
            with lock:
                core.on_frame(SourceFrame(f.image, f.stamp_ns, f.seq, data))
            ready.set()
    finally:
        src.close()
    deadline = time.monotonic() + 5.0  # let the main loop take the last frame
    while core.slot is not None and time.monotonic() < deadline and not node.stop.is_set():
        node.stop.wait(0.01)
    node.stop.set()


class VisionCore:
    """The vision process without its bus and its loop: what the live process and a lockstep run share.

    Per frame taken from the one-frame slot (a frame replaced before it was taken counts as dropped):
    :meth:`admit` (the frozen-camera check against the newest odometry), :meth:`decode`,
    :meth:`process` (the pipeline) and :meth:`publish` (``vision/measurement`` with its latency, then
    the deferred re-match is let go), or all four with :meth:`handle`. ``clock`` stamps the latencies.
    """

    def __init__(self, pipeline, publish, log, clock=None) -> None:
        from robot_driver.clock import WALL

        self.pipeline = pipeline
        self._publish = publish  #: publish(topic, message)
        self.next_seq = None  #: seq source (topic -> int); a plain counter when None
        self.log = log
        self.clock = clock or WALL
        self.odom: M.Odometry | None = None
        self.slot: M.Frame | SourceFrame | None = None
        self.received = self.dropped = 0
        self.last_data = b""
        self.pose_at_change: M.Odometry | None = None
        self.frozen = self.frozen_total = 0
        self.processed = 0
        self.proc_total = self.lat_total = self.cpu_total = self.dec_total = self.age_total = 0.0
        self.qualities: dict[str, int] = {}
        self.counters: dict[str, float] = {}
        self._seq = 0

    # -- arrivals (a subscriber thread live; a delivery event in lockstep) --------------------------
    def on_frame(self, frame) -> None:
        if self.slot is not None:
            self.dropped += 1
        self.slot = frame
        self.received += 1

    def on_odom(self, msg: M.Odometry) -> None:
        self.odom = msg

    def take(self):
        frame, self.slot = self.slot, None
        return frame

    # -- one frame ------------------------------------------------------------------------------
    def admit(self, frame) -> bool:
        """False for a frame repeated bit for bit while the odometry says the robot moved (frozen)."""
        data = frame.data
        o = self.odom
        if data == self.last_data:
            p = self.pose_at_change
            moved = o is not None and p is not None and (
                math.hypot(o.x - p.x, o.y - p.y) > FROZEN_MOVE_M
                or abs(math.remainder(o.theta - p.theta, 2 * math.pi)) > FROZEN_TURN_RAD
            )
            if moved:
                self.frozen += 1
                if self.frozen == 1:
                    self.log(f"frame seq {frame.seq} repeats the last picture bit for bit while the "
                             "robot moved: camera frozen, no measurement", 30)
                self.counters.update(frozen_frames=self.frozen_total + self.frozen)
                return False
        else:
            self.last_data, self.pose_at_change = data, o
            if self.frozen:
                self.frozen_total += self.frozen
                self.log(f"camera live again after {self.frozen} frozen frames", 30)
                self.frozen = 0
        return True

    def decode(self, frame):
        """The frame's image (uint8 grey), or None (said in the log) when its bytes are no image."""
        if isinstance(frame, SourceFrame):  # from --source: decoded already
            return frame.image
        try:
            return decode_image(frame)
        except ValueError as e:
            self.log(str(e), 30)
            return None

    def process(self, img, stamp: int):
        """(the pipeline's measurement, its CPU time s, its wall time s)."""
        t_proc = time.perf_counter()
        c_proc = time.thread_time()
        meas = self.pipeline.process(img, stamp)
        return meas, time.thread_time() - c_proc, time.perf_counter() - t_proc

    def publish(self, meas, stamp: int, age_s: float, decode_s: float, cpu_s: float, wall_s: float) -> None:
        """Publish the measurement, its latency from the frame stamp to now; then the deferred re-match
        may run while the process waits for the next frame."""
        lat = (self.clock.time_ns() - stamp) * 1e-9
        meas.latency_s = lat
        if self.next_seq is not None:
            seq = self.next_seq("vision/measurement")
        else:
            seq, self._seq = self._seq, self._seq + 1
        self._publish("vision/measurement", to_message(meas, seq))
        self.pipeline.start_background()  # a deferred goal re-match runs while we wait for the next frame
        self.processed += 1
        n = self.processed
        self.proc_total += wall_s
        self.cpu_total += cpu_s
        self.dec_total += decode_s
        self.age_total += age_s
        self.lat_total += lat
        self.qualities[meas.quality] = self.qualities.get(meas.quality, 0) + 1
        self.counters.update(
            frames_processed=n,
            frames_dropped=self.dropped,
            frames_received=self.received,
            latency_s=lat,
            mean_process_s=self.proc_total / n,
            mean_process_cpu_s=self.cpu_total / n,
            mean_decode_s=self.dec_total / n,
            mean_age_at_start_s=self.age_total / n,
            mean_latency_s=self.lat_total / n,
        )

    def handle(self, frame) -> bool:
        """All of one frame on the live clock; True if a measurement was published."""
        if not self.admit(frame):
            return False
        stamp = frame.stamp
        age = (self.clock.time_ns() - stamp) * 1e-9  # s from the frame stamp to the start of its processing
        t_dec = time.perf_counter()
        img = self.decode(frame)
        if img is None:
            return False
        dec = time.perf_counter() - t_dec
        meas, cpu, wall = self.process(img, stamp)
        self.publish(meas, stamp, age, dec, cpu, wall)
        return True


def run(args) -> int:
    import cv2

    cv2.setNumThreads(1)  # one frame at a time on one core: no thread pool contending with the camera
    pipeline, rec = build_pipeline(args.goal, pipeline_settings(args.config, args.set))
    node = Node(NAME, args)
    core = VisionCore(pipeline, node.bus.publish, lambda text, level: node.log(text, level=level))
    core.next_seq = node.bus.next_seq
    node.counters = core.counters
    lock = threading.Lock()
    ready = threading.Event()

    def on_frame(_topic: str, msg: M.Message) -> None:
        with lock:
            core.on_frame(msg)
        ready.set()

    reader = None
    if args.source:
        reader = threading.Thread(
            target=_read_source, args=(args, node, core, lock, ready), name="source", daemon=True
        )
    else:
        node.bus.subscribe_messages("camera/image", on_frame)

    def on_odom(_topic: str, msg: M.Message) -> None:
        core.on_odom(msg)  # type: ignore[arg-type]

    node.bus.subscribe_messages("base/odom", on_odom)
    node.log(f"goal {rec.folder} ({len(pipeline.goal) if hasattr(pipeline, 'goal') else '?'} features)")
    node.heartbeat("running", force=True)
    if reader is not None:
        reader.start()
    try:
        while not node.stop.is_set():
            if not ready.wait(0.05):
                node.heartbeat()
                continue
            with lock:
                frame = core.take()
                ready.clear()
            if frame is None:
                continue
            with node.working():
                core.handle(frame)
            node.heartbeat()
    finally:
        node.log(
            f"stopping ({node.stop_reason or 'end'}): {core.processed} frames processed, "
            f"{core.dropped} dropped; qualities {core.qualities}"
        )
        pipeline.close()
        node.close()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
