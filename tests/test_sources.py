"""Frame sources: one interface; end of stream, stalls (never blocking forever), repeated and black frames."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from vision.sources import (
    CallbackSource,
    DeviceConfig,
    DeviceSource,
    FrameMonitor,
    ImageFolderSource,
    ListSource,
    QueueSource,
    SourceBlack,
    SourceError,
    SourceRepeating,
    SourceStalled,
    VideoFileSource,
    open_source,
)


def img(v: int, shape=(48, 64)) -> np.ndarray:
    rng = np.random.default_rng(v)
    return rng.integers(30, 220, shape, dtype=np.uint8)


def test_list_source_in_order_then_end():
    frames = [(1_000 + k, img(k)) for k in range(3)]
    with ListSource(frames) as src:
        got = list(src)
    assert [f.stamp_ns for f in got] == [1000, 1001, 1002]
    assert [f.seq for f in got] == [0, 1, 2]
    assert all(f.issues == () for f in got)
    assert src.stats.delivered == 3


def test_read_after_close_and_bad_images_are_errors():
    src = ListSource([(1, np.zeros((4, 4), np.float32))])
    with pytest.raises(SourceError, match="uint8"):
        src.read()
    src.close()
    with pytest.raises(SourceError, match="read after close"):
        src.read()


def test_queue_source_times_out_instead_of_blocking():
    src = QueueSource()
    t0 = time.monotonic()
    with pytest.raises(SourceStalled, match="no frame for 0.2 s"):
        src.read(timeout_s=0.2)
    assert time.monotonic() - t0 < 2.0
    assert src.stats.stalls == 1


def test_queue_source_drops_the_oldest_and_counts():
    src = QueueSource(maxlen=2)
    for k in range(5):
        src.push(img(k), stamp_ns=100 + k)
    a, b = src.read(0.1), src.read(0.1)
    assert (a.stamp_ns, b.stamp_ns) == (103, 104)  # the newest survive
    assert src.stats.dropped == 3
    src.finish()
    assert src.read(0.1) is None
    with pytest.raises(SourceError, match="push after finish"):
        src.push(img(9))


def test_queue_source_fed_from_another_thread():
    src = QueueSource(maxlen=4)

    def feed():
        for k in range(10):
            src.push(img(k), stamp_ns=k)
            time.sleep(0.005)
        src.finish()

    th = threading.Thread(target=feed)
    th.start()
    stamps = [f.stamp_ns for f in src]
    th.join()
    assert stamps == sorted(stamps) and stamps[-1] == 9
    assert len(stamps) + src.stats.dropped == 10


def test_repeated_and_black_frames_are_flagged_and_counted():
    same = img(1)
    black = np.full((48, 64), 3, np.uint8)
    frames = [(k, same) for k in range(3)] + [(10 + k, black.copy()) for k in range(2)] + [(20, img(2))]
    src = ListSource(frames)
    issues = [f.issues for f in src]
    assert issues[0] == () and issues[1] == ("repeated",) and issues[2] == ("repeated",)
    assert "black" in issues[3] and issues[4] == ("repeated", "black")
    assert issues[5] == ()
    assert src.stats.repeated == 3 and src.stats.black == 2
    assert src.stats.repeat_run == 0 and src.stats.black_run == 0


def test_repeats_and_black_can_be_fatal():
    src = ListSource([(k, img(1)) for k in range(10)], monitor=FrameMonitor(fail_after_repeats=3))
    with pytest.raises(SourceRepeating, match="the same frame 4 times"):
        for _ in src:
            pass
    src = ListSource([(k, np.zeros((8, 8), np.uint8)) for k in range(10)],
                     monitor=FrameMonitor(fail_after_black=2))
    with pytest.raises(SourceBlack, match="2 black frames in a row"):
        for _ in src:
            pass


def test_callback_source():
    k = iter(range(3))

    def fn(timeout):
        i = next(k, None)
        return None if i is None else (img(i), 50 + i)

    assert [f.stamp_ns for f in CallbackSource(fn)] == [50, 51, 52]


def test_image_folder_stamps_from_names_or_rate(tmp_path):
    a = tmp_path / "stamped"
    a.mkdir()
    for s in (1_700_000_000_200_000_000, 1_700_000_000_100_000_000):
        cv2.imwrite(str(a / f"{s}.png"), img(s % 97))
    got = list(ImageFolderSource(a))
    assert [f.stamp_ns for f in got] == [1_700_000_000_100_000_000, 1_700_000_000_200_000_000]
    b = tmp_path / "named"
    b.mkdir()
    for i in range(3):
        cv2.imwrite(str(b / f"frame_{i:03d}.png"), img(i))
    got = list(ImageFolderSource(b, fps=20.0, start_ns=10**18))
    assert [f.stamp_ns for f in got] == [10**18, 10**18 + 50_000_000, 10**18 + 100_000_000]
    np.testing.assert_array_equal(got[1].image, img(1))


def test_image_folder_errors_name_the_file(tmp_path):
    with pytest.raises(SourceError, match="not a folder"):
        ImageFolderSource(tmp_path / "nope")
    with pytest.raises(SourceError, match="no images"):
        ImageFolderSource(tmp_path)
    (tmp_path / "broken.png").write_bytes(b"not a png")
    src = ImageFolderSource(tmp_path)
    with pytest.raises(SourceError, match="broken.png: not a readable image"):
        src.read()


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    assert w.isOpened()
    for k in range(5):
        w.write(cv2.cvtColor(img(k), cv2.COLOR_GRAY2BGR))
    w.release()
    return path


def test_video_file_frames_and_stamps(video):
    with VideoFileSource(video, start_ns=0) as src:
        got = list(src)
    assert len(got) == 5
    assert [f.stamp_ns for f in got] == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]
    assert got[0].image.shape == (48, 64, 3)


def test_device_source_grabs_in_a_thread_and_reports_the_end(video):
    """A capture device (here cv2.VideoCapture over a file): frames arrive through the grabber thread;
    when the device delivers nothing more, read says so instead of waiting forever."""
    src = DeviceSource(DeviceConfig(device=str(video), grayscale=True), buffer=8)
    frames = []
    with pytest.raises(SourceError, match="no more frames"):
        while True:
            frames.append(src.read(timeout_s=2.0))
    src.close()
    assert 1 <= len(frames) <= 5
    assert frames[0].image.ndim == 2
    assert all(b.stamp_ns >= a.stamp_ns for a, b in zip(frames, frames[1:], strict=False))


class _HangingCapture:
    """A capture whose read never returns a frame (an unplugged camera with a stuck driver)."""

    def __init__(self):
        self.released = threading.Event()

    def isOpened(self):  # noqa: N802 (cv2's name)
        return True

    def set(self, *a):
        return True

    def read(self):
        self.released.wait(10.0)
        return False, None

    def release(self):
        self.released.set()


def test_device_source_stall_times_out():
    cap = _HangingCapture()
    src = DeviceSource(DeviceConfig(device=7, width=640, height=480, fps=30, exposure=100), capture=cap)
    t0 = time.monotonic()
    with pytest.raises(SourceStalled, match="camera 7: no frame for 0.3 s"):
        src.read(timeout_s=0.3)
    assert time.monotonic() - t0 < 2.0
    src.close()
    assert cap.released.is_set()


def test_open_source_dispatch(tmp_path, video):
    cv2.imwrite(str(tmp_path / "one.png"), img(3))
    assert isinstance(open_source(str(video)), VideoFileSource)
    assert isinstance(open_source(str(tmp_path)), ImageFolderSource)
    f = open_source(str(tmp_path / "one.png")).read()
    np.testing.assert_array_equal(f.image, img(3))
    with pytest.raises(SourceError, match="no such file, folder or camera"):
        open_source(str(tmp_path / "missing.png"))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(SourceError, match="not a camera, folder, image"):
        open_source(str(tmp_path / "notes.txt"))
    with pytest.raises(ValueError, match="unknown key"):
        DeviceConfig.from_dict({"fsp": 30})
