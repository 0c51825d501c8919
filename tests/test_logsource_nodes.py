"""A run log as the camera of the processes: the camera process and the vision process read ``LOG.mcap``."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from omniservo import messages as M
from omniservo.bus import free_port, open_bus
from omniservo.cli import main
from omniservo.recorder import McapLogWriter, read_log

T0 = 1_700_000_000_000_000_000  #: ns
POSES = [(0.0, -0.6, np.pi / 2), (0.05, -0.55, np.pi / 2 + 0.05), (0.1, -0.5, np.pi / 2 + 0.1)]
GAP_S = 0.3  #: s between the logged frames


@pytest.fixture(scope="module")
def rendered_log(tmp_path_factory):
    """A small log of rendered frames (JPEG, as the SIL camera sends them) and a goal captured from it."""
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import GOAL_POSE, load_scenario

    d = tmp_path_factory.mktemp("logcam")
    sc = load_scenario("paper_section6")
    r = OmniRenderer(sc.camera_path(), sc.scene())
    w = McapLogWriter(d / "run.mcap")
    sent = []
    for i, pose in enumerate(POSES):
        ok, buf = cv2.imencode(".jpg", r.render(pose, i), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        t = T0 + int(i * GAP_S * 1e9)
        f = M.Frame(stamp=t, seq=i, format="jpeg", data=buf.tobytes())
        sent.append(f.data)
        w.write("camera/image", M.encode(f), "Frame", i, t, t)
    ok, buf = cv2.imencode(".png", r.render(tuple(GOAL_POSE)))
    f = M.Frame(stamp=T0 - 1, seq=0, format="png", data=buf.tobytes())
    w.write("goal/image", M.encode(f), "Frame", 0, f.stamp, f.stamp)
    w.close()
    assert main(["goal", "capture", "--camera", "sim_paraboloid_640", "--out", str(d / "goal"),
                 "--source", f"{d / 'run.mcap'}#goal/image"]) in (0, None)
    return d, sent


def run_node(module: str, args: list[str], topic: str, timeout: float = 60.0):
    """Start a node as a process on a bus of this test; (messages received on ``topic``, return code,
    stderr) once it exits by itself."""
    port = free_port()
    run_id = f"logsrc{os.getpid()}"
    bus = open_bus(run_id, listen=[f"tcp/127.0.0.1:{port}"])
    got: list[M.Message] = []
    lock = threading.Lock()

    def on(_t, m):
        with lock:
            got.append(m)

    bus.subscribe_messages(topic, on)
    p = subprocess.Popen(
        [sys.executable, "-m", module, *args, "--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}"],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        _, err = p.communicate(timeout=timeout)
        time.sleep(0.2)
    finally:
        if p.poll() is None:
            p.kill()
        bus.close()
    return got, p.returncode, err


@pytest.mark.slow
def test_the_camera_process_plays_a_log_at_its_recorded_rate_and_ends_with_it(rendered_log):
    d, sent = rendered_log
    t = time.monotonic()
    before = time.time_ns()
    got, rc, err = run_node("omniservo.nodes.camera_node", ["--source", f"{d / 'run.mcap'}#camera/image"],
                            "camera/image")
    assert rc == 0, err
    assert "end of the source" in err
    assert time.monotonic() - t >= (len(POSES) - 1) * GAP_S * 0.95
    assert [m.data for m in got] == sent  # the logged JPEG bytes, not decoded and encoded again
    assert all(m.format == "jpeg" for m in got)
    stamps = [m.stamp for m in got]
    assert stamps[0] >= before  # stamped as a live camera, with the recorded spacing
    assert np.diff(stamps).tolist() == [int(GAP_S * 1e9)] * (len(POSES) - 1)


@pytest.mark.slow
def test_the_vision_process_reads_a_log_with_source_and_stops_at_its_end(rendered_log):
    d, _ = rendered_log
    before = time.time_ns()
    got, rc, err = run_node(
        "omniservo.nodes.vision_node", ["--goal", str(d / "goal"), "--source", str(d / "run.mcap")],
        "vision/measurement",
    )
    assert rc == 0, err
    assert "end of the source" in err
    assert 1 <= len(got) <= len(POSES)
    assert all(m.stamp >= before for m in got)
    assert all(m.quality in ("good", "short_baseline", "too_few_features", "lost") for m in got)
    assert any(m.inliers > 0 for m in got), [(m.quality, m.inliers) for m in got]
    assert read_log(d / "run.mcap").topics == {"camera/image": len(POSES), "goal/image": 1}
