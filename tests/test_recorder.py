"""The recorder writes the bytes that crossed the bus; a killed run's log reads to its last chunk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from omniservo import messages as M
from omniservo.bus import free_port, open_bus
from omniservo.recorder import McapLogWriter, Recorder, read_log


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
