"""The driver loop and its safety layer, independent of any bus.

API (all times are the clock's ``monotonic()`` seconds unless named ``*_ns``; velocities SI: u1 m/s
forward, u2 rad/s counter-clockwise)::

    loop = DriverLoop(base, limits, cmd_timeout=0.5)   # base: a connected robot_driver.base.Base
                                                       # clock=: a robot_driver.clock.Clock (WALL)
    loop.command(u1, u2, stamp_ns)    # a velocity command arrived (from the bus, a CLI, a test)
    loop.estop()                      # latch an emergency stop: base.estop() now, zero until clear_estop()
    loop.clear_estop()
    loop.halt()                       # drop the command, zero now (normal stop, not latched)
    out = loop.step(now)              # call often (>= 20 Hz): polls the base, applies the safety layer,
                                      # sends; returns a StepResult (what went out, odometry, status)
    loop.shutdown()                   # zero velocity, then base.close() (ENABLE 0 + CLOSE on ARCOS)

The safety layer, applied in :meth:`DriverLoop.step` in this order, last before the wire:

1. e-stop latched → zero (the base got its E_STOP / disarm when :meth:`estop` was called);
2. no command for ``cmd_timeout`` s (by receive time), or a command whose ``stamp_ns`` is older than
   ``cmd_timeout`` on arrival, or a non-finite one → zero, immediately (not ramped: the firmware's
   own deceleration applies), and ``timed_out`` is reported;
3. the obstacle guard (``guard=``, a :class:`robot_driver.collision.CollisionMonitor`), fed every step
   with the range readings and bumper bits the base reported: it may scale the command down or cut
   it (stop zone, stale sensor, bumper latch: see :mod:`robot_driver.collision`); what it removes is
   removed at once, not ramped (``loop.clear_guard()`` releases a bumper latch);
4. otherwise the command is clamped to ``±max_v``, ``±max_w`` and its change since the last output is
   limited to ``max_acc_v·dt``, ``max_acc_w·dt`` (dt capped at 0.1 s so a stalled loop cannot jump).

The output is sent when it changes and at least every ``base.keepalive_period`` s. A lost link
(:class:`robot_driver.base.BaseDisconnected`) is reported in the result; when ``reconnect=True`` the
loop tries ``base.connect()`` again with exponential back-off (``backoff_min`` … ``backoff_max`` s) and,
once connected, starts from zero and ignores every command received before the link came back (no
stale command is replayed). :func:`install_signal_handlers` makes SIGINT/SIGTERM call a function
(typically ``loop.request_stop``) so the process stops the base before it exits.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

from robot_driver.base import Base, BaseDisconnected, BaseError, BaseStatus, Limits, Odometry
from robot_driver.clock import WALL, Clock
from robot_driver.collision import CollisionMonitor, Decision

DT_CAP = 0.1  #: s, the largest time step the acceleration limiter integrates over


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`DriverLoop.step` did."""

    u1: float  #: m/s, the output after the safety layer
    u2: float  #: rad/s
    sent: bool  #: bytes went to the base in this step
    timed_out: bool  #: no valid command within cmd_timeout
    estopped: bool
    connected: bool
    new_odometry: bool
    odometry: Odometry | None
    status: BaseStatus | None
    event: str = ""  #: "disconnected: ...", "reconnected", "reconnect failed: ..." or ""
    guard: Decision | None = None  #: the obstacle guard's decision in this step (None: no guard)
    ranges: tuple = ()  #: the RangeReadings the base reported in this step


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def within(value: float, bound: float) -> float:
    """``value`` cut to the magnitude (and sign) of ``bound``: what the guard removed stays removed."""
    if bound == 0.0 or value * bound <= 0.0:
        return 0.0
    return math.copysign(min(abs(value), abs(bound)), bound)


def limit_command(
    target: tuple[float, float], previous: tuple[float, float], limits: Limits, dt: float
) -> tuple[float, float]:
    """Pure limiter: ``target`` (u1, u2) clamped to the speed limits, then moved from ``previous`` by at
    most ``max_acc·dt`` (dt in s, capped at :data:`DT_CAP`)."""
    dt = clamp(dt, 0.0, DT_CAP)
    t1 = clamp(target[0], -limits.max_v, limits.max_v)
    t2 = clamp(target[1], -limits.max_w, limits.max_w)
    dv = limits.max_acc_v * dt
    dw = limits.max_acc_w * dt
    return (clamp(t1, previous[0] - dv, previous[0] + dv), clamp(t2, previous[1] - dw, previous[1] + dw))


class DriverLoop:
    """See the module docstring. Not thread-safe: call everything from one thread (signal handlers
    only set a flag)."""

    def __init__(
        self,
        base: Base,
        limits: Limits,
        cmd_timeout: float = 0.5,
        *,
        reconnect: bool = True,
        connect_timeout: float = 3.0,
        backoff_min: float = 0.25,
        backoff_max: float = 5.0,
        clock: Clock | Callable[[], float] = WALL,
        guard: CollisionMonitor | None = None,
        ledge_ir: bool = False,
    ) -> None:
        if not cmd_timeout > 0:
            raise ValueError(f"cmd_timeout must be > 0 s, got {cmd_timeout}")
        self.base = base
        self.limits = limits
        self.cmd_timeout = float(cmd_timeout)
        self.reconnect = reconnect
        self.connect_timeout = connect_timeout
        self.backoff_min = backoff_min
        self.backoff_max = backoff_max
        if isinstance(clock, Clock):
            self.clock, self._time_ns, self._sleep = clock.monotonic, clock.time_ns, clock.sleep
        else:  # a bare monotonic function (tests); stamps are then checked against the wall clock
            self.clock, self._time_ns, self._sleep = clock, time.time_ns, time.sleep
        self.guard = guard  #: the obstacle guard (step 3 of the safety layer), None = none
        self.ledge_ir = ledge_ir  #: the base's ledge-IR bits count as a front contact
        self._sensor_errors = 0
        self._cmd: tuple[float, float] | None = None
        self._cmd_mono = -math.inf
        self._out = (0.0, 0.0)
        self._last_step: float | None = None
        self._last_send = -math.inf
        self._estopped = False
        self._connected = True
        self._backoff = backoff_min
        self._next_attempt = 0.0
        self.stop_requested = False
        self.rejected = 0  #: commands refused (non-finite, stale stamp)
        self.disconnects = 0
        self.reconnects = 0
        self.last_error = ""

    # ------------------------------------------------------------------ inputs

    def command(self, u1: float, u2: float, stamp_ns: int | None = None, now: float | None = None) -> bool:
        """Take a velocity command (u1 m/s, u2 rad/s, ``stamp_ns`` its time, ns since the epoch).
        Returns False (and counts it) when refused: non-finite, or older than ``cmd_timeout``."""
        now = self.clock() if now is None else now
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.rejected += 1
            return False
        if stamp_ns is not None and (self._time_ns() - stamp_ns) * 1e-9 > self.cmd_timeout:
            self.rejected += 1
            return False
        self._cmd = (float(u1), float(u2))
        self._cmd_mono = now
        return True

    def estop(self) -> None:
        """Latch an emergency stop and send it to the base now (ARCOS E_STOP / MAVLink disarm)."""
        self._estopped = True
        self._cmd = None
        self._out = (0.0, 0.0)
        try:
            self.base.estop()
        except BaseError as e:
            self.last_error = str(e)

    def halt(self) -> None:
        """Drop the current command and send zero now (a normal stop, not latched, not ramped)."""
        self._cmd = None
        self._out = (0.0, 0.0)
        if self._connected:
            try:
                self.base.stop()
                self._last_send = self.clock()
            except BaseDisconnected as e:
                self._on_disconnect(self.clock(), str(e))
            except BaseError as e:
                self.last_error = str(e)

    def clear_guard(self) -> bool:
        """Release the guard's bumper latch (the user's explicit action); motion needs a new command.
        Returns True if it was latched."""
        if self.guard is None or not self.guard.clear():
            return False
        self._cmd = None
        return True

    def clear_estop(self) -> None:
        """Release the e-stop latch; motion needs a new command."""
        self._estopped = False
        self._cmd = None

    def request_stop(self, *_: object) -> None:
        """Ask :meth:`run` to stop (safe to call from a signal handler)."""
        self.stop_requested = True

    @property
    def estopped(self) -> bool:
        return self._estopped

    @property
    def output(self) -> tuple[float, float]:
        return self._out

    # ------------------------------------------------------------------ the step

    def _target(self, now: float) -> tuple[tuple[float, float], bool]:
        if self._estopped:
            return (0.0, 0.0), False
        if self._cmd is None or now - self._cmd_mono > self.cmd_timeout:
            return (0.0, 0.0), True
        return self._cmd, False

    def step(self, now: float | None = None) -> StepResult:
        """Poll the base, apply the safety layer, send. Never raises on a lost link."""
        now = self.clock() if now is None else now
        if not self._connected:
            return self._try_reconnect(now)
        dt = 0.0 if self._last_step is None else now - self._last_step
        self._last_step = now
        event = ""
        new_odom = False
        sent = False
        target, timed_out = self._target(now)
        decision = None
        ranges: tuple = ()
        try:
            new_odom = self.base.poll(0.0)
            asked = target
            if self.guard is not None:  # 3. the obstacle guard, below the controller, before the limits
                decision, ranges = self._guard(target, now)
                target = (decision.u1, decision.u2)
            else:  # no guard: the readings are still the base's to report (published, logged)
                ranges = tuple(self.base.take_ranges())
            if timed_out or self._estopped:
                out = (0.0, 0.0)
            else:
                out = limit_command(target, self._out, self.limits, dt)
                # what the guard removed stays removed at once (not ramped down by the limiter); an axis
                # it left alone ramps as the limits say (a reversal goes through zero at max_acc)
                out = tuple(within(o, t) if t != a else o for o, t, a in zip(out, target, asked, strict=True))
            if out != self._out or now - self._last_send >= 0.5 * self.base.keepalive_period:
                self.base.send_velocity(*out)
                self._last_send = now
                sent = True
            self._out = out
        except BaseDisconnected as e:
            event = self._on_disconnect(now, str(e))
        except BaseError as e:
            self.last_error = str(e)
            event = f"error: {e}"
        return StepResult(
            u1=self._out[0], u2=self._out[1], sent=sent, timed_out=timed_out, estopped=self._estopped,
            connected=self._connected, new_odometry=new_odom, odometry=self._safe(lambda: self.base.odometry),
            status=self._safe(lambda: self.base.status), event=event, guard=decision, ranges=ranges,
        )

    def _guard(self, target: tuple[float, float], now: float) -> tuple[Decision, tuple]:
        """Feed the guard what the base reported since the last step and ask it about ``target``."""
        g = self.guard
        assert g is not None
        ranges = tuple(self.base.take_ranges())
        for r in ranges:
            g.reading(r.sensor, r.range, r.mono)
        errors = self.base.sensor_errors
        if errors > self._sensor_errors:
            g.invalid(errors - self._sensor_errors)
        self._sensor_errors = errors
        st = self.base.status
        front = int(st.bumpers_front) | (int(st.ledge_ir) << 7 if self.ledge_ir else 0)
        g.bumpers(front, int(st.bumpers_rear))
        return g.limit(target[0], target[1], now), ranges

    @staticmethod
    def _safe(f: Callable[[], object]):  # noqa: ANN205
        try:
            return f()
        except Exception:  # noqa: BLE001 - reporting only
            return None

    def _on_disconnect(self, now: float, reason: str) -> str:
        self._connected = False
        self.disconnects += 1
        self.last_error = reason
        self._out = (0.0, 0.0)
        self._cmd = None
        self._backoff = self.backoff_min
        self._next_attempt = now + self._backoff
        try:
            self.base.close()
        except BaseError:
            pass
        return f"disconnected: {reason}"

    def _try_reconnect(self, now: float) -> StepResult:
        event = ""
        if self.reconnect and now >= self._next_attempt:
            try:
                self.base.connect(timeout=self.connect_timeout)
            except BaseError as e:
                self.last_error = str(e)
                after = self.clock()
                self._backoff = min(self.backoff_max, self._backoff * 2)
                self._next_attempt = after + self._backoff
                event = f"reconnect failed: {e}"
            else:
                self._connected = True
                self.reconnects += 1
                self._cmd = None  # never replay what came before the link was back
                self._cmd_mono = -math.inf
                self._out = (0.0, 0.0)
                self._last_step = None
                self._last_send = -math.inf
                event = "reconnected"
        return StepResult(
            u1=0.0, u2=0.0, sent=False, timed_out=True, estopped=self._estopped, connected=self._connected,
            new_odometry=False, odometry=None, status=self._safe(lambda: self.base.status), event=event,
        )

    # ------------------------------------------------------------------ running and stopping

    def run(
        self,
        period: float = 0.02,
        on_step: Callable[[StepResult], None] | None = None,
        until: float | None = None,
    ) -> None:
        """Step every ``period`` s until :meth:`request_stop` (or ``until``, a monotonic time), then
        :meth:`shutdown`."""
        try:
            while not self.stop_requested and (until is None or self.clock() < until):
                t = self.clock()
                r = self.step(t)
                if on_step is not None:
                    on_step(r)
                rest = period - (self.clock() - t)
                if rest > 0:
                    self._sleep(rest)
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Zero velocity, then close the base (ARCOS: ENABLE 0, CLOSE). Safe after a lost link."""
        self._out = (0.0, 0.0)
        self._cmd = None
        try:
            if self._connected:
                self.base.stop()
        except BaseError:
            pass
        try:
            self.base.close()
        except BaseError:
            pass
        self._connected = False


def install_signal_handlers(on_signal: Callable[[], None]) -> Callable[[], None]:
    """Make SIGINT and SIGTERM call ``on_signal()`` (e.g. ``loop.request_stop``) instead of killing
    the process, so the loop can stop the base first. Returns a function restoring the old handlers.
    Main thread only (a Python rule)."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: object) -> None:
        on_signal()

    for s in old:
        signal.signal(s, handler)

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore
