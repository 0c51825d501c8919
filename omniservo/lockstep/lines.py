"""The wires of a lockstep run: a serial line and a datagram link between a driver and a fake base.

Bytes take simulated time: a write arrives ``latency_s`` later, plus, on a serial line with a ``baud``,
10 bits a byte one after the other (a line carries one byte at a time, so a burst queues up). With no
baud (the default) the line is as fast as the pseudo-terminal of a real-time SIL run.

The driver's end is what the driver opens through its usual code: a pyserial port for ARCOS
(``serial.serial_for_url("lockstep://NAME")``, see :mod:`omniservo.lockstep.protocol_lockstep`) with a
``wait_readable(timeout)`` that lets simulated time pass, or a MAVLink link (``lockstep://NAME`` through
:func:`robot_driver.mavlink.open_link`). The fake base's end is a :class:`sim_hw.links.Link` its loop polls
(:class:`BaseEnd`), and every arrival wakes the fake's loop (``on_arrival``) as data wakes its ``select``.
"""

from __future__ import annotations

from collections.abc import Callable

from omniservo.lockstep.scheduler import NS, Scheduler, to_ns
from sim_hw.links import Link, LinkEvent

__all__ = ["BaseEnd", "Line", "lookup", "register"]

_LINES: dict[str, Line] = {}


def register(name: str, line: Line) -> None:
    """Make ``lockstep://name`` open ``line``'s driver end (one run at a time per process)."""
    _LINES[name] = line


def unregister(name: str) -> None:
    _LINES.pop(name, None)


def lookup(url: str) -> Line:
    name = url.split("://", 1)[1] if "://" in url else url
    line = _LINES.get(name)
    if line is None:
        raise OSError(f"{url}: no lockstep line of that name (lines: {', '.join(sorted(_LINES)) or 'none'})")
    return line


class BaseEnd(Link):
    """The fake base's end of a :class:`Line` (a :class:`sim_hw.links.Link`)."""

    def __init__(self, line: Line, description: str) -> None:
        self.line = line
        self.description = description
        self.dropped_tx = 0
        self._events: list[LinkEvent] = []

    def fds(self) -> list[int]:
        return []

    @property
    def has_client(self) -> bool:
        return True

    def poll(self, timeout: float) -> list[LinkEvent]:
        out, self._events = self._events, []
        return out

    def send(self, data: bytes) -> int:
        self.line.to_driver(bytes(data))
        return len(data)

    def close(self) -> None:
        self._events = []


class Line:
    """One wire (see the module docstring). ``datagrams``: keep write boundaries (UDP) instead of a byte
    stream; ``on_arrival()`` is called (in the fake base's process) whenever bytes reach the fake."""

    def __init__(self, scheduler: Scheduler, name: str, *, latency_s: float = 0.0002,
                 baud: int | None = None, datagrams: bool = False,
                 on_arrival: Callable[[], None] | None = None, base_process=None,
                 description: str = "") -> None:
        if latency_s < 0:
            raise ValueError(f"line {name}: latency must be >= 0 s, got {latency_s}")
        if baud is not None and baud <= 0:
            raise ValueError(f"line {name}: baud must be > 0, got {baud}")
        self.scheduler = scheduler
        self.name = name
        self.latency_ns = to_ns(latency_s)
        self.baud = baud
        self.datagrams = datagrams
        self.on_arrival = on_arrival
        self.base_process = base_process
        self.base = BaseEnd(self, description or f"lockstep line {name}")
        self._rx = bytearray()  #: bytes that reached the driver's end, not read yet
        self._rx_datagrams: list[bytes] = []
        self._free_ns = {"up": 0, "down": 0}  #: when each direction's wire is free again
        self.bytes_up = self.bytes_down = 0
        self.closed = False

    def _arrival_ns(self, direction: str, n: int) -> int:
        now = self.scheduler.t_ns
        if self.baud is None:
            return now + self.latency_ns
        start = max(now, self._free_ns[direction])
        end = start + -(-(n * 10 * NS) // self.baud)  # whole ns, rounded up: never sooner than the wire
        self._free_ns[direction] = end
        return end + self.latency_ns

    # -- driver → base ------------------------------------------------------------------------------
    def to_base(self, data: bytes) -> None:
        if self.closed or not data:
            return
        self.bytes_up += len(data)
        t = self._arrival_ns("up", len(data))

        def arrive() -> None:
            self.base._events.append(LinkEvent("data", data))
            if self.on_arrival is not None:
                self.on_arrival()

        self.scheduler.at(t, arrive, process=self.base_process)

    # -- base → driver ------------------------------------------------------------------------------
    def to_driver(self, data: bytes) -> None:
        if self.closed or not data:
            return
        self.bytes_down += len(data)
        t = self._arrival_ns("down", len(data))

        def arrive() -> None:
            if self.datagrams:
                self._rx_datagrams.append(data)
            else:
                self._rx += data

        self.scheduler.at(t, arrive)

    # -- the driver's end -------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        return len(self._rx) if not self.datagrams else sum(len(d) for d in self._rx_datagrams)

    def read(self, size: int) -> bytes:
        """Up to ``size`` bytes that have arrived (no waiting); one datagram at a time on a datagram link."""
        if self.datagrams:
            return self._rx_datagrams.pop(0) if self._rx_datagrams else b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def wait_readable(self, timeout: float) -> bool:
        """Let simulated time pass until bytes have arrived (True) or ``timeout`` s went by (False)."""
        return self.scheduler.wait_for(lambda: self.in_waiting > 0, timeout)

    def close(self) -> None:
        self.closed = True


class DatagramPort:
    """The driver's end of a datagram :class:`Line` as :func:`robot_driver.mavlink.open_link` opens
    ``lockstep://NAME`` (registered in ``robot_driver.mavlink.LINK_SCHEMES``): ``read(timeout)`` lets
    simulated time pass until a datagram has arrived."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._line = lookup(url)

    def read(self, timeout: float) -> bytes:
        line = self._line
        if not line.in_waiting and timeout > 0:
            line.wait_readable(timeout)
        return line.read(1 << 16)

    def write(self, buf: bytes) -> None:
        self._line.to_base(bytes(buf))

    def close(self) -> None:
        pass
