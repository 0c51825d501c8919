"""Fuzz the MAVLink receive path of ``robot_driver/mavlink.py``: :meth:`MavlinkBase.poll` reading from a
link, pymavlink's parser, the signature check and :meth:`MavlinkBase._handle`.

The link is a script (no socket, no serial port, no vehicle): each poll reads the next chunks of a
stream made of junk, well-formed MAVLink 2 frames of the messages the driver handles (and others) with
fuzzed fields (NaN, infinities, extreme integers, text without NUL), from the vehicle or another
sender, signed with the base's key, with a wrong key or not at all, and frames with a byte changed. It
checks that

* ``poll`` raises nothing but :class:`BaseError`;
* odometry, when there is one, is finite, and the status can always be read;
* what the base keeps stays bounded (status texts, acks, other senders);
* with a signing key, frames signed with another key or unsigned change nothing: no frame counted,
  no odometry, no heartbeat, no mode;
* the base writes nothing but its own heartbeats (signed when it has a key): receiving never sends a
  command.

Run through ``tests/fuzz/run.py``, or ``python tests/fuzz/fuzz_mavlink.py [CORPUS] -max_total_time=120``.
"""

from __future__ import annotations

import math
import os
import time

import atheris

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402

with atheris.instrument_imports(include=["robot_driver"]):
    from robot_driver import mavlink as rm
    from robot_driver.base import BaseError

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
MESSAGES = [
    mav2.MAVLink_heartbeat_message, mav2.MAVLink_command_ack_message, mav2.MAVLink_statustext_message,
    mav2.MAVLink_local_position_ned_message, mav2.MAVLink_attitude_message, mav2.MAVLink_sys_status_message,
    mav2.MAVLink_battery_status_message, mav2.MAVLink_autopilot_version_message,
    mav2.MAVLink_gps_raw_int_message, mav2.MAVLink_param_value_message,
]
INTS = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1), "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}


class ScriptLink(rm._Link):
    """A link whose reads return the script's chunks and whose writes are only recorded."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.written: list[bytes] = []

    def read(self, timeout: float) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, buf: bytes) -> None:
        self.written.append(bytes(buf))

    def close(self) -> None:
        pass


def field_value(fdp: atheris.FuzzedDataProvider, ftype: str, length: int):
    if ftype == "char":
        return fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, max(length, 1)))

    def one():
        if ftype in ("float", "double"):
            v = fdp.ConsumeFloat()
            return math.copysign(math.inf, v) if ftype == "float" and abs(v) > 3.4e38 else v
        lo, hi = INTS[ftype]
        return fdp.ConsumeIntInRange(lo, hi)

    return [one() for _ in range(length)] if length else one()


def build_message(fdp: atheris.FuzzedDataProvider):
    cls = MESSAGES[fdp.ConsumeIntInRange(0, len(MESSAGES) - 1)]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = [field_value(fdp, t, lengths[n]) for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    return cls(*values)


def encoder(system: int, component: int, key: bytes | None):
    enc = mav2.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = 0
        enc.signing.timestamp = int((max(time.time(), 1420070400) - 1420070400) * 100_000)
    return enc


def check_written(link: ScriptLink, signed: bool) -> None:
    rx = mav2.MAVLink(None)
    rx.robust_parsing = True
    if signed:  # accept our own signatures when reading back what the base sent
        rx.signing.secret_key = KEY
        rx.signing.allow_unsigned_callback = None
    for buf in link.written:
        assert buf[0] == 0xFD, buf.hex()  # MAVLink 2
        assert bool(buf[2] & 0x01) == signed, buf.hex()  # signed iff the base has a key
        msgs = rx.parse_buffer(buf) or []
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"], (buf.hex(), msgs)
        assert msgs[0].get_srcSystem() == rm.GCS_SYSTEM_ID
    link.written.clear()


def poll_and_check(base, link, signed: bool) -> None:
    """One poll (a refused input may raise only BaseError), then the invariants."""
    try:
        base.poll(0.0)
    except BaseError:
        pass
    check_state(base)
    check_written(link, signed)


def check_state(base: rm.MavlinkBase) -> None:
    odo = base.odometry
    if odo is not None:
        assert all(math.isfinite(v) for v in (odo.x, odo.y, odo.theta, odo.v, odo.w)), odo
        assert -math.pi <= odo.theta <= math.pi, odo
    st = base.status
    assert isinstance(st.faults, tuple) and all(isinstance(f, str) for f in st.faults)
    assert len(base.recent_statustext) <= 20 and len(base._acks) <= 64 and len(base._others) <= 16
    assert isinstance(base.mode, str) and base.warnings == []
    assert math.isnan(base.battery_remaining) or -1 <= base.battery_remaining <= 255


def one_input(raw: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(raw)
    signed = fdp.ConsumeBool()
    link = ScriptLink()
    rm.open_link = lambda url, baud=115200, timeout=5.0: link  # nothing is opened
    base = rm.MavlinkBase("script:", signing_key=KEY if signed else None)
    base._open(0.0)
    vehicle_key = [None, KEY, WRONG_KEY][fdp.ConsumeIntInRange(0, 2)]
    genuine = not signed or vehicle_key == KEY  # frames the base may accept
    senders = {}
    for _ in range(48):
        if not fdp.remaining_bytes():
            break
        op = fdp.ConsumeIntInRange(0, 7)
        if op == 0:
            link.chunks.append(fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 280)))
        elif op <= 5:
            src = (1, 1) if op <= 3 else (fdp.ConsumeIntInRange(0, 255), fdp.ConsumeIntInRange(0, 255))
            enc = senders.setdefault(src, encoder(*src, vehicle_key))
            frame = bytearray(build_message(fdp).pack(enc))
            if op == 5 and frame:  # one byte changed
                i = fdp.ConsumeIntInRange(0, len(frame) - 1)
                frame[i] ^= fdp.ConsumeIntInRange(1, 255)
            cut = fdp.ConsumeIntInRange(0, len(frame))  # split across two reads
            link.chunks += [bytes(frame[:cut]), bytes(frame[cut:])]
        elif op == 6:
            poll_and_check(base, link, signed)
        else:
            link.chunks.append(b"")
    while link.chunks:
        poll_and_check(base, link, signed)
    if not genuine:
        assert base.rx_frames == 0 and base.odometry is None and base.mode == "", (base.rx_frames, base.mode)
        assert base.status.connected is False


def seeds() -> list[bytes]:
    """Starting inputs: unsigned and signed scripts."""
    return [b"\x00\x00\x01" + bytes(range(200)) + b"\x06",
            b"\x01\x01\x01" + bytes(range(255, 0, -1)) + b"\x06"]


if __name__ == "__main__":
    from _harness import main

    main(one_input, seeds)
