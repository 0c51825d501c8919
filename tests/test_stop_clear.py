"""``omniservo stop --clear``: the command sends the guard clear (an estop message with engage false) on
the run's bus; without --clear it still sends the e-stop."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from omniservo import messages as M
from omniservo.bus import free_port, open_bus


@pytest.mark.slow
@pytest.mark.parametrize("clear", [True, False])
def test_stop_clear_sends_engage_false(clear):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    bus = open_bus("clearrun", listen=[ep])
    got: list[M.EStop] = []
    ev = threading.Event()

    def on(_t, m):
        got.append(m)
        ev.set()

    bus.subscribe_messages("estop", on)
    try:
        cmd = [sys.executable, "-m", "omniservo", "stop", "--connect", ep, "--run-id", "clearrun",
               "--reason", "box moved"] + (["--clear"] if clear else [])
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            ev.wait(0.1)
    finally:
        bus.close()
    assert got and all(m.engage is (not clear) for m in got)
    assert got[0].reason == "box moved"
    assert ("guard clear sent" in p.stdout) is clear


@pytest.mark.parametrize("flag", [True, False])
def test_sim_no_guard_reaches_the_driver_command_line(monkeypatch, tmp_path, flag):
    """``omniservo sim --no-guard`` is passed on to the driver process (and only with the flag)."""
    from omniservo import cli, sil

    seen = {}

    def fake_run(self):
        seen["driver"] = next(s for s in self.specs() if s.name == "driver").args
        return {"reached": True, "failure": None, "outcome": "done", "phase": "done", "scenario": "x",
                "base": "pioneer", "start": [0, 0, 0], "final_pose": None, "final_position_error_m": 0.0,
                "final_heading_error_deg": 0.0, "time_s": 0.0, "path_length_m": 0.0, "frames_processed": 0,
                "frames_dropped": 0, "frames_rendered": 0, "commands_sent": 0, "log": "-"}

    monkeypatch.setattr(sil.SilRun, "run", fake_run)
    argv = ["sim", "--scenario", "obstacle_box", "--out", str(tmp_path), "--no-report"]
    assert cli.main(argv + (["--no-guard"] if flag else [])) == 0
    assert ("--no-guard" in seen["driver"]) is flag
