"""The frames of an MCAP run log as a frame source: order, stamps, topics, timing, end of stream."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from omniservo import messages as M
from omniservo.bus import free_port, open_bus
from omniservo.cli import main
from omniservo.logsource import LogFrameSource, is_log_spec, parse_spec
from omniservo.recorder import McapLogWriter, Recorder
from vision.sources import SourceError, SourceStalled, open_source

T0 = 1_700_000_000_000_000_000  #: ns, a fixed epoch for the frames' stamps
N = 4


def picture(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A small grey picture that differs from frame to frame."""
    rng = np.random.default_rng(i)
    return rng.integers(0, 255, (h, w), dtype=np.uint8)


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def write_log(path, gap_s: float = 0.05, n: int = N, size=(48, 64), topic: str = "camera/image") -> list:
    """A log as the recorder writes it: frames (PNG) interleaved with odometry, frame i received at
    ``T0 + i * gap_s`` with stamp 10 ms before."""
    w = McapLogWriter(path)
    imgs = []
    for i in range(n):
        img = picture(i, *size)
        imgs.append(img)
        t = T0 + int(i * gap_s * 1e9)
        f = M.Frame(stamp=t - 10_000_000, seq=i, format="png", data=png(img))
        w.write(topic, M.encode(f), "Frame", i, f.stamp, t)
        o = M.Odometry(stamp=t, seq=i, x=0.1 * i)
        w.write("base/odom", M.encode(o), "Odometry", i, o.stamp, t + 1)
    w.close()
    return imgs


def test_a_log_written_by_the_recorder_from_the_bus_plays_back_its_frames(tmp_path):
    port = free_port()
    rec_bus = open_bus("logsrc", listen=[f"tcp/127.0.0.1:{port}"])
    pub = open_bus("logsrc", connect=[f"tcp/127.0.0.1:{port}"])
    imgs = [picture(i) for i in range(N)]
    try:
        assert pub.wait_for_peers(1)
        rec = Recorder(rec_bus, tmp_path / "run.mcap")
        time.sleep(0.3)
        for i, img in enumerate(imgs):
            pub.send("camera/image", M.Frame, stamp=T0 + i, format="png", data=png(img))
            pub.send("base/odom", M.Odometry, x=0.1 * i)
        deadline = time.monotonic() + 5
        while rec.count < 2 * N and time.monotonic() < deadline:
            time.sleep(0.05)
        rec.stop()
    finally:
        pub.close()
        rec_bus.close()
    src = open_source(str(tmp_path / "run.mcap"))
    assert isinstance(src, LogFrameSource)
    got = list(src)
    assert [f.stamp_ns for f in got] == [T0 + i for i in range(N)]
    assert [f.seq for f in got] == list(range(N))
    for f, img in zip(got, imgs, strict=True):
        assert np.array_equal(f.image, img)  # PNG: the pixels that were sent
    assert src.read() is None and src.stats.delivered == N and not src.truncated


def test_end_of_the_log_is_the_end_of_the_stream_and_jpeg_frames_decode(tmp_path):
    path = tmp_path / "run.mcap"
    w = McapLogWriter(path)
    img = picture(7)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    f = M.Frame(stamp=T0, seq=0, format="jpeg", data=buf.tobytes())
    w.write("camera/image", M.encode(f), "Frame", 0, T0, T0)
    w.close()
    with open_source(str(path)) as src:
        first = src.read()
        assert first is not None and first.image.shape == img.shape
        assert src.last_encoded == ("jpeg", buf.tobytes())  # the logged bytes, for re-publishing as they are
        assert float(np.abs(first.image.astype(int) - img).mean()) < 20
        assert src.read() is None
        assert src.read() is None


def test_topic_and_options_from_the_spec(tmp_path):
    write_log(tmp_path / "a.mcap", topic="camera/image")
    write_log(tmp_path / "b.mcap", topic="camera/left")
    assert is_log_spec("x/run.mcap") and is_log_spec("run.MCAP#camera/left") and not is_log_spec("run.mp4")
    assert not is_log_spec(0)
    path, opts = parse_spec("r.mcap#/camera/left,timing=recorded,speed=2,restamp=yes,skip=3")
    assert str(path) == "r.mcap"
    assert opts == {"topic": "camera/left", "timing": "recorded", "speed": 2.0, "restamp": True, "skip": 3}
    src = open_source(f"{tmp_path / 'b.mcap'}#camera/left")
    assert len(list(src)) == N
    src = open_source(f"{tmp_path / 'a.mcap'}#skip=2")
    assert [f.stamp_ns for f in src] == [T0 + int(i * 0.05e9) - 10_000_000 for i in (2, 3)]


@pytest.mark.parametrize(
    "frag, words",
    [
        ("camera/image,x=1", "unknown option 'x'"),
        ("timing=slow", "timing must be one of fast, recorded"),
        ("speed=fast", "speed must be a number"),
        ("restamp=maybe", "expected true or false"),
        ("skip=-1", "skip must be a whole number"),
        ("a,b", "a second topic"),
    ],
)
def test_bad_specs_name_the_item(tmp_path, frag, words):
    write_log(tmp_path / "a.mcap")
    with pytest.raises(SourceError, match=words):
        open_source(f"{tmp_path / 'a.mcap'}#{frag}")


def test_a_frame_that_is_not_an_image_is_named(tmp_path):
    w = McapLogWriter(tmp_path / "a.mcap")
    for i, (fmt, data) in enumerate([("rgb8", png(picture(0))), ("png", b"not a png")]):
        f = M.Frame(stamp=T0 + i, seq=i, format=fmt, data=data)
        w.write("camera/image", M.encode(f), "Frame", i, f.stamp, f.stamp)
    w.close()
    src = open_source(str(tmp_path / "a.mcap"))
    with pytest.raises(SourceError, match="frame seq 0: frame format 'rgb8', expected jpeg or png"):
        src.read()
    with pytest.raises(SourceError, match="frame seq 1: 9 bytes are not a png image"):
        src.read()


def test_wrong_topics_and_files_are_named(tmp_path):
    write_log(tmp_path / "a.mcap")
    no_frames = r"no frames on topic 'camera/right'.*topics: base/odom, camera/image"
    with pytest.raises(SourceError, match=no_frames):
        open_source(f"{tmp_path / 'a.mcap'}#camera/right").read()
    with pytest.raises(SourceError, match="holds Odometry messages, not camera frames"):
        open_source(f"{tmp_path / 'a.mcap'}#base/odom").read()
    with pytest.raises(SourceError, match="no such log file"):
        open_source(str(tmp_path / "missing.mcap"))
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(SourceError, match="not an MCAP file"):
        open_source(str(tmp_path / "junk.mcap")).read()
    with pytest.raises(SourceError, match="speed 0"):
        LogFrameSource(tmp_path / "a.mcap", speed=0)


def test_a_killed_runs_log_plays_to_its_last_complete_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    w = McapLogWriter(path, chunk_size=1)  # one chunk per record
    for i in range(N):
        f = M.Frame(stamp=T0 + i, seq=i, format="png", data=png(picture(i)))
        w.write("camera/image", M.encode(f), "Frame", i, f.stamp, f.stamp)
        w.maybe_flush(force=True)
    w.close()
    data = path.read_bytes()
    cut = len(data) * (N - 1) // N  # inside the last frame's chunk (or the summary after it)
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    src = open_source(str(tmp_path / "cut.mcap"))
    got = list(src)
    assert 1 <= len(got) <= N - 1 and [f.stamp_ns for f in got] == [T0 + i for i in range(len(got))]
    assert src.truncated


def test_recorded_timing_speed_and_stalls(tmp_path):
    write_log(tmp_path / "a.mcap", gap_s=0.2)  # 3 gaps of 0.2 s
    t = time.monotonic()
    n = len(list(open_source(f"{tmp_path / 'a.mcap'}#timing=recorded")))
    assert n == N and time.monotonic() - t >= 0.6 * 0.95
    t = time.monotonic()
    n = len(list(open_source(f"{tmp_path / 'a.mcap'}#timing=recorded,speed=2")))
    assert n == N and time.monotonic() - t >= 0.3 * 0.95
    # a frame not due within the read's timeout: stalled, then delivered when due
    write_log(tmp_path / "slow.mcap", gap_s=1.0, n=2)
    src = LogFrameSource(tmp_path / "slow.mcap", timing="recorded")
    assert src.read(0.1) is not None
    with pytest.raises(SourceStalled, match="due in"):
        src.read(0.1)
    assert src.stats.stalls == 1
    assert src.read(5.0) is not None and src.read(0.1) is None


def test_restamped_frames_keep_their_recorded_spacing(tmp_path):
    write_log(tmp_path / "a.mcap", gap_s=0.05)
    before = time.time_ns()
    got = list(LogFrameSource(tmp_path / "a.mcap", restamp=True, speed=0.5))
    assert got[0].stamp_ns >= before
    assert np.diff([f.stamp_ns for f in got]).tolist() == [100_000_000] * (N - 1)  # 50 ms at half speed


def test_goal_capture_takes_the_last_frame_of_a_log(tmp_path, capsys):
    imgs = write_log(tmp_path / "run.mcap", size=(480, 640))
    code = main(["goal", "capture", "--camera", "sim_paraboloid_640", "--out", str(tmp_path / "goal"),
                 "--source", f"{tmp_path / 'run.mcap'}#camera/image"])
    assert code in (0, None), capsys.readouterr()
    saved = cv2.imread(str(tmp_path / "goal" / "image.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(saved if saved.ndim == 2 else cv2.cvtColor(saved, cv2.COLOR_BGR2GRAY), imgs[-1])


def test_a_launch_files_camera_field_takes_a_log_relative_to_the_launch_file(tmp_path):
    from omniservo.commands.run import load_launch

    write_log(tmp_path / "run.mcap")
    (tmp_path / "goal").mkdir()
    launch = tmp_path / "robot.yaml"
    launch.write_text("base: pioneer\ncamera: run.mcap#camera/image\ngoal: goal\n")
    cfg = load_launch(launch)
    assert cfg["camera"] == f"{tmp_path / 'run.mcap'}#camera/image"
    src = open_source(cfg["camera"])
    assert isinstance(src, LogFrameSource) and len(list(src)) == N
