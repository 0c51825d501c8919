"""The pure ARCOS codec: the worked examples of the protocol reference byte for byte, round trips,
and a streaming parser that resynchronises after junk and bit flips without raising."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_driver import arcos
from robot_driver.arcos_base import signed15, unwrap15, wrap_angle

H = bytes.fromhex

# the encoders are called inside the test (not at collection), so that each encoder is tested by it
WORKED = [
    (lambda: arcos.sync0(), "fa fb 03 00 00 00"),
    (lambda: arcos.pulse(), "fa fb 03 00 00 00"),
    (lambda: arcos.sync1(), "fa fb 03 01 00 01"),
    (lambda: arcos.open_(None), "fa fb 03 01 00 01"),
    (lambda: arcos.sync2(), "fa fb 03 02 00 02"),
    (lambda: arcos.close(None), "fa fb 03 02 00 02"),
    (lambda: arcos.open_(1), "fa fb 06 01 3b 01 00 02 3b"),
    (lambda: arcos.open_(), "fa fb 06 01 3b 01 00 02 3b"),  # ARIA's form by default
    (lambda: arcos.enable(True), "fa fb 06 04 3b 01 00 05 3b"),
    (lambda: arcos.enable(False), "fa fb 06 04 3b 00 00 04 3b"),
    (lambda: arcos.vel(300), "fa fb 06 0b 3b 2c 01 37 3c"),
    (lambda: arcos.vel(200), "fa fb 06 0b 3b c8 00 d3 3b"),
    (lambda: arcos.vel(-200), "fa fb 06 0b 1b c8 00 d3 1b"),
    (lambda: arcos.rvel(-30), "fa fb 06 15 1b 1e 00 33 1b"),
    (lambda: arcos.vel2(10, -10), "fa fb 06 20 3b f6 0a 16 45"),
    (lambda: arcos.config_request(), "fa fb 06 12 3b 01 00 13 3b"),
    (lambda: arcos.e_stop(), "fa fb 03 37 00 37"),
    (lambda: arcos.close(1), "fa fb 06 02 3b 01 00 03 3b"),
    (lambda: arcos.close(), "fa fb 06 02 3b 01 00 03 3b"),
    # worked out by hand from the reference's checksum (16-bit big-endian words of DATA)
    (lambda: arcos.sonar(True), "fa fb 06 1c 3b 01 00 1d 3b"),
    (lambda: arcos.sonar(False), "fa fb 06 1c 3b 00 00 1c 3b"),
    (lambda: arcos.bumpstall(0), "fa fb 06 2c 3b 00 00 2c 3b"),
    (lambda: arcos.bumpstall(1), "fa fb 06 2c 3b 01 00 2d 3b"),
    (lambda: arcos.bumpstall(2), "fa fb 06 2c 3b 02 00 2e 3b"),
    (lambda: arcos.bumpstall(3), "fa fb 06 2c 3b 03 00 2f 3b"),
]


@pytest.mark.parametrize(("got", "want"), WORKED, ids=[w for _, w in WORKED])
def test_worked_examples_byte_for_byte(got, want):
    assert got() == H(want)


def test_out_of_range_arguments_are_named():
    for f, name in ((arcos.seta, "SETA"), (arcos.setv, "SETV"), (arcos.setra, "SETRA"),
                    (arcos.setrv, "SETRV"), (arcos.vel, "VEL"), (arcos.rvel, "RVEL")):
        with pytest.raises(arcos.ArcosError, match=rf"^ARCOS {name} argument 40000 out of range "
                                                   r"-32768\.\.32767$"):
            f(40000)
    for bad in (4, -1):
        with pytest.raises(arcos.ArcosError, match=rf"^ARCOS BUMPSTALL argument {bad}, expected 0, 1, 2 "
                                                   r"or 3$"):
            arcos.bumpstall(bad)


def test_encode_config_names_what_is_wrong():
    first = arcos.CONFIG_FIELDS[0][0]
    with pytest.raises(arcos.ArcosError, match=r"^unknown CONFIG fields: \['bogus', 'zzz'\]$"):
        arcos.encode_config({first: "Pioneer", "zzz": 1, "bogus": 2})
    second = arcos.CONFIG_FIELDS[1][0]
    with pytest.raises(arcos.ArcosError, match=rf"^CONFIG field {first!r} missing before a later field$"):
        arcos.encode_config({second: "x"})
    int_field, kind = next((n, k) for n, k in arcos.CONFIG_FIELDS if k != "str")
    upto = [n for n, _ in arcos.CONFIG_FIELDS].index(int_field) + 1
    values = {n: ("x" if k == "str" else 0) for n, k in arcos.CONFIG_FIELDS[:upto]}
    values[int_field] = 10**9
    with pytest.raises(arcos.ArcosError, match=rf"^CONFIG field {int_field!r}=1000000000: "):
        arcos.encode_config(values)
    data = arcos.encode_config({first: "Pioné"})  # strings are Latin-1, NUL-terminated
    assert data == bytes([arcos.CONFIG_PACKET]) + "Pioné".encode("latin-1") + b"\x00"


def test_parser_stats_as_a_dict():
    p = arcos.PacketParser()
    p.feed(b"\x00\x01" + H("fa fb 03 00 00 00") + H("fa fb 03 00 00 01"))
    assert p.stats.as_dict() == {"bytes_in": 14, "packets": 1, "junk_bytes": p.stats.junk_bytes,
                                 "bad_checksum": 1, "bad_length": 0}
    assert p.stats.junk_bytes >= 2


def test_amrisim_sync2_reply_vector():
    pkt = H("fa fb 18 02") + b"AMRISim\0Pioneer\0p3dx\0" + H("eb bd")
    data = arcos.unframe(pkt)
    assert arcos.decode_sync2_reply(data) == ("AMRISim", "Pioneer", "p3dx")
    assert arcos.frame(arcos.encode_sync2_reply("AMRISim", "Pioneer", "p3dx")) == pkt


def test_other_commands_numbers_and_args():
    assert arcos.decode_command_data(arcos.unframe(arcos.seta(-300))) == arcos.Command(5, -300)
    assert arcos.decode_command_data(arcos.unframe(arcos.setv(750))) == arcos.Command(6, 750)
    assert arcos.decode_command_data(arcos.unframe(arcos.setra(100))) == arcos.Command(23, 100)
    assert arcos.decode_command_data(arcos.unframe(arcos.setrv(100))) == arcos.Command(10, 100)
    assert arcos.decode_command_data(arcos.unframe(arcos.sonar(False))) == arcos.Command(28, 0)
    assert arcos.decode_command_data(arcos.unframe(arcos.bumpstall(3))) == arcos.Command(44, 3)
    assert arcos.decode_command_data(arcos.unframe(arcos.hostbaud(38400))) == arcos.Command(50, 2)
    assert arcos.decode_command_data(arcos.unframe(arcos.stop())) == arcos.Command(29)
    assert arcos.encode_command(arcos.Cmd.SAY, b"\x05\x10") == arcos.frame(b"\x0f\x2b\x02\x05\x10")


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: arcos.vel(40000), "VEL argument 40000"),
        (lambda: arcos.vel2(128, 0), "left wheel value 128"),
        (lambda: arcos.hostbaud(4800), "baud 4800"),
        (lambda: arcos.bumpstall(7), "BUMPSTALL argument 7"),
        (lambda: arcos.frame(b""), "1..198 bytes"),
        (lambda: arcos.unframe(H("fa fb 03 00 00 01")), "checksum is 0001, expected 0000"),
        (lambda: arcos.unframe(H("fa fc 03 00 00 00")), "header is fa fc"),
        (lambda: arcos.decode_sip(b"\x20abc"), "not a standard SIP"),
        (lambda: arcos.decode_sip(b"\x32\x00\x00"), "SIP too short"),
        (lambda: arcos.decode_command_data(b"\x0b\x3b\x01"), "needs 2 bytes"),
        (lambda: arcos.decode_command_data(b"\x0b\x99\x01\x00"), "argument type byte 0x99"),
    ],
)
def test_bad_values_raise_clear_errors(call, match):
    with pytest.raises(arcos.ArcosError, match=match):
        call()


@given(st.binary(min_size=1, max_size=198))
def test_frame_unframe_round_trip(data):
    pkt = arcos.frame(data)
    assert pkt[2] == len(data) + 2
    assert arcos.unframe(pkt) == data


@given(st.integers(0, 255), st.one_of(st.none(), st.integers(-65535, 65535), st.binary(max_size=195)))
def test_command_round_trip(cmd, arg):
    data = arcos.encode_command_data(cmd, arg)
    assert arcos.decode_command_data(data) == arcos.Command(cmd, arg)
    if isinstance(arg, int):
        assert data[1] == (0x3B if arg >= 0 else 0x1B)


@given(st.integers(-128, 127), st.integers(-128, 127))
def test_vel2_round_trip_and_sign_magnitude(left, right):
    v = arcos.vel2_value(left, right)
    assert arcos.vel2_split(v) == (left, right)
    cmd = arcos.decode_command_data(arcos.unframe(arcos.vel2(left, right)))
    assert cmd.arg == v and arcos.vel2_split(cmd.arg) == (left, right)
    assert (v < 0) == (left < 0)


def _u(n):
    return st.integers(0, 2**n - 1)


def _s(n):
    return st.integers(-(2 ** (n - 1)), 2 ** (n - 1) - 1)


EXT = [_u(16), _u(8), _s(16), _u(16), _s(16), _s(8), _u(8), _u(32), _u(32)]


@st.composite
def sips(draw):
    n_ext = draw(st.integers(0, len(EXT)))
    ext = {name: draw(EXT[i]) for i, (name, _) in enumerate(arcos.SIP_EXTENSIONS[:n_ext])}
    return arcos.Sip(
        moving=draw(st.booleans()), xpos=draw(_u(15)), ypos=draw(_u(15)), thpos=draw(_s(16)),
        lvel=draw(_s(16)), rvel=draw(_s(16)), battery=draw(_u(8)), stall_bumpers=draw(_u(16)),
        control=draw(_s(16)), flags=draw(_u(16)), compass=draw(_u(8)),
        sonars=tuple(draw(st.lists(st.tuples(_u(8), _u(16)), max_size=32))),
        grip_state=draw(_u(8)), anport=draw(_u(8)), analog=draw(_u(8)), digin=draw(_u(8)),
        digout=draw(_u(8)), **ext,
    )


@given(sips())
def test_sip_round_trip(sip):
    data = arcos.encode_sip(sip)
    assert arcos.decode_sip(data) == sip
    assert arcos.decode_sip(arcos.unframe(arcos.frame(data))) == sip


def test_sip_field_layout_by_hand():
    # type, x=0x1234, y=0x7ffc, th=-614, lvel=199, rvel=-199, battery 130, stall L + front bumper 2,
    # control 0, flags 0x21 (motors, STOP button), compass 0, 1 sonar (3, 5000), grip.., digin 0xff, ext
    data = (
        H("33 34 12 fc 7f") + (-614).to_bytes(2, "little", signed=True) + H("c7 00") + H("39 ff")
        + H("82") + H("01 04") + H("00 00") + H("21 00") + H("00 01") + H("03 88 13")
        + H("00 00 00 ff 00") + H("80 00") + H("00") + (-300).to_bytes(2, "little", signed=True)
    )
    s = arcos.decode_sip(data)
    assert (s.moving, s.xpos, s.ypos, s.thpos, s.lvel, s.rvel) == (True, 0x1234, 0x7FFC, -614, 199, -199)
    assert s.battery == 130 and s.stall_left and not s.stall_right and s.bumpers_front == 2
    assert s.motors_enabled and s.estop_pressed and s.sonars == ((3, 5000),) and s.digin == 0xFF
    assert (s.battery_x10, s.charge_state, s.rotvel, s.fault_flags) == (128, 0, -300, None)
    # a partial trailing field is ignored, like ARIA does
    assert arcos.decode_sip(data + b"\x01").fault_flags is None


def test_config_packet_round_trip_and_truncation():
    vals = {name: (f"s{i}" if kind == "str" else 1 + i) for i, (name, kind) in enumerate(arcos.CONFIG_FIELDS)}
    vals["drift_factor"] = -5
    data = arcos.encode_config(vals)
    assert arcos.decode_config(data) == vals
    short = {k: vals[k] for k in list(vals)[:19]}  # up to watchdog
    assert arcos.decode_config(arcos.encode_config(short)) == short
    with pytest.raises(arcos.ArcosError, match="inside string field 'subtype'"):
        arcos.decode_config(b"\x20Pioneer\x00p3d")


# ----------------------------------------------------------------------------- the streaming parser

payloads = st.lists(st.binary(min_size=1, max_size=60), min_size=1, max_size=12, unique=True)


@given(payloads, st.lists(st.integers(1, 40), min_size=1, max_size=12))
def test_parser_any_chunking_gives_the_packets(datas, cuts):
    stream = b"".join(arcos.frame(d) for d in datas)
    p = arcos.PacketParser()
    out, i, k = [], 0, 0
    while i < len(stream):
        n = cuts[k % len(cuts)]
        out += p.feed(stream[i : i + n])
        i += n
        k += 1
    assert out == datas
    assert p.stats.packets == len(datas) and p.stats.junk_bytes == 0 and p.pending == 0


@settings(max_examples=150)
@given(payloads, st.lists(st.binary(max_size=30), min_size=13, max_size=13))
def test_parser_resynchronises_after_random_junk(datas, junks):
    stream = b"".join(junks[i] + arcos.frame(d) for i, d in enumerate(datas)) + junks[-1]
    p = arcos.PacketParser()
    out = p.feed(stream)
    out += p.expire() if p.pending else []
    while p.pending:
        out += p.expire()
    it = iter(out)
    assert all(any(o == d for o in it) for d in datas)  # every packet, in order (junk may add none)


@settings(max_examples=150)
@given(payloads, st.data())
def test_parser_drops_a_bit_flipped_packet_and_keeps_the_others(datas, data):
    frames = [arcos.frame(d) for d in datas]
    k = data.draw(st.integers(0, len(frames) - 1))
    pos = data.draw(st.integers(0, len(frames[k]) - 1))
    bit = data.draw(st.integers(0, 7))
    bad = bytearray(frames[k])
    bad[pos] ^= 1 << bit
    stream = b"".join(bytes(bad) if i == k else f for i, f in enumerate(frames))
    p = arcos.PacketParser()
    out = p.feed(stream)
    while p.pending:
        out += p.expire()
    others = [d for i, d in enumerate(datas) if i != k]
    it = iter(out)
    assert all(any(o == d for o in it) for d in others)
    if 3 <= pos < len(bad) and pos != 2:  # a flip in DATA or checksum: the checksum catches it
        assert datas[k] not in out and p.stats.bad_checksum >= 1


@given(st.binary(max_size=600))
def test_parser_never_raises_on_noise(noise):
    p = arcos.PacketParser()
    p.feed(noise)
    for _ in range(len(noise) + 1):
        p.expire()
    s = p.stats
    assert s.bytes_in == len(noise) and p.pending == 0


def test_parser_counts_bad_length_and_checksum():
    p = arcos.PacketParser()
    good = arcos.vel(300)
    out = p.feed(H("fa fb 02 00 00") + H("fa fb c9") + H("fa fb 03 00 00 07") + good)
    assert out == [arcos.unframe(good)]
    assert p.stats.bad_length == 2 and p.stats.bad_checksum == 1


# ----------------------------------------------------------------------------- odometry helpers


@given(_u(15), st.integers(-0x3FFF, 0x3FFF))
def test_unwrap15_recovers_any_step_below_half_range(start, step):
    assert unwrap15(start, (start + step) % 32768) == step


def test_signed15_and_wrap():
    assert signed15(0x7FFC) == -4 and signed15(100) == 100
    assert wrap_angle(math.pi) == pytest.approx(math.pi) and wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_command_data_and_vel2_errors_are_exact():
    with pytest.raises(arcos.ArcosError, match=r"^ARCOS command DATA is empty$"):
        arcos.decode_command_data(b"")
    with pytest.raises(arcos.ArcosError, match=r"^ARCOS command 11: integer argument needs 2 bytes, got 1$"):
        arcos.decode_command_data(bytes([11, 0x3B, 0x01]))
    for left, right, which in ((0, 200, "right"), (-129, 0, "left"), (128, 0, "left"), (0, -129, "right")):
        with pytest.raises(arcos.ArcosError, match=rf"^ARCOS VEL2 {which} wheel value -?\d+ out of range "
                                                   r"-128\.\.127$"):
            arcos.vel2(left, right)
    assert arcos.vel2_value(-128, 127) == -32641 and arcos.vel2_split(-32641) == (-128, 127)
    assert arcos.vel2_split(0x00F6) == (0, -10) and arcos.vel2_split(0xF600) == (-10, 0)


def test_expire_counts_what_it_drops():
    # a partial packet with its COUNT (3+ bytes) is a bad length; a lone header is junk; then the held
    # bytes after the dropped 0xFA are searched again, so a packet inside the claimed length is found
    p = arcos.PacketParser()
    for _ in range(2):
        assert p.feed(H("fa fb 06")) == [] and p.pending
        assert p.expire() == []
    assert (p.stats.bad_length, p.stats.junk_bytes) == (2, 4)  # each time: the FB and the 06 after the FA
    p = arcos.PacketParser()
    for _ in range(2):
        assert p.feed(H("fa fb")) == []
        assert p.expire() == []
    assert (p.stats.bad_length, p.stats.junk_bytes) == (0, 4)
    p = arcos.PacketParser()
    assert p.feed(H("fa fb 0a") + H("fa fb 03 00 00 00")) == []  # COUNT 10: waits for more
    assert p.expire() == [H("00")]  # the SYNC0 inside
    assert (p.stats.bad_length, p.stats.junk_bytes, p.stats.packets) == (1, 2, 1)
    assert arcos.PacketParser().expire() == []


def test_sip_positions_must_be_15_bit_each():
    import dataclasses

    sip = arcos.decode_sip(arcos.encode_sip(arcos.Sip(
        moving=False, xpos=0, ypos=0, thpos=0, lvel=0, rvel=0, battery=120, stall_bumpers=0, control=0,
        flags=0, compass=0, sonars=(), grip_state=0, anport=0, analog=0, digin=0, digout=0)))
    top = dataclasses.replace(sip, xpos=0x7FFF, ypos=0x7FFF)
    assert arcos.decode_sip(arcos.encode_sip(top)) == top
    for x, y in ((0x8000, 0), (0, 0x8000), (-1, 5), (5, -1)):
        with pytest.raises(arcos.ArcosError, match=rf"^SIP xpos/ypos must be 15-bit \(0\.\.32767\), got "
                                                   rf"{x}, {y}$"):
            arcos.encode_sip(dataclasses.replace(sip, xpos=x, ypos=y))


def test_a_string_argument_whose_length_byte_lies_is_named():
    for data in (bytes([3, 0x2B, 5]) + b"ab", bytes([3, 0x2B, 1]) + b"abc"):
        with pytest.raises(arcos.ArcosError, match=r"^ARCOS command 3: string length byte does not match the "
                                                   r"packet$"):
            arcos.decode_command_data(data)
    assert arcos.decode_command_data(bytes([3, 0x2B, 2]) + b"ab").arg == b"ab"
