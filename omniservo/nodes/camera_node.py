"""SIL fake omnicamera: renders the scenario's room through the mirror from the latest ground truth.

Subscribes ``sim/ground_truth``; at ``--rate`` Hz (default: the scenario's ``frame_rate``) renders the
view from the newest true pose, applies the scenario's ``camera_faults`` (dropped, black, frozen
frames), encodes it (``--format``: JPEG by default, quality ``--jpeg-quality``; PNG for lossless frames)
and publishes ``camera/image`` (``CompressedImage``, ``format`` "jpeg" or "png"). The frame's ``stamp`` is
the stamp of the ground-truth sample it was rendered from: the exposure time of a real camera.

OpenCV runs on one thread here (``cv2.setNumThreads(1)``): the renderer's remap shares the cores with
the vision process, and two processes each spreading over both cores wait on each other.
"""

from __future__ import annotations

import sys
import threading
import time

from omniservo import messages as M
from omniservo.nodes._node import Node, main_guard, parser

NAME = "camera"
FORMATS = ("jpeg", "png")
#: JPEG quality of the frames by default: the vision accuracy on rendered frames matches PNG's at it.
JPEG_QUALITY = 90


def build_parser():
    p = parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--scenario", help="SIL: scenario name or file (config/scenarios/) to render")
    p.add_argument(
        "--source",
        help="real camera instead: /dev/videoN, an index, a video file, an image folder, or the frames of a "
        "log (LOG.mcap[#topic], at the recorded rate)",
    )
    p.add_argument("--fps", type=float, default=15.0, help="--source: frame rate for folders (15)")
    p.add_argument("--rate", type=float, help="frame rate, Hz (default: the scenario's frame_rate)")
    p.add_argument(
        "--format", choices=FORMATS, default="jpeg", help="frame encoding: jpeg (default) or png (lossless)"
    )
    p.add_argument("--jpeg-quality", type=int, default=JPEG_QUALITY, help=f"1-100 ({JPEG_QUALITY})")
    return p


def encode_image(img, fmt: str, jpeg_quality: int = JPEG_QUALITY) -> bytes:
    """``img`` (uint8 H x W or H x W x 3) as ``fmt`` ("png": fastest zlib level; "jpeg": ``jpeg_quality``)."""
    import cv2

    if fmt not in FORMATS:
        raise ValueError(f"frame format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if not 1 <= int(jpeg_quality) <= 100:
        raise ValueError(f"JPEG quality {jpeg_quality}: expected 1-100")
    if fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not ok:
        raise RuntimeError(f"cannot encode a {img.shape} image as {fmt}")
    return buf.tobytes()


def run_source(args) -> int:
    """A real camera (or a recorded video / image folder): frames as they come, stamped at capture."""
    from omniservo.logsource import live_options  # registers LOG.mcap[#topic] as a source
    from vision.sources import SourceError, SourceStalled, open_source

    src = open_source(args.source, fps=args.fps, **live_options(args.source))
    node = Node(NAME, args)
    node.log(f"camera {args.source}")
    frames = stalls = 0
    node.heartbeat("running", force=True)
    try:
        while not node.stop.is_set():
            try:
                f = src.read(0.5)
            except SourceStalled as e:
                stalls += 1
                node.log(f"camera stalled: {e}", level=30)
                node.heartbeat()
                continue
            except SourceError as e:
                node.log(f"camera failed: {e}", level=40)
                return 1
            if f is None:
                node.log("end of the source")
                break
            logged = getattr(src, "last_encoded", None)  # a log's frame, already encoded: sent as it is
            if logged is not None and logged[0] == args.format:
                data = logged[1]
            else:
                data = encode_image(f.image, args.format, args.jpeg_quality)
            node.bus.send("camera/image", M.Frame, stamp=f.stamp_ns, format=args.format, data=data)
            frames += 1
            node.counters.update(
                frames=frames, dropped=float(getattr(src.stats, "dropped", 0)), stalls=stalls
            )
            node.heartbeat()
    finally:
        src.close()
        node.log(f"stopping ({node.stop_reason or 'end'}) after {frames} frames")
        node.close()
    return 0


def run(args) -> int:
    import cv2

    cv2.setNumThreads(1)
    if args.source:
        return run_source(args)
    if not args.scenario:
        raise SystemExit(f"{NAME}: give --scenario (SIL rendering) or --source (a real camera)")
    from sim_hw.scenario import load_scenario

    sc = load_scenario(args.scenario)
    core = CameraCore.for_scenario(sc, args.format, args.jpeg_quality)
    rate = args.rate or sc.frame_rate
    node = Node(NAME, args)
    latest: list[M.GroundTruth | None] = [None]
    lock = threading.Lock()
    fresh = threading.Event()

    def on_gt(_topic: str, msg: M.Message) -> None:
        with lock:
            latest[0] = msg  # type: ignore[assignment]
        fresh.set()

    node.bus.subscribe_messages("sim/ground_truth", on_gt)
    node.log(f"rendering {sc.camera} at {rate:g} Hz ({args.format})")
    node.counters = core.counters
    period = 1.0 / rate
    next_t = time.monotonic()
    node.heartbeat("running", force=True)
    try:
        while not node.stop.is_set():
            # expose on the first ground-truth sample after the frame time: the pose is then fresh (~0 ms
            # old instead of up to one ground-truth period)
            fresh.clear()
            fresh.wait(0.1)
            with lock:
                gt = latest[0]
            if gt is not None:
                data = core.frame((gt.x, gt.y, gt.theta), gt.stamp, lambda text, level: node.log(text, level))
                if data is not None:
                    node.bus.send("camera/image", M.Frame, stamp=gt.stamp, format=args.format, data=data)
            node.heartbeat()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                node.stop.wait(delay)
            else:
                next_t = time.monotonic()  # late: do not try to catch up with a burst
    finally:
        node.log(f"stopping ({node.stop_reason or 'end'}) after {core.frames} frames, {core.dropped} dropped")
        node.close()
    return 0


class CameraCore:
    """The SIL camera without its bus and its loop: what the live process and a lockstep run share.

    :meth:`frame` renders the view from a true pose (exposure at ``stamp``, ns), applies the scenario's
    camera faults (by time since the first frame) and encodes it; None for a frame the faults drop or
    a pose that cannot be rendered (said through ``log(text, level)``, the first three times).
    """

    def __init__(self, renderer, faults, fmt: str = "jpeg", jpeg_quality: int = JPEG_QUALITY) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"frame format {fmt!r}: expected one of {', '.join(FORMATS)}")
        self.renderer = renderer
        self.faults = faults
        self.format = fmt
        self.jpeg_quality = jpeg_quality
        self.frames = self.dropped = self.errors = 0
        self.t0: int | None = None
        self.counters: dict[str, float] = {}

    @classmethod
    def for_scenario(cls, sc, fmt: str = "jpeg", jpeg_quality: int = JPEG_QUALITY) -> CameraCore:
        from sim_hw.camera_faults import CameraFaultInjector
        from sim_hw.omnicam import OmniRenderer

        renderer = OmniRenderer(sc.camera_path(), sc.scene(), **sc.camera_sensor)
        return cls(renderer, CameraFaultInjector(sc.fault_config()), fmt, jpeg_quality)

    def frame(self, pose: tuple[float, float, float], stamp: int, log) -> bytes | None:
        self.t0 = stamp if self.t0 is None else self.t0
        data = None
        try:
            img = self.renderer.render(pose, self.frames)
        except ValueError as e:
            self.errors += 1
            if self.errors <= 3:
                log(f"cannot render from the true pose: {e}", 30)
            img = None
        if img is not None:
            out, _fault = self.faults.apply(img, (stamp - self.t0) * 1e-9)
            if out is None:
                self.dropped += 1
            else:
                data = encode_image(out, self.format, self.jpeg_quality)
        self.frames += 1
        self.counters.update(frames=self.frames, dropped=self.dropped, render_errors=self.errors)
        return data


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return main_guard(NAME, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
