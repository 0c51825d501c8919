"""The launcher: real node processes on a real bus; a dead or silent process is named, stop is ordered."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from omniservo.launcher import Launcher, ProcSpec

pytestmark = pytest.mark.slow


def _specs(tmp_path):
    return [
        ProcSpec("recorder", "omniservo.nodes.recorder_node", ["--out", str(tmp_path / "run.mcap")]),
        ProcSpec("controller", "omniservo.nodes.controller_node", ["--config", "robust"]),
    ]


def _wait_failure(la, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        f = la.check()
        if f is not None:
            return f, time.monotonic()
        time.sleep(0.02)
    return None, time.monotonic()


def test_a_killed_process_is_named_and_the_rest_stop_in_order(tmp_path):
    with Launcher("launch-kill", tmp_path, startup_timeout=60) as la:
        for s in _specs(tmp_path):
            la.start(s)
        assert la.wait_running() is None
        assert (tmp_path / "bus.txt").read_text().split() == [la.endpoint, "launch-kill"]
        assert la.check() is None
        os.kill(la.procs["controller"].popen.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        failure, t_seen = _wait_failure(la, 5.0)
        assert failure is not None and failure.process == "controller"
        assert "SIGKILL" in failure.reason
        assert t_seen - t_kill < 1.0
        lines = la.stop(str(failure))
    assert lines[0].startswith("controller: already exited")
    assert lines[-1].startswith("recorder: stopped")  # the recorder last, by SIGTERM, cleanly
    assert la.procs["recorder"].popen.returncode == 0


def test_a_process_that_stops_publishing_is_a_failure(tmp_path):
    with Launcher("launch-stall", tmp_path, startup_timeout=60, heartbeat_timeout=1.0) as la:
        for s in _specs(tmp_path):
            la.start(s)
        assert la.wait_running() is None
        pid = la.procs["controller"].popen.pid
        os.kill(pid, signal.SIGSTOP)  # alive, but silent
        try:
            failure, _ = _wait_failure(la, 5.0)
        finally:
            os.kill(pid, signal.SIGCONT)
        assert failure is not None and failure.process == "controller"
        assert "stopped publishing" in failure.reason
        la.stop(str(failure))
    assert la.procs["controller"].popen.returncode == 0  # SIGTERM after SIGCONT: an orderly exit


def test_a_process_that_cannot_start_is_reported_with_its_log(tmp_path):
    with Launcher("launch-bad", tmp_path, startup_timeout=30) as la:
        la.start(ProcSpec("controller", "omniservo.nodes.controller_node", ["--config", "no_such_config"]))
        failure = la.wait_running()
        la.stop()
    assert failure is not None and failure.process == "controller"
    assert "exited with status 1" in failure.reason
    assert "no_such_config" in failure.log_tail


def test_launch_file_errors_name_the_file_and_the_field(tmp_path):
    from omniservo.commands.run import LaunchError, load_launch

    goal = tmp_path / "goal"
    goal.mkdir()
    f = tmp_path / "robot.yaml"
    f.write_text("base: pioneer3dx\ncamera: /dev/video0\ngoal: goal\nspeed: 3\n")
    with pytest.raises(LaunchError, match=r"robot\.yaml: unknown field\(s\) speed"):
        load_launch(f)
    f.write_text("base: pioneer3dx\ngoal: goal\n")
    with pytest.raises(LaunchError, match="field 'camera' is missing"):
        load_launch(f)
    f.write_text("base: pioneer3dx\ncamera: /dev/video0\ngoal: goal\ncmd_timeout: -1\n")
    with pytest.raises(LaunchError, match="cmd_timeout"):
        load_launch(f)
    f.write_text("base: pioneer3dx\ncamera: /dev/video0\ngoal: goal\nout: runs\n")
    cfg = load_launch(f)
    assert cfg["goal"] == str(tmp_path / "goal") and cfg["out"] == str(tmp_path / "runs")
    assert cfg["controller"] == "robust" and cfg["cmd_timeout"] == 0.5


def test_sim_refuses_a_start_inside_a_wall(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    p = subprocess.run(
        [sys.executable, "-m", "omniservo", "sim", "--start", "20", "0", "0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
        timeout=120,
    )
    assert p.returncode == 2
    assert "--start (20.0, 0.0, 0.0): not free floor" in p.stderr
    p = subprocess.run(
        [sys.executable, "-m", "omniservo", "sim", "--scenario", "no_such_scenario"],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
        timeout=120,
    )
    assert p.returncode == 2 and "no_such_scenario" in p.stderr


def test_the_recorder_runs_before_anything_that_publishes_starts(tmp_path):
    """``start_all`` starts the recorder first and waits until it has subscribed: the log of a run begins
    with the run, even when a camera streams from its first moment."""
    with Launcher("launch-order", tmp_path, startup_timeout=60) as la:
        specs = list(reversed(_specs(tmp_path)))  # the controller listed first on purpose
        assert la.start_all(specs) is None
        rec, ctrl = la.procs["recorder"], la.procs["controller"]
        assert rec.started < ctrl.started
        # the recorder said "running" (it had subscribed) before the controller was even started
        assert rec.running and ctrl.running
        assert rec.running_at is not None and rec.running_at <= ctrl.started
        la.stop()


def test_a_real_camera_starts_once_the_processes_that_use_its_frames_run(tmp_path):
    """A recorded folder streams from its first moment: ``start_all`` starts the camera last, after the
    vision side (here the controller) reports running, so no frame is spent before anyone listens."""
    import cv2
    import numpy as np

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((8, 8), 40 * i, np.uint8))
    cam = ProcSpec("camera", "omniservo.nodes.camera_node", ["--source", str(frames), "--fps", "1"])
    with Launcher("launch-camera", tmp_path, startup_timeout=60) as la:
        assert la.start_all([cam, *_specs(tmp_path)]) is None
        rec, ctrl, camera = la.procs["recorder"], la.procs["controller"], la.procs["camera"]
        assert ctrl.running_at is not None and ctrl.running_at <= camera.started
        assert rec.running_at is not None and rec.running_at <= ctrl.started
        la.stop()


def test_a_process_can_be_given_its_own_bus_configuration(tmp_path):
    from omniservo.bus import BusConfig

    with Launcher("launch-client", tmp_path) as la:
        default = la.node_args(ProcSpec("controller", "omniservo.nodes.controller_node"))
        assert default[default.index("--connect") + 1] == la.endpoint and "--listen" in default
        client = BusConfig(run_id="launch-client", listen=(), connect=("tcp/127.0.0.1:9",), mode="client")
        args = la.node_args(ProcSpec("driver", "omniservo.nodes.driver_node", bus=client))
        assert args == ["--run-id", "launch-client", "--bus-mode", "client", "--connect", "tcp/127.0.0.1:9"]
        other = BusConfig(run_id="another-run", connect=(la.endpoint,))
        with pytest.raises(ValueError, match="another-run"):
            la.node_args(ProcSpec("driver", "omniservo.nodes.driver_node", bus=other))


def test_a_restarted_launcher_session_is_not_taken_for_silent_processes(tmp_path):
    """The launcher's session (the peer every node dials) is down for 3 s, longer than the heartbeat
    timeout: no process is reported silent; the nodes dial it again by themselves, their heartbeats
    arrive on the same endpoint within a second of its return, and a process that really goes silent
    afterwards is still caught."""
    with Launcher("launch-rebus", tmp_path, startup_timeout=60, heartbeat_timeout=2.5) as la:
        for s in _specs(tmp_path):
            la.start(s)
        assert la.wait_running() is None
        endpoint = la.endpoint
        seen = []
        done = threading.Event()

        def watch():
            while not done.is_set():
                seen.append(la.check())
                time.sleep(0.05)

        th = threading.Thread(target=watch, daemon=True)
        th.start()
        down = la.restart_bus(pause=3.0)
        t_back = time.monotonic()
        time.sleep(1.0)
        done.set()
        th.join(2.0)
        assert down >= 3.0 and la.endpoint == endpoint
        assert all(f is None for f in seen), [f for f in seen if f is not None]
        for name in ("recorder", "controller"):
            hb = la.procs[name].last_heartbeat
            assert hb is not None and hb > t_back, f"{name}: no heartbeat since the session came back"
        pid = la.procs["controller"].popen.pid
        os.kill(pid, signal.SIGSTOP)
        try:
            failure, _ = _wait_failure(la, 6.0)
        finally:
            os.kill(pid, signal.SIGCONT)
        assert failure is not None and failure.process == "controller"
        assert "stopped publishing" in failure.reason
        la.stop(str(failure))
    assert la.procs["recorder"].popen.returncode == 0


def test_a_driver_still_connecting_to_its_base_is_waited_for_past_the_startup_timeout(tmp_path):
    """A MAVLink vehicle that has just been switched on may need its arming timeout (90 s) before the
    driver runs: a driver that heartbeats "connecting" is not failed by the launcher's startup timeout;
    its own connect timeout ends the wait, with its own reason."""
    with Launcher("launch-connecting", tmp_path, startup_timeout=60.0) as la:
        la.start(ProcSpec("driver", "omniservo.nodes.driver_node",
                          ["--base", "pioneer3dx", "--port", str(tmp_path / "no_such_tty"),
                           "--connect-timeout", "6"]))
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # the process is up (a slow machine takes seconds for that)
            hb = la.procs["driver"].heartbeat
            if hb is not None and hb.state == "connecting":
                break
            time.sleep(0.05)
        assert hb is not None and hb.state == "connecting"
        la.startup_timeout = 0.5  # it is past its startup time now, and still connecting
        t0 = time.monotonic()
        f = la.wait_running(timeout=0.5)
        took = time.monotonic() - t0
    assert f is not None and f.process == "driver"
    assert "did not report running" not in f.reason, f
    assert "cannot connect to the base within 6 s" in f.log_tail and "no such device" in f.log_tail
    assert took > 0.5  # waited for the driver's own deadline, not the startup timeout
