"""The run log: every topic of a run written to MCAP as the bytes that crossed the bus, and read back.

Writing (:class:`Recorder`): ROS 2 profile, one channel per topic (``/<topic>``, message encoding
``cdr``, schema = the type's ROS 2 definition, encoding ``ros2msg``), chunked and zstd-compressed. Each
record keeps ``log_time`` = receive time (ns), ``publish_time`` = the message's stamp (ns) and
``sequence`` = its seq (mod 2^32), and ``data`` = the payload exactly as received. The chunk in progress
is closed and flushed to disk at least every ``flush_period`` seconds, so a killed run leaves a file that
reads up to its last complete chunk. Configuration, calibration and the goal image go in as attachments;
the run's facts (run id, base, scenario, start pose) as metadata ``run``.

Reading (:class:`LogReader`): streams the file front to back and stops cleanly at a truncated tail,
so it reads both finished logs and logs of killed runs (``truncated`` tells which).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, Footer, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from omniservo import messages as M
from omniservo.bus import Bus, Received


class LogError(RuntimeError):
    """A log file that cannot be opened or is not an omniservo MCAP log."""


#: The largest chunk a reader decompresses (bytes): ours are 512 kB, or one large frame. A chunk that says
#: it holds more is refused before any buffer is allocated for it.
MAX_CHUNK_BYTES = 256 * 1024 * 1024


def mcap_topic(topic: str) -> str:
    """The MCAP channel name of a bus topic: ``camera/image`` → ``/camera/image``."""
    return "/" + topic.lstrip("/")


class McapLogWriter:
    """Writes bus samples (payload bytes unchanged) to an MCAP file. Not thread-safe: one thread owns it."""

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 512 * 1024, flush_period: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="ros2", library="omniservo")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._flush_period = flush_period
        self._last_flush = time.monotonic()
        self.count = 0
        self.bytes = 0
        self._closed = False

    def _channel(self, topic: str, type_name: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cls = M.type_by_name(type_name)
            sid = self._schemas.get(cls.ros_type)
            if sid is None:
                sid = self._w.register_schema(cls.ros_type, "ros2msg", cls.schema_text.encode())
                self._schemas[cls.ros_type] = sid
            cid = self._w.register_channel(mcap_topic(topic), "cdr", sid, {"type": type_name})
            self._channels[topic] = cid
        return cid

    def write(self, topic: str, payload: bytes, type_name: str, seq: int, stamp: int, log_time: int) -> None:
        self._w.add_message(
            self._channel(topic, type_name),
            log_time=log_time,
            data=payload,
            publish_time=stamp,
            sequence=seq & 0xFFFFFFFF,
        )
        self.count += 1
        self.bytes += len(payload)
        self.maybe_flush()

    def write_received(self, r: Received) -> None:
        self.write(r.topic, r.payload, r.type_name, r.seq, r.stamp, r.receive_ns)

    def maybe_flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_flush >= self._flush_period:
            self._w.flush()  # closes the chunk in progress and flushes the file
            self._last_flush = now

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        t = M.now_ns()
        self._w.add_attachment(create_time=t, log_time=t, name=name, media_type=media_type, data=data)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._w.add_metadata(name, {k: str(v) for k, v in values.items()})

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._file.close()


def _media_type(path: Path) -> str:
    ext = path.suffix.lower()
    return {
        ".yaml": "application/yaml",
        ".yml": "application/yaml",
        ".png": "image/png",
        ".jpg": "image/jpeg",
        ".jpeg": "image/jpeg",
        ".json": "application/json",
        ".xml": "application/xml",
    }.get(ext, "application/octet-stream")


class Recorder:
    """Subscribes to every topic of a run and writes it to MCAP on its own thread.

    ``attachments`` maps attachment names to files (config, calibration, goal image); ``metadata`` is
    written as the ``run`` metadata record. ``stop()`` drains the queue and finishes the file.
    """

    def __init__(
        self,
        bus: Bus,
        path: str | os.PathLike[str],
        attachments: dict[str, Path] | None = None,
        metadata: dict[str, str] | None = None,
        flush_period: float = 1.0,
    ):
        self.writer = McapLogWriter(path, flush_period=flush_period)
        self.writer.metadata("run", {"run_id": bus.run_id, **(metadata or {})})
        for name, p in (attachments or {}).items():
            p = Path(p)
            self.writer.attach(name, p.read_bytes(), _media_type(p))
        self.writer.maybe_flush(force=True)
        self._q: queue.Queue[Received | None] = queue.Queue()
        self.error = ""  #: why writing stopped (disk full, ...); "" while all is well
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self.dropped = 0
        bus.subscribe("**", self._q.put)

    def _run(self) -> None:
        while True:
            try:
                r = self._q.get(timeout=0.2)
            except queue.Empty:
                self.writer.maybe_flush()
                continue
            if r is None:
                break
            try:
                self.writer.write_received(r)
            except M.MessageError:
                self.dropped += 1  # unknown type name: not ours
            except OSError as e:  # disk full, file too large, device gone: say so, stop writing
                self.error = f"{self.writer.path}: cannot write the log ({e.strerror or e})"
                return

    @property
    def count(self) -> int:
        return self.writer.count

    def stop(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)
        try:
            self.writer.close()
        except OSError as e:
            if not self.error:
                raise
            self.error += f"; closing: {e.strerror or e}"


# ----------------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoggedMessage:
    """One record of the log."""

    topic: str  #: bus topic (no leading '/')
    type_name: str  #: short type name
    data: bytes  #: CDR payload, as it crossed the bus
    seq: int
    stamp: int  #: publish_time: the message's stamp, ns
    log_time: int  #: receive time, ns

    def decode(self) -> M.Message:
        return M.decode(self.type_name, self.data, seq=self.seq)


@dataclass
class LogContents:
    path: Path
    messages: list[LoggedMessage] = field(default_factory=list)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False  #: the file ended before its footer (a killed run)
    truncation_error: str = ""

    def topic(self, topic: str) -> list[LoggedMessage]:
        return [m for m in self.messages if m.topic == topic]

    def decoded(self, topic: str) -> list[M.Message]:
        return [m.decode() for m in self.messages if m.topic == topic]

    @property
    def topics(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages:
            out[m.topic] = out.get(m.topic, 0) + 1
        return out


class LogReader:
    """Reads an omniservo MCAP log front to back; stops cleanly at a truncated tail."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file")

    def records(self) -> Iterator[object]:
        """Raw MCAP records; chunks are broken up one by one, so a bad chunk ends the stream there."""
        with open(self.path, "rb") as f:
            magic = f.read(8)
            if magic != b"\x89MCAP0\r\n":
                raise LogError(f"{self.path}: not an MCAP file (bad magic {magic!r})")
            f.seek(0)
            reader = StreamReader(f, emit_chunks=True)
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if rec.uncompressed_size > MAX_CHUNK_BYTES:
                        raise LogError(
                            f"{self.path}: chunk before byte {f.tell()} says it holds "
                            f"{rec.uncompressed_size} bytes, more than {MAX_CHUNK_BYTES}: not a log of ours, "
                            "or corrupted"
                        )
                    yield from breakup_chunk(rec, validate_crc=True)
                else:
                    yield rec

    def _check_channel(self, ch: Channel, schemas: dict[int, Schema]) -> str:
        """The short type name of a channel's messages; LogError naming the channel if it is not ours."""
        where = f"{self.path}: channel {ch.topic!r}"
        if ch.message_encoding != "cdr":
            raise LogError(f"{where}: message encoding {ch.message_encoding!r}, expected 'cdr'")
        schema = schemas.get(ch.schema_id)
        if schema is None:
            raise LogError(f"{where}: no schema (id {ch.schema_id}); an omniservo log has a ros2msg schema "
                           "for every channel")
        if schema.encoding != "ros2msg":
            raise LogError(f"{where}: schema encoding {schema.encoding!r}, expected 'ros2msg'")
        tname = ch.metadata.get("type")
        try:
            cls = M.type_by_name(tname) if tname else None
        except M.MessageError:
            raise LogError(f"{where}: type {tname!r} is not an omniservo message type") from None
        if cls is None:
            cls = next((c for c in M.TYPES.values() if c.ros_type == schema.name), None)
            if cls is None:
                raise LogError(f"{where}: schema {schema.name!r} is not an omniservo message type")
        if cls.ros_type != schema.name:
            raise LogError(f"{where}: type {tname!r} is {cls.ros_type}, but the schema is {schema.name!r}")
        return cls.__name__

    def read(self) -> LogContents:
        out = LogContents(path=self.path)
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        types: dict[int, str] = {}
        it = self.records()
        footer = False
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except LogError:
                raise
            except Exception as e:  # truncated record / chunk of a killed run
                out.truncated = True
                out.truncation_error = f"{type(e).__name__}: {e}"
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                types[rec.id] = self._check_channel(rec, schemas)
            elif isinstance(rec, McapMessage):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                tname = types[rec.channel_id]
                out.messages.append(
                    LoggedMessage(
                        topic=ch.topic.lstrip("/"),
                        type_name=tname,
                        data=rec.data,
                        seq=rec.sequence,
                        stamp=rec.publish_time,
                        log_time=rec.log_time,
                    )
                )
            elif isinstance(rec, Attachment):
                out.attachments[rec.name] = rec.data
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Footer):
                footer = True
        if not footer and not out.truncated:
            out.truncated = True
            out.truncation_error = "no footer"
        out.messages.sort(key=lambda m: m.log_time)
        return out


def read_log(path: str | os.PathLike[str]) -> LogContents:
    """Everything in a log (see :class:`LogReader`)."""
    return LogReader(path).read()
