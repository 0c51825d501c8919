"""Integration: the driver (ArcosBase + DriverLoop) against sim_hw's fake Pioneer over a real pty and
TCP. The two sides share no protocol code; this checks they agree on the wire."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from robot_driver.arcos_base import ArcosBase
from robot_driver.base import BaseDisconnected
from robot_driver.driver import DriverLoop
from robot_driver.models import load_base_config
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.world import DiffDriveWorld, WorldConfig

CFG = load_base_config("pioneer3dx")


def _world():
    return DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))


def _drive(loop, seconds, u):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if u is not None:
            loop.command(*u)
        loop.step()
        time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_connect_drive_turn_and_close_against_the_fake(transport):
    world = _world()
    kw = {"pty": True} if transport == "pty" else {"tcp_port": 0}
    with FakePioneer(world, "p3dx", log=lambda m: None, **kw) as fp:
        url = fp.pty_path if transport == "pty" else f"socket://127.0.0.1:{fp.tcp_port}"
        base = ArcosBase(url, CFG)
        info = base.connect(timeout=10)
        assert (info.robot_class, info.subclass) == ("Pioneer", "p3dx") and info.name
        assert base.status.motors_enabled and fp.motors_enabled  # our ENABLE 1 did it
        assert base.config_packet is not None  # the fake answers CONFIG
        loop = DriverLoop(base, CFG.limits)
        _drive(loop, 1.5, (0.3, 0.0))
        loop.halt()
        _drive(loop, 1.0, None)
        o, w = base.odometry, world.odometry()
        assert o.x > 0.25 and abs(o.y) < 0.01
        assert o.x == pytest.approx(w.x, abs=0.005) and o.theta == pytest.approx(w.theta, abs=0.01)
        _drive(loop, 1.0, (0.0, 0.5))  # counter-clockwise
        loop.halt()
        _drive(loop, 1.0, None)
        o, w = base.odometry, world.odometry()
        assert o.theta > 0.3 and o.theta == pytest.approx(w.theta, abs=0.01)
        loop.shutdown()
        time.sleep(0.3)
        assert not fp.connected and not fp.motors_enabled
        assert base.parser.stats.bad_checksum == 0


@pytest.mark.slow
def test_corrupted_line_and_command_timeout_against_the_fake():
    world = _world()
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None,
                     faults={"corrupt_rate": 0.004, "direction": "tx", "seed": 3}) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits, cmd_timeout=0.5, reconnect=False)
        _drive(loop, 1.3, (0.3, 0.0))
        assert fp.status()["cmd_v"] > 0.25, (loop.last_error, base.stats)
        t_last = time.monotonic()
        while fp.status()["cmd_v"] != 0.0 and time.monotonic() - t_last < 2.0:
            loop.step()
            time.sleep(0.01)
        stopped_after = time.monotonic() - t_last
        loop.shutdown()
        assert stopped_after < 0.5 + 0.25  # the fake was told zero within cmd_timeout + margin
        st = base.parser.stats
        assert st.bad_checksum + st.bad_length + st.junk_bytes > 0 and base.sips > 10
        assert not math.isnan(base.status.battery_v)


@pytest.mark.slow
def test_usb_unplugged_and_back_reconnects_at_zero(tmp_path):
    world = _world()
    link = str(tmp_path / "ttyPioneer")
    faults = {"events": [{"at": 1.5, "action": "reopen_link"}]}
    with FakePioneer(world, "p3dx", symlink=link, log=lambda m: None, faults=faults) as fp:
        base = ArcosBase(link, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits, backoff_min=0.2, connect_timeout=3.0)
        events = []
        end = time.monotonic() + 6.0
        while time.monotonic() < end and "reconnected" not in events:
            if not events:
                loop.command(0.3, 0.0)  # the controller stops sending once the link is lost
            r = loop.step()
            if r.event:
                events.append(r.event)
            time.sleep(0.02)
        assert events[0].startswith("disconnected") and events[-1] == "reconnected", events
        _drive(loop, 0.5, None)
        assert fp.connected and fp.status()["cmd_v"] == 0.0  # nothing stale replayed
        assert fp.motors_enabled  # ENABLE 1 again after the reconnect
        loop.shutdown()


@pytest.mark.slow
def test_stop_button_is_reported_and_motors_stay_off():
    world = _world()
    faults = {"events": [{"at": 1.0, "action": "stop_button", "duration": 0.5}]}
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None, faults=faults) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits)
        seen = []
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            r = loop.step()
            seen.append(r.status)
            time.sleep(0.02)
        loop.shutdown()
    assert any(s.estop_pressed and not s.ready and "STOP button pressed" in s.faults for s in seen)
    last = seen[-1]
    assert not last.estop_pressed and not last.motors_enabled and not last.ready


def test_switches_to_38400_baud_when_config_offers_autobaud():
    with FakePioneer(_world(), "p3dx", pty=True, log=lambda m: None) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        try:
            assert base.config_packet["auto_baud"] == 2
            assert fp.status()["host_baud"] == 38400 and base.baudrate == 38400
            assert base.poll(0.5) and not base.warnings
        finally:
            base.close()


def test_vel2_wheel_speeds_agree_with_the_fake():
    import dataclasses

    cfg = dataclasses.replace(CFG, arcos=dataclasses.replace(CFG.arcos, velocity_command="vel2"))
    world = _world()
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None) as fp:
        base = ArcosBase(fp.pty_path, cfg)
        base.connect(timeout=10)
        loop = DriverLoop(base, cfg.limits)
        _drive(loop, 1.0, (0.2, 0.4))  # forward and counter-clockwise
        loop.halt()
        _drive(loop, 0.8, None)
        loop.shutdown()
        o, w = base.odometry, world.odometry()
    assert o.x > 0.05 and o.theta > 0.1 and o.y > 0.0  # curving to the left
    assert o.theta == pytest.approx(w.theta, abs=0.01) and o.x == pytest.approx(w.x, abs=0.005)


def test_a_base_that_stops_reading_times_out_the_write_and_close_returns(tmp_path):
    """The base hung (the fake's process SIGSTOPped): nothing reads the line. The driver's writes fill
    it, one times out after ``write_timeout`` and the link counts as lost; closing the port does not
    block either."""
    link = tmp_path / "ttyHung"
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniservo", "sim", "base", "pioneer", "--pty", str(link), "--quiet",
         "--status-period", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while not link.is_symlink() and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        base = ArcosBase(str(link), CFG)  # its default write_timeout
        base.connect(timeout=10)
        os.kill(proc.pid, signal.SIGSTOP)
        result: dict = {"n": 0}

        def drive() -> None:
            try:
                while result["n"] < 100_000:
                    base.send_velocity(0.1, 0.0)
                    result["n"] += 1
            except BaseDisconnected as e:
                result["error"] = str(e)
            base.close()
            result["closed"] = True

        t = threading.Thread(target=drive, daemon=True)
        t.start()
        t.join(20.0)
        assert not t.is_alive(), "the driver blocked on a line nobody reads"
        assert "write timed out" in result.get("error", ""), result
        assert result["n"] > 100  # the line took commands until it was full
        assert result.get("closed") and not base.connected
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
