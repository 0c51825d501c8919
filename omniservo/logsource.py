"""The frames of a recorded run (an omniservo MCAP log) as a frame source.

:class:`LogFrameSource` is a :class:`vision.sources.FrameSource` over the ``CompressedImage`` frames of
one topic of a log written by :mod:`omniservo.recorder` (``camera/image`` by default). The log is
streamed chunk by chunk (a long run is never held in memory); the end of the log, or the last complete
chunk of a killed run's log, is the end of the stream (``read`` returns ``None``).

Timing: ``timing="fast"`` delivers the frames as fast as they are read; ``timing="recorded"`` delivers
them at the rate they were recorded (the gaps between their receive times ``log_time``, divided by
``speed``). A frame that is not due within a ``read``'s timeout raises
:class:`vision.sources.SourceStalled`, like a camera that stalled while the run was recorded.

Stamps: the frame's recorded ``stamp`` (exposure time, ns since the Unix epoch), or with
``restamp=True`` the time it is delivered shifted by the recorded offsets (for a log standing in for a
live camera, whose consumers check the age of a frame).

Importing this module registers the kind with :func:`vision.sources.open_source`, so every place that
takes a camera spec accepts ``LOG.mcap``, optionally with a fragment of comma-separated items: a topic
and ``key=value`` options (``timing=fast|recorded``, ``speed=F``, ``restamp=true|false``, ``skip=N``
frames to skip at the start)::

    run.mcap
    run.mcap#camera/image
    run.mcap#camera/image,timing=recorded,speed=2
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from omniservo import messages as M
from omniservo.recorder import LogError, LogReader
from vision.sources import FrameSource, SourceError, SourceStalled, register_source_kind

DEFAULT_TOPIC = "camera/image"
TIMINGS = ("fast", "recorded")
LOG_SUFFIX = ".mcap"


def is_log_spec(spec: object) -> bool:
    """Whether a camera spec names an MCAP log (``*.mcap``, optionally ``#fragment``)."""
    return isinstance(spec, str) and spec.split("#", 1)[0].lower().endswith(LOG_SUFFIX)


def _bool(text: str, where: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise SourceError(f"{where}: expected true or false, got {text!r}")


def parse_spec(spec: str) -> tuple[Path, dict[str, object]]:
    """``LOG.mcap[#TOPIC][,key=value...]`` → (path, options: ``topic`` and any of ``timing``, ``speed``,
    ``restamp``, ``skip``). :class:`SourceError` naming the item for anything else."""
    path, _, frag = spec.partition("#")
    opts: dict[str, object] = {}
    for item in (i.strip() for i in frag.split(",")) if frag else ():
        if not item:
            continue
        where = f"{spec}: {item!r}"
        if "=" not in item:
            if "topic" in opts:
                raise SourceError(f"{where}: a second topic (expected key=value options after the topic)")
            opts["topic"] = item.lstrip("/")
            continue
        k, v = (s.strip() for s in item.split("=", 1))
        if k == "topic":
            opts["topic"] = v.lstrip("/")
        elif k == "timing":
            if v not in TIMINGS:
                raise SourceError(f"{where}: timing must be one of {', '.join(TIMINGS)}")
            opts["timing"] = v
        elif k == "speed":
            try:
                opts["speed"] = float(v)
            except ValueError:
                raise SourceError(f"{where}: speed must be a number > 0") from None
        elif k == "restamp":
            opts["restamp"] = _bool(v, where)
        elif k == "skip":
            if not v.isdigit():
                raise SourceError(f"{where}: skip must be a whole number of frames >= 0")
            opts["skip"] = int(v)
        else:
            raise SourceError(f"{where}: unknown option {k!r} (expected topic, timing, speed, restamp, skip)")
    return Path(path), opts


def decode_frame(frame: M.Frame, where: str) -> np.ndarray:
    """The image of a ``Frame`` message (uint8, H x W for grey frames, H x W x 3 BGR for colour)."""
    import cv2

    fmt = frame.format.lower()
    if not any(k in fmt for k in ("jpeg", "jpg", "png")):  # "jpeg", "png", "bgr8; jpeg compressed bgr8"
        raise SourceError(f"{where}: frame format {frame.format!r}, expected jpeg or png")
    img = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SourceError(f"{where}: {len(frame.data)} bytes are not a {frame.format} image")
    return img


class LogFrameSource(FrameSource):
    """The frames of ``topic`` of the MCAP log ``path`` (see the module docstring).

    ``timing``: "fast" or "recorded"; ``speed``: factor on the recorded rate (> 0); ``restamp``: stamp
    frames with the delivery clock instead of the recorded stamps; ``skip``: frames skipped at the start.
    After each ``read``, ``last_encoded`` is ``(format, bytes)`` of the frame as it was logged (a consumer
    that re-publishes it need not encode it again); ``truncated`` tells whether the log ended before its
    footer (a killed run), once the end has been reached.
    """

    def __init__(self, path: str | os.PathLike[str], topic: str = DEFAULT_TOPIC, *, timing: str = "fast",
                 speed: float = 1.0, restamp: bool = False, skip: int = 0, name: str | None = None, **kw):
        self.path = Path(path)
        self.topic = str(topic).lstrip("/")
        super().__init__(name or f"{self.path}#{self.topic}", **kw)
        if timing not in TIMINGS:
            raise SourceError(f"{self.name}: timing {timing!r}, expected one of {', '.join(TIMINGS)}")
        if not (speed > 0 and np.isfinite(speed)):
            raise SourceError(f"{self.name}: speed {speed!r}, expected a number > 0")
        if int(skip) < 0:
            raise SourceError(f"{self.name}: skip {skip!r}, expected >= 0 frames")
        self.timing, self.speed, self.restamp, self.skip = timing, float(speed), bool(restamp), int(skip)
        try:
            self._reader = LogReader(self.path)
        except LogError as e:
            raise SourceError(str(e)) from None
        self._it = self._frames()
        self._wake = threading.Event()
        self._t0: tuple[int, float] | None = None  #: (log_time of the first frame, monotonic then)
        self._stamp0: tuple[int, int] | None = None  #: (recorded stamp of the first frame, wall ns then)
        self._pending: tuple[int, M.Frame] | None = None  #: a frame read but not yet due
        self.last_encoded: tuple[str, bytes] | None = None
        self.truncated = False
        self.topics_seen: dict[str, str] = {}  #: topic -> type name, of the log's channels read so far
        self.frames_read = 0  #: frames of the topic read from the log (including skipped ones)

    def _frames(self) -> Iterator[tuple[int, M.Frame]]:
        """(log_time, Frame) of the topic, in log order; sets ``truncated`` at a killed run's tail."""
        from mcap.records import Channel, Footer, Schema
        from mcap.records import Message as McapMessage

        schemas: dict[int, Schema] = {}
        wanted: set[int] = set()
        records = self._reader.records()
        footer = False
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except LogError as e:
                raise SourceError(str(e)) from None
            except Exception:  # a truncated record or chunk: the log of a killed run ends here
                self.truncated = True
                return
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                topic = rec.topic.lstrip("/")
                try:
                    tname = self._reader._check_channel(rec, schemas)
                except LogError as e:
                    raise SourceError(str(e)) from None
                self.topics_seen[topic] = tname
                if topic == self.topic:
                    if tname != "Frame":
                        raise SourceError(f"{self.name}: topic {self.topic!r} holds {tname} messages, not "
                                          "camera frames (Frame / sensor_msgs/msg/CompressedImage)")
                    wanted.add(rec.id)
            elif isinstance(rec, McapMessage) and rec.channel_id in wanted:
                try:
                    msg = M.decode("Frame", rec.data, seq=rec.sequence)
                except M.MessageError as e:
                    raise SourceError(f"{self.name}: message seq {rec.sequence}: {e}") from None
                assert isinstance(msg, M.Frame)
                yield rec.log_time, msg
            elif isinstance(rec, Footer):
                footer = True
        self.truncated = not footer

    def _next(self, timeout_s: float):
        while True:
            if self._pending is None:
                try:
                    got = next(self._it)
                except StopIteration:
                    if self.frames_read == 0:
                        seen = ", ".join(sorted(self.topics_seen)) or "none"
                        raise SourceError(f"{self.name}: no frames on topic {self.topic!r} in the log "
                                          f"(topics: {seen})") from None
                    return None
                self.frames_read += 1
                if self.frames_read <= self.skip:
                    continue
                self._pending = got
            log_time, frame = self._pending
            now = time.monotonic()
            if self._t0 is None:
                self._t0 = (log_time, now)
                self._stamp0 = (frame.stamp, time.time_ns())
            if self.timing == "recorded":
                due = self._t0[1] + (log_time - self._t0[0]) * 1e-9 / self.speed
                if due - now > timeout_s:
                    self._wake.wait(max(timeout_s, 0.0))
                    raise SourceStalled(f"{self.name}: the next frame (seq {frame.seq}) is due in "
                                        f"{due - now:.2f} s at the recorded rate, more than {timeout_s:g} s")
                if due > now:
                    self._wake.wait(due - now)
                if self.closed:
                    return None
            self._pending = None
            where = f"{self.name}: frame seq {frame.seq}"
            image = decode_frame(frame, where)
            self.last_encoded = (frame.format, frame.data)
            stamp = frame.stamp
            if self.restamp:
                assert self._stamp0 is not None
                stamp = self._stamp0[1] + int((frame.stamp - self._stamp0[0]) / self.speed)
            return image, int(stamp)

    def close(self) -> None:
        super().close()
        self._wake.set()
        try:
            self._it.close()
        except ValueError:  # being read on another thread: that read ends at its next frame
            pass


def open_log_source(spec: str, fps: float | None = None, **kw) -> LogFrameSource:
    """A :class:`LogFrameSource` for ``LOG.mcap[#TOPIC][,key=value...]``; the spec's options override
    ``kw`` (the caller's defaults). ``fps`` is ignored (a log has its own rate)."""
    path, opts = parse_spec(spec)
    merged = {**kw, **opts}
    return LogFrameSource(path, **merged)  # type: ignore[arg-type]


def live_options(spec: object) -> dict[str, object]:
    """Defaults for a log standing in for a live camera (the camera process): recorded rate, frames
    stamped now. Empty for anything but a log spec."""
    return {"timing": "recorded", "restamp": True} if is_log_spec(spec) else {}


register_source_kind("mcap-log", is_log_spec, open_log_source)
