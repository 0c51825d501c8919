"""MavlinkBase against sim_hw's fake ArduPilot Rover (written independently, its own vehicle logic),
over a real UDP socket and a pseudo-terminal: connect through the not-ready-yet arming refusals,
drive and compare the odometry with the simulated world, the GCS failsafe to HOLD, signing, close."""

from __future__ import annotations

import math
import time

import pytest

from robot_driver.mavlink import MavlinkBase
from sim_hw.fake_rover import FakeRover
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
            assert rover.mode == 4  # and it stays there: the driver does not fight the failsafe
        finally:
            base.close()
        assert rover.armed and rover.mode == 4  # left to the failsafe: not disarmed behind its back
