"""The pure helpers of robot_driver/arcos_base.py (documented API), pinned where the mutation check
(benchmarks/mutation.py) found single-line changes no other test caught: angle wrapping, the 15-bit
encoder counters, and naming the protocol a wrong device speaks."""

from __future__ import annotations

import math

import pytest

from robot_driver.arcos_base import signed15, sniff_protocol, unwrap15, wrap_angle


def test_wrap_angle_keeps_its_range_and_values_in_it():
    for a in (-3.0, -2.5, -1.0, -0.3, 0.0, 0.3, 0.9, 1.0, 3.0, math.pi):
        assert wrap_angle(a) == pytest.approx(a, abs=1e-12)
        assert wrap_angle(a + 2 * math.pi) == pytest.approx(a, abs=1e-12)
        assert wrap_angle(a - 6 * math.pi) == pytest.approx(a, abs=1e-12)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]


def test_the_15_bit_counters():
    assert [signed15(v) for v in (0, 1, 0x3FFF, 0x4000, 0x7FFC, 0x7FFF, 0x8005)] == [
        0, 1, 0x3FFF, -0x4000, -4, -1, 5]
    assert unwrap15(0x7FFE, 0x0003) == 5  # forward across the wrap
    assert unwrap15(0x0003, 0x7FFE) == -5  # backward across it
    assert unwrap15(100, 100 + 0x3FFF) == 0x3FFF and unwrap15(100, 100 + 0x4000) == -0x4000
    assert unwrap15(0x7000, 0x7000) == 0


def _heartbeat_bytes() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(10, 3, 0, 0, 0).pack(mav)


def test_sniff_protocol_names_mavlink_and_nothing_else():
    hb = _heartbeat_bytes()
    assert sniff_protocol(hb + hb) == "MAVLink"
    assert sniff_protocol(hb) is None  # one frame could be chance in random bytes: two of one sender
    assert sniff_protocol(b"\x00\x17junk" + hb + hb) == "MAVLink"  # found after garbage too
    assert sniff_protocol(b"") is None
    assert sniff_protocol(b"\x00\x01\x02 hello, not a protocol \xff" * 3) is None
    assert sniff_protocol(bytes.fromhex("fafb03000000")) is None  # ARCOS is not named here
