"""robot_driver/arcos.py pinned where the mutation check (benchmarks/mutation.py) found single-line
changes no other test caught: the checksum and framing at their limits, the argument encoders at
their ranges, the SYNC2 reply's strings, the SIP and CONFIG decoders' refusals and truncations, and
the streaming parser's bookkeeping. Every vector is built by hand (struct, literal bytes), not with
another implementation of the codec."""

from __future__ import annotations

import struct

import pytest

from robot_driver import arcos

H = bytes.fromhex


def _exact(msg: str) -> str:
    """A regex matching exactly ``msg``."""
    import re

    return "^" + re.escape(msg) + "$"


# ----------------------------------------------------------------------------- checksum and framing


@pytest.mark.parametrize(
    ("data", "ck"),
    [
        ("01", 0x0001),  # odd length: the last byte XORed into the low byte
        ("12 34 56", 0x1234 ^ 0x56),
        ("12 34 56 78", 0x1234 + 0x5678),
        ("ff ff 00 02", 0x0001),  # the word sum wraps at 16 bits
        ("80 01 80 02 7f", (0x8001 + 0x8002) & 0xFFFF ^ 0x7F),
        ("00 ff ff 00 ff", (0x00FF + 0xFF00) ^ 0xFF),
    ],
    ids=["one_byte", "odd", "even", "carry", "carry_odd", "mixed"],
)
def test_checksum_by_hand(data, ck):
    assert arcos.checksum(H(data)) == ck


def test_frame_at_its_limits():
    # COUNT 200 is the largest a Pioneer accepts: 198 DATA bytes fit, 199 do not
    data = bytes(range(198))
    ck = sum(struct.unpack(">99H", data)) & 0xFFFF
    pkt = arcos.frame(data)
    assert pkt == H("fa fb c8") + data + struct.pack(">H", ck)
    assert arcos.unframe(pkt) == data
    for bad in (b"", bytes(199)):
        with pytest.raises(arcos.ArcosError, match=_exact(f"ARCOS packet DATA must be 1..198 bytes, got "
                                                          f"{len(bad)}")):
            arcos.frame(bad)
    # a checksum whose high byte differs from its low byte, and one above 0xff00
    assert arcos.frame(H("12 34 56")) == H("fa fb 05 12 34 56 12 62")
    assert arcos.frame(H("ff 00 00 ab")) == H("fa fb 06 ff 00 00 ab ff ab")


def test_unframe_names_what_is_wrong():
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS packet too short: 3 bytes, need at least 6")):
        arcos.unframe(H("fa fb 03"))
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS packet header is fa fc, expected fa fb")):
        arcos.unframe(H("fa fc 03 00 00 00"))
    # COUNT says 4 but only 3 bytes follow: refused even though the bytes would pass as a 1-byte packet
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS COUNT byte is 4, but the packet has 3 bytes "
                                                      "after it")):
        arcos.unframe(H("fa fb 04 00 00 00"))
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS COUNT byte is 3, but the packet has 4 bytes "
                                                      "after it")):
        arcos.unframe(H("fa fb 03 00 00 00 00"))
    # COUNT 201 is over the limit even when the length matches it
    body = bytes(199)
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS COUNT byte is 201, but the packet has 201 bytes "
                                                      "after it")):
        arcos.unframe(H("fa fb c9") + body + H("00 00"))


# ----------------------------------------------------------------------------- client commands


def test_int_arg_range_is_sign_magnitude_16_bit():
    assert arcos.encode_int_arg(-0xFFFF) == H("1b ff ff")
    assert arcos.encode_int_arg(0xFFFF) == H("3b ff ff")
    for bad in (-0x10000, 0x10000):
        with pytest.raises(arcos.ArcosError, match=_exact(f"ARCOS integer argument {bad} out of range "
                                                          "-65535..65535")):
            arcos.encode_int_arg(bad)


def test_int16_arguments_at_their_limits():
    assert arcos.vel(-32768) == arcos.frame(H("0b 1b 00 80"))
    assert arcos.rvel(32767) == arcos.frame(H("15 3b ff 7f"))
    for bad in (-32769, 32768):
        with pytest.raises(arcos.ArcosError, match=_exact(f"ARCOS SETA argument {bad} out of range "
                                                          "-32768..32767")):
            arcos.seta(bad)


def test_command_number_range():
    assert arcos.encode_command_data(255) == H("ff")
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS command number 256 out of range 0..255")):
        arcos.encode_command_data(256)
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS command number -1 out of range 0..255")):
        arcos.encode_command_data(-1)


def test_string_arguments_are_latin1_and_fit_a_packet():
    # SAY with text: a length byte then the Latin-1 bytes, no NUL
    assert arcos.encode_command_data(arcos.Cmd.SAY, "hi") == H("0f 2b 02") + b"hi"
    assert arcos.encode_command_data(arcos.Cmd.POLLING, "é") == H("03 2b 01 e9")
    # 195 bytes is the longest string: command, type and length byte + 195 = 198 DATA bytes, COUNT 200
    longest = arcos.encode_command(arcos.Cmd.POLLING, b"\x01" * 195)
    assert longest[:6] == H("fa fb c8 03 2b c3") and len(longest) == 3 + 200
    assert arcos.decode_command_data(arcos.unframe(longest)) == arcos.Command(3, b"\x01" * 195)
    # one more byte is refused by name (before, 196 bytes passed here and failed only in the framing)
    for n in (196, 197):
        with pytest.raises(arcos.ArcosError, match=_exact(f"ARCOS string argument is {n} bytes, at most 195 "
                                                          "fit in a packet")):
            arcos.encode_command_data(arcos.Cmd.POLLING, b"\x01" * n)


# ----------------------------------------------------------------------------- SYNC2 reply


def test_sync2_reply_strings():
    d = arcos.decode_sync2_reply
    assert d(b"\x02") == ("", "", "")  # an echo without the strings
    assert d(b"\x02AMRISim\x00Pioneer\x00p3dx") == ("AMRISim", "Pioneer", "p3dx")  # no final NUL
    assert d(b"\x02AMRISim\x00Pioneer\x00") == ("AMRISim", "Pioneer", "")  # ends at the last one's start
    assert d(b"\x02\xe9\x00Pioneer\x00p3dx\x00") == ("é", "Pioneer", "p3dx")  # Latin-1
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS packet 0x02: string 3 missing")):
        d(b"\x02AMRISim\x00Pioneer")
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS packet 0x02: string 2 missing")):
        d(b"\x02AMRISim")


def test_sync2_reply_of_another_id_is_named():
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS SYNC2 reply must start with id 2, got nothing")):
        arcos.decode_sync2_reply(b"")
    with pytest.raises(arcos.ArcosError, match=_exact("ARCOS SYNC2 reply must start with id 2, got 03")):
        arcos.decode_sync2_reply(b"\x03AMRISim\x00")


def test_cstrings_offsets():
    # the offset after the strings: one past each NUL; a string cut off by the data's end counts as if
    # its NUL were just past the end
    data = b"\x02ab\x00c\x00de"
    assert arcos._cstrings(data, 1, 2) == (["ab", "c"], 6)
    assert arcos._cstrings(data, 1, 3) == (["ab", "c", "de"], len(data) + 1)
    assert arcos._cstrings(b"\x02\x00", 1, 1) == ([""], 2)


# ----------------------------------------------------------------------------- SIP


def _sip_head(nson: int) -> bytes:
    # type 0x32, x, y, th, lvel, rvel, battery, stall/bumpers, control, flags, compass, sonar count
    return b"\x32" + struct.pack("<HHhhhBHhHBB", 10, 20, 30, 0, 0, 120, 0, 0, 1, 0, nson)


def test_sip_refusals_name_the_sizes():
    for data, msg in (
        (b"", "not a standard SIP: type none, expected 0x30..0x34"),
        (b"\x20\x00", "not a standard SIP: type 20, expected 0x30..0x34"),
        (b"\x35" + bytes(30), "not a standard SIP: type 35, expected 0x30..0x34"),
        (b"\x32\x00\x00", "SIP too short: 3 bytes, the fixed part needs 25"),
        (_sip_head(0)[:-1], "SIP too short: 19 bytes, the fixed part needs 25"),
        # the head is complete: the sonar count says what else is needed
        (_sip_head(0), "SIP with 0 sonar readings needs 25 bytes, got 20"),
        (_sip_head(2) + H("00 e8 03 01 d0 07"), "SIP with 2 sonar readings needs 31 bytes, got 26"),
        (_sip_head(2) + H("00 e8 03 01 d0 07") + bytes(4),
         "SIP with 2 sonar readings needs 31 bytes, got 30"),
    ):
        with pytest.raises(arcos.ArcosError, match=_exact(msg)):
            arcos.decode_sip(data)
    s = arcos.decode_sip(_sip_head(2) + H("00 e8 03 01 d0 07") + bytes(5))
    assert s.sonars == ((0, 1000), (1, 2000)) and (s.xpos, s.ypos, s.thpos, s.battery) == (10, 20, 30, 120)


def _big_sip(nson: int, **ext) -> arcos.Sip:
    return arcos.Sip(sonars=tuple((i % 16, 1000 + i) for i in range(nson)), **ext)


def test_sip_encoder_fits_a_packet():
    # 20 head + 57 sonars * 3 + 5 tail + battery_x10 = 198 bytes: COUNT 200, the largest
    sip = _big_sip(57, battery_x10=125)
    data = arcos.encode_sip(sip)
    assert len(data) == 198 and arcos.frame(data)[2] == 200
    assert arcos.decode_sip(data) == sip
    four = {"battery_x10": 1, "charge_state": 2, "rotvel": 3, "fault_flags": 4}
    for big, size in ((_big_sip(58), 199), (_big_sip(56, **four), 200)):
        with pytest.raises(arcos.ArcosError, match=_exact(f"SIP DATA is {size} bytes, at most 198 fit in a "
                                                          "packet")):
            arcos.encode_sip(big)


def test_sip_encoder_errors_are_named():
    with pytest.raises(arcos.ArcosError, match=_exact("SIP extension battery_x10 is None but a later "
                                                      "extension is set")):
        arcos.encode_sip(arcos.Sip(charge_state=1))
    with pytest.raises(arcos.ArcosError, match=_exact("SIP extension rotvel is None but a later extension "
                                                      "is set")):
        arcos.encode_sip(arcos.Sip(battery_x10=1, charge_state=1, fault_flags=0))
    with pytest.raises(arcos.ArcosError, match=r"^SIP field out of range: "):
        arcos.encode_sip(arcos.Sip(battery=256))


# ----------------------------------------------------------------------------- CONFIG


def test_config_refusals_name_the_type():
    for data, got in ((b"", "none"), (b"\x21\x00", "21"), (b"\x32Pioneer\x00", "32")):
        with pytest.raises(arcos.ArcosError, match=_exact(f"not a CONFIG packet: type {got}, expected 0x20")):
            arcos.decode_config(data)


def test_config_cut_inside_a_later_string_keeps_the_fields_before():
    # old firmware: the three strings and the speeds, then the name without its NUL
    data = (b"\x20Pioneer\x00p3dx\x00SN1\x00" + struct.pack("<BHHHHH", 0, 360, 2200, 300, 2000, 1000)
            + b"Robo")
    assert arcos.decode_config(data) == {
        "robot_type": "Pioneer", "subtype": "p3dx", "serial": "SN1", "four_mots": 0, "rot_vel_top": 360,
        "trans_vel_top": 2200, "rot_accel_top": 300, "trans_accel_top": 2000, "pwm_max": 1000}
    assert arcos.decode_config(b"\x20P\xe9\x00p\x00s\x00")["subtype"] == "p"
    assert arcos.decode_config(b"\x20P\xe9\x00p\x00s\x00")["robot_type"] == "Pé"


# ----------------------------------------------------------------------------- the streaming parser

SYNC0 = H("fa fb 03 00 00 00")
VEL300 = H("fa fb 06 0b 3b 2c 01 37 3c")


def _stats(p: arcos.PacketParser) -> tuple[int, int, int, int, int]:
    s = p.stats
    return s.bytes_in, s.packets, s.junk_bytes, s.bad_checksum, s.bad_length


def test_parser_back_to_back_packets_and_counts():
    p = arcos.PacketParser()
    assert p.feed(VEL300 + SYNC0 + VEL300) == [H("0b 3b 2c 01"), H("00"), H("0b 3b 2c 01")]
    assert p.feed(b"\x07" + SYNC0) == [H("00")]
    assert _stats(p) == (24 + 7, 4, 1, 0, 0) and p.pending == 0


def test_parser_largest_packet():
    data = bytes(range(198))
    pkt = H("fa fb c8") + data + struct.pack(">H", sum(struct.unpack(">99H", data)) & 0xFFFF)
    p = arcos.PacketParser()
    assert p.feed(pkt) == [data]
    assert _stats(p) == (len(pkt), 1, 0, 0, 0)


def test_parser_junk_accounting():
    p = arcos.PacketParser()
    assert p.feed(SYNC0 + H("01 02")) == [H("00")]  # junk after a packet
    assert _stats(p) == (8, 1, 2, 0, 0) and p.pending == 0
    p = arcos.PacketParser()
    assert p.feed(H("fa 00")) == []  # 0xFA not followed by 0xFB: both are junk, nothing held
    assert _stats(p) == (2, 0, 2, 0, 0) and p.pending == 0
    p = arcos.PacketParser()
    assert p.feed(H("05 fa 00 07")) == []
    assert _stats(p) == (4, 0, 4, 0, 0) and p.pending == 0
    p = arcos.PacketParser()
    assert p.feed(H("fa fa 00 fa") + SYNC0) == [H("00")]  # a packet right after a lone 0xFA
    assert _stats(p) == (10, 1, 4, 0, 0)


def test_parser_holds_a_header_at_the_end():
    p = arcos.PacketParser()
    assert p.feed(H("00 fa fb")) == []  # header without COUNT: held, the junk before it dropped
    assert p.pending == 2 and _stats(p) == (3, 0, 1, 0, 0)
    assert p.feed(H("03 00")) == [] and p.pending == 4  # COUNT and part of the packet: held
    assert p.feed(H("00 00")) == [H("00")] and p.pending == 0
    assert _stats(p) == (7, 1, 1, 0, 0)


def test_parser_bad_count_at_the_end_is_dropped_at_once():
    for count in ("c9", "02"):
        p = arcos.PacketParser()
        assert p.feed(H(f"fa fb {count}")) == []
        assert p.pending == 0 and _stats(p) == (3, 0, 2, 0, 1)  # FB and COUNT are junk after the FA
    p = arcos.PacketParser()
    # a COUNT of 0xfa: the bad packet's COUNT byte starts the next search
    assert p.feed(H("fa fb fa fb 03 00 00 00")) == [H("00")]
    assert _stats(p) == (8, 1, 1, 0, 1)


def test_parser_bad_checksums_are_counted_and_skipped():
    p = arcos.PacketParser()
    assert p.feed(H("fa fb 03 00 00 07") + H("fa fb 03 00 00 08")) == []
    assert _stats(p) == (12, 0, 10, 2, 0)  # after each FA: FB, COUNT, DATA and the checksum are junk
    assert p.feed(H("fa fb 03 00 07 00") + SYNC0) == [H("00")]  # the checksum's high byte checked too
    assert _stats(p) == (24, 1, 15, 3, 0)
