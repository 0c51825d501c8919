"""Fuzz the ARCOS codec (``robot_driver/arcos.py``): the streaming :class:`PacketParser` and the
decoders a client and a server apply to what it delivers.

The input is a script: junk bytes, well-framed packets (framed here with the manual's checksum, not
with the codec's ``frame``), packets with one byte changed, chunk boundaries and ``expire()`` calls.
It checks that

* ``feed``/``expire`` never raise, deliver DATA of 1..198 bytes, and hold at most one packet's worth of
  bytes (bounded memory);
* with no junk and no damage, exactly the packets framed are delivered, in order;
* ``decode_sip``, ``decode_config``, ``decode_sync2_reply``, ``decode_command_data`` and ``unframe``
  raise nothing but :class:`ArcosError`, and what they decode encodes and decodes again to the same.

Nothing is sent anywhere: no port is opened. Run through ``tests/fuzz/run.py``, or
``python tests/fuzz/fuzz_arcos.py [CORPUS] -max_total_time=120``.
"""

from __future__ import annotations

import atheris

with atheris.instrument_imports(include=["robot_driver"]):
    from robot_driver import arcos

MAX_HELD = arcos.MAX_COUNT + 3  # header, COUNT, and COUNT bytes: one packet at most waits for its rest


def manual_frame(data: bytes) -> bytes:
    """Header, COUNT, DATA, checksum (16-bit big-endian word sum, odd byte XORed in; high byte first)."""
    c = 0
    for i in range(0, len(data) - 1, 2):
        c = (c + (data[i] << 8 | data[i + 1])) & 0xFFFF
    if len(data) % 2:
        c ^= data[-1]
    return b"\xfa\xfb" + bytes((len(data) + 2,)) + data + bytes((c >> 8, c & 0xFF))


def check_decoders(data: bytes) -> None:
    try:
        sip = arcos.decode_sip(data)
    except arcos.ArcosError:
        pass
    else:
        assert arcos.decode_sip(arcos.encode_sip(sip)) == sip, (data.hex(), sip)
    try:
        cfg = arcos.decode_config(data)
    except arcos.ArcosError:
        pass
    else:
        assert arcos.decode_config(arcos.encode_config(cfg)) == cfg, data.hex()
    try:
        arcos.decode_sync2_reply(data)
    except arcos.ArcosError:
        pass
    try:
        cmd = arcos.decode_command_data(data)
    except arcos.ArcosError:
        pass
    else:
        again = arcos.decode_command_data(arcos.encode_command_data(cmd.cmd, cmd.arg))
        assert again.cmd == cmd.cmd and again.arg == cmd.arg, (data.hex(), cmd, again)


def check_delivered(parser: arcos.PacketParser, got: list[bytes], out: list[bytes]) -> None:
    assert parser.pending <= MAX_HELD, parser.pending
    for d in got:
        assert isinstance(d, bytes) and 1 <= len(d) <= arcos.MAX_COUNT - 2, d
        check_decoders(d)
    out += got


def one_input(raw: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(raw)
    parser = arcos.PacketParser()
    framed: list[bytes] = []
    out: list[bytes] = []
    pending = bytearray()
    clean = True
    for _ in range(64):
        if not fdp.remaining_bytes():
            break
        op = fdp.ConsumeIntInRange(0, 5)
        if op == 0:  # line noise
            junk = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 300))
            pending += junk
            clean = clean and not junk
        elif op in (1, 2):  # a good packet (type byte first: SIPs, CONFIG, SYNC replies, commands)
            data = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, arcos.MAX_COUNT - 2))
            if data:
                framed.append(data)
                pending += manual_frame(data)
        elif op == 3:  # a packet with one byte changed (may still be good if the change is in junk)
            data = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, arcos.MAX_COUNT - 2))
            if data:
                pkt = bytearray(manual_frame(data))
                i = fdp.ConsumeIntInRange(0, len(pkt) - 1)
                pkt[i] ^= fdp.ConsumeIntInRange(1, 255)
                pending += pkt
                clean = False
        elif op == 4:  # a chunk boundary: what the serial port returns in one read
            check_delivered(parser, parser.feed(bytes(pending)), out)
            pending.clear()
        else:  # no more bytes came for a while
            check_delivered(parser, parser.feed(bytes(pending)), out)
            pending.clear()
            assert not clean or parser.pending == 0, parser.pending  # only whole packets were fed
            check_delivered(parser, parser.expire(), out)
    check_delivered(parser, parser.feed(bytes(pending)), out)
    if clean:
        assert out == framed, (len(out), len(framed))
    try:
        arcos.unframe(raw[: arcos.MAX_COUNT + 3])
    except arcos.ArcosError:
        pass


def seeds() -> list[bytes]:
    """Starting inputs: scripts that frame a SIP, a CONFIG packet and SYNC replies."""
    sip = arcos.encode_sip(arcos.Sip(moving=True, xpos=100, ypos=200, thpos=-5, lvel=300, rvel=-300,
                                     battery=121, sonars=((0, 500), (1, 700)), battery_x10=1215))
    cfg = arcos.encode_config({"robot_type": "Pioneer", "subtype": "p3dx-sh", "serial": "x"})
    out = []
    sync2 = arcos.encode_sync2_reply("MyBot", "Pioneer", "p3dx-sh")
    for data in (sip, cfg, sync2, b"\x00", b"\x0b\x3b\x10\x00"):
        out.append(bytes((1, len(data))) + data + b"\x04")
    return out


if __name__ == "__main__":
    from _harness import main

    main(one_input, seeds)
