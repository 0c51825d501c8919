"""A Pioneer (ARCOS / P2OS) base over one pyserial link: ``/dev/ttyUSB0``, a pseudo-terminal, or
``socket://host:8101`` (MobileSim / AMRISim), all through :func:`serial.serial_for_url`.

Connection follows ARIA: SYNC0, SYNC1, SYNC2 each waiting up to ``sync_wait`` s for its echo (a reply
with another id restarts at SYNC0; a SIP means the robot is still open from an earlier client, so
CLOSE is sent first; after two silent tries in a row CLOSE, after three OPEN "to dislodge"); the SYNC2
echo carries name, class, subclass. Then OPEN 1, CONFIG 1 every 200 ms for up to ``config_wait`` s
(optional), ENABLE 1 (a Pioneer 2 comes up with its motors disabled), SETV/SETRV from the limits, and
zero velocity. Afterwards every :meth:`ArcosBase.poll` unwraps the 15-bit odometry counters into a pose
in metres and radians (odometry frame of the firmware: x forward at OPEN, y left, θ counter-clockwise).

Units: SI outside (m, m/s, rad, rad/s, V); mm, mm/s, deg/s and encoder units only inside, converted
with the model's factors from ``config/bases/<model>.yaml``.
"""

from __future__ import annotations

import collections
import math
import select
import socket

import serial

from robot_driver import arcos
from robot_driver.base import (
    Base,
    BaseDisconnected,
    BaseError,
    BaseInfo,
    BaseStatus,
    Limits,
    Odometry,
    RangeReading,
)
from robot_driver.clock import WALL, Clock
from robot_driver.models import ArcosParams, BaseConfig

_PKT_EXPIRE_S = 0.1  #: a partial packet with no new byte for this long is dropped (ARIA: ~100 ms)


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def unwrap15(prev: int, new: int) -> int:
    """Signed step between two 15-bit counter readings, assuming |step| < 0x4000 (half the range)."""
    d = (new - prev) & 0x7FFF
    return d - 0x8000 if d >= 0x4000 else d


def signed15(v: int) -> int:
    """A 15-bit counter read as a signed value (0x7FFC → -4)."""
    v &= 0x7FFF
    return v - 0x8000 if v >= 0x4000 else v


def sniff_protocol(raw: bytes) -> str | None:
    """Name the protocol in bytes that are not ARCOS, if it is one we can recognise ("MAVLink").

    One CRC-valid MAVLink frame turns up by chance in a few kilobytes of noise (a Pioneer read at the
    wrong baud rate), so a protocol is named only when at least two frames from the same system and
    component are found, of messages the dialect knows (a frame of an unknown id has no CRC seed to
    check it by: repeated noise such as ``fe 09 fe 09 ...`` parses as such frames)."""
    if not raw:
        return None
    try:
        from pymavlink.dialects.v20 import common as mavcommon

        m = mavcommon.MAVLink(None)
        m.robust_parsing = True
        msgs = [x for x in (m.parse_buffer(bytes(raw)) or [])
                if x.get_type() != "BAD_DATA" and not x.get_type().startswith("UNKNOWN_")]
        senders = collections.Counter((x.get_srcSystem(), x.get_srcComponent()) for x in msgs)
        if senders and max(senders.values()) >= 2:
            return "MAVLink"
    except Exception:  # noqa: BLE001 - only a diagnosis; any failure means "don't know"
        pass
    return None


class ArcosBase(Base):
    """A Pioneer base speaking ARCOS/P2OS.

    ``ArcosBase(url, config, baudrate=None)``: ``config`` is a :class:`robot_driver.models.BaseConfig`
    with ``protocol: arcos``; ``baudrate`` overrides its ``baud``. Timing knobs (seconds): ``sync_wait``
    per handshake step (ARIA 1.0), ``config_wait`` for the optional CONFIG packet (ARIA 1.0),
    ``write_timeout`` for one write. ``clock`` (:mod:`robot_driver.clock`) gives every time it reads,
    waits and stamps; a port object with ``wait_readable(timeout)`` is waited on through it.

    Counters for diagnosis: :attr:`stats` (parser counters, bytes and packets out, SIPs, connects).
    """

    def __init__(
        self,
        url: str,
        config: BaseConfig,
        baudrate: int | None = None,
        *,
        sync_wait: float = 1.0,
        config_wait: float = 1.0,
        write_timeout: float = 0.5,
        enable_wait: float = 1.0,
        clock: Clock = WALL,
    ) -> None:
        if config.arcos is None:
            raise BaseError(f"{config.path}: protocol is {config.protocol!r}, not 'arcos'")
        self.clock = clock
        self.url = url
        self.config = config
        self.params: ArcosParams = config.arcos
        self.limits: Limits = config.limits
        self.baudrate = int(baudrate or self.params.baud)
        self.sync_wait = sync_wait
        self.config_wait = config_wait
        self.write_timeout = write_timeout
        self.enable_wait = enable_wait
        sensors = config.sensors
        self._sonar_index = dict(sensors.sonar_index) if sensors is not None else {}
        self._ser: serial.SerialBase | None = None
        self.info: BaseInfo | None = None
        self.config_packet: dict[str, int | str] | None = None
        self.warnings: list[str] = []
        self.connects = 0
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self.parser = arcos.PacketParser()
        self._queue: collections.deque[bytes] = collections.deque()
        self._raw_capture = bytearray()
        self._last_byte_mono = 0.0
        self._last_write_mono = 0.0
        self._last_sip_mono: float | None = None
        self._sip: arcos.Sip | None = None
        self._odom: Odometry | None = None
        self._raw_xy: tuple[int, int] | None = None
        self._x_mm = 0.0
        self._y_mm = 0.0
        self._connected = False
        self._lost_reason = ""
        self.bytes_out = 0
        self.packets_out = 0
        self.sips = 0
        self.last_command: tuple[int, int] | None = None  #: last (VEL mm/s, RVEL deg/s) or VEL2 units sent
        self._ranges: list[RangeReading] = []
        self._sensor_errors = 0
        self.sonar_readings = 0

    @property
    def stats(self) -> dict[str, int]:
        d = self.parser.stats.as_dict()
        d.update(bytes_out=self.bytes_out, packets_out=self.packets_out, sips=self.sips,
                 sonar_readings=self.sonar_readings, sensor_errors=self._sensor_errors)
        d["connects"] = self.connects
        return d

    # ------------------------------------------------------------------ low-level I/O

    def _open_port(self) -> None:
        try:
            self._ser = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0, write_timeout=self.write_timeout
            )
        except (serial.SerialException, OSError, ValueError) as e:
            raise BaseError(f"cannot open {self.url}: {e}") from None
        sock = getattr(self._ser, "_socket", None)  # socket://: pyserial leaves Nagle on
        if sock is not None:
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise BaseDisconnected(f"{self.url}: port is not open")
        try:
            self._ser.write(data)
        except serial.SerialTimeoutException:
            self._lost(f"{self.url}: write timed out after {self.write_timeout} s")
        except (serial.SerialException, OSError) as e:
            self._lost(f"{self.url}: write failed: {e}")
        self.bytes_out += len(data)
        self.packets_out += 1
        self._last_write_mono = self.clock.monotonic()

    def _lost(self, reason: str) -> None:
        self._connected = False
        self._lost_reason = reason
        raise BaseDisconnected(reason)

    def _read(self, timeout: float) -> bytes:
        """Bytes available within ``timeout`` s (b"" if none)."""
        ser = self._ser
        if ser is None:
            raise BaseDisconnected(f"{self.url}: port is not open")
        try:
            if timeout > 0:
                wait = getattr(ser, "wait_readable", None)  # a simulated line (lockstep runs) waits itself
                if wait is not None:
                    if not wait(timeout):
                        return b""
                else:
                    r, _, _ = select.select([ser.fileno()], [], [], timeout)
                    if not r:
                        return b""
            data = ser.read(4096)
        except (serial.SerialException, OSError, ValueError) as e:
            self._lost(f"{self.url}: read failed ({e}): port closed or device unplugged")
        if data:
            self._last_byte_mono = self.clock.monotonic()
            if len(self._raw_capture) < 4096:
                self._raw_capture += data[: 4096 - len(self._raw_capture)]
        return data

    def _pump(self, timeout: float) -> None:
        """Read once (waiting up to ``timeout``) and queue complete packets."""
        data = self._read(timeout)
        if data:
            self._queue.extend(self.parser.feed(data))
        elif self.parser.pending and self.clock.monotonic() - self._last_byte_mono > _PKT_EXPIRE_S:
            self._queue.extend(self.parser.expire())

    def _next_packet(self, timeout: float) -> bytes | None:
        """The next packet DATA, waiting up to ``timeout`` s."""
        deadline = self.clock.monotonic() + timeout
        while not self._queue:
            left = deadline - self.clock.monotonic()
            if left <= 0:
                return None
            self._pump(min(left, _PKT_EXPIRE_S))
        return self._queue.popleft()

    # ------------------------------------------------------------------ connection

    def connect(self, timeout: float = 10.0) -> BaseInfo:
        self._close_port()
        self._reset_state()
        self.warnings = []
        self.config_packet = None
        self._open_port()
        try:
            info = self._handshake(self.clock.monotonic() + timeout)
        except BaseError:
            self.close()  # a robot already OPENed is stopped, disabled and CLOSEd; not connected either way
            raise
        self.info = info
        self.connects += 1
        return info

    def _diagnose(self, elapsed: float, tries: int, seen: set[int]) -> str:
        st = self.parser.stats
        if st.bytes_in == 0:
            return (
                f"no answer from {self.url} in {elapsed:.1f} s ({tries} SYNC packets sent): is the robot "
                f"switched on, the cable plugged in and the port right?"
            )
        if st.packets == 0:
            other = sniff_protocol(bytes(self._raw_capture))
            if other:
                return (
                    f"{self.url} speaks {other}, not ARCOS: use a {other} base configuration "
                    f"(protocol: mavlink), not {self.config.name}"
                )
            return (
                f"{self.url} sent {st.bytes_in} bytes but no valid ARCOS packet ({st.junk_bytes} junk bytes, "
                f"{st.bad_checksum} bad checksums) at {self.baudrate} baud: wrong baud rate (try --baud "
                f"9600, 38400 or 115200), or not an ARCOS robot"
            )
        ids = ", ".join(f"{i:#04x}" for i in sorted(seen))
        return (
            f"{self.url}: ARCOS packets arrived (ids {ids}) but the SYNC0/1/2 handshake did not complete in "
            f"{elapsed:.1f} s"
        )

    def _handshake(self, deadline: float) -> BaseInfo:
        t0 = self.clock.monotonic()
        state = 0
        silent_in_a_row = 0
        tries = 0
        seen: set[int] = set()
        sync = (arcos.sync0(), arcos.sync1(), arcos.sync2())
        names = ("", "", "")
        while True:
            now = self.clock.monotonic()
            if now >= deadline:
                raise BaseError(self._diagnose(now - t0, tries, seen))
            self._write(sync[state])
            tries += 1
            pkt = self._next_packet(min(self.sync_wait, deadline - now))
            if pkt is None:
                silent_in_a_row += 1
                state = 0
                if silent_in_a_row == 2:
                    self._write(arcos.close())
                elif silent_in_a_row >= 3:
                    self._write(arcos.open_())
                    silent_in_a_row = 0
                continue
            silent_in_a_row = 0
            seen.add(pkt[0])
            if pkt[0] == state:
                if state == 2:
                    try:
                        names = arcos.decode_sync2_reply(pkt)
                    except arcos.ArcosError as e:
                        self.warnings.append(f"{self.url}: SYNC2 reply: {e}")
                    break
                state += 1
            elif pkt[0] in arcos.SIP_TYPES:
                # still open from an earlier client: close it and start over
                self._write(arcos.close())
                self._drain(0.2)
                state = 0
            else:
                state = 0
        name, cls, sub = names
        if sub and sub.lower() != self.params.subclass.lower():
            self.warnings.append(
                f"{self.url}: the robot says subclass {sub!r}, the configuration {self.config.name} is for "
                f"{self.params.subclass!r}: check --base"
            )
        self._write(arcos.open_())
        self._connected = True
        self._read_config(deadline)
        self._maybe_switch_baud()
        self._write(arcos.enable(True))
        if self._sonar_index:
            self._write(arcos.sonar(True))  # the guard needs the ring (on by default; say so anyway)
        if self.params.set_firmware_limits:
            self._write(arcos.setv(min(32767, math.ceil(self.limits.max_v * 1000))))
            self._write(arcos.setrv(min(32767, math.ceil(math.degrees(self.limits.max_w)))))
        self.send_velocity(0.0, 0.0)
        self._wait_first_sip(deadline)
        firmware = ""
        if self.config_packet:
            c = self.config_packet
            firmware = " ".join(
                f"{k}={c[k]}" for k in ("robot_type", "subtype", "serial", "firmware_version") if c.get(k)
            )
        return BaseInfo(protocol="arcos", name=name, robot_class=cls, subclass=sub, firmware=firmware)

    def _drain(self, seconds: float) -> None:
        end = self.clock.monotonic() + seconds
        while self.clock.monotonic() < end:
            self._pump(end - self.clock.monotonic())
        self._queue.clear()

    def _read_config(self, deadline: float) -> None:
        end = min(deadline, self.clock.monotonic() + self.config_wait)
        next_ask = 0.0
        while self.clock.monotonic() < end:
            now = self.clock.monotonic()
            if now >= next_ask:
                self._write(arcos.config_request())
                next_ask = now + 0.2
            pkt = self._next_packet(min(next_ask, end) - self.clock.monotonic())
            if pkt is not None:
                self._handle(pkt)
                if self.config_packet is not None:
                    return

    def _maybe_switch_baud(self) -> None:
        """ARIA's baud switch: when CONFIG says AUTOBAUD 2 and ``switch_to_baud`` is faster than the
        current rate, send HOSTBAUD, switch the port, PULSE, and wait up to 0.9 s for any packet; with
        none, go back to the old rate. Serial ports only (not ``socket://``)."""
        new = self.params.switch_to_baud
        c = self.config_packet
        if (not c or c.get("auto_baud") != 2 or not new or new <= self.baudrate
                or "://" in self.url or self._ser is None):
            return
        old = self.baudrate
        self._write(arcos.hostbaud(new))
        try:
            self._ser.flush()
            self.clock.sleep(0.01)
            self._ser.baudrate = new
        except (serial.SerialException, OSError, ValueError) as e:
            self.warnings.append(f"{self.url}: could not switch to {new} baud: {e}")
            return
        self._queue.clear()
        self._write(arcos.pulse())
        pkt = self._next_packet(0.9)
        if pkt is not None:
            self.baudrate = new
            self._handle(pkt)
            return
        self._ser.baudrate = old
        self.warnings.append(f"{self.url}: no answer at {new} baud after HOSTBAUD, staying at {old}")

    def _wait_first_sip(self, deadline: float) -> None:
        end = min(deadline, self.clock.monotonic() + max(3 * self.params.sip_timeout, self.enable_wait))
        while self.clock.monotonic() < end:
            pkt = self._next_packet(end - self.clock.monotonic())
            if pkt is not None:
                self._handle(pkt)
            if self._sip is not None and self._sip.motors_enabled:
                return
        if self._sip is None:
            raise BaseError(f"{self.url}: handshake done (SYNC0-2, OPEN) but no SIP arrived: not streaming")
        if not self._sip.motors_enabled:
            self.warnings.append(
                f"{self.url}: motors still disabled after ENABLE 1 (robot STOP button pressed, or MOTORS "
                f"switch off)"
            )

    # ------------------------------------------------------------------ packets

    def _handle(self, pkt: bytes) -> bool:
        """Process one packet DATA; True if it was a SIP."""
        t = pkt[0]
        if t in arcos.SIP_TYPES:
            try:
                sip = arcos.decode_sip(pkt)
            except arcos.ArcosError:
                self.parser.stats.bad_length += 1
                self._sensor_errors += 1  # its sonar readings are lost with it: counted, not "free"
                return False
            self._on_sip(sip)
            return True
        if t == arcos.CONFIG_PACKET:
            try:
                self.config_packet = arcos.decode_config(pkt)
            except arcos.ArcosError as e:
                self.warnings.append(f"{self.url}: CONFIG packet: {e}")
        return False

    def _on_sip(self, sip: arcos.Sip) -> None:
        p = self.params
        if self._raw_xy is None:
            self._x_mm = signed15(sip.xpos) * p.dist_conv_factor
            self._y_mm = signed15(sip.ypos) * p.dist_conv_factor
        else:
            self._x_mm += unwrap15(self._raw_xy[0], sip.xpos) * p.dist_conv_factor
            self._y_mm += unwrap15(self._raw_xy[1], sip.ypos) * p.dist_conv_factor
        self._raw_xy = (sip.xpos, sip.ypos)
        lv = sip.lvel * p.vel_conv_factor
        rv = sip.rvel * p.vel_conv_factor
        if sip.rotvel is not None:
            w = math.radians(sip.rotvel / 10.0)
        else:
            w = (rv - lv) / 2.0 * p.diff_conv_factor
        self._sip = sip
        self._last_sip_mono = self.clock.monotonic()
        self.sips += 1
        if sip.sonars and self._sonar_index:
            mono, ns = self._last_sip_mono, self.clock.time_ns()
            for number, raw in sip.sonars:
                k = self._sonar_index.get(number)
                if k is None:
                    self._sensor_errors += 1  # a sonar number the configuration does not have
                    continue
                self._ranges.append(RangeReading(k, raw * p.range_conv_factor / 1000.0, mono, ns))
                self.sonar_readings += 1
            del self._ranges[:-256]  # nobody reading: keep the newest
        self._odom = Odometry(
            stamp_ns=self.clock.time_ns(), x=self._x_mm / 1000.0, y=self._y_mm / 1000.0,
            theta=wrap_angle(sip.thpos * p.angle_conv_factor), v=(lv + rv) / 2000.0, w=w,
        )

    # ------------------------------------------------------------------ Base API

    def velocity_packets(self, u1: float, u2: float) -> bytes:
        """The bytes :meth:`send_velocity` writes for (u1 m/s, u2 rad/s), after clamping to the
        firmware's absolute caps and quantising (VEL 1 mm/s, RVEL 1 deg/s, VEL2 Vel2Divisor mm/s)."""
        p = self.params
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise BaseError(f"velocity command must be finite, got u1={u1}, u2={u2}")
        u1 = max(-p.absolute_max_v, min(p.absolute_max_v, u1))
        u2 = max(-p.absolute_max_w, min(p.absolute_max_w, u2))
        if p.velocity_command == "vel2":
            half = u2 / p.diff_conv_factor  # mm/s: (r - l) / 2
            vmm = u1 * 1000.0
            left = max(-128, min(127, round((vmm - half) / p.vel2_divisor)))
            right = max(-128, min(127, round((vmm + half) / p.vel2_divisor)))
            self.last_command = (left, right)
            return arcos.vel2(left, right)
        mm = round(u1 * 1000.0)
        deg = round(math.degrees(u2))
        self.last_command = (mm, deg)
        return arcos.vel(mm) + arcos.rvel(deg)

    def send_velocity(self, u1: float, u2: float) -> None:
        self._write(self.velocity_packets(u1, u2))

    def poll(self, timeout: float = 0.0) -> bool:
        if self._ser is None or not self._connected:
            raise BaseDisconnected(self._lost_reason or f"{self.url}: not connected")
        got = False
        end = self.clock.monotonic() + timeout
        while True:
            self._pump(max(0.0, min(end - self.clock.monotonic(), _PKT_EXPIRE_S)))
            while self._queue:
                got = self._handle(self._queue.popleft()) or got
            now = self.clock.monotonic()
            if got or now >= end:
                break
        if self._last_sip_mono is not None and now - self._last_sip_mono > self.params.sip_timeout:
            age = now - self._last_sip_mono
            reason = f"{self.url}: no SIP for {age:.2f} s (limit {self.params.sip_timeout} s)"
            try:
                self.send_velocity(0.0, 0.0)
            except BaseError:
                pass
            self._lost(reason)
        if now - self._last_write_mono >= self.params.keepalive:
            self._write(arcos.pulse())
        return got

    @property
    def odometry(self) -> Odometry | None:
        return self._odom

    @property
    def status(self) -> BaseStatus:
        now = self.clock.time_ns()
        s = self._sip
        if s is None:
            faults = (self._lost_reason,) if self._lost_reason else ()
            return BaseStatus(stamp_ns=now, connected=self._connected, faults=faults)
        faults = []
        if not s.motors_enabled:
            faults.append("motors disabled")
        if s.estop_pressed:
            faults.append("STOP button pressed")
        if s.stall_left or s.stall_right:
            faults.append("wheel stall")
        if self._lost_reason:
            faults.append(self._lost_reason)
        battery = (s.battery_x10 if s.battery_x10 else s.battery) / 10.0
        return BaseStatus(
            stamp_ns=now, connected=self._connected, battery_v=battery, motors_enabled=s.motors_enabled,
            stall_left=s.stall_left, stall_right=s.stall_right, bumpers_front=s.bumpers_front,
            bumpers_rear=s.bumpers_rear, estop_pressed=s.estop_pressed, ledge_ir=(s.flags >> 7) & 0x3,
            ready=self._connected and s.motors_enabled and not s.estop_pressed, faults=tuple(faults),
        )

    def take_ranges(self) -> list[RangeReading]:
        out, self._ranges = self._ranges, []
        return out

    @property
    def sensor_errors(self) -> int:
        return self._sensor_errors

    @property
    def keepalive_period(self) -> float:
        return self.params.keepalive

    @property
    def connected(self) -> bool:
        return self._connected

    def stop(self) -> None:
        self.send_velocity(0.0, 0.0)

    def estop(self) -> None:
        self.last_command = (0, 0)
        self._write(arcos.e_stop())

    def close(self) -> None:
        if self._ser is not None and self._connected:
            try:
                self._write(self.velocity_packets(0.0, 0.0) + arcos.enable(False))
                self._ser.flush()
                self.clock.sleep(0.1)
                self._write(arcos.close())
                self._ser.flush()
            except (BaseError, serial.SerialException, OSError):
                pass
        self._connected = False
        self._close_port()

    def _close_port(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            self._ser = None
