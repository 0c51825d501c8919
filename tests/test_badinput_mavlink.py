"""Bad bytes from a MAVLink vehicle: a connected :class:`robot_driver.mavlink.MavlinkBase` fed line noise,
frames with a wrong CRC, truncated frames and well-formed frames from other systems and components
over a real pseudo-terminal while it polls.

The relay of ``test_badinput_arcos`` sits between the driver (on the pty) and sim_hw's fake Rover (on
TCP). The driver's output is split into MAVLink 2 frames by a few lines written here: while the test
only polls, the driver may send its heartbeat and nothing else (no mode change, no arming, no
setpoint); its status stays ready in GUIDED and its odometry stays where the rover is.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_badinput_arcos import Relay

from robot_driver.base import BaseDisconnected
from robot_driver.mavlink import MavlinkBase
from sim_hw.fake_rover import FakeRover, RoverBoot
from sim_hw.world import DiffDriveWorld, WorldConfig


def msgids(raw: bytes) -> list[int]:
    """Message ids of the MAVLink 2 frames the driver wrote (it writes whole frames)."""
    out, i = [], 0
    while True:
        i = raw.find(b"\xfd", i)
        if i < 0 or i + 10 > len(raw):
            return out
        n, incompat = raw[i + 1], raw[i + 2]
        out.append(raw[i + 7] | raw[i + 8] << 8 | raw[i + 9] << 16)
        i += 12 + n + (13 if incompat & 1 else 0)


def packer(sysid: int, compid: int) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def forged(sysid: int, compid: int, kind: str) -> bytes:
    """A well-formed frame (right CRC) from ``sysid``/``compid`` that would hurt if it were believed."""
    m = packer(sysid, compid)
    if kind == "hold":  # "I am the rover, armed, in HOLD"
        msg = m.heartbeat_encode(10, 3, 0x81, 4, 4, 3)
    elif kind == "disarmed":
        msg = m.heartbeat_encode(10, 3, 0x01, 15, 4, 3)
    elif kind == "armed_guided":  # "I am armed in GUIDED": would end a pre-arm wait that believed it
        msg = m.heartbeat_encode(10, 3, 0x89, 15, 4, 3)
    elif kind == "prearm_ok":  # SYS_STATUS with every health bit set, the pre-arm check's included
        msg = m.sys_status_encode(0x1FFFFFFF, 0x1FFFFFFF, 0x1FFFFFFF, 0, 12000, -1, 90, 0, 0, 0, 0, 0, 0)
    elif kind == "position":
        msg = m.local_position_ned_encode(1, 1e6, -1e6, 0.0, 50.0, 50.0, 0.0)
    elif kind == "attitude":
        msg = m.attitude_encode(1, 0.0, 0.0, math.nan, 0.0, 0.0, math.inf)
    elif kind == "ack":
        msg = m.command_ack_encode(400, 0)
    else:
        msg = m.statustext_encode(2, b"Failsafe: GCS" + b"\xff" * 10)
    return msg.pack(m)


KINDS = st.sampled_from(["hold", "disarmed", "position", "attitude", "ack", "text"])
VEHICLE_FRAME = KINDS.map(lambda k: forged(1, 1, k))


def bad_crc(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[-1] ^= 0x5A
    return bytes(b)


GARBAGE = st.lists(
    st.one_of(
        st.binary(min_size=1, max_size=300),  # line noise
        VEHICLE_FRAME.map(bad_crc),  # the vehicle's own ids, wrong CRC
        VEHICLE_FRAME.flatmap(lambda f: st.integers(1, len(f) - 1).map(lambda n: f[:n])),  # cut short
        st.tuples(st.integers(2, 254), st.integers(0, 255), KINDS).map(lambda a: forged(*a)),  # other system
        st.tuples(st.integers(2, 255), KINDS).map(lambda a: forged(1, a[0], a[1])),  # other component
        st.integers(1, 30).map(lambda n: b"\xfd\xff\x00\x00" * n),  # headers promising 255 bytes
        st.binary(max_size=40).map(lambda d: b"\xfd" + bytes([len(d)]) + b"\x01" + d),  # "signed" junk
    ),
    min_size=1,
    max_size=6,
)


class Rig:
    def __init__(self) -> None:
        self.world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
        self.fake = FakeRover(self.world, tcp_port=0, ready_delay=0.0, log=lambda m: None).start()
        self.relay = Relay(self.fake.tcp_port)
        self.base = MavlinkBase(self.relay.path, arm_retry_period=0.1, ack_timeout=0.5)
        self.base.connect(timeout=8.0)

    def close(self) -> None:
        self.base.close()
        self.relay.close()
        self.fake.stop()


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    yield r
    r.close()


def assert_untouched(rig: Rig, mark: int) -> None:
    s = rig.base.status
    assert s.ready and s.mode == "GUIDED" and s.motors_enabled and not s.faults, s
    o = rig.base.odometry
    assert o is not None and abs(o.x) < 0.05 and abs(o.y) < 0.05 and math.isfinite(o.theta)
    assert set(msgids(rig.relay.since(mark))) <= {0}  # heartbeats only
    assert rig.fake.armed and rig.fake.mode == 15
    assert rig.world.target_velocity == (0.0, 0.0)


@pytest.mark.slow
@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(garbage=GARBAGE)
def test_garbage_on_a_live_link_changes_nothing(rig, garbage):
    # Garbage can swallow the vehicle's genuine heartbeats (a header promising 255 bytes eats what follows
    # it), and a link that hears no heartbeat for link_timeout is rightly lost. So each example starts on a
    # link that has heard the vehicle within the last second: examples in a row must not add up to 3 s.
    deadline = time.monotonic() + 5.0
    while time.monotonic() - rig.base._last_vehicle_hb > 1.0 and time.monotonic() < deadline:
        rig.base.poll(0.05)
    rig.base.poll(0.05)
    mark = rig.relay.mark()
    errors = rig.base.rx_errors
    for g in garbage:
        rig.relay.inject(g)
    end = time.monotonic() + 0.1
    while time.monotonic() < end:
        t = time.monotonic()
        rig.base.poll(0.03)  # BaseDisconnected would fail the test: garbage must not look like a lost link
        assert time.monotonic() - t < 0.5
    time.sleep(0.02)
    assert_untouched(rig, mark)
    assert rig.base.rx_errors >= errors


@pytest.mark.slow
def test_a_flood_of_noise_and_foreign_frames_is_survived(rig):
    rig.base.poll(0.05)
    mark = rig.relay.mark()
    junk = bytes((i * 131 + 7) % 256 for i in range(4096)) + forged(7, 1, "hold") + forged(1, 50, "hold")
    end = time.monotonic() + 1.0
    n = 0
    while n < 25 or time.monotonic() < end:  # a flood: 25 bursts at least, for 1 s at least
        rig.relay.inject(junk)
        n += 1
        try:
            rig.base.poll(0.01)
        except BaseDisconnected:
            pytest.fail("a noisy line was taken for a lost vehicle")
    rig.base.poll(0.3)
    assert rig.base.rx_errors > 0
    assert_untouched(rig, mark)
    seen = rig.base._others  # the foreign senders are remembered, bounded
    assert 0 < len(seen) <= 16
    mark = rig.relay.mark()
    rig.base.send_velocity(0.2, 0.0)  # the frame check above sees a real setpoint
    time.sleep(0.05)
    assert 84 in msgids(rig.relay.since(mark))
    rig.base.stop()


@pytest.mark.slow
def test_non_finite_telemetry_from_the_vehicle_is_not_odometry(rig):
    rig.base.poll(0.3)
    errors = rig.base.rx_errors
    m = packer(1, 1)
    for _ in range(3):
        rig.relay.inject(m.attitude_encode(1, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0).pack(m))
        rig.relay.inject(m.local_position_ned_encode(1, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0).pack(m))
        rig.base.poll(0.05)
        o = rig.base.odometry
        assert all(math.isfinite(v) for v in (o.x, o.y, o.theta, o.v, o.w))
    assert rig.base.rx_errors >= errors + 6


@pytest.mark.slow
def test_forged_frames_during_the_prearm_wait_neither_end_it_nor_make_it_arm_early():
    """While a vehicle just switched on refuses to arm, frames claiming "armed in GUIDED", "pre-arm
    checks pass" or "ARM accepted" from other systems and components, or from the vehicle's own ids
    with a bad CRC, change nothing: connect returns when the vehicle itself armed, in GUIDED."""
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    boot = RoverBoot(initialising_s=0.4, manual_arm_s=0.5, prearm_s=2.5, prearm_report_s=30.0)
    fake = FakeRover(world, tcp_port=0, boot=boot, log=lambda m: None).start()
    relay = Relay(fake.tcp_port)
    stop = threading.Event()
    lies = b"".join(forged(1, 50, k) + forged(7, 1, k) + bad_crc(forged(1, 1, k))
                    for k in ("armed_guided", "prearm_ok", "ack"))

    def forge() -> None:
        while not stop.wait(0.05):
            relay.inject(lies)

    th = threading.Thread(target=forge, daemon=True)
    th.start()
    base = MavlinkBase(relay.path, arm_retry_period=0.2, ack_timeout=0.5)
    try:
        base.connect(timeout=5.0, arm_timeout=20.0)
        assert fake.armed and fake.mode == 15 and base.status.ready
        assert [mode for _, mode in fake.arm_events] == [15] and fake.arm_events[0][0] >= boot.prearm_s
        assert base.rx_errors > 0 and len(base._others) >= 2  # the lies were read, and not believed
    finally:
        stop.set()
        th.join(2.0)
        base.close()
        relay.close()
        fake.stop()
