"""The recorder writes the bytes that crossed the bus; a killed run's log reads to its last chunk."""

from __future__ import annotations

import errno
import inspect
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from waits import wait_for

from omniservo import messages as M
from omniservo import recorder
from omniservo.bus import Received, free_port, open_bus
from omniservo.recorder import LogWriteError, McapLogWriter, Recorder, read_log


def test_records_bus_bytes_unchanged_with_attachments(tmp_path):
    port = free_port()
    rec_bus = open_bus("rec", listen=[f"tcp/127.0.0.1:{port}"])
    pub = open_bus("rec", connect=[f"tcp/127.0.0.1:{port}"])
    try:
        assert pub.wait_for_peers(1)
        cal = tmp_path / "cam.yaml"
        cal.write_text("model: unified\nxi: 1.0\n")
        rec = Recorder(
            rec_bus,
            tmp_path / "run.mcap",
            attachments={"calibration.yaml": cal},
            metadata={"base": "pioneer"},
        )
        time.sleep(0.3)
        sent = []
        for i in range(30):
            sent.append(M.encode(pub.send("base/odom", M.Odometry, x=0.1 * i)))
            pub.send("camera/image", M.Frame, format="png", data=bytes([i]) * 1000)
        deadline = time.monotonic() + 5
        while rec.count < 60 and time.monotonic() < deadline:
            time.sleep(0.05)
        rec.stop()
    finally:
        pub.close()
        rec_bus.close()
    log = read_log(tmp_path / "run.mcap")
    assert not log.truncated
    assert log.topics == {"base/odom": 30, "camera/image": 30}
    assert [m.data for m in log.topic("base/odom")] == sent
    assert [m.seq for m in log.topic("base/odom")] == list(range(30))
    assert log.attachments["calibration.yaml"] == cal.read_bytes()
    assert log.metadata["run"] == {"run_id": "rec", "base": "pioneer"}
    # A standard MCAP reader with the ROS 2 decoder reads it too (summary, schemas, CDR).
    from mcap_ros2.decoder import DecoderFactory

    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        xs = [
            msg.pose.pose.position.x for _, ch, _, msg in reader.iter_decoded_messages(topics=["/base/odom"])
        ]
    assert xs == [0.1 * i for i in range(30)]


_CHILD = """
import sys, time
from omniservo import messages as M
from omniservo import recorder
from omniservo.recorder import McapLogWriter
w = McapLogWriter(sys.argv[1], flush_period=0.05)
i = 0
while True:
    m = M.GroundTruth(stamp=M.now_ns(), seq=i, x=float(i))
    w.write("sim/ground_truth", M.encode(m), "GroundTruth", i, m.stamp, m.stamp)
    i += 1
    if i == 200:
        print("ready", flush=True)
    time.sleep(0.001)
"""


def test_killed_writer_leaves_a_log_readable_to_its_last_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    p = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, env=env)
    try:
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(0.3)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    log = read_log(path)
    assert log.truncated
    xs = [m.decode().x for m in log.messages]
    assert len(xs) >= 200
    assert xs == [float(i) for i in range(len(xs))]  # every message up to the last chunk, in order


def test_truncated_at_any_byte_never_raises(tmp_path):
    path = tmp_path / "full.mcap"
    w = McapLogWriter(path, chunk_size=2000)
    for i in range(300):
        m = M.Log(stamp=i + 1, seq=i, text=f"line {i}")
        w.write("log", M.encode(m), "Log", i, m.stamp, m.stamp)
    w.close()
    data = path.read_bytes()
    counts = []
    for cut in range(len(data) // 2, len(data), max(1, len(data) // 40)):
        (tmp_path / "cut.mcap").write_bytes(data[:cut])
        log = read_log(tmp_path / "cut.mcap")
        assert log.truncated
        assert [m.decode().text for m in log.messages] == [f"line {i}" for i in range(len(log.messages))]
        counts.append(len(log.messages))
    assert counts == sorted(counts) and counts[-1] > 0


def _write_split(path, n=600, split_s=1.0, split_bytes=0, close=True):
    """n ground-truth messages 10 ms apart in log time, in parts of split_s s; returns the writer."""
    w = McapLogWriter(path, chunk_size=4000, split_s=split_s, split_bytes=split_bytes)
    w.metadata("run", {"run_id": "split"})
    w.attach("goal.png", b"\x89PNG not really")
    t0 = 1_700_000_000_000_000_000
    for i in range(n):
        m = M.GroundTruth(stamp=t0 + i * 10_000_000, seq=i, x=float(i))
        w.write("sim/ground_truth", M.encode(m), "GroundTruth", i, m.stamp, m.stamp)
        if i % 7 == 0:
            lg = M.Log(stamp=m.stamp, seq=i // 7, text=f"line {i}")
            w.write("log", M.encode(lg), "Log", lg.seq, lg.stamp, lg.stamp)
    if close:
        w.close()
    return w


def test_a_long_log_is_split_into_complete_parts_that_read_as_one(tmp_path):
    from mcap_ros2.decoder import DecoderFactory

    from omniservo.recorder import part_path

    w = _write_split(tmp_path / "run.mcap", n=600, split_s=1.0)  # 6 s of log time: 6 parts
    names = [p.name for p in w.parts]
    assert names == ["run.mcap", *(f"run_{k:03d}.mcap" for k in range(1, 6))]
    assert [part_path(tmp_path / "run.mcap", k).name for k in range(3)] == names[:3]
    log = read_log(tmp_path / "run.mcap")
    assert not log.truncated and [p.name for p in log.parts] == names
    assert [m.decode().x for m in log.topic("sim/ground_truth")] == [float(i) for i in range(600)]
    assert [m.seq for m in log.topic("log")] == list(range(86))
    assert log.attachments == {"goal.png": b"\x89PNG not really"}  # in the first part only
    assert log.metadata["run"] == {"run_id": "split"}
    # every part is a complete MCAP file on its own (summary, footer), with the same channel ids, the run's
    # metadata, and says which part it is; each but the last says where the log continues
    ids, per_part = set(), []
    for k, name in enumerate(names):
        with open(tmp_path / name, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count > 0
            ids.add(tuple(sorted((c.id, c.topic) for c in summary.channels.values())))
            meta = {r.name: r.metadata for r in reader.iter_metadata()}
            xs = [msg.x for _, _, _, msg in reader.iter_decoded_messages(topics=["/sim/ground_truth"])]
        per_part.append(xs)
        assert meta["run"] == {"run_id": "split"}
        assert meta.get("part") == (None if k == 0 else {"index": str(k), "first": "run.mcap"})
        assert meta.get("continues") == (None if k == len(names) - 1 else {"next": names[k + 1]})
        assert xs and max(xs) - min(xs) < 100  # 1 s of log time per part (100 messages)
    assert len(ids) == 1
    assert [x for xs in per_part for x in xs] == [float(i) for i in range(600)]
    # read from a later part on
    later = read_log(tmp_path / "run_004.mcap")
    assert [p.name for p in later.parts] == names[4:]
    assert [m.decode().x for m in later.topic("sim/ground_truth")] == [float(i) for i in range(400, 600)]


def test_split_by_size_and_no_split_by_default(tmp_path):
    w = _write_split(tmp_path / "a.mcap", n=600, split_s=0.0, split_bytes=8000)
    assert len(w.parts) > 2
    sizes = [p.stat().st_size for p in w.parts]
    assert all(s < 8000 + 3 * 4000 for s in sizes)  # a part ends at the first chunk past the limit
    assert [m.seq for m in read_log(tmp_path / "a.mcap").topic("sim/ground_truth")] == list(range(600))
    w = _write_split(tmp_path / "b.mcap", n=600, split_s=0.0)
    assert [p.name for p in w.parts] == ["b.mcap"] and not (tmp_path / "b_001.mcap").exists()


def test_a_split_log_cut_anywhere_in_its_last_part_reads_to_its_last_chunk(tmp_path):
    w = _write_split(tmp_path / "run.mcap", n=300, split_s=1.0)
    last = w.parts[-1]
    data = last.read_bytes()
    counts = []
    for cut in [0, 3, 8, *range(20, len(data), max(1, len(data) // 30))]:
        last.write_bytes(data[:cut])
        log = read_log(tmp_path / "run.mcap")
        assert log.truncated and len(log.parts) == len(w.parts)
        xs = [m.decode().x for m in log.topic("sim/ground_truth")]
        assert xs == [float(i) for i in range(len(xs))]
        counts.append(len(xs))
    assert counts == sorted(counts) and counts[0] == 200 and counts[-1] > 200


def test_a_missing_or_foreign_part_is_named(tmp_path):
    import pytest

    from omniservo.recorder import LogError

    w = _write_split(tmp_path / "run.mcap", n=300, split_s=1.0)
    w.parts[2].unlink()  # run_002.mcap gone
    log = read_log(tmp_path / "run.mcap")
    assert log.truncated and "run_002.mcap, which is missing" in log.truncation_error
    assert [m.seq for m in log.topic("sim/ground_truth")] == list(range(200))
    # another log's file under the next part's name is refused, naming it
    _write_split(tmp_path / "other.mcap", n=10, split_s=0.0).close()
    (tmp_path / "other.mcap").rename(tmp_path / "run_002.mcap")
    with pytest.raises(LogError, match=r"run_002\.mcap: a message before the metadata 'part'"):
        read_log(tmp_path / "run.mcap")
    o = _write_split(tmp_path / "x.mcap", n=300, split_s=1.0)
    o.parts[2].rename(tmp_path / "run_002.mcap")  # part 2, but of x.mcap
    with pytest.raises(LogError, match=r"says part 2 of 'x\.mcap', expected part 2 of 'run\.mcap'"):
        read_log(tmp_path / "run.mcap")


_CHILD_SPLIT = """
import sys, time
from omniservo import messages as M
from omniservo import recorder
from omniservo.recorder import McapLogWriter
w = McapLogWriter(sys.argv[1], flush_period=0.05, split_s=0.2)
i = 0
while True:
    m = M.GroundTruth(stamp=M.now_ns(), seq=i, x=float(i))
    w.write("sim/ground_truth", M.encode(m), "GroundTruth", i, m.stamp, m.stamp)
    i += 1
    if i == 500:
        print("ready", flush=True)
    time.sleep(0.001)
"""


def test_killed_writer_of_a_split_log_leaves_every_part_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    p = subprocess.Popen([sys.executable, "-c", _CHILD_SPLIT, str(path)], stdout=subprocess.PIPE, env=env)
    try:
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(0.3)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    log = read_log(path)
    assert log.truncated and len(log.parts) >= 2
    xs = [m.decode().x for m in log.messages]
    assert len(xs) >= 500
    assert xs == [float(i) for i in range(len(xs))]  # every message up to the last chunk, in order


def test_a_part_that_cannot_be_opened_ends_the_log_with_all_written_before(tmp_path):
    import pytest

    (tmp_path / "run_001.mcap").mkdir()  # the next part's name is taken: it cannot be opened
    w = McapLogWriter(tmp_path / "run.mcap", chunk_size=4000, split_s=1.0)
    t0 = 1_700_000_000_000_000_000
    written = 0
    with pytest.raises(OSError):
        for i in range(300):
            m = M.GroundTruth(stamp=t0 + i * 10_000_000, seq=i, x=float(i))
            w.write("sim/ground_truth", M.encode(m), "GroundTruth", i, m.stamp, m.stamp)
            written += 1
    w.close()  # nothing left open: no second error
    assert written == 100
    log = read_log(tmp_path / "run.mcap")
    assert log.truncated and "continues in run_001.mcap, which is missing" in log.truncation_error
    assert [m.seq for m in log.topic("sim/ground_truth")] == list(range(100))


# ---------------------------------------------------------------------------------------- the writer thread
class _OneProcessBus:
    """What a Recorder uses of a bus: the run id and one subscription, whose callback the test calls as
    zenoh's thread would (no network: the point is the writer thread behind it)."""

    run_id = "rec"

    def __init__(self):
        self.callback = None

    def subscribe(self, topic, callback):
        assert topic == "**"
        self.callback = callback


def _received(i: int):

    m = M.GroundTruth(stamp=1_700_000_000_000_000_000 + i * 10_000_000, seq=i, x=float(i))
    return Received(topic="sim/ground_truth", payload=M.encode(m), seq=i, stamp=m.stamp,
                    type_name="GroundTruth", receive_ns=m.stamp)


def test_stop_with_a_full_queue_writes_every_queued_message(tmp_path):
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    write = rec.writer.write_received

    def slow_write(r):  # a slow disk: the queue is still full when stop() is called
        time.sleep(0.002)
        write(r)

    rec.writer.write_received = slow_write
    for i in range(300):
        bus.callback(_received(i))
    rec.stop()  # must wait for the writer: closing the file under it loses the queue
    assert rec.error == "" and rec.lost == 0 and rec.count == 300
    log = read_log(tmp_path / "run.mcap")
    assert not log.truncated
    assert [m.seq for m in log.topic("sim/ground_truth")] == list(range(300))


def test_any_exception_in_the_writer_ends_writing_and_is_reported(tmp_path):


    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    write = rec.writer.write_received

    def buggy_write(r):  # not an OSError: a bug, or a file closed under the writer
        if r.seq == 5:
            raise ValueError("write to closed file")
        write(r)

    rec.writer.write_received = buggy_write
    for i in range(20):
        bus.callback(_received(i))
    wait_for(lambda: rec.error, 30.0, "the writer's error")
    assert rec.error == f"{tmp_path / 'run.mcap'}: cannot write the log (ValueError: write to closed file)"
    for i in range(20, 30):  # received after: counted, not queued for a writer that is gone
        bus.callback(_received(i))
    assert rec._q.qsize() <= 15
    with pytest.raises(LogWriteError, match=r"ValueError: write to closed file\); 25 message\(s\) received "
                                            r"were not written"):
        rec.stop()
    assert rec.lost == 25 and rec.count == 5
    log = read_log(tmp_path / "run.mcap")  # everything written before the error is in the file
    assert not log.truncated
    assert [m.seq for m in log.topic("sim/ground_truth")] == [0, 1, 2, 3, 4]


def test_a_full_disk_while_idle_ends_writing_and_is_reported(tmp_path):



    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap", flush_period=0.05)

    def full(force=False):
        raise OSError(errno.ENOSPC, "No space left on device")

    rec.writer.maybe_flush = full  # the periodic flush of a writer with nothing queued
    wait_for(lambda: rec.error, 30.0, "the writer's error")
    assert rec.error == f"{tmp_path / 'run.mcap'}: cannot write the log (No space left on device)"
    bus.callback(_received(0))
    with pytest.raises(LogWriteError, match=r"No space left on device\); 1 message\(s\) received were not "):
        rec.stop()
    assert rec.lost == 1


def test_stop_gives_up_on_a_writer_that_makes_no_progress(tmp_path, monkeypatch):



    monkeypatch.setattr(recorder, "STALL_S", 0.5)
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    write = rec.writer.write_received
    hung = threading.Event()
    release = threading.Event()

    def hung_write(r):  # a disk that stops answering on the third message
        if r.seq == 2:
            hung.set()
            release.wait(10)  # (a mutant of stop() that waits for it costs 10 s, not a minute)
        write(r)

    rec.writer.write_received = hung_write
    for i in range(10):
        bus.callback(_received(i))
    wait_for(hung.is_set, 30.0, "the writer to hang")
    try:
        with pytest.raises(LogWriteError, match=r"wrote nothing for 0\.5 s; 7 queued message\(s\)"):
            rec.stop()  # returns (raising) instead of waiting forever or closing the file under the writer
        assert rec._thread.is_alive()
    finally:
        release.set()
        rec._thread.join(30)
        rec.writer.close()
    assert [m.seq for m in read_log(tmp_path / "run.mcap").topic("sim/ground_truth")] == list(range(10))


# ------------------------------------------------------------------------------- the writer's small print
def test_attachments_are_typed_by_their_extension(tmp_path):
    from omniservo.recorder import _media_type

    assert {e: _media_type(Path("x" + e)) for e in (".yaml", ".YML", ".png", ".jpg", ".JPEG", ".json", ".xml",
                                                     ".bin", "")} == {
        ".yaml": "application/yaml", ".YML": "application/yaml", ".png": "image/png", ".jpg": "image/jpeg",
        ".JPEG": "image/jpeg", ".json": "application/json", ".xml": "application/xml",
        ".bin": "application/octet-stream", "": "application/octet-stream"}
    (tmp_path / "goal.png").write_bytes(b"\x89PNG")
    rec = Recorder(_OneProcessBus(), tmp_path / "run.mcap", attachments={"goal": tmp_path / "goal.png"})
    rec.stop()
    with open(tmp_path / "run.mcap", "rb") as f:
        atts = list(make_reader(f).iter_attachments())
    assert [(a.name, a.media_type, a.data) for a in atts] == [("goal", "image/png", b"\x89PNG")]


def test_topics_names_and_counters(tmp_path):
    from omniservo.recorder import mcap_topic, part_path

    assert mcap_topic("camera/image") == "/camera/image" and mcap_topic("/camera/image") == "/camera/image"
    assert part_path(tmp_path / "run.mcap", 0) == tmp_path / "run.mcap"
    assert part_path(tmp_path / "run.mcap", 12) == tmp_path / "run_012.mcap"
    with pytest.raises(ValueError, match=r"part index must be >= 0, got -1"):
        part_path(tmp_path / "run.mcap", -1)
    for bad in ({"split_s": -1.0}, {"split_bytes": -1}):
        with pytest.raises(ValueError, match=r"split_s and split_bytes must be >= 0 \(0: never\)"):
            McapLogWriter(tmp_path / "bad.mcap", **bad)
    w = McapLogWriter(tmp_path / "sub" / "dir" / "run.mcap")  # the folder is made
    w.metadata("run", {"run_id": "x", "n": 3})
    payloads = []
    for i, seq in enumerate((0, 1, 2**32 + 5)):
        m = M.Log(stamp=1_700_000_000_000_000_000 + i, seq=i, text="x" * i)
        payloads.append(M.encode(m))
        w.write("log", payloads[-1], "Log", seq, m.stamp, m.stamp + 7)
    assert w.count == 3 and w.bytes == sum(len(p) for p in payloads) and w.current == w.path
    w.close()
    w.close()  # twice: nothing more to do
    log = read_log(tmp_path / "sub" / "dir" / "run.mcap")
    assert log.metadata["run"] == {"run_id": "x", "n": "3"}  # values written as text
    assert [m.seq for m in log.messages] == [0, 1, 5]  # the MCAP sequence is 32 bits
    assert [m.log_time - m.stamp for m in log.messages] == [7, 7, 7]
    assert log.topics == {"log": 3} and [m.text for m in log.decoded("log")] == ["", "x", "xx"]
    assert log.parts == [tmp_path / "sub" / "dir" / "run.mcap"]


def test_the_chunk_in_progress_reaches_the_disk_every_flush_period(tmp_path):
    # a killed run keeps what was flushed: with a flush period of 0 every message is on disk at once, with
    # a long one nothing is until the chunk fills
    for period in (0.0, 3600.0):
        path = tmp_path / f"flush{period}.mcap"
        w = McapLogWriter(path, flush_period=period)
        for i in range(20):
            m = M.Log(stamp=1_700_000_000_000_000_000 + i, seq=i, text="x")
            w.write("log", M.encode(m), "Log", i, m.stamp, m.stamp)
        if period == 0.0:  # read while the writer is still open, as after a kill
            log = read_log(path)
            assert log.truncated and len(log.messages) == 20
        else:
            assert path.stat().st_size == 0  # all still in the chunk (and the file's buffer)
        w.maybe_flush(force=True)
        assert len(read_log(path).messages) == 20
        w.close()


def test_the_recorder_passes_its_options_on_and_flushes_the_header_at_once(tmp_path):
    cal = tmp_path / "cam.yaml"
    cal.write_text("xi: 1.0\n")
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap", attachments={"calibration.yaml": cal},
                   metadata={"base": "p3dx"}, flush_period=0.0, split_bytes=6000)
    assert rec._thread.name == "recorder" and rec._thread.daemon  # named in tracebacks; never holds the exit
    # before any message, a run killed now leaves its attachments and metadata on disk, whatever the
    # flush period
    for name, period in (("run.mcap", 0.0), ("slow.mcap", 3600.0)):
        r = rec if period == 0.0 else Recorder(_OneProcessBus(), tmp_path / name, metadata={"base": "p3dx"},
                                               attachments={"calibration.yaml": cal}, flush_period=period)
        head = read_log(tmp_path / name)
        assert head.attachments == {"calibration.yaml": b"xi: 1.0\n"}
        assert head.metadata["run"] == {"run_id": "rec", "base": "p3dx"}
        if r is not rec:
            r.stop()
    assert inspect.signature(Recorder).parameters["flush_period"].default == 1.0  # documented: 1 s
    assert rec.writer._flush_period == 0.0  # passed on
    bus.callback(_received(0))
    wait_for(lambda: len(read_log(tmp_path / "run.mcap").messages) == 1, 30.0, "the first message on disk")
    for i in range(1, 300):
        bus.callback(_received(i))
    rec.stop()
    log = read_log(tmp_path / "run.mcap")
    assert len(log.parts) >= 3  # split_bytes passed on
    assert [m.seq for m in log.messages] == list(range(300))
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "bytime.mcap", split_s=0.5)
    for i in range(300):  # 10 ms apart in log time: 3 s
        bus.callback(_received(i))
    rec.stop()
    assert len(read_log(tmp_path / "bytime.mcap").parts) >= 5  # split_s passed on


def test_a_message_of_a_type_not_ours_is_dropped_and_counted_not_an_error(tmp_path):
    from omniservo.bus import Received

    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    bus.callback(_received(0))
    for seq in (0, 1):
        bus.callback(Received(topic="x/y", payload=b"\x00", seq=seq, stamp=1, type_name="NotOurs",
                              receive_ns=1))
    bus.callback(_received(1))
    rec.stop()
    assert rec.dropped == 2 and rec.error == "" and rec.lost == 0 and rec.count == 2
    assert [m.seq for m in read_log(tmp_path / "run.mcap").messages] == [0, 1]


@pytest.mark.slow
def test_a_slow_writer_that_makes_progress_is_waited_for(tmp_path, monkeypatch):
    # stop() gives up only on a writer that takes nothing from the queue for STALL_S, not on a slow one
    monkeypatch.setattr(recorder, "STALL_S", 2.5)
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    write = rec.writer.write_received

    def slow_write(r):  # 0.1 s a message: 60 messages take 6 s, more than two STALL_S windows
        time.sleep(0.1)
        write(r)

    rec.writer.write_received = slow_write
    for i in range(60):
        bus.callback(_received(i))
    rec.stop()
    assert rec.error == "" and rec.count == 60


def test_one_schema_per_type_and_each_channel_says_its_type(tmp_path):
    w = McapLogWriter(tmp_path / "run.mcap")
    for topic in ("sim/ground_truth", "sim/ground_truth_2", "log"):
        tname = "Log" if topic == "log" else "GroundTruth"
        m = M.Log(stamp=1, seq=0, text="x") if tname == "Log" else M.GroundTruth(stamp=1, seq=0, x=1.0)
        w.write(topic, M.encode(m), tname, 0, 1, 1)
    w.attach("blob", b"\x00")  # no media type given: octet-stream
    w.close()
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        atts = list(reader.iter_attachments())
    assert sorted(s.name for s in summary.schemas.values()) == ["omniservo/msg/GroundTruth",
                                                                "omniservo/msg/Log"]
    assert {c.topic: c.metadata for c in summary.channels.values()} == {
        "/sim/ground_truth": {"type": "GroundTruth"}, "/sim/ground_truth_2": {"type": "GroundTruth"},
        "/log": {"type": "Log"}}
    assert [(a.name, a.media_type) for a in atts] == [("blob", "application/octet-stream")]
    from omniservo.recorder import mcap_topic

    assert mcap_topic("XY/z") == "/XY/z"  # only leading slashes are taken off


def test_a_file_that_cannot_be_finished_is_reported_by_stop(tmp_path):
    bus = _OneProcessBus()
    rec = Recorder(bus, tmp_path / "run.mcap")
    close = rec.writer.close

    def full_close():
        close()
        raise OSError(errno.ENOSPC, "No space left on device")

    rec.writer.close = full_close
    bus.callback(_received(0))
    with pytest.raises(OSError, match="No space left on device"):  # nothing else went wrong: that error
        rec.stop()
    # after a writer error, the closing error is added to it
    full = OSError(errno.ENOSPC, "No space left on device")
    for exc, text in ((full, "; closing: No space left on device"),
                      (ValueError("I/O operation on closed file"),
                       "; closing: ValueError: I/O operation on closed file")):
        bus = _OneProcessBus()
        rec = Recorder(bus, tmp_path / "run2.mcap")

        def failing_write(r):
            raise ValueError("bug")

        def failing_close(exc=exc, close=rec.writer.close):
            close()
            raise exc

        rec.writer.write_received, rec.writer.close = failing_write, failing_close
        bus.callback(_received(0))
        wait_for(lambda rec=rec: rec.error, 30.0, "the writer's error")
        with pytest.raises(LogWriteError) as got:
            rec.stop()
        assert rec.error == f"{tmp_path / 'run2.mcap'}: cannot write the log (ValueError: bug){text}"
        assert str(got.value) == rec.error + "; 1 message(s) received were not written"


def test_the_writer_s_file_header_chunks_and_defaults(tmp_path):
    from mcap.records import Chunk as ChunkRecord
    from mcap.stream_reader import StreamReader

    assert inspect.signature(McapLogWriter).parameters["flush_period"].default == 1.0
    w = McapLogWriter(tmp_path / "run.mcap")  # by default a log is never split
    t0 = 1_700_000_000_000_000_000
    for i in range(400):  # 8 s of log time
        m = M.GroundTruth(stamp=t0 + i * 20_000_000, seq=i, x=float(i))
        w.write("sim/ground_truth", M.encode(m), "GroundTruth", i, m.stamp, m.stamp)
    w.close()
    assert w.parts == [tmp_path / "run.mcap"]
    with open(tmp_path / "run.mcap", "rb") as f:
        header = make_reader(f).get_header()
    assert (header.profile, header.library) == ("ros2", "omniservo")
    with open(tmp_path / "run.mcap", "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, ChunkRecord)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    log = read_log(tmp_path / "run.mcap")
    assert [m.decode().seq for m in log.messages[:3]] == [0, 1, 2]  # the envelope's seq, decoded


def test_a_short_file_is_not_a_log_but_a_short_next_part_is_a_truncated_one(tmp_path):
    from omniservo.recorder import LogError

    (tmp_path / "short.mcap").write_bytes(b"\x89MCA")
    with pytest.raises(LogError, match=r"short\.mcap: not an MCAP file \(bad magic"):
        read_log(tmp_path / "short.mcap")
    _write_split(tmp_path / "run.mcap", n=300, split_s=1.0)
    part1 = tmp_path / "run_001.mcap"
    part1.write_bytes(part1.read_bytes()[:3])  # a run killed as the next part began
    log = read_log(tmp_path / "run.mcap")
    assert log.truncated and log.truncation_error == f"EOFError: {part1}: the part ends after 3 bytes"
    assert log.messages


def test_a_chunk_is_checked_against_its_crc_and_its_size_limit_is_inclusive(tmp_path):
    from mcap.writer import CompressionType, Writer

    from omniservo.recorder import MAX_CHUNK_BYTES, LogError, mcap_topic

    # an uncompressed chunk whose message payload was corrupted on disk: the CRC says so, the message
    # is not delivered as if it were good
    path = tmp_path / "flip.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(M.GroundTruth.ros_type, "ros2msg", M.GroundTruth.schema_text.encode())
        cid = w.register_channel(mcap_topic("sim/ground_truth"), "cdr", sid, {"type": "GroundTruth"})
        m = M.GroundTruth(stamp=5, seq=0, x=1234.5)
        payload = M.encode(m)
        w.add_message(cid, log_time=5, data=payload, publish_time=5, sequence=0)
        w.finish()
    data = bytearray(path.read_bytes())
    at = data.index(payload)
    data[at + len(payload) - 1] ^= 0x40
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.truncated and log.messages == [] and "crc" in log.truncation_error.lower()
    # a chunk that says it holds exactly the limit is read, one byte more is refused
    for size, refused in ((MAX_CHUNK_BYTES, False), (MAX_CHUNK_BYTES + 1, True)):
        good = McapLogWriter(tmp_path / "ok.mcap")
        good.write("sim/ground_truth", payload, "GroundTruth", 0, 5, 5)
        good.close()
        raw = bytearray((tmp_path / "ok.mcap").read_bytes())
        chunk_at = raw.index(b"\x06", 8)  # the first chunk record after the header
        size_at = chunk_at + 1 + 8 + 16  # opcode, length, start and end times
        raw[size_at:size_at + 8] = size.to_bytes(8, "little")
        (tmp_path / "big.mcap").write_bytes(bytes(raw))
        if refused:
            with pytest.raises(LogError, match=r"not a log of ours, or corrupted$"):
                read_log(tmp_path / "big.mcap")
        else:
            read_log(tmp_path / "big.mcap")  # no LogError


def _crafted(path, *, schema="GroundTruth", type_meta="GroundTruth", part=None, schema_id=True,
             topic="sim/ground_truth", continues=None):
    """A one-message MCAP file written with the mcap library directly (not our writer)."""
    from mcap.writer import CompressionType, Writer

    from omniservo.recorder import mcap_topic

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        cls = M.type_by_name(schema)
        sid = w.register_schema(cls.ros_type, "ros2msg", cls.schema_text.encode()) if schema_id else 0
        cid = w.register_channel(mcap_topic(topic), "cdr", sid, {"type": type_meta})
        if part is not None:
            w.add_metadata("part", part)
        m = M.GroundTruth(stamp=5, seq=0, x=1.0)
        w.add_message(cid, log_time=5, data=M.encode(m), publish_time=5, sequence=0)
        if continues is not None:
            w.add_metadata("continues", {"next": continues})
        w.finish()


def test_foreign_channels_and_parts_are_named(tmp_path):
    from omniservo.recorder import LogError

    p = tmp_path / "x.mcap"
    _crafted(p, schema="Log", type_meta="GroundTruth")
    with pytest.raises(LogError, match=r"channel '/sim/ground_truth': type 'GroundTruth' is "
                                       r"omniservo/msg/GroundTruth, but the schema is 'omniservo/msg/Log'$"):
        read_log(p)
    _crafted(p, schema_id=False)
    with pytest.raises(LogError, match=r"channel '/sim/ground_truth': no schema \(id 0\); an omniservo log "
                                       r"has a ros2msg schema for every channel$"):
        read_log(p)
    _crafted(p, part={"index": "1"})
    with pytest.raises(LogError, match=r"metadata 'part': expected an index and the first part's file name, "
                                       r"got index '1', first ''$"):
        read_log(p)


def test_parts_that_do_not_belong_to_the_log_are_named(tmp_path):
    from omniservo.recorder import LogError

    first, second = tmp_path / "run.mcap", tmp_path / "run_001.mcap"
    for part, expect in (({"index": "x", "first": "run.mcap"}, "got index 'x', first 'run.mcap'"),
                         ({"first": "run.mcap"}, "got index '', first 'run.mcap'"),
                         ({"index": "1", "first": "a/run.mcap"}, "got index '1', first 'a/run.mcap'")):
        _crafted(first, part=part)
        with pytest.raises(LogError, match=r"metadata 'part': expected an index and the first part's file "
                                           r"name, " + expect.replace("(", r"\(") + "$"):
            read_log(first)
    _crafted(first, continues="other_001.mcap")
    with pytest.raises(LogError, match=r"run\.mcap: metadata 'continues': next 'other_001\.mcap', expected "
                                       r"'run_001\.mcap'$"):
        read_log(first)
    _crafted(first, continues="run_001.mcap")
    _crafted(second, part={"index": "2", "first": "run.mcap"})
    with pytest.raises(LogError, match=r"run_001\.mcap: metadata 'part' says part 2 of 'run\.mcap', "
                                       r"expected part 1 of 'run\.mcap': not a part of this log$"):
        read_log(first)
    _crafted(second, part={"index": "1", "first": "run.mcap"}, topic="other")
    with pytest.raises(LogError, match=r"run_001\.mcap: channel 1 is '/other' here and '/sim/ground_truth' "
                                       r"in an earlier part: not a part of this log$"):
        read_log(first)
    _crafted(second, part={"index": "1", "first": "run.mcap"})
    log = read_log(first)  # and a second part that does belong to it
    assert log.path == first and log.parts == [first, second] and len(log.messages) == 2 and not log.truncated


def test_every_part_keeps_the_channels_types_and_topics_keep_their_case(tmp_path):
    from omniservo.recorder import LogReader

    _write_split(tmp_path / "run.mcap", n=300, split_s=1.0)
    with open(tmp_path / "run_001.mcap", "rb") as f:
        channels = make_reader(f).get_summary().channels.values()
    assert {c.topic: c.metadata for c in channels} == {"/sim/ground_truth": {"type": "GroundTruth"},
                                                        "/log": {"type": "Log"}}
    reader = LogReader(tmp_path / "run.mcap")
    assert reader.parts == []  # nothing read yet
    w = McapLogWriter(tmp_path / "x.mcap")
    m = M.Log(stamp=1, seq=0, text="x")
    w.write("Xcam/log", M.encode(m), "Log", 0, 1, 1)
    w.close()
    assert read_log(tmp_path / "x.mcap").topics == {"Xcam/log": 1}
