"""The run log: every topic of a run written to MCAP as the bytes that crossed the bus, and read back.

Writing (:class:`Recorder`): ROS 2 profile, one channel per topic (``/<topic>``, message encoding
``cdr``, schema = the type's ROS 2 definition, encoding ``ros2msg``), chunked and zstd-compressed. Each
record keeps ``log_time`` = receive time (ns), ``publish_time`` = the message's stamp (ns) and
``sequence`` = its seq (mod 2^32), and ``data`` = the payload exactly as received. The chunk in progress
is closed and flushed to disk at least every ``flush_period`` seconds, so a killed run leaves a file that
reads up to its last complete chunk. Configuration, calibration and the goal image go in as attachments;
the run's facts (run id, base, scenario, start pose) as metadata ``run``.

Long logs are split into parts (as rosbag2 splits a bag): when a part has ``split_s`` seconds of log
time or ``split_bytes`` bytes, it is finished (summary, footer) and the next one begins: ``run.mcap``,
``run_001.mcap``, ``run_002.mcap``, ... An MCAP writer keeps one chunk index per chunk (about 1.5 kB
with its message-index offsets) until the file is finished, so a file that never ends grows the
recorder's memory with the log's length; a part bounds it. Every part is a complete MCAP file with the
same schema and channel ids, the ``run`` metadata, and a ``part`` metadata record (``index``, ``first``:
the first part's name); a part followed by another says so in a ``continues`` record (``next``). The
attachments are in the first part only.

Reading (:class:`LogReader`): streams the file front to back, on through the parts it continues in,
and stops cleanly at a truncated tail, so it reads both finished logs and logs of killed runs
(``truncated`` tells which). Give it the first part (or any part: it reads from there on).
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, Footer, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from omniservo import messages as M
from omniservo.bus import Bus, Received
from robot_driver.clock import WALL, Clock


class LogError(RuntimeError):
    """A log file that cannot be opened or is not an omniservo MCAP log."""


#: The largest chunk a reader decompresses (bytes): ours are 512 kB, or one large frame. A chunk that says
#: it holds more is refused before any buffer is allocated for it.
MAX_CHUNK_BYTES = 256 * 1024 * 1024
_MAGIC = b"\x89MCAP0\r\n"


def mcap_topic(topic: str) -> str:
    """The MCAP channel name of a bus topic: ``camera/image`` → ``/camera/image``."""
    return "/" + topic.lstrip("/")


#: Default split of a recorder's log: a new part every 5 minutes of log time or 1 GiB, whichever first.
SPLIT_S = 300.0
SPLIT_BYTES = 1 << 30


def part_path(first: str | os.PathLike[str], index: int) -> Path:
    """The file of part ``index`` of a log whose first part is ``first``: ``run.mcap`` (0),
    ``run_001.mcap`` (1), ``run_002.mcap`` (2), ..."""
    first = Path(first)
    if index < 0:
        raise ValueError(f"part index must be >= 0, got {index}")
    return first if index == 0 else first.with_name(f"{first.stem}_{index:03d}{first.suffix}")


class McapLogWriter:
    """Writes bus samples (payload bytes unchanged) to an MCAP log. Not thread-safe: one thread owns it.

    ``split_s`` (s of log time) and ``split_bytes`` (bytes) end a part and begin the next (see the module
    docstring); 0 never splits on that count. ``path`` is the first part, ``current`` the one being
    written, ``parts`` all so far. ``clock`` (:mod:`robot_driver.clock`) times the flushes and stamps the
    attachments: with a simulated clock the file is the same bytes on every run.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        chunk_size: int = 512 * 1024,
        flush_period: float = 1.0,
        split_s: float = 0.0,
        split_bytes: int = 0,
        clock: Clock = WALL,
    ):
        if not (split_s >= 0.0 and split_bytes >= 0):
            raise ValueError(f"split_s and split_bytes must be >= 0 (0: never), got {split_s!r}, "
                             f"{split_bytes!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._chunk_size = chunk_size
        self._split_ns = int(split_s * 1e9)
        self._split_bytes = int(split_bytes)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._schema_list: list[tuple[str, bytes]] = []  #: (name, text) in id order, for the next part
        self._channel_list: list[tuple[str, int, str]] = []  #: (topic, schema id, type name) in id order
        self._meta: list[tuple[str, dict[str, str]]] = []  #: metadata records, repeated in every part
        self._flush_period = flush_period
        self.clock = clock
        self._last_flush = clock.monotonic()
        self.count = 0
        self.bytes = 0
        self.part = 0
        self.parts: list[Path] = []
        self._closed = False
        self._open(self.path)

    @property
    def current(self) -> Path:
        """The part being written."""
        return self.parts[-1]

    def _open(self, path: Path) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close() / at the next part
        self.parts.append(path)
        self._w = Writer(self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="ros2", library="omniservo")
        self._part_t0: int | None = None
        # the same schema and channel ids in every part
        for i, (name, text) in enumerate(self._schema_list, 1):
            sid = self._w.register_schema(name, "ros2msg", text)
            assert sid == i
        for i, (topic, sid, type_name) in enumerate(self._channel_list, 1):
            cid = self._w.register_channel(mcap_topic(topic), "cdr", sid, {"type": type_name})
            assert cid == i
        if self.part:
            for name, values in self._meta:
                self._w.add_metadata(name, values)
            self._w.add_metadata("part", {"index": str(self.part), "first": self.path.name})
            self._w.flush()

    def _next_part(self) -> None:
        nxt = part_path(self.path, self.part + 1)
        self._w.add_metadata("continues", {"next": nxt.name})
        self._w.finish()
        self._file.close()
        self._closed = True  # until the next part is open (a part that cannot be opened ends the log)
        self.part += 1
        self._open(nxt)
        self._closed = False
        self._last_flush = self.clock.monotonic()

    def _channel(self, topic: str, type_name: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cls = M.type_by_name(type_name)
            sid = self._schemas.get(cls.ros_type)
            if sid is None:
                text = cls.schema_text.encode()
                sid = self._w.register_schema(cls.ros_type, "ros2msg", text)
                self._schemas[cls.ros_type] = sid
                self._schema_list.append((cls.ros_type, text))
            cid = self._w.register_channel(mcap_topic(topic), "cdr", sid, {"type": type_name})
            self._channels[topic] = cid
            self._channel_list.append((topic, sid, type_name))
        return cid

    def _split_due(self, log_time: int) -> bool:
        if self._part_t0 is None:
            return False
        if self._split_ns and log_time - self._part_t0 >= self._split_ns:
            return True
        return bool(self._split_bytes) and self._file.tell() >= self._split_bytes

    def write(self, topic: str, payload: bytes, type_name: str, seq: int, stamp: int, log_time: int) -> None:
        cid = self._channel(topic, type_name)
        if self._split_due(log_time):
            self._next_part()
        if self._part_t0 is None:
            self._part_t0 = log_time
        self._w.add_message(
            cid,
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
        now = self.clock.monotonic()
        if force or now - self._last_flush >= self._flush_period:
            self._w.flush()  # closes the chunk in progress and flushes the file
            self._last_flush = now

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        t = self.clock.time_ns()
        self._w.add_attachment(create_time=t, log_time=t, name=name, media_type=media_type, data=data)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        values = {k: str(v) for k, v in values.items()}
        self._w.add_metadata(name, values)
        self._meta.append((name, values))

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


class LogWriteError(RuntimeError):
    """The recorder could not write everything it received (see :attr:`Recorder.error`)."""


#: s: :meth:`Recorder.stop` waits for the writer as long as it makes progress; this long without a
#: message written (a hung disk) it gives up, leaving the file to read up to its last flushed chunk.
STALL_S = 10.0


class Recorder:
    """Subscribes to every topic of a run and writes it to MCAP on its own thread.

    ``attachments`` maps attachment names to files (config, calibration, goal image); ``metadata`` is
    written as the ``run`` metadata record; ``flush_period`` (s, default 1) bounds how long a message waits
    in memory before it is on disk; ``split_s`` / ``split_bytes`` split the log into parts (0: never).
    ``stop()`` waits for the writer to drain the queue and finishes the file.

    Any exception in the writer (disk full, a device gone, a bug) stops writing and sets ``error``
    (file and reason); what was received after it is counted in ``lost`` and not queued any more.
    ``stop()`` then raises :class:`LogWriteError` with ``error`` and how many messages were not written.
    """

    def __init__(
        self,
        bus: Bus,
        path: str | os.PathLike[str],
        attachments: dict[str, Path] | None = None,
        metadata: dict[str, str] | None = None,
        flush_period: float = 1.0,
        split_s: float = SPLIT_S,
        split_bytes: int = SPLIT_BYTES,
    ):
        self.writer = McapLogWriter(path, flush_period=flush_period, split_s=split_s, split_bytes=split_bytes)
        self.writer.metadata("run", {"run_id": bus.run_id, **(metadata or {})})
        for name, p in (attachments or {}).items():
            p = Path(p)
            self.writer.attach(name, p.read_bytes(), _media_type(p))
        self.writer.maybe_flush(force=True)
        self._q: queue.Queue[Received | None] = queue.Queue()
        self.error = ""  #: why writing stopped (disk full, ...); "" while all is well
        self.dropped = 0  #: messages of a type that is not ours, not written
        # messages received and not written because writing stopped: one count per thread that adds to it
        self._lost_writing = 0  # the message being written (writer thread)
        self._lost_later = 0  # received after (the bus's thread)
        self._lost_queued = 0  # left in the queue (stop)
        self._taken = 0  # messages the writer has taken from the queue: its progress
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        bus.subscribe("**", self._receive)

    def _receive(self, r: Received) -> None:
        if self.error:  # writing has stopped: count it rather than queue it for nobody
            self._lost_later += 1
        else:
            self._q.put(r)

    def _run(self) -> None:
        try:
            while True:
                try:
                    r = self._q.get(timeout=0.2)
                except queue.Empty:
                    self.writer.maybe_flush()
                    continue
                if r is None:
                    break
                self._taken += 1
                try:
                    self.writer.write_received(r)
                except M.MessageError:
                    self.dropped += 1  # unknown type name: not ours
                except Exception:
                    self._lost_writing += 1
                    raise
        except OSError as e:  # disk full, file too large, device gone: say so, stop writing
            self.error = f"{self.writer.current}: cannot write the log ({e.strerror or e})"
        except Exception as e:  # noqa: BLE001 - anything else (a bug) stops writing just as loudly
            self.error = f"{self.writer.current}: cannot write the log ({type(e).__name__}: {e})"

    @property
    def count(self) -> int:
        return self.writer.count

    @property
    def lost(self) -> int:
        """Messages received and not written because writing had stopped on an error."""
        return self._lost_writing + self._lost_later + self._lost_queued

    def stop(self) -> None:
        """Wait for the writer to write everything queued, finish the file. Raises
        :class:`LogWriteError` (``error``, and how many messages were not written) if writing failed."""
        self._q.put(None)
        # A long queue of frames on a slow disk takes as long as it takes: wait while the writer makes
        # progress, and never close the file under it (it is not thread-safe).
        while True:
            taken = self._taken
            self._thread.join(timeout=STALL_S)
            if not self._thread.is_alive():
                break
            if self._taken == taken:
                self.error = self.error or (f"{self.writer.current}: the log writer wrote nothing for "
                                            f"{STALL_S:g} s")
                raise LogWriteError(f"{self.error}; {self._q.qsize() - 1} queued message(s) not written")
        while True:  # left in the queue when the writer stopped on an error
            try:
                r = self._q.get_nowait()
            except queue.Empty:
                break
            if r is not None:
                self._lost_queued += 1
        try:
            self.writer.close()
        except OSError as e:
            if not self.error:
                raise
            self.error += f"; closing: {e.strerror or e}"
        except Exception as e:  # noqa: BLE001 - the writer failed: say how it ended
            if not self.error:
                raise
            self.error += f"; closing: {type(e).__name__}: {e}"
        if self.error:
            raise LogWriteError(f"{self.error}; {self.lost} message(s) received were not written")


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
    parts: list[Path] = field(default_factory=list)  #: the files read (one unless the log was split)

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
    """Reads an omniservo MCAP log front to back, on through its parts; stops cleanly at a truncated tail.

    ``parts`` lists the files read so far.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file")
        self.parts: list[Path] = []

    def _file_records(self, path: Path, followed: bool = False) -> Iterator[object]:
        """Raw MCAP records of one file; chunks are broken up one by one, so a bad chunk ends it there.
        ``followed``: a next part, which a run killed as it began may have left shorter than the magic."""
        with open(path, "rb") as f:
            magic = f.read(8)
            if magic != _MAGIC:
                if followed and _MAGIC.startswith(magic):
                    raise EOFError(f"{path}: the part ends after {len(magic)} bytes")
                raise LogError(f"{path}: not an MCAP file (bad magic {magic!r})")
            f.seek(0)
            reader = StreamReader(f, emit_chunks=True)
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if rec.uncompressed_size > MAX_CHUNK_BYTES:
                        raise LogError(
                            f"{path}: chunk before byte {f.tell()} says it holds "
                            f"{rec.uncompressed_size} bytes, more than {MAX_CHUNK_BYTES}: not a log of ours, "
                            "or corrupted"
                        )
                    yield from breakup_chunk(rec, validate_crc=True)
                else:
                    yield rec

    def records(self) -> Iterator[object]:
        """Raw MCAP records of the log, part after part (the footer only of the last part read).

        A part that says it ``continues`` goes on in the next part's file, which must name itself that
        part of this log before its first message (else :class:`LogError`); a missing next part ends the
        stream with :class:`FileNotFoundError` (a truncated log, like a killed run's).
        """
        self.parts = []
        path, first = self.path, self.path
        index: int | None = None  #: the part's index; None for the file given until its "part" record
        channels: dict[int, str] = {}
        while True:
            self.parts.append(path)
            nxt = None
            named = index is None  # a part followed to must name itself before its first message
            for rec in self._file_records(path, followed=len(self.parts) > 1):
                if isinstance(rec, Metadata) and rec.name == "part":
                    got, of = rec.metadata.get("index", ""), str(rec.metadata.get("first", ""))
                    if not got.isdigit() or not of or Path(of).name != of:
                        raise LogError(f"{path}: metadata 'part': expected an index and the first part's "
                                       f"file name, got index {got!r}, first {of!r}")
                    if index is None:  # the file given: a later part read from there on
                        first, index = path.with_name(of), int(got)
                    elif int(got) != index or of != first.name:
                        raise LogError(f"{path}: metadata 'part' says part {got} of {of!r}, expected part "
                                       f"{index} of {first.name!r}: not a part of this log")
                    named = True
                elif isinstance(rec, Metadata) and rec.name == "continues":
                    nxt = rec.metadata.get("next")
                elif isinstance(rec, Channel):
                    known = channels.setdefault(rec.id, rec.topic)
                    if known != rec.topic:
                        raise LogError(f"{path}: channel {rec.id} is {rec.topic!r} here and {known!r} in an "
                                       "earlier part: not a part of this log")
                elif isinstance(rec, McapMessage) and not named:
                    raise LogError(f"{path}: a message before the metadata 'part' naming this file part "
                                   f"{index} of {first.name!r}: not a part of this log")
                elif isinstance(rec, Footer) and nxt is not None:
                    continue  # the end of a part, not of the log
                yield rec
            if nxt is None:
                return
            index = (index or 0) + 1
            want = part_path(first, index)
            if nxt != want.name:
                raise LogError(f"{path}: metadata 'continues': next {nxt!r}, expected {want.name!r}")
            if not want.is_file():
                raise FileNotFoundError(f"{path}: the log continues in {want.name}, which is missing")
            path = want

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
                out.metadata.setdefault(rec.name, dict(rec.metadata))  # the first part's, if repeated
            elif isinstance(rec, Footer):
                footer = True
        out.parts = list(self.parts)
        if not footer and not out.truncated:
            out.truncated = True
            out.truncation_error = "no footer"
        out.messages.sort(key=lambda m: m.log_time)
        return out


def read_log(path: str | os.PathLike[str]) -> LogContents:
    """Everything in a log (see :class:`LogReader`)."""
    return LogReader(path).read()
