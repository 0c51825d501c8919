"""Replay: the logged bytes go out again with their timing; --rerun vision processes the frames the live
vision processed and repeats its measurements bit for bit, and reports how they change with other
settings."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omniservo import messages as M
from omniservo.recorder import LoggedMessage, McapLogWriter, read_log
from omniservo.replay import format_rerun, plan_rerun, publish, rerun_vision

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


#: The "live" vision of the fixture's log: pipeline settings (attached as vision.yaml), and the frames it
#: did not process: dropped for a newer frame, a frozen camera's repeat (the bytes of the frame before it
#: while the robot moved), a frame that does not decode.
LIVE_SETTINGS = {"seed": 7, "max_track_age": 3}  # a goal re-match every 3 frames: deferred, joining later
N_FRAMES = 16
DROPPED = {3, 4, 8, 12}
FROZEN = 6  #: a copy of frame 5's bytes
UNDECODABLE = 10


def _live_measurements(frames: list[M.Frame], cam, goal_img) -> list[M.EpipolarMeasurement]:
    """What the vision process did with these frames: its pipeline code, skipping the frames it skipped
    (dropped ones never reach it; a frozen repeat and a frame that does not decode give no measurement),
    publishing each measurement with its own seq and the live timing, then starting the deferred re-match
    while it waits for the next frame."""
    from omniservo.nodes.vision_node import decode_image, to_message
    from vision.pipeline import GoalImage, PipelineConfig, VisionPipeline

    cfg = PipelineConfig.from_dict(LIVE_SETTINGS)
    out = []
    with VisionPipeline(cam, GoalImage.from_image(goal_img, cam, cfg), cfg) as pipe:
        for i, f in enumerate(frames):
            if i in DROPPED or i == FROZEN:
                continue
            try:
                img = decode_image(f)
            except ValueError:
                continue
            meas = pipe.process(img, f.stamp)
            meas.latency_s = 0.05 + 0.003 * i  # the wall clock's: no re-run repeats it
            out.append(to_message(meas, len(out)))
            pipe.start_background()
    return out


@pytest.fixture(scope="module")
def vision_log(tmp_path_factory):
    """A log as a run with dropped frames writes it: rendered frames (PNG) in the order the camera sent them,
    the measurements the live vision published for the frames it processed, goal image, calibration and
    vision settings attached."""
    import yaml

    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import load_scenario
    from vision.camera import load_calibration

    d = tmp_path_factory.mktemp("rerun")
    sc = load_scenario("paper_section6")
    ren = OmniRenderer(sc.camera_path(), sc.scene())
    cam = load_calibration(sc.camera_path())
    goal = ren.render((0.0, 0.0, math.pi / 2))
    t0 = 1_800_000_000_000_000_000
    frames = []
    for i in range(N_FRAMES):
        pose = (1.0 - 0.06 * i, 1.2 - 0.02 * i, math.pi / 2 - 0.03 * i)
        data = cv2.imencode(".png", ren.render(pose, i))[1].tobytes()
        if i == FROZEN:
            data = frames[-1].data
        if i == UNDECODABLE:
            data = b"\x89PNG but not really"
        frames.append(M.Frame(stamp=t0 + i * 66_000_000, seq=i, format="png", data=data))
    meas = _live_measurements(frames, cam, goal)
    w = McapLogWriter(d / "run.mcap")
    w.attach("goal.png", cv2.imencode(".png", goal)[1].tobytes(), "image/png")
    w.attach("camera.yaml", sc.camera_path().read_bytes(), "application/yaml")
    w.attach("vision.yaml", yaml.safe_dump(LIVE_SETTINGS).encode(), "application/yaml")
    by_stamp = {m.stamp: m for m in meas}
    for f in frames:
        w.write("camera/image", M.encode(f), "Frame", f.seq, f.stamp, f.stamp)
        m = by_stamp.get(f.stamp)
        if m is not None:  # published after its frame's processing
            published = f.stamp + 40_000_000
            w.write("vision/measurement", M.encode(m), "EpipolarMeasurement", m.seq, m.stamp, published)
    w.close()
    return d / "run.mcap"


LIVE_PROCESSED = N_FRAMES - len(DROPPED) - 2  # the frozen repeat and the undecodable frame


@pytest.mark.slow
def test_rerun_vision_processes_the_live_frames_and_repeats_every_measurement(vision_log):
    log = read_log(vision_log)
    assert log.topics["camera/image"] == N_FRAMES and log.topics["vision/measurement"] == LIVE_PROCESSED
    r = rerun_vision(log)
    assert (r.frames, r.frames_logged, r.undecodable) == (LIVE_PROCESSED, N_FRAMES, 0)
    assert r.compared == r.identical == LIVE_PROCESSED
    assert "vision.yaml" in r.settings and not r.first_difference
    assert r.new_qualities == r.old_qualities
    for k in ("y1", "y2", "s", "s_px", "inliers"):
        assert r.diffs[k]["max_abs"] == 0.0, k
    logged = log.decoded("vision/measurement")
    assert [m.stamp for m in r.measurements] == [m.stamp for m in logged]
    assert [m.seq for m in r.measurements] == [m.seq for m in logged]
    text = format_rerun(r)
    assert f"{LIVE_PROCESSED} of {LIVE_PROCESSED} measurements identical" in text
    assert f"the {LIVE_PROCESSED} the live vision processed" in text


@pytest.mark.slow
def test_every_frame_as_before_does_not_repeat_the_live_measurements(vision_log):
    """The old behaviour (every logged frame) on the same log: the tracks go another way."""
    r = rerun_vision(read_log(vision_log), all_frames=True)
    assert r.frames == N_FRAMES - 1 and r.undecodable == 1  # the frame that does not decode is skipped
    assert r.compared == LIVE_PROCESSED
    assert r.identical < r.compared and r.first_difference
    assert r.diffs["y1"]["max_abs"] > 0


@pytest.mark.slow
def test_the_logged_settings_are_what_repeat_the_numbers(vision_log):
    r = rerun_vision(read_log(vision_log), ["seed=0", "max_track_age=0"])  # the defaults, not the log's
    assert r.frames == LIVE_PROCESSED and r.identical < r.compared
    assert "seed=0 max_track_age=0" in format_rerun(r)


@pytest.mark.slow
def test_rerun_vision_with_settings_reports_the_change(vision_log):
    r = rerun_vision(read_log(vision_log), ["min_inliers=100000"])
    assert r.new_qualities == {"too_few_features": LIVE_PROCESSED}
    assert r.identical == 0
    with pytest.raises(ValueError, match="no_such_setting"):
        rerun_vision(read_log(vision_log), ["no_such_setting=1"])


def test_a_sil_run_attaches_the_vision_settings_it_runs_with(tmp_path):
    import yaml

    from omniservo.sil import SilOptions, SilRun

    run = SilRun(SilOptions(out_dir=str(tmp_path), vision_set=["seed=3", "features.max_features=700"]))
    files = run.prepare()
    assert yaml.safe_load(files["vision"].read_text()) == {"seed": 3, "features": {"max_features": 700}}
    rec = next(s for s in run.specs() if s.name == "recorder")
    assert f"vision.yaml={files['vision']}" in rec.args


def _msg(topic: str, stamp: int, seq: int) -> LoggedMessage:
    return LoggedMessage(topic=topic, type_name="Frame", data=b"", seq=seq, stamp=stamp, log_time=stamp)


@given(
    live=st.lists(st.booleans(), min_size=1, max_size=60),
    unlogged=st.sets(st.integers(0, 59)),
    restart=st.integers(0, 60),
)
def test_the_plan_is_the_live_frames_in_the_live_order(live, unlogged, restart):
    """One frame per logged measurement, the one of its stamp; frames the recorder missed are counted; a
    measurement seq going back starts a fresh pipeline there."""
    n = len(live)
    frames = [_msg("camera/image", 1000 + i, i) for i in range(n) if i not in unlogged]
    processed = [i for i in range(n) if live[i]]
    seqs = [k if k < restart else k - restart for k in range(len(processed))]
    meas = [_msg("vision/measurement", 1000 + i, s) for i, s in zip(processed, seqs, strict=True)]
    plan = plan_rerun(frames, meas)
    kept = [i for i in processed if i not in unlogged]
    assert [f.stamp for f in plan.frames] == [1000 + i for i in kept]
    assert [m.stamp for m in plan.logged] == [f.stamp for f in plan.frames]
    assert plan.missing == len(processed) - len(kept)
    assert plan.frames_logged == len(frames)
    if 0 < restart < len(processed):
        at = sum(1 for i in processed[:restart] if i not in unlogged)
        assert plan.fresh == (frozenset({at}) if 0 < at < len(plan.frames) else frozenset())
    else:
        assert plan.fresh == frozenset()
    every = plan_rerun(frames, meas, all_frames=True)
    assert every.frames == frames and every.fresh == frozenset() and every.missing == 0
    assert [m.stamp if m else None for m in every.logged] == [
        f.stamp if f.stamp - 1000 in processed else None for f in frames
    ]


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
    assert f"re-ran vision on {LIVE_PROCESSED} of {N_FRAMES} logged frames" in p.stdout
    assert "y1" in p.stdout and "inliers" in p.stdout
    assert "with features.max_features=300" in p.stdout


@pytest.mark.slow
def test_the_command_repeats_the_live_frames_and_all_frames_takes_every_one(vision_log, capsys):
    from omniservo.cli import main

    assert main(["replay", str(vision_log), "--rerun", "vision"]) == 0
    out = capsys.readouterr().out
    assert f"{LIVE_PROCESSED} of {LIVE_PROCESSED} measurements identical" in out
    assert main(["replay", str(vision_log), "--rerun", "vision", "--all-frames"]) == 0
    out = capsys.readouterr().out
    assert f"re-ran vision on {N_FRAMES - 1} of {N_FRAMES} logged frames" in out
    assert "every logged frame" in out and "first difference" in out
    assert main(["replay", str(vision_log), "--all-frames"]) == 2
    assert "--all-frames goes with --rerun vision" in capsys.readouterr().err


def test_replay_of_a_missing_log_says_so(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "omniservo", "replay", str(tmp_path / "nope.mcap")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert p.returncode == 2 and "no such log file" in p.stderr
