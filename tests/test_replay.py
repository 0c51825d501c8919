"""Replay: the logged bytes go out again with their timing; --rerun vision is deterministic and reports
how the measurements change with other settings."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

from omniservo import messages as M
from omniservo.recorder import McapLogWriter, read_log
from omniservo.replay import publish, rerun_vision

ROOT = Path(__file__).resolve().parent.parent


class _Sink:
    def __init__(self):
        self.sent = []

    def publish_raw(self, topic, payload, seq, stamp, type_name):
        self.sent.append((time.monotonic(), topic, payload, seq, stamp, type_name))


def _log_of_commands(path: Path, n: int = 20, spacing_s: float = 0.05) -> list[bytes]:
    w = McapLogWriter(path)
    out = []
    t0 = 1_800_000_000_000_000_000
    for i in range(n):
        m = M.VelocityCommand(stamp=t0 + i, seq=i, u1=0.01 * i, u2=0.0)
        data = M.encode(m)
        out.append(data)
        w.write("controller/cmd_vel", data, "VelocityCommand", i, m.stamp, t0 + int(i * spacing_s * 1e9))
    w.close()
    return out


def test_publish_keeps_bytes_seq_stamp_and_spacing(tmp_path):
    data = _log_of_commands(tmp_path / "c.mcap")
    log = read_log(tmp_path / "c.mcap")
    sink = _Sink()
    assert publish(log, sink, speed=2.0) == 20
    assert [s[2] for s in sink.sent] == data
    assert [s[3] for s in sink.sent] == list(range(20))
    assert sink.sent[0][5] == "VelocityCommand"
    assert sink.sent[-1][0] - sink.sent[0][0] >= 19 * 0.05 / 2.0 - 1e-3  # recorded spacing / speed, at least


@pytest.fixture(scope="module")
def vision_log(tmp_path_factory):
    """A small log as the SIL writes it: rendered frames, the logged measurements, goal and calibration."""
    from omniservo.nodes.vision_node import to_message
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import load_scenario
    from vision.camera import load_calibration
    from vision.pipeline import GoalImage, VisionPipeline

    d = tmp_path_factory.mktemp("rerun")
    sc = load_scenario("paper_section6")
    ren = OmniRenderer(sc.camera_path(), sc.scene())
    cam = load_calibration(sc.camera_path())
    goal = ren.render((0.0, 0.0, math.pi / 2))
    pipe = VisionPipeline(cam, GoalImage.from_image(goal, cam))
    w = McapLogWriter(d / "run.mcap")
    w.attach("goal.png", cv2.imencode(".png", goal)[1].tobytes(), "image/png")
    w.attach("camera.yaml", sc.camera_path().read_bytes(), "application/yaml")
    t0 = 1_800_000_000_000_000_000
    for i in range(6):
        pose = (1.0 - 0.1 * i, 1.2, math.pi / 2 - 0.05 * i)
        img = ren.render(pose, i)
        f = M.Frame(
            stamp=t0 + i * 66_000_000, seq=i, format="png", data=cv2.imencode(".png", img)[1].tobytes()
        )
        w.write("camera/image", M.encode(f), "Frame", i, f.stamp, f.stamp)
        m = to_message(pipe.process(img, f.stamp), i)
        w.write("vision/measurement", M.encode(m), "EpipolarMeasurement", i, m.stamp, m.stamp)
    w.close()
    return d / "run.mcap"


@pytest.mark.slow
def test_rerun_vision_is_deterministic(vision_log):
    log = read_log(vision_log)
    r = rerun_vision(log)
    assert r.frames == 6
    assert r.new_qualities == r.old_qualities
    for k in ("y1", "y2", "s", "s_px", "inliers"):
        assert r.diffs[k]["n"] == 6
        assert r.diffs[k]["max_abs"] == 0.0, k
    again = rerun_vision(log)
    assert [m.y1 for m in again.measurements] == [m.y1 for m in r.measurements]


@pytest.mark.slow
def test_rerun_vision_with_settings_reports_the_change(vision_log):
    r = rerun_vision(read_log(vision_log), ["min_inliers=100000"])
    assert r.new_qualities == {"too_few_features": 6}
    with pytest.raises(ValueError, match="no_such_setting"):
        rerun_vision(read_log(vision_log), ["no_such_setting=1"])


@pytest.mark.slow
def test_replay_command_prints_the_comparison(vision_log):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "omniservo",
            "replay",
            str(vision_log),
            "--rerun",
            "vision",
            "--set",
            "features.max_features=300",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert "re-ran vision on 6 frames" in p.stdout
    assert "y1" in p.stdout and "inliers" in p.stdout


def test_replay_of_a_missing_log_says_so(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "omniservo", "replay", str(tmp_path / "nope.mcap")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert p.returncode == 2 and "no such log file" in p.stderr
