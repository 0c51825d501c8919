"""Bad run logs: MCAP files with bytes flipped anywhere, cut short and flipped, written by someone else
with schemas that are not ours, with a schema that does not match the channel's type, with chunks that
promise more bytes than any log of ours holds, or not MCAP at all. Contract: :func:`read_log` gives a
:class:`LogError` naming the file (and the channel or record), or the messages it could read (every
one of them decodes or raises :class:`MessageError`); never another exception, never unbounded memory.
"""

from __future__ import annotations

import struct
import tempfile
from pathlib import Path

import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer

from omniservo import messages as M
from omniservo.recorder import MAX_CHUNK_BYTES, LogError, McapLogWriter, read_log

MAGIC = b"\x89MCAP0\r\n"


def write_template(path: Path) -> None:
    w = McapLogWriter(path, chunk_size=1500)
    w.metadata("run", {"run_id": "t", "base": "pioneer"})
    w.attach("run.yaml", b"run_id: t\n", "application/yaml")
    seq = 0
    for i in range(60):
        for topic, msg in (
            ("controller/cmd_vel", M.VelocityCommand(stamp=i + 1, seq=i, u1=0.01 * i, u2=-0.02 * i)),
            ("base/odom", M.Odometry(stamp=i + 1, seq=i, x=0.1 * i, y=0.0, theta=0.01 * i, v=0.1, w=0.0)),
            ("log", M.Log(stamp=i + 1, seq=i, level=20, node="t", text=f"line {i}")),
        ):
            w.write(topic, M.encode(msg), type(msg).__name__, msg.seq, msg.stamp, msg.stamp + 5)
            seq += 1
    w.close()


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> bytes:
    p = tmp_path_factory.mktemp("log") / "t.mcap"
    write_template(p)
    return p.read_bytes()


def check(path: Path):
    try:
        log = read_log(path)
    except LogError as e:
        assert path.name in str(e), str(e)
        return None
    for m in log.messages:
        try:
            m.decode()
        except M.MessageError as e:
            assert str(e)
    return log


def test_the_template_reads_whole(template, tmp_path):
    (tmp_path / "t.mcap").write_bytes(template)
    log = check(tmp_path / "t.mcap")
    assert log is not None and not log.truncated
    assert log.topics == {"controller/cmd_vel": 60, "base/odom": 60, "log": 60}


@settings(max_examples=80)
@given(st.data())
def test_bytes_flipped_anywhere(template, data):
    raw = bytearray(template)
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(8, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(8, len(raw)))]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bad.mcap"
        p.write_bytes(bytes(raw))
        check(p)


@pytest.mark.parametrize("content", [b"", b"\x89MCAP", b"hello" * 10, MAGIC[:-1] + b"\x00" + b"\x00" * 64])
def test_not_mcap_at_all(tmp_path, content):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(LogError, match=r"x\.mcap: not an MCAP file"):
        read_log(p)


def test_a_folder_or_a_missing_file(tmp_path):
    for p in (tmp_path, tmp_path / "none.mcap"):
        with pytest.raises(LogError, match="no such log file"):
            read_log(p)


def foreign_log(path: Path, schema: tuple[str, str, bytes] | None, metadata: dict, encoding: str = "cdr",
                payload: bytes = b"\x00\x01\x00\x00" + b"\x00" * 60) -> None:
    """A log written with the mcap library directly, one channel ``/thing``."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="someone else")
        sid = 0
        if schema is not None:
            sid = w.register_schema(schema[0], schema[1], schema[2])
        cid = w.register_channel("/thing", encoding, sid, metadata)
        for i in range(3):
            w.add_message(cid, log_time=i + 1, publish_time=i + 1, sequence=i, data=payload)
        w.finish()


def odom_schema() -> tuple[str, str, bytes]:
    return (M.Odometry.ros_type, "ros2msg", M.Odometry.schema_text.encode())


@pytest.mark.parametrize(
    "schema, metadata, encoding, expect",
    [
        (("foo_msgs/msg/Bar", "ros2msg", b"int32 x\n"), {}, "cdr", r"schema 'foo_msgs/msg/Bar'"),
        (None, {}, "cdr", r"no schema"),
        (odom_schema(), {"type": "VelocityCommand"}, "cdr",
         r"type 'VelocityCommand' .* schema is 'nav_msgs/msg/Odometry'"),
        (odom_schema(), {"type": "NoSuchType"}, "cdr", r"type 'NoSuchType'"),
        (odom_schema(), {}, "json", r"encoding 'json'"),
        (("nav_msgs/msg/Odometry", "jsonschema", b"{}"), {}, "cdr", r"schema encoding 'jsonschema'"),
    ],
    ids=["unknown-schema", "no-schema", "type-vs-schema", "unknown-type", "json", "jsonschema"],
)
def test_wrong_schemas_are_named(tmp_path, schema, metadata, encoding, expect):
    p = tmp_path / "foreign.mcap"
    foreign_log(p, schema, metadata, encoding)
    with pytest.raises(LogError, match=r"foreign\.mcap: channel '/thing'.*" + expect):
        read_log(p)


def test_a_channel_of_ours_with_garbage_payloads_decodes_to_message_errors(tmp_path):
    p = tmp_path / "garbage.mcap"
    foreign_log(p, odom_schema(), {"type": "Odometry"}, payload=b"\x01\x02\x03")
    log = read_log(p)
    assert len(log.messages) == 3
    for m in log.messages:
        with pytest.raises(M.MessageError, match="3 bytes are not a valid nav_msgs/msg/Odometry"):
            m.decode()


def chunk_bomb(path: Path, uncompressed_size: int, payload: bytes) -> None:
    """An MCAP whose one chunk says it holds ``uncompressed_size`` bytes and carries ``payload``
    (a zstd frame without a content size, so a decoder sizes its buffer from the chunk's word)."""
    comp = zstandard.ZstdCompressor(write_content_size=False).compress(payload)
    body = struct.pack("<QQQI", 0, 1, uncompressed_size, 0)  # start, end, size, crc (0 = unchecked)
    body += struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(comp)) + comp
    header = bytes([0x01]) + struct.pack("<Q", 4 + 4) + struct.pack("<I", 0) + struct.pack("<I", 0)
    chunk = bytes([0x06]) + struct.pack("<Q", len(body)) + body
    path.write_bytes(MAGIC + header + chunk)


@pytest.mark.parametrize("size", [MAX_CHUNK_BYTES + 1, 1 << 40, (1 << 64) - 1])
def test_a_chunk_promising_too_many_bytes_is_refused_before_decompressing(tmp_path, size):
    p = tmp_path / "bomb.mcap"
    chunk_bomb(p, size, b"\x00" * 1000)
    with pytest.raises(LogError, match=rf"bomb\.mcap: chunk before byte \d+ says it holds {size} bytes"):
        read_log(p)


def test_a_chunk_that_decompresses_to_more_than_it_says_is_not_read_past_its_word(tmp_path):
    p = tmp_path / "liar.mcap"
    chunk_bomb(p, 1000, b"\x00" * (50 << 20))  # 50 MB of zeros in a ~2 kB frame, the chunk says 1000 bytes
    check(p)  # a LogError or a truncated log, within the promised size
