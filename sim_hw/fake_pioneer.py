"""A fake Pioneer 2/3 base: an ARCOS server on a pseudo-terminal and/or a TCP port, driving a world.

Behaviour (from the ARCOS/P2OS facts; see ``sim_hw.arcos_server`` for the wire format):

* not connected: SYNC0 / SYNC1 are echoed, SYNC2 is answered with name, class and subclass; bytes
  that are not a packet (ARIA's ``"WMS2\\r"``) are skipped; bad checksums are ignored.
* OPEN (with or without its int argument) after SYNC2 starts the SIP stream (every ``sip_period`` s,
  type 0x33 while moving, 0x32 stopped, positions with the model's DistConvFactor and a 15-bit
  roll-over); motors are DISABLED until ``ENABLE 1`` (as a real Pioneer 2).
* VEL / RVEL / ROTATE / VEL2 drive the world (clamped to SETV / SETRV and the model's maxima),
  SETA / SETRA set accelerations (negative: deceleration), STOP, E_STOP (maximum deceleration),
  PULSE (keep-alive), ENABLE, SONAR, BUMPSTALL, HOSTBAUD, SETO, CONFIG (answered with a 0x20 packet).
  HEAD / DHEAD / DCHEAD turn to an (odometry) heading at up to SETRV, MOVE drives a distance at up
  to SETV (simple servo loops; VEL cancels MOVE, RVEL / ROTATE / VEL2 cancel a heading).
* watchdog: with no valid packet for ``watchdog`` s the drives stop (motors stay enabled); the next
  packet re-arms it, the old velocity is not resumed.
* CLOSE, a TCP client that goes away, or (pty) ``lost_client_timeout`` s of silence: drives stopped,
  motors disabled, back to not connected. One client at a time.
* sonar (after SONAR 1): the ring of the model (ARIA's SonarUnit geometry, :mod:`sim_hw.sonar`) fires
  front and rear banks in parallel, one transducer each every 40 ms; each SIP carries the readings
  fired since the last one, cast against ``obstacles`` (walls, boxes, pillars, moving boxes: nearest
  echo over a 30° beam, 0.1–5 m, ``sonar_noise`` m of Gaussian noise; 5 m = no echo).
* bumpers: the footprint touching an obstacle presses the front or rear ring's segment (bits in the
  SIP) and stops the drives at once, as a collision does (faults can press them too).

Run it in a thread: ``with FakePioneer(world, pty=True) as fp: print(fp.pty_path)``.
"""

from __future__ import annotations

import math
import select
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_driver.clock import WALL, Clock
from sim_hw import arcos_server as ac
from sim_hw import sonar as sn
from sim_hw.fake_base import FakeBase
from sim_hw.faults import FaultConfig, FaultRunner, FaultyLink
from sim_hw.links import Link, PtyLink, TcpServerLink
from sim_hw.world import DiffDriveWorld

__all__ = ["FakePioneer"]

HOSTBAUD_RATES = {0: 9600, 1: 19200, 2: 38400, 3: 57600, 4: 115200}


@dataclass
class _Session:
    link: FaultyLink
    reader: ac.PacketReader = field(default_factory=ac.PacketReader)
    sync_stage: int = 0  #: 0 none, 1 after SYNC0, 2 after SYNC1, 3 after SYNC2
    last_rx: float = 0.0  #: monotonic time of the last valid packet
    last_byte: float = 0.0


class FakePioneer(FakeBase):
    """An ARCOS server for ``world``.

    Parameters: ``model`` (ARIA subclass, e.g. "p3dx", "p2de"), ``pty`` (serve a pseudo-terminal),
    ``symlink`` (path of a symlink to its slave device; implies ``pty``), ``tcp_port`` (serve TCP; 0 =
    any free port), ``tcp_host``, ``name`` (SYNC2 robot name), ``sip_period`` (s), ``watchdog`` (s),
    ``lost_client_timeout`` (s of silence after which a pty client counts as gone; None = never),
    ``motors_enabled_on_open`` (False like a Pioneer 2; True like AMRISim), ``faults``
    (:class:`~sim_hw.faults.FaultConfig` or its dict), ``step_world`` (advance the world in real time
    from this fake's thread), ``battery_v`` (V), ``log`` (callable taking a line, default stderr),
    ``clock`` (:mod:`robot_driver.clock`: every time it reads), ``links`` (links of its own to serve as
    well: a lockstep run's simulated line).
    Life cycle (``start``, ``stop``, ``with``, ``where``, ``pty_path``, ``tcp_port``): :class:`FakeBase`.
    """

    thread_name = "fake-pioneer"

    def __init__(self, world: DiffDriveWorld, model: str = "p3dx", *, pty: bool = False,
                 symlink: str | None = None, tcp_port: int | None = None, tcp_host: str = "127.0.0.1",
                 name: str = "omniservo-sim", sip_period: float = 0.1, watchdog: float = 2.0,
                 lost_client_timeout: float | None = 5.0, motors_enabled_on_open: bool = False,
                 faults: FaultConfig | dict[str, Any] | None = None, step_world: bool = True,
                 battery_v: float = 13.0, log=None, obstacles: sn.Obstacles | None = None,
                 sonar_noise: float = 0.01, seed: int = 0, clock: Clock = WALL,
                 links: list[Link] | None = None) -> None:
        super().__init__()
        self.world = world
        self.model = ac.model(model)
        self.name = name
        self.sip_period = float(sip_period)
        self.watchdog = float(watchdog)
        self.lost_client_timeout = lost_client_timeout
        self.motors_enabled_on_open = motors_enabled_on_open
        self.step_world = step_world
        self.battery_v = battery_v
        self.log = log if log is not None else (lambda m: print(f"fake pioneer: {m}", file=sys.stderr))
        self.fault_config = faults if isinstance(faults, FaultConfig) else FaultConfig.from_dict(faults)
        self.clock = clock
        if symlink is not None:
            pty = True
        raw: list[Link] = list(links or ())
        if not pty and tcp_port is None and not raw:
            raise ValueError("FakePioneer: serve a pty (pty=True or symlink=PATH) and/or a TCP port")
        try:
            if pty:
                raw.append(PtyLink(symlink))
            if tcp_port is not None:
                raw.append(TcpServerLink(tcp_port, tcp_host))
        except Exception:
            for lk in raw:
                lk.close()
            raise
        self.links = [FaultyLink(lk, self.fault_config, clock=clock.monotonic) for lk in raw]
        self._sessions = [_Session(lk) for lk in self.links]
        self._owner: _Session | None = None  #: the session that is OPEN
        self._faults = FaultRunner(self.fault_config, self, log=self.log)
        cfg = world.config
        self._max_v = min(self.model.max_velocity, cfg.max_v * 1000.0)  # mm/s (SETV)
        self._max_rv = min(self.model.max_rvelocity, math.degrees(cfg.max_w))  # deg/s (SETRV)
        self.config_values = ac.ConfigValues(
            subclass=self.model.subclass, name=name,
            trans_vel_max=int(self._max_v), rot_vel_max=int(self._max_rv),
            trans_accel=int(cfg.max_acc_v * 1000), trans_decel=int(cfg.max_dec_v * 1000),
            rot_accel=int(math.degrees(cfg.max_acc_w)), rot_decel=int(math.degrees(cfg.max_dec_w)),
            watchdog_ms=int(self.watchdog * 1000), sip_cycle_ms=int(round(self.sip_period * 1000)))
        self._lock = threading.RLock()
        # robot state
        self.motors_enabled = False
        self.sonar_enabled = False
        self.stop_button = False
        self.bumpstall = 0
        self.host_baud = 9600
        self.watchdog_tripped = False
        self._v = 0.0  #: commanded forward speed, m/s
        self._w = 0.0  #: commanded yaw rate, rad/s
        self._head: float | None = None  #: heading servo target (odometry frame, rad)
        self._move: tuple[float, float, float, float] | None = None  #: x0, y0, theta0 (m, rad), distance (m)
        self._sonar_next = 0
        self._bump_stalled = False
        self.obstacles = obstacles if obstacles is not None else sn.Obstacles()
        self.sonar_noise = float(sonar_noise)
        self._rng = np.random.default_rng(seed)
        ring = sn.RINGS.get(self.model.subclass, sn.RINGS["p3dx"])
        self._ring = [(x, y, math.radians(h)) for x, y, h in ring]
        self._footprint = sn.FOOTPRINTS.get(self.model.subclass, sn.FOOTPRINTS["p3dx"])
        self._cycler = sn.SonarCycler((range(0, 8), range(8, len(self._ring))))
        self.contact = (0, 0)  #: bumper bits pressed by obstacles (not by faults)
        self.contacts = 0  #: how many times the robot touched an obstacle
        # counters
        self.counts: dict[str, int] = {}
        self.unsupported: dict[str, int] = {}
        self.sips_sent = 0
        self.sessions_opened = 0

    # ------------------------------------------------------------------ connection
    @property
    def connected(self) -> bool:
        """True while a client has the connection OPEN."""
        return self._owner is not None

    # ------------------------------------------------------------------ hooks for faults and tests
    def set_stop_button(self, pressed: bool) -> None:
        """The robot's red STOP button: pressing disables the motors and stops at once; releasing
        leaves them disabled until ENABLE 1 (or the MOTORS button)."""
        with self._lock:
            self.stop_button = bool(pressed)
            if pressed:
                self.motors_enabled = False
                self._head = self._move = None
                self._v = self._w = 0.0
                self.world.emergency_stop()

    def press_motors_button(self) -> None:
        """The white MOTORS button: enables the motors (unless STOP is pressed)."""
        with self._lock:
            if not self.stop_button:
                self.motors_enabled = True

    def status(self) -> dict[str, Any]:
        """A snapshot for status lines and tests (SI units; truth included, for display only)."""
        with self._lock:
            x, y, th = self.world.true_pose
            return {
                "connected": self.connected, "motors_enabled": self.motors_enabled,
                "watchdog_tripped": self.watchdog_tripped, "stop_button": self.stop_button,
                "cmd_v": self._v, "cmd_w": self._w, "true_pose": (x, y, th),
                "true_velocity": self.world.true_velocity, "sips": self.sips_sent,
                "bad_checksums": sum(s.reader.bad_checksum for s in self._sessions),
                "junk_bytes": sum(s.reader.junk for s in self._sessions), "host_baud": self.host_baud,
            }

    def status_line(self) -> str:
        s = self.status()
        x, y, th = s["true_pose"]
        v, w = s["true_velocity"]
        state = "OPEN" if s["connected"] else "no client"
        motors = "on" if s["motors_enabled"] else "off"
        wd = " WATCHDOG" if s["watchdog_tripped"] else ""
        stop = " STOP" if s["stop_button"] else ""
        return (f"{state:9s} motors {motors:3s}{wd}{stop} v={v:+.3f} m/s w={w:+.3f} rad/s "
                f"truth x={x:+.3f} y={y:+.3f} th={math.degrees(th):+7.1f}° SIPs {s['sips']} "
                f"bad ck {s['bad_checksums']}")

    # ------------------------------------------------------------------ the loop
    def begin(self) -> None:
        """Start the clocks of the loop (the thread does it; a lockstep run calls it, then :meth:`tick`)."""
        t0 = self.clock.monotonic()
        self._t0 = self._last = t0
        self._next_sip = t0 + self.sip_period
        for s in self._sessions:
            s.last_rx = s.last_byte = t0

    def _advance(self) -> float:
        """Move the world to now and apply the scheduled faults; returns the time to wait for bytes."""
        now = self.clock.monotonic()
        if self.step_world and now > self._last:
            self.world.step(min(now - self._last, 1.0))
        self._last = now
        self._faults.update(now - self._t0)
        return max(0.0, min(0.01, self._next_sip - now))

    def _service(self) -> None:
        """Take what the links brought, run the timers and the servos, send a SIP when it is due."""
        for s in self._sessions:
            for ev in s.link.poll(0.0):
                self._event(s, ev)
        now = self.clock.monotonic()
        with self._lock:
            self._check_timers(now)
            self._check_bumpers()
            self._servo()
            if now >= self._next_sip:
                self._next_sip += self.sip_period
                if self._next_sip < now:
                    self._next_sip = now + self.sip_period
                if self._owner is not None:
                    self._send_sip(self._owner)

    def tick(self) -> None:
        """One pass of the loop without waiting (a lockstep run calls it at its control period and when
        bytes arrive)."""
        self._advance()
        self._service()

    def _run(self) -> None:
        self.begin()
        try:
            while self._running.is_set():
                timeout = self._advance()
                fds = [fd for lk in self.links for fd in lk.fds()]
                if fds:
                    try:
                        select.select(fds, [], [], timeout)
                    except (OSError, ValueError):
                        self.clock.sleep(timeout)
                else:
                    self.clock.sleep(timeout)
                self._service()
        except Exception as exc:  # the loop must not die silently
            self.log(f"loop stopped by an error: {exc!r}")
            self.world.emergency_stop()
            raise

    def _event(self, s: _Session, ev) -> None:
        now = self.clock.monotonic()
        with self._lock:
            if ev.kind == "connected":
                s.reader = ac.PacketReader()
                s.sync_stage = 0
                s.last_rx = s.last_byte = now
                self.log(f"client connected on {s.link.description} from {ev.peer}")
            elif ev.kind == "lost":
                self.log(f"client lost on {s.link.description}")
                if self._owner is s:
                    self._to_noconn(s, "client lost")
                s.sync_stage = 0
                s.reader = ac.PacketReader()
            elif ev.kind == "data":
                s.last_byte = now
                for data in s.reader.feed(ev.data):
                    self._packet(s, data, now)

    def _check_timers(self, now: float) -> None:
        for s in self._sessions:
            if s.reader.pending and now - s.last_byte > 0.1:
                for data in s.reader.expire():
                    self._packet(s, data, now)
        o = self._owner
        if o is None:
            return
        quiet = now - o.last_rx
        if quiet > self.watchdog and not self.watchdog_tripped:
            self.watchdog_tripped = True
            self._v = self._w = 0.0
            self._head = self._move = None
            self.world.stop()
            self.log(f"watchdog: no valid packet for {quiet:.1f} s, drives stopped")
        if (self.lost_client_timeout is not None and isinstance(o.link.inner, PtyLink)
                and quiet > self.lost_client_timeout):
            self._to_noconn(o, f"no packet for {quiet:.1f} s")
            o.link.inner.drop_client()

    def _servo(self) -> None:
        """The position modes (HEAD / DHEAD / MOVE): proportional servos under the SETV / SETRV caps."""
        if self._head is None and self._move is None:
            return
        if self._owner is None or not self.motors_enabled or self.stop_button or self._bump_stalled:
            self._head = self._move = None
            return
        ox, oy, oth = self.world.odometry()
        if self._head is not None:
            err = math.remainder(self._head - oth, 2.0 * math.pi)
            if abs(err) < math.radians(0.5):
                self._w = 0.0
                self._head = None
            else:
                wmax = math.radians(self._max_rv)
                # slow enough near the target to stop within the deceleration limit
                reach = math.sqrt(1.4 * self.world.dec_w * abs(err))  # 70 % of the decel: margin
                self._w = math.copysign(min(wmax, reach, 6.0 * abs(err) + 0.05), err)
        if self._move is not None:
            x0, y0, th0, dist = self._move
            done = (ox - x0) * math.cos(th0) + (oy - y0) * math.sin(th0)
            rem = dist - done
            if abs(rem) < 0.003:
                self._v = 0.0
                self._move = None
            else:
                reach = math.sqrt(1.4 * self.world.dec_v * abs(rem))
                self._v = math.copysign(min(self._max_v / 1000.0, reach, 5.0 * abs(rem) + 0.02), rem)
        if self.motors_enabled:
            self.world.command(self._v, self._w)

    def _touch(self) -> None:
        """Obstacles against the footprint: press the bumpers and stop the drives (a collision)."""
        w = self.world
        o = self.obstacles
        if not (o.room or o.boxes or o.cylinders or o.moving):
            return
        pose, t = w.true_pose, w.time
        if sn.footprint_clearance(self.obstacles, t, pose, self._footprint) > 0.005:
            self.contact = (0, 0)
            return
        f, r = sn.contact_bumpers(self.obstacles, t, pose, self._footprint)
        if not (f or r):
            f, r = (0x04, 0) if w.motor_velocity[0] >= 0 else (0, 0x04)
        if self.contact == (0, 0):
            self.contacts += 1
            self.log(f"contact: bumpers front 0x{f:02x} rear 0x{r:02x} at ({pose[0]:+.3f}, {pose[1]:+.3f})")
            self._v = self._w = 0.0
            self._head = self._move = None
            w.emergency_stop()
        self.contact = (f, r)

    @property
    def bumpers(self) -> tuple[int, int]:
        """(front, rear) bits pressed now: by contact or by a fault."""
        return self.world.bumpers_front | self.contact[0], self.world.bumpers_rear | self.contact[1]

    def _check_bumpers(self) -> None:
        w = self.world
        self._touch()
        front, rear = self.bumpers
        hit = ((self.bumpstall & 1) and front) or ((self.bumpstall & 2) and rear)
        if hit and not self._bump_stalled:
            self._bump_stalled = True
            self._v = self._w = 0.0
            w.emergency_stop()
        elif not hit:
            self._bump_stalled = False

    def _to_noconn(self, s: _Session, why: str) -> None:
        self._owner = None
        self._head = self._move = None
        s.sync_stage = 0
        self.motors_enabled = False
        self._v = self._w = 0.0
        self.world.stop()
        self.watchdog_tripped = False
        self.log(f"not connected ({why})")

    # ------------------------------------------------------------------ packets
    def _send(self, s: _Session, data: bytes) -> None:
        s.link.send(ac.frame(data))

    def _packet(self, s: _Session, data: bytes, now: float) -> None:
        try:
            c = ac.decode_command(data)
        except ac.CommandParseError as exc:
            self.counts["malformed"] = self.counts.get("malformed", 0) + 1
            self.log(str(exc))
            return
        self.counts[c.name] = self.counts.get(c.name, 0) + 1
        if self._owner is not s:
            if self._owner is not None:
                return  # another client has the robot
            self._sync(s, c, now)
            return
        s.last_rx = now
        if self.watchdog_tripped:
            self.watchdog_tripped = False
            self.log("watchdog: packets again")
        self._command(s, c)

    def _sync(self, s: _Session, c: ac.Command, now: float) -> None:
        if c.arg is not None:
            # SYNC packets carry no argument: OPEN 1 (ARIA) after SYNC2 opens; CLOSE 1 / OPEN 1 sent
            # "to dislodge" a robot that is not open are ignored.
            if c.cmd == 1 and s.sync_stage >= 3:
                self._open(s, now)
            return
        if c.cmd == 0:
            s.sync_stage = 1
            self._send(s, b"\x00")
        elif c.cmd == 1:
            if s.sync_stage >= 3:
                self._open(s, now)
            else:
                s.sync_stage = 2
                self._send(s, b"\x01")
        elif c.cmd == 2:
            s.sync_stage = 3
            self._send(s, ac.encode_sync2(self.name, "Pioneer", self.model.subclass))
        # anything else before OPEN is ignored, like a real P2OS

    def _open(self, s: _Session, now: float) -> None:
        self._owner = s
        s.last_rx = now
        self.sessions_opened += 1
        self.motors_enabled = self.motors_enabled_on_open and not self.stop_button
        self.watchdog_tripped = False
        self._v = self._w = 0.0
        cfg = self.world.config
        self._max_v = min(self.model.max_velocity, cfg.max_v * 1000.0)
        self._max_rv = min(self.model.max_rvelocity, math.degrees(cfg.max_w))
        self.world.set_accelerations(cfg.max_acc_v, cfg.max_dec_v, cfg.max_acc_w, cfg.max_dec_w)
        self.log(f"OPEN on {s.link.description}")

    def _drive(self) -> None:
        if self.motors_enabled and not self.stop_button and not self._bump_stalled:
            self.world.command(self._v, self._w)
        else:
            self._v = self._w = 0.0
            self.world.stop()

    def _int(self, c: ac.Command) -> int | None:
        return c.arg if isinstance(c.arg, int) else None

    def _command(self, s: _Session, c: ac.Command) -> None:
        n, a = c.cmd, self._int(c)
        if n == ac.Cmd.PULSE or n == ac.Cmd.OPEN:
            return
        if n == ac.Cmd.CLOSE:
            self._to_noconn(s, "CLOSE")
            return
        if n == ac.Cmd.ENABLE:
            if a == 1 and not self.stop_button:
                self.motors_enabled = True
            elif a == 0:
                self.motors_enabled = False
                self._v = self._w = 0.0
                self.world.stop()
            return
        if n in (ac.Cmd.VEL, ac.Cmd.VEL2, ac.Cmd.STOP, ac.Cmd.E_STOP, ac.Cmd.ENABLE):
            self._move = None
        if n in (ac.Cmd.RVEL, ac.Cmd.ROTATE, ac.Cmd.VEL2, ac.Cmd.STOP, ac.Cmd.E_STOP, ac.Cmd.ENABLE):
            self._head = None
        if n == ac.Cmd.VEL and a is not None:
            self._v = max(-self._max_v, min(self._max_v, a)) / 1000.0
            self._drive()
        elif n in (ac.Cmd.RVEL, ac.Cmd.ROTATE) and a is not None:
            self._w = math.radians(max(-self._max_rv, min(self._max_rv, a)))
            self._drive()
        elif n == ac.Cmd.VEL2 and a is not None:
            left, right = ac.vel2_wheels(a)
            vl = left * self.model.vel2_divisor / 1000.0
            vr = right * self.model.vel2_divisor / 1000.0
            self._v = 0.5 * (vl + vr)
            self._w = (vr - vl) / self.world.config.wheel_base
            self._drive()
        elif n == ac.Cmd.SETV and a is not None and a > 0:
            self._max_v = min(float(a), self.model.max_velocity)
        elif n == ac.Cmd.SETRV and a is not None and a > 0:
            self._max_rv = min(float(a), self.model.max_rvelocity)
        elif n == ac.Cmd.SETA and a:
            if a > 0:
                self.world.set_accelerations(acc_v=a / 1000.0)
            else:
                self.world.set_accelerations(dec_v=-a / 1000.0)
        elif n == ac.Cmd.SETRA and a:
            if a > 0:
                self.world.set_accelerations(acc_w=math.radians(a))
            else:
                self.world.set_accelerations(dec_w=math.radians(-a))
        elif n == ac.Cmd.STOP:
            self._v = self._w = 0.0
            self.world.stop()
        elif n == ac.Cmd.E_STOP:
            self._v = self._w = 0.0
            self.world.emergency_stop()
        elif n == ac.Cmd.SONAR and a is not None:
            self.sonar_enabled = a != 0
        elif n == ac.Cmd.BUMPSTALL and a is not None and 0 <= a <= 3:
            self.bumpstall = a
        elif n == ac.Cmd.HOSTBAUD and a in HOSTBAUD_RATES:
            self.host_baud = HOSTBAUD_RATES[a]
        elif n == ac.Cmd.SETO:
            self.world.reset_odometry()
        elif n == ac.Cmd.CONFIG:
            self._send(s, ac.encode_config(self.config_values))
        elif n in (ac.Cmd.HEAD, ac.Cmd.DHEAD, ac.Cmd.DCHEAD) and a is not None:
            if self.motors_enabled:
                base = 0.0
                if n == ac.Cmd.DHEAD:
                    base = self.world.odometry().theta
                elif n == ac.Cmd.DCHEAD:
                    base = self._head if self._head is not None else self.world.odometry().theta
                self._head = math.remainder(base + math.radians(a), 2.0 * math.pi)
        elif n == ac.Cmd.MOVE and a is not None:
            if self.motors_enabled:
                ox, oy, oth = self.world.odometry()
                self._move = (ox, oy, oth, a / 1000.0)
        elif n in (ac.Cmd.POLLING, ac.Cmd.SAY, ac.Cmd.SETRVDIR, ac.Cmd.JOYDRIVE, ac.Cmd.E_STALL, ac.Cmd.GYRO):
            self.unsupported[c.name] = self.unsupported.get(c.name, 0) + 1

    def _send_sip(self, s: _Session) -> None:
        w = self.world
        ox, oy, oth = w.odometry()
        vl, vr = w.wheel_speeds_measured
        stall_l, stall_r = w.stalled
        sonar: tuple[tuple[int, float], ...] = ()
        if self.sonar_enabled:
            pose, t = w.true_pose, w.time
            sonar = tuple(
                (k, sn.beam_range(self.obstacles, t, pose, self._ring[k], math.radians(30), 0.1, 5.0,
                                  self.sonar_noise, self._rng))
                for k in self._cycler.due(t) if k < len(self._ring))
        moving = abs(vl) > 1e-4 or abs(vr) > 1e-4 or w.moving
        sip = ac.SipFields(
            moving=moving, x=ox, y=oy, theta=oth, v_left=vl, v_right=vr, battery_v=self.battery_v,
            stall_left=stall_l or self._bump_stalled, stall_right=stall_r or self._bump_stalled,
            bumpers_front=self.bumpers[0], bumpers_rear=self.bumpers[1],
            motors_enabled=self.motors_enabled, sonar_enabled=self.sonar_enabled,
            estop_pressed=self.stop_button, sonar=sonar, rot_vel=w.odometry_velocity[1])
        self._send(s, ac.encode_sip(sip, self.model))
        self.sips_sent += 1
