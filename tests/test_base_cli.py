"""``omniservo base check`` / ``drive`` against the in-test ARCOS server over a real pty and TCP, and
the one-line errors for a wrong port, a wrong baud (garbage bytes), a silent device and a device that
speaks MAVLink; against sim_hw's fake rover from power-on: the check that never arms, --wait,
--arm-timeout, the progress lines, the pilot taking the vehicle while driving."""

from __future__ import annotations

import json
import math
import os
import random
import re
import subprocess
import sys
import threading
import time

import pytest
from test_arcos_link import MiniArcos

from omniservo.cli import main


def _run(capsys, *argv):
    code = main(["base", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_check_json_over_pty(capsys):
    with MiniArcos("pty") as srv:
        code, out, err = _run(capsys, "check", "--base", "pioneer3dx", "--port", srv.url, "--json")
    assert code == 0, err
    r = json.loads(out)
    assert (r["protocol"], r["name"], r["class"], r["subclass"]) == ("arcos", "MiniArcos", "Pioneer", "p3dx")
    assert r["battery_v"] == pytest.approx(12.8) and r["motors_enabled"] is True
    assert r["pose"] == pytest.approx([0.0, 0.0, 0.0])
    assert "serial=TEST42" in r["firmware"]
    assert 2 in srv.names()  # disconnected cleanly with CLOSE


def test_check_text_over_tcp(capsys):
    with MiniArcos("tcp", subclass="p2de", dist=0.969) as srv:
        code, out, err = _run(capsys, "check", "--base", "pioneer2de", "--port", srv.url)
    assert code == 0, err
    assert "subclass     p2de" in out and "battery      12.8 V" in out and "motors       enabled" in out


def test_drive_json_moves_forward_and_stops(capsys):
    # MiniArcos has no sonar ring: driving it needs the guard off (see the guard's tests below)
    with MiniArcos("pty") as srv:
        code, out, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", srv.url, "--u1", "0.2",
                              "--u2", "0", "--seconds", "1.0", "--json", "--no-guard")
        # the command has closed the port: the server reads the last bytes (the stop, then CLOSE) when
        # it gets a core, which on a loaded machine can be later than any fixed sleep
        deadline = time.monotonic() + 10.0
        while (srv.vel != 0.0 or srv.open) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert srv.vel == 0.0 and not srv.open
    assert code == 0, err
    assert "warning: obstacle guard OFF (--no-guard): nothing stops the robot" in err
    r = json.loads(out)
    assert r["guard"] == {"enabled": False}
    assert r["pose_before"] == pytest.approx([0.0, 0.0, 0.0])
    dx = r["pose_after"][0] - r["pose_before"][0]
    # ramp at 0.3 m/s² to 0.2 m/s, 1 s: between 0.1 and 0.2 m; no turn
    assert 0.08 < dx < 0.21 and abs(r["pose_after"][2]) < 1e-9
    assert max(a for _, a in srv.commands(11)) == 200  # never above the asked speed


def test_drive_is_limited_by_the_base_config(capsys):
    with MiniArcos("pty") as srv:
        code, _, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", srv.url, "--u1", "5",
                            "--u2", "-9", "--seconds", "0.5", "--json", "--no-guard")
        rv = [a for _, a in srv.commands(21)]
    assert code == 0 and "limited" in err
    assert min(rv) >= -100  # 100 deg/s: the configured max_w


@pytest.mark.parametrize("args", [("--u1", "nan"), ("--seconds", "-1")])
def test_drive_refuses_bad_numbers(capsys, args):
    argv = dict(zip(["--u1", "--u2", "--seconds"], ["0.1", "0", "1"], strict=True))
    argv[args[0]] = args[1]
    flat = [x for kv in argv.items() for x in kv]
    code, _, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", "/dev/null", *flat)
    assert code == 1 and err.count("\n") == 1 and "error:" in err


def _one_line_error(capsys, *argv):
    code, out, err = _run(capsys, *argv)
    assert code == 1 and out == "" and err.count("\n") == 1 and err.startswith("omniservo base ")
    return err


def test_wrong_port(capsys):
    err = _one_line_error(capsys, "check", "--base", "pioneer3dx", "--port", "/dev/ttyNOPE9")
    assert "cannot open /dev/ttyNOPE9" in err


def test_unknown_config(capsys):
    err = _one_line_error(capsys, "check", "--base", "pioneer9zz", "--port", "/dev/null")
    assert "pioneer9zz" in err and "pioneer3dx" in err  # names what is known


class _Talker:
    """Writes ``chunk()`` to a pty master every 20 ms (garbage at a wrong baud, MAVLink, ...)."""

    def __init__(self, chunk):
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self._chunk = chunk
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.wait(0.02):
            try:
                os.write(self.master, self._chunk())
            except OSError:
                return

    def close(self):
        self._stop.set()
        self._t.join(1)
        os.close(self.master)
        os.close(self.slave)


def test_silent_device(capsys):
    t = _Talker(lambda: b"")
    try:
        err = _one_line_error(capsys, "check", "--base", "pioneer3dx", "--port", t.path, "--timeout", "1.2")
    finally:
        t.close()
    assert "no answer from" in err


def test_wrong_baud_gives_garbage(capsys):
    rng = random.Random(3)
    # what a 9600-baud SIP stream looks like when read at another rate: bytes, never a valid frame. No
    # 0xFA (ARCOS), 0xFD or 0xFE (MAVLink start bytes) among them, so however many bytes arrive before the
    # timeout on a loaded machine, no chance frame of either protocol can be in them (what the sniffer does
    # with chance frames is tested on its own below).
    t = _Talker(lambda: bytes(rng.choice([0x00, 0x80, 0xF8, 0x1E, 0xE0, 0x78, 0x06]) for _ in range(12)))
    try:
        err = _one_line_error(capsys, "check", "--base", "pioneer3dx", "--port", t.path, "--timeout", "1.2",
                              "--baud", "38400")
    finally:
        t.close()
    assert "no valid ARCOS packet" in err and "wrong baud rate" in err and "38400" in err


def test_sniffer_needs_more_than_one_chance_frame():
    """One CRC-valid MAVLink frame in noise is what a Pioneer at the wrong baud rate can produce: not
    enough to name the protocol; two from the same system are."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mav

    from robot_driver.arcos_base import sniff_protocol

    m = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    hb = m.heartbeat_encode(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0).pack(m)
    other = mav.MAVLink(None, srcSystem=9, srcComponent=3)
    hb2 = other.heartbeat_encode(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_GENERIC, 0, 0, 0).pack(other)
    noise = bytes(random.Random(5).randrange(256) for _ in range(3000))
    assert sniff_protocol(noise[:1500] + hb + noise[1500:]) is None
    assert sniff_protocol(noise[:1000] + hb + noise[1000:2000] + hb2 + noise[2000:]) is None  # two senders
    assert sniff_protocol(noise[:1000] + hb + noise[1000:2000] + hb + noise[2000:]) == "MAVLink"
    # repeated noise that frames as messages of an unknown id (which have no CRC seed to check) from
    # one "sender": not MAVLink either
    assert sniff_protocol(b"\xfe\x09" * 20) is None


def test_device_speaking_mavlink(capsys):
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mav

    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = m.heartbeat_encode(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0).pack(m)
    t = _Talker(lambda: hb)
    try:
        err = _one_line_error(capsys, "check", "--base", "pioneer3dx", "--port", t.path, "--timeout", "1.2")
    finally:
        t.close()
    assert "speaks MAVLink, not ARCOS" in err


def test_console_command_runs_as_a_process():
    with MiniArcos("tcp") as srv:
        p = subprocess.run([sys.executable, "-m", "omniservo", "base", "check", "--base", "pioneer3dx",
                            "--port", srv.url, "--json"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["subclass"] == "p3dx" and math.isfinite(r["battery_v"])


def test_sigint_during_drive_stops_the_base_before_exit():
    import signal

    with MiniArcos("tcp") as srv:
        p = subprocess.Popen([sys.executable, "-m", "omniservo", "base", "drive", "--base", "pioneer3dx",
                              "--port", srv.url, "--u1", "0.3", "--u2", "0", "--seconds", "30", "--json",
                              "--no-guard"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 20
        while srv.vel <= 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.vel > 0
        t_sig = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
        deadline = time.monotonic() + 10.0  # the server reads the last bytes when it gets a core
        while srv.open and time.monotonic() < deadline:
            time.sleep(0.02)
        zero = [t for t, a in srv.commands(11) if a == 0 and t > t_sig]
        assert p.returncode == 130, err
        assert zero and zero[0] - t_sig < 0.5  # VEL 0 went out promptly
        assert srv.names()[-2:] == [4, 2] and not srv.open  # ENABLE 0, CLOSE
        assert json.loads(out)["interrupted"] is True


def _rover():
    from sim_hw.fake_rover import FakeRover
    from sim_hw.world import DiffDriveWorld, WorldConfig

    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    return FakeRover(world, tcp_port=0, ready_delay=0.2, log=lambda m: None)


@pytest.mark.slow
def test_mavlink_base_goes_through_the_same_command(capsys):
    with _rover() as rv:
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "check", "--base", "ardurover", "--port", port, "--json")
        assert code == 0, err
        r = json.loads(out)
        assert r["protocol"] == "mavlink" and len(r["pose"]) == 3
        code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", port, "--u1", "0.3",
                              "--u2", "0", "--seconds", "1.0", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["pose_after"][0] - r["pose_before"][0] > 0.05


def _booting_rover(**boot):
    from sim_hw.fake_rover import FakeRover, RoverBoot
    from sim_hw.world import DiffDriveWorld, WorldConfig

    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    return FakeRover(world, tcp_port=0, boot=RoverBoot(**boot), log=lambda m: None)


def _phases(err: str) -> list[str]:
    """The phases of the progress lines ("omniservo base drive: [  1.2 s] pre-arm wait (1/90 s): ...")."""
    out = []
    for line in err.splitlines():
        if "] " in line and line.startswith("omniservo base "):
            out.append(line.split("] ", 1)[1].split(" (")[0].split(":")[0])
    return out


@pytest.mark.slow
def test_mavlink_check_says_why_it_is_not_armable_without_arming_then_waits_until_it_is(capsys):
    # no INITIALISING phase here: the vehicle is found in MANUAL, the mode check puts it back in
    with _booting_rover(initialising_s=0.0, manual_arm_s=0.5, prearm_s=5.0, prearm_report_s=30.0) as rv:
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "check", "--base", "ardurover", "--port", port, "--json")
        assert code == 1, err
        r = json.loads(out)
        assert r["armable"] is False and r["motors_enabled"] is False and r["prearm_check"] is False
        assert "AHRS: waiting for home" in r["arm_blockers"]
        assert r["ekf"].startswith("attitude, velocity; no horizontal position")
        assert err.splitlines()[-1].startswith("omniservo base check: vehicle not armable in GUIDED now: ")
        assert {"link", "vehicle found", "telemetry", "pre-arm wait"} <= set(_phases(err))
        code, out, err = _run(capsys, "check", "--base", "ardurover", "--port", port, "--wait",
                              "--arm-timeout", "20")
        assert code == 0, err
        assert "armable      yes" in out and "EKF          attitude, velocity, position (absolute)" in out
        assert "/20 s)" in err  # waited in the pre-arm phase, within --arm-timeout
        assert rv.arm_events == []  # checked twice, never armed
        assert rv.mode == 0  # and left in the mode it was found in (MANUAL)
        assert [who for *_, who in rv.mode_changes] == ["gcs"] * 4  # GUIDED, back, GUIDED, back


@pytest.mark.slow
def test_mavlink_drive_from_power_on_waits_to_arm_with_progress_and_arm_timeout(capsys):
    with _booting_rover(initialising_s=0.5, manual_arm_s=0.8, prearm_s=2.0, prearm_report_s=30.0) as rv:
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", port, "--u1", "0.3", "--u2",
                              "0", "--seconds", "1.0", "--arm-timeout", "30", "--json")
        assert code == 0, err
        r = json.loads(out)
        assert r["pose_after"][0] - r["pose_before"][0] > 0.05
        assert [m for _, m in rv.arm_events] == [15]  # armed once, in GUIDED
        phases = _phases(err)
        assert phases[0] == "link" and phases[-1] == "armed" and "pre-arm wait" in phases
        assert "(0/30 s)" in err  # the pre-arm wait's own budget, from --arm-timeout


@pytest.mark.slow
def test_mavlink_drive_arm_timeout_names_the_reason(capsys):
    with _booting_rover(initialising_s=0.2, manual_arm_s=0.3, prearm_s=300.0, prearm_report_s=30.0) as rv:
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", port, "--u1", "0.3",
                              "--u2", "0", "--seconds", "1", "--arm-timeout", "2.5")
        assert code == 1 and out == ""
        last = err.splitlines()[-1]
        assert last.startswith("omniservo base drive: error: ") and "within 2.5 s of pre-arm wait" in last
        assert re.search(r"vehicle says: .*AHRS: (waiting for home|not using configured AHRS type)", last)
        assert "EKF: attitude, velocity; no horizontal position" in last and "--arm-timeout" in last
        assert rv.arm_events == [] and not rv.armed


@pytest.mark.slow
def test_mavlink_drive_stops_when_the_pilot_takes_the_vehicle(capsys):
    with _booting_rover(initialising_s=0.0, manual_arm_s=0.0, prearm_s=0.2, prearm_report_s=30.0) as rv:

        def pilot() -> None:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not (rv.armed and len(rv.setpoints) > 10):
                time.sleep(0.02)
            rv.pilot_set_mode("MANUAL")

        th = threading.Thread(target=pilot, daemon=True)
        th.start()
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", port, "--u1", "0.3",
                              "--u2", "0", "--seconds", "20")
        th.join(5)
        assert code == 1, err
        last = err.splitlines()[-1]
        assert "stopped commanding after" in last and "left GUIDED while armed: now MANUAL" in last
        assert rv.armed and rv.mode == 0  # left to the pilot, armed: not disarmed behind the pilot's back


def test_arm_timeout_is_checked_and_said_to_be_mavlink_only(capsys):
    code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", "udpin:127.0.0.1:1", "--u1", "0",
                          "--u2", "0", "--seconds", "1", "--arm-timeout", "-1")
    assert code == 1 and "--arm-timeout must be in (0, 3600] s" in err
    with MiniArcos("pty") as srv:
        code, out, err = _run(capsys, "check", "--base", "pioneer3dx", "--port", srv.url,
                              "--arm-timeout", "5", "--wait")
    assert code == 0 and "--arm-timeout applies to MAVLink bases only" in err
    assert "--wait applies to MAVLink bases only" in err


# ------------------------------------------------------------------ the obstacle guard through the command


def test_drive_without_sonar_readings_is_blocked_and_never_moves(capsys):
    """MiniArcos sends SIPs without sonar readings: with the guard on, every sonar is stale, so the drive
    does not start, says why, and exits 3."""
    with MiniArcos("pty") as srv:
        code, out, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", srv.url, "--u1", "0.2",
                              "--u2", "0", "--seconds", "1.0", "--json")
        vel = [a for _, a in srv.commands(11)]
    assert code == 3, err
    last = err.splitlines()[-1]
    assert last.startswith("omniservo base drive: blocked by the obstacle guard after 0.0 s of 1 s: ")
    assert "no reading from sonar0" in last and "stale sensors are blocked" in last
    assert not any(v for v in vel if v)  # never a non-zero VEL
    r = json.loads(out)
    assert r["guard"]["blocked"] is True and r["sensors"]["front"]["range_m"] is None


def _pioneer(obstacles=None, **kw):
    from sim_hw.fake_pioneer import FakePioneer
    from sim_hw.world import DiffDriveWorld, WorldConfig

    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    return FakePioneer(world, "p3dx", pty=True, log=lambda m: None, obstacles=obstacles, **kw), world


ROOM = (-4.0, 4.0, -4.0, 4.0)


@pytest.mark.slow
def test_check_shows_the_nearest_reading_per_side_and_what_the_guard_allows(capsys):
    from sim_hw import sonar as sn

    box = (0.21 + 0.08, 0.7, -0.4, 0.4)  # 8 cm ahead of the front edge: inside the 10 cm stop zone
    fp, _ = _pioneer(sn.Obstacles(room=ROOM, boxes=[box]))
    with fp:
        code, out, err = _run(capsys, "check", "--base", "pioneer3dx", "--port", fp.pty_path, "--json")
        assert code == 0, err
        r = json.loads(out)
        code, text, _ = _run(capsys, "check", "--base", "pioneer3dx", "--port", fp.pty_path)
    front = r["sensors"]["front"]
    assert front["echo"] and front["sensor"] in ("sonar3", "sonar4") and front["range_m"] < 0.2
    assert r["sensors"]["rear"]["range_m"] > 3.0 and r["sensors"]["left"]["range_m"] > 0.2
    g = r["guard"]
    assert g["enabled"] and g["forward"].startswith("stopped: stop zone") and g["backward"] == "free"
    assert g["stale"] == [] and g["invalid"] == 0 and g["readings"] >= 16 and g["nearest_m"] < 0.1
    assert code == 0 and "sensors      front 0.1" in text
    assert "guard        forward stopped: stop zone" in text


@pytest.mark.slow
def test_drive_into_a_box_is_stopped_by_the_guard_says_so_and_exits_3(capsys):
    from sim_hw import sonar as sn

    box = (1.0, 1.4, -0.5, 0.5)
    fp, world = _pioneer(sn.Obstacles(room=ROOM, boxes=[box]))
    with fp:
        code, out, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", fp.pty_path, "--u1", "0.5",
                              "--u2", "0", "--seconds", "20", "--json")
        contacts = fp.contacts
    assert code == 3, err
    last = err.splitlines()[-1]
    assert last.startswith("omniservo base drive: blocked by the obstacle guard after ") and "of 20 s" in last
    assert "stopped: stop zone" in last
    r = json.loads(out)
    g = r["guard"]
    assert g["blocked"] and g["states"]["slowing"] > 0.5 and "stopped" in g["states"]
    assert contacts == 0
    left = box[0] - (world.true_pose.x + 0.21)
    assert 0.08 <= left < 0.5, left  # the stop margin (10 cm), less the ground truth's noise
    assert r["pose_after"][0] > 0.4  # it did drive up to the box


@pytest.mark.slow
def test_drive_in_open_space_reports_the_guard_free_and_a_bumper_hit_latches_and_blocks(capsys):
    from sim_hw import sonar as sn

    fp, _ = _pioneer(sn.Obstacles(room=ROOM))
    with fp:
        code, out, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", fp.pty_path, "--u1", "0.2",
                              "--u2", "0", "--seconds", "1.5", "--json")
        assert code == 0, err
        g = json.loads(out)["guard"]
        assert g == {**g, "enabled": True, "blocked": False, "reason": "", "latched": False}
        assert set(g["states"]) == {"free"} and g["states"]["free"] > 1.0
    # a bumper pressed 1.5 s after the fake starts (the fault of sim_hw.faults) while driving
    fp, world = _pioneer(sn.Obstacles(room=ROOM), faults={"events": [
        {"at": 1.5, "action": "bump", "front": 4, "duration": 0.3}]})
    with fp:
        code, out, err = _run(capsys, "drive", "--base", "pioneer3dx", "--port", fp.pty_path, "--u1", "0.2",
                              "--u2", "0", "--seconds", "20", "--json")
    assert code == 3, err
    assert "latched: bumper front 0x04" in err.splitlines()[-1]
    g = json.loads(out)["guard"]
    assert g["blocked"] and g["latched"] and "latched" in g["states"]


def _rover_with(obstacles):
    from sim_hw.fake_rover import FakeRover
    from sim_hw.world import DiffDriveWorld, WorldConfig

    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    return FakeRover(world, tcp_port=0, ready_delay=0.2, log=lambda m: None, obstacles=obstacles), world


@pytest.mark.slow
def test_mavlink_check_shows_the_rangefinder_and_scan_and_drive_into_a_box_is_blocked(capsys):
    from sim_hw import sonar as sn

    box = (1.25, 1.6, -0.6, 0.6)  # 1.0 m from the rover's front edge
    rv, world = _rover_with(sn.Obstacles(room=(-6, 6, -6, 6), boxes=[box]))
    with rv:
        port = f"tcp:127.0.0.1:{rv.tcp_port}"
        code, out, err = _run(capsys, "check", "--base", "ardurover", "--port", port, "--json")
        assert code == 0, err
        r = json.loads(out)
        front = r["sensors"]["front"]
        assert front["sensor"] in ("rangefinder0", "sector0", "sector1", "sector71")
        assert front["range_m"] < 1.3
        assert r["guard"]["forward"] == "free" and r["guard"]["stale"] == [] and r["sensor_errors"] == 0
        assert r["sensors"]["rear"] is None  # the rover's file has no sensor looking back
        code, out, err = _run(capsys, "drive", "--base", "ardurover", "--port", port, "--u1", "1.0",
                              "--u2", "0", "--seconds", "20", "--json")
        contacts = rv.contacts
    assert code == 3, err
    assert "blocked by the obstacle guard" in err.splitlines()[-1] and "stop zone" in err.splitlines()[-1]
    assert contacts == 0
    left = box[0] - (world.true_pose.x + 0.25)
    assert 0.13 <= left < 0.6, left  # the rover's stop margin is 15 cm
