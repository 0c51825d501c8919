"""Frame sources: one interface over cameras, video files, image folders and frames handed in by code.

Every source has ``read(timeout_s) -> Frame | None``: the next frame, ``None`` at the end of a finite
stream (file, folder, list), and :class:`SourceStalled` when no frame came within ``timeout_s`` (a
source never blocks forever). Each frame is checked by a :class:`FrameMonitor`: frames identical to the
previous one, and black frames, are flagged in ``Frame.issues`` and counted in ``source.stats``; with
``fail_after_repeats`` / ``fail_after_black`` set, that many in a row raise :class:`SourceRepeating` /
:class:`SourceBlack` instead.

Sources:

* :class:`DeviceSource`: a V4L2 camera (``/dev/videoN`` or an index) through ``cv2.VideoCapture``, with
  resolution, frame rate and exposure from configuration; a grabber thread keeps only the newest frames;
* :class:`VideoFileSource`: a video file, frame by frame (stamps from the file's timestamps);
* :class:`ImageFolderSource`: the images of a folder in name order (stamps from integer file names in ns,
  else from a frame rate);
* :class:`QueueSource`: frames pushed by other code (e.g. the runtime, from the bus): bounded, the OLDEST
  frames are dropped when the consumer falls behind, and the drops are counted;
* :class:`ListSource`: a list of ``(stamp_ns, image)``.

Frames of an MCAP log are read by the runtime package (it owns the log format): it registers that kind
of source with :func:`register_source_kind`, and :func:`open_source` then opens ``LOG.mcap``.
Timestamps are int ns since the Unix epoch.
"""

from __future__ import annotations

import abc
import collections
import hashlib
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".webm", ".mjpeg", ".mjpg", ".m4v")


class SourceError(RuntimeError):
    """A frame source failed; the message names the source and what happened."""


class SourceStalled(SourceError):
    """No frame within the timeout."""


class SourceRepeating(SourceError):
    """The same frame, again and again."""


class SourceBlack(SourceError):
    """Black frames, again and again."""


@dataclass
class Frame:
    """One frame: ``image`` (uint8, H x W or H x W x 3 BGR), ``stamp_ns`` (capture time, ns since the Unix
    epoch), ``seq`` (0, 1, ... per source), ``issues`` (e.g. ("repeated",), ("black",))."""

    image: np.ndarray
    stamp_ns: int
    seq: int
    issues: tuple[str, ...] = ()


@dataclass
class SourceStats:
    """Counters of a source: frames delivered, dropped (queue overflow / grabber overwrote), repeated,
    black, stalls (timeouts), and the current runs of repeated and black frames."""

    delivered: int = 0
    dropped: int = 0
    repeated: int = 0
    black: int = 0
    stalls: int = 0
    repeat_run: int = 0
    black_run: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class FrameMonitor:
    """Flags repeated frames (byte-identical to the previous one) and black frames (mean grey level below
    ``black_level`` and standard deviation below ``black_std``); raises after ``fail_after_repeats`` /
    ``fail_after_black`` such frames in a row when those are set (``None``: only flag and count)."""

    black_level: float = 10.0
    black_std: float = 4.0
    fail_after_repeats: int | None = None
    fail_after_black: int | None = None
    _last_digest: bytes | None = field(default=None, repr=False)

    def check(self, image: np.ndarray, stats: SourceStats, name: str) -> tuple[str, ...]:
        issues: list[str] = []
        digest = hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()
        if digest == self._last_digest:
            issues.append("repeated")
            stats.repeated += 1
            stats.repeat_run += 1
        else:
            stats.repeat_run = 0
        self._last_digest = digest
        sub = image[::4, ::4]
        if float(sub.mean()) < self.black_level and float(sub.std()) < self.black_std:
            issues.append("black")
            stats.black += 1
            stats.black_run += 1
        else:
            stats.black_run = 0
        if self.fail_after_repeats is not None and stats.repeat_run >= self.fail_after_repeats:
            raise SourceRepeating(f"{name}: the same frame {stats.repeat_run + 1} times in a row")
        if self.fail_after_black is not None and stats.black_run >= self.fail_after_black:
            raise SourceBlack(f"{name}: {stats.black_run} black frames in a row")
        return tuple(issues)


def _check_image(image, name: str) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise SourceError(f"{name}: expected a numpy image, got {type(image).__name__}")
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or image.size == 0:
        raise SourceError(f"{name}: expected a non-empty uint8 H x W or H x W x C image, got dtype "
                          f"{image.dtype}, shape {image.shape}")
    return image


class FrameSource(abc.ABC):
    """The interface of every source (see the module docstring). Use as a context manager or iterator."""

    def __init__(self, name: str, monitor: FrameMonitor | None = None, timeout_s: float = 2.0):
        self.name = name
        self.monitor = monitor or FrameMonitor()
        self.timeout_s = float(timeout_s)
        self.stats = SourceStats()
        self._seq = 0
        self.closed = False

    @abc.abstractmethod
    def _next(self, timeout_s: float) -> tuple[np.ndarray, int] | None:
        """(image, stamp_ns), None at the end; raise SourceStalled after ``timeout_s``."""

    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The next frame, ``None`` at the end of the stream; :class:`SourceStalled` after the timeout."""
        if self.closed:
            raise SourceError(f"{self.name}: read after close")
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        try:
            got = self._next(t)
        except SourceStalled:
            self.stats.stalls += 1
            raise
        if got is None:
            return None
        image, stamp = got
        image = _check_image(image, self.name)
        issues = self.monitor.check(image, self.stats, self.name)
        frame = Frame(image=image, stamp_ns=int(stamp), seq=self._seq, issues=issues)
        self._seq += 1
        self.stats.delivered += 1
        return frame

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while True:
            f = self.read()
            if f is None:
                return
            yield f


# -------------------------------------------------------------------------------------------- in memory


class ListSource(FrameSource):
    """Frames from a list of ``(stamp_ns, image)`` (e.g. rendered sequences, log excerpts)."""

    def __init__(self, frames: Iterable[tuple[int, np.ndarray]], name: str = "list", **kw):
        super().__init__(name, **kw)
        self._frames = list(frames)
        self._i = 0

    def _next(self, timeout_s: float):
        if self._i >= len(self._frames):
            return None
        stamp, image = self._frames[self._i]
        self._i += 1
        return image, int(stamp)


class QueueSource(FrameSource):
    """Frames pushed from other code or threads with :meth:`push`; ``read`` waits up to the timeout.

    At most ``maxlen`` frames wait; when full, the OLDEST is dropped (``stats.dropped``), so a slow consumer
    always gets the newest frames. :meth:`finish` ends the stream (``read`` then returns ``None`` once the
    queue is empty).
    """

    def __init__(self, maxlen: int = 2, name: str = "queue", **kw):
        super().__init__(name, **kw)
        if maxlen < 1:
            raise ValueError(f"{name}: maxlen = {maxlen}: expected >= 1")
        self._q: collections.deque = collections.deque()
        self._maxlen = maxlen
        self._cv = threading.Condition()
        self._finished = False

    def push(self, image: np.ndarray, stamp_ns: int | None = None) -> None:
        """Hand in a frame (``stamp_ns`` default: now)."""
        stamp = time.time_ns() if stamp_ns is None else int(stamp_ns)
        with self._cv:
            if self._finished:
                raise SourceError(f"{self.name}: push after finish")
            while len(self._q) >= self._maxlen:
                self._q.popleft()
                self.stats.dropped += 1
            self._q.append((image, stamp))
            self._cv.notify()

    def finish(self) -> None:
        with self._cv:
            self._finished = True
            self._cv.notify_all()

    def pending(self) -> int:
        with self._cv:
            return len(self._q)

    def _next(self, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not self._q:
                if self._finished:
                    return None
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SourceStalled(f"{self.name}: no frame for {timeout_s:.3g} s")
                self._cv.wait(left)
            return self._q.popleft()

    def close(self) -> None:
        self.finish()
        super().close()


class CallbackSource(FrameSource):
    """Frames from a function ``fn(timeout_s) -> (image, stamp_ns) | None`` (None = end), called directly."""

    def __init__(self, fn, name: str = "callback", **kw):
        super().__init__(name, **kw)
        self._fn = fn

    def _next(self, timeout_s: float):
        got = self._fn(timeout_s)
        if got is None:
            return None
        image, stamp = got
        return image, int(stamp)


# ------------------------------------------------------------------------------------------------ files


def _imread(path: Path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SourceError(f"{path}: not a readable image")
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        else:
            raise SourceError(f"{path}: expected an 8-bit or 16-bit image, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img


class ImageFolderSource(FrameSource):
    """The images of a folder (suffixes in ``IMAGE_SUFFIXES``) in name order.

    Stamps: a file named by an integer (``1700000000123456789.png``) is stamped with it (ns); otherwise
    ``start_ns + i / fps`` (``start_ns`` default: now).
    """

    def __init__(self, folder: str | os.PathLike[str], fps: float = 10.0, start_ns: int | None = None,
                 name: str | None = None, **kw):
        folder = Path(folder)
        super().__init__(name or str(folder), **kw)
        if not folder.is_dir():
            raise SourceError(f"{folder}: not a folder of images")
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        if not fps > 0:
            raise ValueError(f"{folder}: fps = {fps}: expected > 0")
        self.fps = float(fps)
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self._i = 0

    def _next(self, timeout_s: float):
        if self._i >= len(self.files):
            return None
        p = self.files[self._i]
        img = _imread(p)
        stamp = int(p.stem) if p.stem.isdigit() and len(p.stem) >= 15 else (
            self.start_ns + int(round(self._i * 1e9 / self.fps)))
        self._i += 1
        return img, stamp


class VideoFileSource(FrameSource):
    """The frames of a video file in order; stamps ``start_ns`` + the file's frame time (ms → ns)."""

    def __init__(self, path: str | os.PathLike[str], start_ns: int | None = None, name: str | None = None,
                 **kw):
        import cv2

        path = Path(path)
        super().__init__(name or str(path), **kw)
        if not path.is_file():
            raise SourceError(f"{path}: no such video file")
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            raise SourceError(f"{path}: cannot open as a video")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0) or 30.0
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self._i = 0

    def _next(self, timeout_s: float):
        import cv2

        ok, img = self._cap.read()
        if not ok or img is None:
            return None
        ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
        t = ms * 1e6 if ms > 0 or self._i == 0 else self._i * 1e9 / self.fps
        self._i += 1
        return img, self.start_ns + int(round(t))

    def close(self) -> None:
        self._cap.release()
        super().close()


# ----------------------------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class DeviceConfig:
    """A camera device: ``device`` (index or path such as ``/dev/video0``), ``width``/``height`` (px),
    ``fps``, ``exposure`` (driver units, None = automatic), ``fourcc`` (e.g. "MJPG"), ``grayscale``."""

    device: int | str = 0
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    exposure: float | None = None
    fourcc: str | None = None
    grayscale: bool = False

    @classmethod
    def from_dict(cls, d: dict | None) -> DeviceConfig:
        d = dict(d or {})
        bad = sorted(set(d) - set(cls.__dataclass_fields__))
        if bad:
            raise ValueError(f"camera device: unknown key(s) {', '.join(bad)}; known: "
                             f"{', '.join(sorted(cls.__dataclass_fields__))}")
        return cls(**d)


class DeviceSource(FrameSource):
    """A live camera through ``cv2.VideoCapture`` (V4L2 on Linux).

    A grabber thread reads frames as the camera delivers them and keeps the newest ``buffer`` ones (older
    ones are dropped and counted), stamping each with the time it arrived. ``read`` waits up to the
    timeout and raises :class:`SourceStalled` if nothing came; when the device stops for good (unplugged,
    end of a file opened as a device) ``read`` raises :class:`SourceError` naming it.
    """

    def __init__(self, config: DeviceConfig | int | str = 0, buffer: int = 1, name: str | None = None,
                 capture=None, **kw):
        import cv2

        cfg = config if isinstance(config, DeviceConfig) else DeviceConfig(device=config)
        super().__init__(name or f"camera {cfg.device}", **kw)
        self.config = cfg
        dev = cfg.device
        if isinstance(dev, str) and dev.isdigit():
            dev = int(dev)
        if capture is not None:
            cap = capture
        elif isinstance(dev, int) and hasattr(cv2, "CAP_V4L2") and os.name == "posix":
            cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(dev)
        if not cap.isOpened():
            raise SourceError(f"{self.name}: cannot open the device")
        if cfg.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*cfg.fourcc[:4]))
        if cfg.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
        if cfg.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
        if cfg.fps:
            cap.set(cv2.CAP_PROP_FPS, cfg.fps)
        if cfg.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual
            cap.set(cv2.CAP_PROP_EXPOSURE, cfg.exposure)
        self._cap = cap
        self._buf: collections.deque = collections.deque()
        self._bufmax = max(1, int(buffer))
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._ended: str | None = None
        self._thread = threading.Thread(target=self._grab, name=f"grab {self.name}", daemon=True)
        self._thread.start()

    #: The capture properties :meth:`properties` asks the device for (name -> cv2.CAP_PROP_* name).
    PROPERTIES = {"width": "CAP_PROP_FRAME_WIDTH", "height": "CAP_PROP_FRAME_HEIGHT", "fps": "CAP_PROP_FPS",
                  "fourcc": "CAP_PROP_FOURCC", "exposure": "CAP_PROP_EXPOSURE",
                  "auto_exposure": "CAP_PROP_AUTO_EXPOSURE", "gain": "CAP_PROP_GAIN",
                  "brightness": "CAP_PROP_BRIGHTNESS"}

    def properties(self) -> dict[str, float | str | None]:
        """What the device reports about itself (V4L2 controls through ``cv2.VideoCapture.get``): frame
        size, nominal frame rate, pixel format (``fourcc``, text), exposure, auto exposure, gain,
        brightness. A property the device does not report is None (OpenCV returns -1 or fails)."""
        import cv2

        out: dict[str, float | str | None] = {}
        for key, prop in self.PROPERTIES.items():
            try:
                v = float(self._cap.get(getattr(cv2, prop)))
            except (cv2.error, TypeError, ValueError, AttributeError):
                v = -1.0
            if not np.isfinite(v) or v == -1.0:
                out[key] = None
            elif key == "fourcc":
                code = int(v)
                text = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
                out[key] = text if code and text.isprintable() else None
            else:
                out[key] = v
        return out

    def _grab(self) -> None:
        import cv2

        try:
            while not self._stop.is_set():
                ok, img = self._cap.read()
                stamp = time.time_ns()
                if not ok or img is None:
                    with self._cv:
                        self._ended = "the device delivered no more frames"
                        self._cv.notify_all()
                    return
                if self.config.grayscale and img.ndim == 3:
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                with self._cv:
                    while len(self._buf) >= self._bufmax:
                        self._buf.popleft()
                        self.stats.dropped += 1
                    self._buf.append((img, stamp))
                    self._cv.notify_all()
        except Exception as exc:  # the reason goes to the reader, not to a thread's traceback
            with self._cv:
                self._ended = f"grabber failed: {exc}"
                self._cv.notify_all()

    def _next(self, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not self._buf:
                if self._ended is not None:
                    raise SourceError(f"{self.name}: {self._ended}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SourceStalled(f"{self.name}: no frame for {timeout_s:.3g} s")
                self._cv.wait(left)
            return self._buf.popleft()

    def close(self) -> None:
        """Stop the grabber and release the device (a grabber stuck in a hung driver is given up on after
        a second: it is a daemon thread and cannot keep the process alive)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self._cap.release()
        finally:
            self._thread.join(timeout=1.0)
            super().close()


# ---------------------------------------------------------------------------------------------- factory


#: Extra source kinds registered by other packages: (kind name, matches(spec) -> bool, factory(spec, **kw)).
_EXTRA_KINDS: list[tuple[str, Callable[[str], bool], Callable[..., FrameSource]]] = []


def register_source_kind(kind: str, matches: Callable[[str], bool],
                         factory: Callable[..., FrameSource]) -> None:
    """Let :func:`open_source` open one more kind of source: a spec for which ``matches(spec)`` is true is
    opened as ``factory(spec, fps=..., **kw)``. Registering a kind name again replaces it."""
    _EXTRA_KINDS[:] = [k for k in _EXTRA_KINDS if k[0] != kind]
    _EXTRA_KINDS.append((kind, matches, factory))


def open_source(spec: str | int, *, fps: float = 10.0, device: DeviceConfig | None = None,
                **kw) -> FrameSource:
    """A source from a short description: an integer or ``/dev/video*`` (camera), a folder (images), an
    image file (one frame), a video file, or a kind registered with :func:`register_source_kind`. Raises
    :class:`SourceError` for anything else."""
    if isinstance(spec, str):
        for _kind, matches, factory in _EXTRA_KINDS:
            if matches(spec):
                return factory(spec, fps=fps, **kw)
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        cfg = device or DeviceConfig()
        return DeviceSource(DeviceConfig(**{**cfg.__dict__, "device": int(spec)}), **kw)
    s = str(spec)
    if s.startswith("/dev/video"):
        cfg = device or DeviceConfig()
        return DeviceSource(DeviceConfig(**{**cfg.__dict__, "device": s}), **kw)
    p = Path(s)
    if p.is_dir():
        return ImageFolderSource(p, fps=fps, **kw)
    if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
        return ListSource([(time.time_ns(), _imread(p))], name=str(p), **kw)
    if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
        return VideoFileSource(p, **kw)
    if not p.exists():
        raise SourceError(f"{s}: no such file, folder or camera")
    raise SourceError(f"{s}: not a camera, folder, image ({', '.join(IMAGE_SUFFIXES)}) or video "
                      f"({', '.join(VIDEO_SUFFIXES)})")
