"""MAVLink 2 signing on a live link: sim_hw's fake Rover and the driver both sign, and a third party on
the wire (the relay of ``test_badinput_arcos`` between the driver's pty and the fake's TCP port) tries to
command the vehicle or to fool the driver.

Already covered elsewhere (not repeated here): the fake drops an unsigned or wrongly signed ARM
(``test_fake_rover``), the driver refuses an unsigned or wrongly signed vehicle at connect and keeps
the key out of its messages (``test_mavlink``). Here, while the signed driver is driving: unsigned or
wrongly signed setpoints, mode changes and disarms are ignored by the fake; a signed frame captured
earlier and played again is refused (its timestamp is old); an unsigned "vehicle" heartbeat in HOLD
does not make the driver believe the vehicle left GUIDED; and a forged frame with a wrong signature and
a far-future timestamp does not lock the driver out of the vehicle's genuine frames.
"""

from __future__ import annotations

import hashlib
import math
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_badinput_arcos import Relay

from robot_driver.mavlink import MavlinkBase
from sim_hw.fake_rover import FakeRover
from sim_hw.world import DiffDriveWorld, WorldConfig

KEY = hashlib.sha256(b"omniservo signing test").digest()
SIGNING_EPOCH = 1420070400

pytestmark = pytest.mark.slow


def frames(raw: bytes) -> list[bytes]:
    """Whole MAVLink 2 frames in bytes a sender wrote (split by header and length only)."""
    out, i = [], 0
    while True:
        i = raw.find(b"\xfd", i)
        if i < 0 or i + 10 > len(raw):
            return out
        n = 12 + raw[i + 1] + (13 if raw[i + 2] & 1 else 0)
        out.append(raw[i : i + n])
        i += n


def msgid(f: bytes) -> int:
    return f[7] | f[8] << 8 | f[9] << 16


def setpoint_vx(f: bytes) -> float:
    """vx (m/s) of a SET_POSITION_TARGET_LOCAL_NED frame (payload: time_boot_ms, x, y, z, vx, ...)."""
    payload = f[10 : 10 + f[1]].ljust(53, b"\x00")
    return struct.unpack_from("<f", payload, 16)[0]


def intruder(key: bytes | None = None, ts_offset: int = 0) -> mavlink2.MAVLink:
    """A packer claiming to be the ground station (255/190); signing with ``key`` if given."""
    m = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 0
        m.signing.timestamp = int((time.time() - SIGNING_EPOCH) * 1e5) + ts_offset
    return m


def setpoint(m: mavlink2.MAVLink, vx: float) -> bytes:
    return m.set_position_target_local_ned_encode(0, 1, 1, 8, 1511, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0).pack(m)


class Rig:
    def __init__(self) -> None:
        self.world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
        self.fake = FakeRover(self.world, tcp_port=0, ready_delay=0.0, signing_key=KEY, log=lambda m: None)
        self.fake.start()
        self.relay = Relay(self.fake.tcp_port)
        self.base = MavlinkBase(self.relay.path, signing_key=KEY, arm_retry_period=0.1, ack_timeout=0.5)
        self.base.connect(timeout=8.0)

    def to_vehicle(self, data: bytes) -> None:
        self.relay.sock.sendall(data)

    def drive(self, u1: float, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.base.send_velocity(u1, 0.0)
            self.base.poll(self.base.keepalive_period)

    def close(self) -> None:
        self.base.close()
        self.relay.close()
        self.fake.stop()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_unsigned_or_wrongly_signed_commands_do_not_move_or_switch_the_vehicle(rig):
    rig.drive(0.0, 0.3)
    assert rig.fake.armed and rig.fake.mode == 15
    for m in (intruder(), intruder(bytes(32)), intruder(KEY[::-1])):
        for _ in range(10):
            rig.to_vehicle(setpoint(m, 0.8))
            rig.base.poll(0.03)
            rig.base.stop()
        assert rig.world.target_velocity == (0.0, 0.0)
        rig.to_vehicle(m.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(m))  # DO_SET_MODE HOLD
        rig.to_vehicle(m.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(m))  # force disarm
        rig.base.poll(0.2)
        assert rig.fake.armed and rig.fake.mode == 15
    assert rig.fake.status()["rx_errors"] >= 30
    rig.drive(0.3, 0.5)  # the genuine, signed driver still drives it
    assert rig.world.target_velocity[0] > 0.2
    assert rig.base.status.ready


def test_a_captured_signed_setpoint_played_again_is_refused(rig):
    mark = rig.relay.mark()
    rig.drive(0.4, 0.4)
    captured = [f for f in frames(rig.relay.since(mark)) if msgid(f) == 84 and f[2] & 1]
    assert captured and math.isclose(setpoint_vx(captured[-1]), 0.4, abs_tol=1e-6)
    rig.base.stop()
    rig.drive(0.0, 0.6)
    assert rig.world.target_velocity == (0.0, 0.0)
    errors = rig.fake.status()["rx_errors"]
    for f in captured[-5:]:
        rig.to_vehicle(f)
        rig.base.poll(0.05)
        rig.base.stop()
        assert rig.world.target_velocity == (0.0, 0.0)
    assert rig.fake.status()["rx_errors"] > errors  # counted as bad frames, not just ignored


def test_an_unsigned_vehicle_heartbeat_in_hold_is_not_believed(rig):
    rig.drive(0.0, 0.3)
    m = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # the vehicle's ids, no signature
    for _ in range(5):
        rig.relay.inject(m.heartbeat_encode(10, 3, 0x01, 4, 4, 3).pack(m))  # disarmed, HOLD
        rig.base.poll(0.05)
    s = rig.base.status
    assert s.ready and s.mode == "GUIDED" and not s.faults


def test_a_forged_far_future_signature_does_not_lock_the_driver_out(rig):
    rig.drive(0.0, 0.3)
    # wrong key, the vehicle's ids and link id, a timestamp years ahead: if it were recorded before the
    # signature was checked, every genuine frame after it would be "older" and dropped
    m = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    m.signing.secret_key = bytes(32)
    m.signing.sign_outgoing = True
    m.signing.link_id = 0
    m.signing.timestamp = int((time.time() - SIGNING_EPOCH) * 1e5) + 100_000 * 3600 * 24 * 365
    rig.relay.inject(m.heartbeat_encode(10, 3, 0x81, 15, 4, 3).pack(m))
    rig.base.poll(0.05)
    before = rig.base.rx_frames
    rig.drive(0.0, 1.5)
    assert rig.base.rx_frames > before + 5  # the vehicle's own frames still count
    assert rig.base.status.connected and rig.base.status.ready


def test_a_stray_datagram_does_not_take_the_setpoints_of_a_listening_driver():
    """``udpin:`` (the driver listens, as behind a telemetry radio or a router): replies go to the vehicle
    that sent a good frame, not to whoever sent the last datagram (another ground station, a scanner)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    fake = FakeRover(world, udp_out=("127.0.0.1", port), ready_delay=0.0, log=lambda m: None).start()
    base = MavlinkBase(f"udpin:127.0.0.1:{port}", arm_retry_period=0.1, ack_timeout=0.5)
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stray.bind(("127.0.0.1", 0))
    stray.settimeout(0.0)
    try:
        base.connect(timeout=8.0)
        other = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
        junk = [b"\x00" * 20, other.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(other)]
        got = b""
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            base.poll(base.keepalive_period)
            for j in junk:
                stray.sendto(j, ("127.0.0.1", port))
            time.sleep(0.003)
            base.poll(0.0)  # the stray datagrams are the last ones read before the setpoint goes out
            base.send_velocity(0.3, 0.0)
            try:
                got += stray.recv(65536)
            except BlockingIOError:
                pass
        assert got == b""  # nothing of the driver's went to the stray sender
        assert world.target_velocity[0] > 0.2  # the setpoints kept reaching the vehicle
    finally:
        base.close()
        stray.close()
        fake.stop()
