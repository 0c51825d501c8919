"""MavlinkBase against sim_hw's fake ArduPilot Rover (written independently, its own vehicle logic),
over a real UDP socket and a pseudo-terminal: connect through the not-ready-yet arming refusals,
drive and compare the odometry with the simulated world, the GCS failsafe to HOLD, signing, close;
from power-on with the boot modelled (the reset to MANUAL, the pre-arm wait, its reasons), and the
pilot's switch to MANUAL while armed."""

from __future__ import annotations

import math
import time

import pytest
from waits import wait_for

from robot_driver.base import BaseError
from robot_driver.mavlink import MavlinkBase
from sim_hw.fake_rover import FakeRover, RoverBoot
from sim_hw.world import DiffDriveWorld, WorldConfig

KEY = bytes(range(100, 132))


def world() -> DiffDriveWorld:
    return DiffDriveWorld(
        WorldConfig(
            slip_std=0.0,
            encoder_noise_std=0.0,
            max_acc_v=2.0,
            max_dec_v=2.0,
            max_acc_w=4.0,
            max_dec_w=4.0,
            start_pose=(1.0, 2.0, 0.7),
        )
    )


def drive(base: MavlinkBase, u1: float, u2: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        base.send_velocity(u1, u2)
        base.poll(timeout=base.keepalive_period)


def wait_read(rover: FakeRover, base: MavlinkBase, timeout: float = 10.0) -> None:
    """Until the fake has read and handled every message the base has sent so far."""
    sent = base._mav.total_packets_sent
    wait_for(lambda: rover.status()["frames"] >= sent, timeout, f"the fake to read the {sent} messages sent")


@pytest.mark.slow
@pytest.mark.parametrize("link", ["udp", "pty"])
def test_drive_the_fake_rover(link: str) -> None:
    w = world()
    kw = {"udp_port": 0} if link == "udp" else {"pty": True}
    with FakeRover(w, ready_delay=0.8, log=lambda m: None, **kw) as rover:
        url = f"udpout:127.0.0.1:{rover.udp_port}" if link == "udp" else rover.pty_path
        base = MavlinkBase(url, arm_retry_period=0.2, ack_timeout=0.5)
        try:
            info = base.connect(timeout=8.0)
            assert (info.robot_class, info.subclass) == ("GROUND_ROVER", "ARDUPILOTMEGA")
            assert info.firmware.startswith("4.7.0")
            assert rover.armed and rover.mode == 15
            assert base.status.ready and base.status.battery_v == pytest.approx(12.6)
            drive(base, 0.4, 0.5, 2.0)  # forward and counter-clockwise
            base.stop()
            drive(base, 0.0, 0.0, 0.6)
            o = base.odometry
            ox, oy, oth = w.odometry()  # the rover's own frame: starts at 0, x forward, CCW positive
            assert o is not None and o.x > 0.3 and o.y > 0.05 and o.theta > 0.4  # it went left, turned CCW
            assert (o.x, o.y) == pytest.approx((ox, oy), abs=0.03)
            assert math.remainder(o.theta - oth, 2 * math.pi) == pytest.approx(0.0, abs=0.03)
            assert abs(o.v) < 0.05 and abs(o.w) < 0.05
        finally:
            base.close()
        assert not rover.armed


@pytest.mark.slow
def test_fake_rover_gcs_failsafe_to_hold_is_reported() -> None:
    with FakeRover(
        world(),
        udp_port=0,
        ready_delay=0.0,
        gcs_failsafe=True,
        fs_gcs_timeout=2.0,
        fs_timeout=0.3,
        signing_key=KEY,
        log=lambda m: None,
    ) as rover:
        base = MavlinkBase(f"udpout:127.0.0.1:{rover.udp_port}", signing_key=KEY, arm_retry_period=0.2)
        try:
            base.connect(timeout=5.0)
            drive(base, 0.3, 0.0, 0.5)
            assert base.status.ready and base.rx_errors == 0
            time.sleep(2.6)  # the owner loop stalls: no heartbeats → the vehicle's GCS failsafe
            drive(base, 0.3, 0.0, 0.5)
            s = base.status
            assert rover.mode == 4 and "Failsafe: GCS" in rover.statustexts
            assert not s.ready and s.mode == "HOLD" and any("left GUIDED" in f for f in s.faults)
            # the reason, as the vehicle gave it just before it switched
            assert any("now HOLD" in f and "vehicle said: 'Failsafe: GCS'" in f for f in s.faults), s.faults
            assert rover.mode == 4  # and it stays there: the driver does not fight the failsafe
        finally:
            base.close()
        assert rover.armed and rover.mode == 4  # left to the failsafe: not disarmed behind its back


# ---------------------------------------------------------------------------------------------------
# From power-on, with the boot modelled (INITIALISING, the reset to MANUAL, the pre-arm wait)

GUIDED, MANUAL = 15, 0
#: a boot like the real one (SITL_BOOT: 1.3 s, 25 s, 41 s), shortened so a test takes seconds
SHORT_BOOT = RoverBoot(initialising_s=0.8, manual_arm_s=1.0, prearm_s=2.5, prearm_report_s=1.0)


@pytest.mark.slow
def test_a_driver_started_at_power_on_arms_in_guided_after_the_prearm_time_never_in_manual() -> None:
    with FakeRover(world(), udp_port=0, boot=SHORT_BOOT, log=lambda m: None) as rover:
        base = MavlinkBase(f"udpout:127.0.0.1:{rover.udp_port}", arm_retry_period=0.2, ack_timeout=0.5)
        progress = []
        try:
            base.connect(timeout=5.0, arm_timeout=20.0, on_progress=progress.append)
            # from the fake's side: one arming, in GUIDED, once GUIDED could arm; never in MANUAL
            assert len(rover.arm_events) == 1
            t_armed, mode_armed = rover.arm_events[0]
            assert mode_armed == GUIDED and t_armed >= SHORT_BOOT.prearm_s
            assert rover.armed and rover.mode == GUIDED and base.status.ready
            # GUIDED was accepted during the boot, reset to MANUAL at its end, and asked for again
            changes = [(a, b, who) for _, a, b, who in rover.mode_changes]
            assert changes[:3] == [(16, GUIDED, "gcs"), (GUIDED, MANUAL, "boot"), (MANUAL, GUIDED, "gcs")]
            assert "Flight mode change failed" in rover.statustexts
            # MANUAL would have armed 1.5 s earlier: the driver never tried there
            assert any(t.startswith("Arm: AHRS") for t in rover.statustexts)
            phases = [p.phase for p in progress]
            assert phases[:3] == ["link", "vehicle found", "telemetry"] and phases[-1] == "armed"
            first_wait = phases.index("pre-arm wait")
            assert "mode GUIDED" in phases[first_wait:]  # the reset took it back to the mode phase
            assert any("AHRS" in p.detail for p in progress if p.phase == "pre-arm wait")
            drive(base, 0.3, 0.0, 0.5)
            assert w_moved(rover)
        finally:
            base.close()
        assert not rover.armed


def w_moved(rover: FakeRover) -> bool:
    return rover.world.true_velocity[0] > 0.1


@pytest.mark.slow
def test_the_timeout_of_the_prearm_wait_names_the_vehicles_reason_and_state() -> None:
    boot = RoverBoot(initialising_s=0.3, manual_arm_s=0.5, prearm_s=120.0, prearm_report_s=30.0)
    with FakeRover(world(), udp_port=0, boot=boot, log=lambda m: None) as rover:
        base = MavlinkBase(f"udpout:127.0.0.1:{rover.udp_port}", arm_retry_period=0.3, ack_timeout=0.5)
        with pytest.raises(BaseError) as e:
            base.connect(timeout=5.0, arm_timeout=2.0)
        msg = str(e.value)
        assert "not armed in GUIDED within 2 s of pre-arm wait" in msg
        assert "AHRS: waiting for home" in msg or "AHRS: not using configured AHRS type" in msg
        assert "EKF: attitude, velocity; no horizontal position (constant-position mode)" in msg
        assert "GPS: no fix, 0 satellites" in msg and "pre-arm checks failing" in msg
        assert rover.arm_events == [] and not rover.armed  # and nothing was armed meanwhile


@pytest.mark.slow
def test_switched_to_manual_while_armed_the_setpoints_stop_within_one_keepalive() -> None:
    with FakeRover(world(), udp_port=0, ready_delay=0.3, log=lambda m: None) as rover:
        base = MavlinkBase(f"udpout:127.0.0.1:{rover.udp_port}", arm_retry_period=0.2, ack_timeout=0.5)
        try:
            base.connect(timeout=8.0)
            drive(base, 0.30, 0.0, 0.5)  # before the switch: vx 0.30
            t_switch = rover.pilot_set_mode("MANUAL")  # between two iterations of the driver's loop
            # after it vx 0.31: from the fake's side, a setpoint with 0.31 was sent after the switch
            end = time.monotonic() + 5.0
            while base.status.ready and time.monotonic() < end:
                base.send_velocity(0.31, 0.0)
                base.poll(timeout=base.keepalive_period)
            assert not base.status.ready
            # what the base sent until now has all been read by the fake (on a loaded machine its thread
            # may still hold the last setpoints when the base has already stopped)
            wait_read(rover, base)
            n_seen = len(rover.setpoints)
            drive(base, 0.31, 0.0, 1.0)
            after = [sp for sp in rover.setpoints if sp[3] == pytest.approx(0.31)]
            # the one iteration that sent before it read the heartbeat, at most; none once it had
            assert len(after) <= 1 and all(sp[1] == MANUAL for sp in after)
            wait_read(rover, base)
            assert len(rover.setpoints) == n_seen
            fault = [f for f in base.status.faults if "left GUIDED" in f]
            assert fault and "while armed: now MANUAL" in fault[0]
            # not fought: no request for GUIDED, still armed in MANUAL after close
            assert [c for c in rover.mode_changes if c[0] > t_switch] == []
        finally:
            base.close()
        assert rover.armed and rover.mode == MANUAL
