"""Software-in-the-loop in real time: the whole system as real processes, a real pseudo-terminal / UDP
socket, rendered images: runs reach the goal through both bases, their logs and reports are whole, and
killed processes, an e-stop and Ctrl-C stop the robot in time. Ground truth comes from the fake base's
world. (The loop's logic, the paper's Section VI start among others: tests/test_lockstep.py.)"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from omniservo.bus import free_port, open_bus
from omniservo.recorder import read_log
from omniservo.replay import publish
from omniservo.sil import SilOptions, SilRun

pytestmark = [pytest.mark.slow, pytest.mark.sil]

ROOT = Path(__file__).resolve().parent.parent
POS_TOL = 0.02  #: m (the paper's experiment: about 2 cm)
HEADING_TOL = math.radians(1.0)


@pytest.fixture(scope="module")
def pioneer_run(tmp_path_factory):
    """The real-time run of the whole system through the Pioneer pty, with its log and report, read by
    the tests below (close_start: 0.5 m and 0.4 rad from the goal; the paper's Section VI start goes
    through the same loop in tests/test_lockstep.py, and over a slow link in tests/test_netns.py)."""
    out = tmp_path_factory.mktemp("sil_close_start")
    return SilRun(SilOptions(scenario="close_start", out_dir=str(out), timeout=60.0, report=True)).run()


def _assert_reached(s, way: float):
    assert s["failure"] is None, s["failure"]
    assert s["outcome"] == "done"
    assert s["final_position_error_m"] <= POS_TOL
    assert s["final_heading_error_rad"] <= HEADING_TOL
    assert s["reached"] is True
    assert s["frames_processed"] > 50 and s["commands_sent"] > 50
    assert s["path_length_m"] > way  # it really drove


def test_a_close_start_reaches_the_goal_through_the_pioneer_pty(pioneer_run):
    _assert_reached(pioneer_run, 0.4)
    assert all(
        ln.split(":")[0] in ("driver", "base", "controller", "vision", "camera", "simbase", "recorder")
        for ln in pioneer_run["stop"]
    )
    assert pioneer_run["stop"][0].startswith("driver:")  # the base is stopped first
    assert pioneer_run["stop"][1].startswith("base: stood still")  # and the log went on until it stood


def test_the_log_opens_and_holds_every_topic(pioneer_run):
    log = read_log(pioneer_run["log"])
    assert not log.truncated
    for topic in (
        "camera/image",
        "vision/measurement",
        "controller/cmd_vel",
        "controller/state",
        "base/odom",
        "base/status",
        "sim/ground_truth",
        "heartbeat/driver",
        "log",
    ):
        assert log.topics.get(topic, 0) > 0, topic
    for name in ("scenario.yaml", "camera.yaml", "controller.yaml", "base.yaml", "goal.png", "run.yaml"):
        assert name in log.attachments
    assert log.metadata["run"]["base"] == "pioneer"
    last = log.decoded("sim/ground_truth")[-1]
    assert math.hypot(last.x, last.y) == pytest.approx(pioneer_run["final_position_error_m"], abs=0.005)


def test_the_log_replays_the_same_bytes(pioneer_run):
    log = read_log(pioneer_run["log"])
    topics = ["controller/cmd_vel", "vision/measurement"]
    expected = [m.data for m in log.messages if m.topic in topics]
    port = free_port()
    src = open_bus("replay-test", listen=[f"tcp/127.0.0.1:{port}"])
    dst = open_bus("replay-test", connect=[f"tcp/127.0.0.1:{port}"])
    got, lock = [], threading.Lock()
    try:
        assert dst.wait_for_peers(1)
        dst.subscribe("**", lambda r: (lock.acquire(), got.append(r.payload), lock.release()))
        time.sleep(0.5)
        n = publish(log, src, speed=0.0, topics=topics)
        deadline = time.monotonic() + 10
        while len(got) < n and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        dst.close()
        src.close()
    assert n == len(expected)
    assert got == expected


def test_a_report_is_produced(pioneer_run):
    page = Path(pioneer_run["report"])
    assert page.name == "index.html" and page.is_file()
    for png in (
        "fig6_outputs_trajectory.png",
        "fig7_velocities.png",
        "fig8_step2.png",
        "fig9_experiment.png",
        "fig11_feature_motion.png",
    ):
        f = page.parent / png
        assert f.is_file() and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
        assert png in page.read_text()


def test_rerun_of_a_real_sil_log_repeats_every_measurement(pioneer_run):
    """A real-time run (real processes, frames over the bus, drops decided by the machine's load): the
    re-run takes the frames the vision process took, with the settings the run attached, and repeats
    each of its measurements bit for bit."""
    from omniservo.replay import rerun_vision

    log = read_log(pioneer_run["log"])
    assert "vision.yaml" in log.attachments
    r = rerun_vision(log)
    n = log.topics["vision/measurement"]
    assert r.frames == r.compared == r.identical == n > 50
    assert r.frames_logged == log.topics["camera/image"] >= n
    assert r.missing == 0 and r.restarts == 0 and not r.first_difference


def test_the_report_of_a_real_sil_run_reads_at_a_glance(pioneer_run):
    s = pioneer_run
    log = read_log(s["log"])
    from test_report import _rows

    from omniservo.report import phase_times, run_facts

    r = _rows(run_facts(log, s))
    assert r["result"].startswith("REACHED" if s["reached"] else "NOT REACHED")
    assert r["tolerances"] == "position 2.00 cm, heading 1.00° (run.yaml in the log)"
    assert r["final position error"] == f"{s['final_position_error_m'] * 100:.2f} cm"
    assert r["clock"] == "wall clock"
    assert r["scenario"].startswith("close_start") and r["base"] == "pioneer"
    assert r["base configuration"] == "pioneer3dx.yaml" and r["controller"] == "robust.yaml (mode robust)"
    assert r["camera"] == "sim_paraboloid_640, unified model, 640×480 px"
    assert r["frame rate, format"].startswith("15 Hz set") and r["frame rate, format"].endswith("jpeg")
    hb = log.decoded("heartbeat/vision")[-1]
    dropped = int(dict(zip(hb.counters, hb.values, strict=True))["frames_dropped"])
    assert r["frames"].startswith(f"{log.topics['vision/measurement']} processed (measurements), "
                                  f"{dropped} dropped by the vision")
    phases = [p for p, _, _ in phase_times(log.decoded("controller/state"))]
    # "start" is logged only when the controller was updated before the first measurement came (one that
    # came up after the vision, as on a loaded machine, goes to its first rotation at its first update)
    assert phases[phases[0] == "start":][:2] == ["rotate", "step1"]
    page = Path(s["report"]).read_text()
    assert "REACHED" in page and "final_position_error_m" not in page
    n = log.topics["camera/image"]
    assert f"<code>camera/image</code></td><td>Frame</td><td class=n>{n}</td>" in page


def test_a_start_reaches_the_goal_through_the_mavlink_fake_via_the_command(tmp_path):
    """``omniservo sim --base mavlink --json``: the whole command, its exit status and its JSON summary
    (the behind_goal start: 2 m straight behind the goal, a step 2 of its own)."""
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "omniservo",
            "sim",
            "--base",
            "mavlink",
            "--start",
            "0.05",
            "-1.0",
            "1.5707963267948966",
            "--json",
            "--no-report",
            "--timeout",
            "90",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=200,
    )
    s = json.loads(p.stdout)
    for key in (
        "reached",
        "final_position_error_m",
        "final_heading_error_rad",
        "time_s",
        "path_length_m",
        "frames_processed",
        "frames_dropped",
        "log",
        "report",
    ):
        assert key in s, key
    _assert_reached(s, 0.8)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "goal" in p.stderr  # the progress lines
    assert read_log(s["log"]).metadata["run"]["base"] == "mavlink"


def _stop_delay(log_path: str, kill_ns: int) -> tuple[bool, float]:
    """(moving when killed, s from the kill to the first ground-truth sample with the drives at zero)."""
    gt = read_log(log_path).decoded("sim/ground_truth")
    before = [g for g in gt if g.stamp <= kill_ns]
    after = [g for g in gt if g.stamp > kill_ns]
    moving = bool(before) and (before[-1].v_target != 0.0 or before[-1].w_target != 0.0)
    stopped = next((g for g in after if g.v_target == 0.0 and g.w_target == 0.0), None)
    assert stopped is not None, "the drives were never commanded to zero after the kill"
    assert all(g.v_target == 0.0 and g.w_target == 0.0 for g in after if g.stamp >= stopped.stamp)
    return moving, (stopped.stamp - kill_ns) * 1e-9


def test_killing_the_controller_stops_the_robot_within_half_a_second(tmp_path):
    s = SilRun(
        SilOptions(base="pioneer", out_dir=str(tmp_path), report=False, kill_after=("controller", 5.0))
    ).run()
    assert s["failure"]["process"] == "controller" and "SIGKILL" in s["failure"]["reason"]
    assert s["reached"] is False
    moving, delay = _stop_delay(s["log"], s["kill_ns"])
    assert moving
    # driver cmd_timeout 0.5 s + one ARCOS cycle (0.1 s), with margin for a loaded machine
    assert delay <= 0.5 + 0.1 + 0.3
    assert not read_log(s["log"]).truncated


def test_killing_the_driver_leaves_the_base_watchdog_to_stop_the_robot(tmp_path):
    s = SilRun(
        SilOptions(base="pioneer", out_dir=str(tmp_path), report=False, kill_after=("driver", 5.0))
    ).run()
    assert s["failure"]["process"] == "driver" and "SIGKILL" in s["failure"]["reason"]
    moving, delay = _stop_delay(s["log"], s["kill_ns"])
    assert moving
    assert (
        1.5 <= delay <= 2.0 + 0.1 + 0.5
    )  # the fake Pioneer's 2 s watchdog, nothing earlier, one cycle + margin
    assert not read_log(s["log"]).truncated


def test_omniservo_stop_then_ctrl_c_stop_the_run_in_order(tmp_path):
    """E-stop from another process mid-run (`omniservo stop`), then Ctrl-C: base stopped, log closed."""
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "omniservo",
            "sim",
            "--json",
            "--no-report",
            "--timeout",
            "90",
            "--out",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True).start()
    try:
        deadline = time.monotonic() + 60
        while not any("goal" in ln and "[" in ln for ln in lines) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(4.0)  # rotating or driving by now
        t_stop = time.time_ns()
        st = subprocess.run(
            [sys.executable, "-m", "omniservo", "stop", "--run-dir", str(tmp_path)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
        assert st.returncode == 0, st.stderr
        time.sleep(1.5)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1  # not reached
    s = json.loads(out)
    assert s["outcome"] == "interrupted (Ctrl-C)" and s["failure"] is None
    assert s["stop"][0].startswith("driver: stopped")
    log = read_log(s["log"])
    assert not log.truncated
    estops = log.decoded("estop")
    assert estops and estops[0].engage and estops[0].source == "omniservo stop"
    gt = [g for g in log.decoded("sim/ground_truth") if g.stamp > estops[0].stamp]
    first_zero = next(g for g in gt if g.v_target == 0.0 and g.w_target == 0.0)
    assert (first_zero.stamp - estops[0].stamp) * 1e-9 <= 0.5
    assert all(g.v_target == 0.0 and g.w_target == 0.0 for g in gt if g.stamp >= first_zero.stamp)
    assert estops[0].stamp >= t_stop
    assert any("E-STOP" in m.decode().text for m in log.messages if m.topic == "log")


def test_omniservo_run_supervises_a_real_source_and_stops_the_base_first(tmp_path):
    """`omniservo run --config`: a recorded image folder as the camera, a fake Pioneer on a pty as the robot.
    The folder runs out, the camera process exits: the launcher names it and stops the driver first."""
    import cv2

    from sim_hw.fake_pioneer import FakePioneer
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import load_scenario
    from sim_hw.world import DiffDriveWorld
    from vision.camera import load_calibration
    from vision.goal import save_goal

    sc = load_scenario("paper_section6")
    ren = OmniRenderer(sc.camera_path(), sc.scene())
    save_goal(tmp_path / "goal", ren.render((0.0, 0.0, math.pi / 2)), load_calibration(sc.camera_path()))
    frames = tmp_path / "frames"
    frames.mkdir()
    # 45 frames at the folder source's 15 Hz: 3 s. The launcher starts the camera once the vision process
    # and the driver run, so every frame reaches a vision process that is ready for it, however slowly the
    # other processes start (in CI once, with the camera started among them, all 120 of 8 s were spent)
    for i in range(45):
        cv2.imwrite(str(frames / f"{i:04d}.png"), ren.render((1.0, 1.0, math.pi / 2), i))
    link = tmp_path / "robot.tty"
    (tmp_path / "robot.yaml").write_text(
        f"base: pioneer3dx\nport: {link}\ncamera: frames\ngoal: goal\nout: runs\ntimeout: 60\n"
    )
    fake = FakePioneer(DiffDriveWorld(), "p3dx", symlink=str(link), log=lambda m: None).start()
    try:
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "omniservo",
                "run",
                "--config",
                str(tmp_path / "robot.yaml"),
                "--no-report",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
    finally:
        fake.stop()
    assert p.returncode == 1
    assert "process 'camera' exited with status 0" in p.stderr
    stop_lines = [ln.strip() for ln in p.stderr.splitlines() if ln.startswith("  ") and ": " in ln]
    assert stop_lines[0].startswith("driver: stopped")
    (run_dir,) = list((tmp_path / "runs").iterdir())
    log = read_log(run_dir / "run.mcap")
    assert not log.truncated
    assert 1 <= log.topics.get("camera/image", 0) <= 45  # frames are dropped, not queued, under congestion
    assert log.topics.get("vision/measurement", 0) >= 1
    assert any("connected: arcos" in m.decode().text for m in log.messages if m.topic == "log")
    assert "launch.yaml" in log.attachments and "goal.png" in log.attachments
