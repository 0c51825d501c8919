"""A TCP relay a test can cut, slow down and make lossy: the network link between two hosts.

A process that is told to connect to the relay's port instead of its peer's gets the same bytes both
ways, until the test calls :meth:`TcpRelay.cut` (every relayed connection is closed at both ends, as a
pulled cable or a lost radio link ends in a reset, and new connections are refused until
:meth:`TcpRelay.restore`) or :meth:`TcpRelay.stall` (the connections stay open but nothing moves: the
bytes wait in the kernel's buffers and arrive late, in one burst, at :meth:`TcpRelay.restore`, as over a
radio link that fades and comes back). Nothing in the process under test knows about it.

**The link's character** (:class:`LinkModel`; the kernel's netem is not available on every machine, and
a relay needs no privileges): one-way ``delay`` plus uniform ``jitter`` (±), a ``bandwidth`` limit
(bytes/s: a chunk occupies the link for its length / bandwidth, so a burst queues behind itself), and
``loss``. The relay carries a TCP stream, which never loses bytes: a packet lost on a real link is sent
again by TCP, and what the application sees is the **delay of that retransmission**, holding up every
byte behind it (TCP delivers in order). So each chunk is "lost" with the probability that any of its
``mss``-byte segments is (``1 - (1 - loss) ** segments``) and then arrives ``rto`` s later (0.2 s: Linux's
minimum retransmission timeout, the pessimistic case of no fast retransmit), and nothing overtakes it.
:func:`schedule` is that model as a pure function; each direction has a reader thread that stamps chunks
with their delivery time and a writer thread that delivers them on time, and a reader stops reading when
``buffer`` bytes are queued, so a sender faster than the link fills its own socket buffer and feels the
back-pressure, as on a real bottleneck.

Run as a process (``python -m sim_hw.tcp_relay --listen HOST:PORT --target HOST:PORT --delay 0.02 ...``,
e.g. inside a network namespace between two others): it prints ``relay listening HOST:PORT`` and then
obeys lines on its standard input: ``cut``, ``stall``, ``restore``, ``stats``, ``quit``; each is answered
with one line ``<command> <time_ns>`` (the wall clock when it acted) or the counters.
"""

from __future__ import annotations

import argparse
import math
import random
import select
import socket
import sys
import threading
from collections import deque
from dataclasses import dataclass

from robot_driver.clock import WALL, Clock

CHUNK = 16384  #: bytes read at a time (the granularity of the delay, bandwidth and loss model)


@dataclass(frozen=True)
class LinkModel:
    """What the link does to the bytes of one direction (see the module docstring). All in s, bytes."""

    delay: float = 0.0  #: one way
    jitter: float = 0.0  #: uniform in [-jitter, +jitter], added to the delay (never below zero in total)
    bandwidth: float = 0.0  #: bytes/s; 0: unlimited
    loss: float = 0.0  #: probability that one segment is lost on the wire (and sent again by TCP)
    rto: float = 0.2  #: how much later a lost segment arrives
    mss: int = 1448  #: bytes per segment

    def __post_init__(self) -> None:
        for k in ("delay", "jitter", "bandwidth", "rto"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"link {k} {v!r}: expected a finite number >= 0")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"link loss {self.loss!r}: expected a probability in [0, 1)")
        if self.mss < 1:
            raise ValueError(f"link mss {self.mss!r}: expected >= 1 byte")

    @property
    def plain(self) -> bool:
        return not (self.delay or self.jitter or self.bandwidth or self.loss)


@dataclass(frozen=True)
class LinkState:
    """What :func:`schedule` carries from one chunk to the next (one direction)."""

    link_free: float = -math.inf  #: when the link has finished sending what was queued before
    last_due: float = -math.inf  #: when the previous chunk is delivered (nothing overtakes it)


def loss_probability(model: LinkModel, nbytes: int) -> float:
    """The probability that at least one of the segments of ``nbytes`` bytes is lost."""
    if model.loss <= 0 or nbytes <= 0:
        return 0.0
    segments = math.ceil(nbytes / model.mss)
    return 1.0 - (1.0 - model.loss) ** segments


def schedule(model: LinkModel, state: LinkState, t: float, nbytes: int, u_jitter: float,
             u_loss: float) -> tuple[float, bool, LinkState]:
    """(delivery time, lost and sent again, next state) of ``nbytes`` read at time ``t``.

    ``u_jitter`` and ``u_loss`` are uniform draws in [0, 1) (the caller's seeded generator), so the
    function is pure: the same draws give the same schedule."""
    serial = nbytes / model.bandwidth if model.bandwidth > 0 else 0.0
    start = max(t, state.link_free)
    link_free = start + serial
    one_way = max(0.0, model.delay + model.jitter * (2.0 * u_jitter - 1.0))
    lost = u_loss < loss_probability(model, nbytes)
    due = link_free + one_way + (model.rto if lost else 0.0)
    due = max(due, state.last_due)
    return due, lost, LinkState(link_free=link_free, last_due=due)


class _Direction:
    """One direction of one relayed connection: a reader that schedules, a writer that delivers."""

    def __init__(self, relay: TcpRelay, src: socket.socket, dst: socket.socket, up: bool, seed: int):
        self.relay, self.src, self.dst, self.up = relay, src, dst, up
        self.rng = random.Random(seed)
        self.state = LinkState()
        self.queue: deque[tuple[float, bytes]] = deque()
        self.queued = 0
        self.cv = threading.Condition()
        self.eof = False
        self.dead = False

    def start(self) -> None:
        threading.Thread(target=self._read, name="tcp-relay-read", daemon=True).start()
        threading.Thread(target=self._write, name="tcp-relay-write", daemon=True).start()

    def _read(self) -> None:
        r, clock = self.relay, self.relay.clock
        try:
            while not self.dead:
                if not r._flowing.is_set():
                    clock.sleep(0.01)
                    continue
                with self.cv:
                    while self.queued >= r.buffer and not self.dead:
                        self.cv.wait(0.05)
                readable, _, _ = select.select([self.src], [], [], 0.05)
                if not readable or not r._flowing.is_set():
                    continue
                data = self.src.recv(CHUNK)
                if not data:
                    break
                now = clock.monotonic()
                due, lost, self.state = schedule(r.model, self.state, now, len(data),
                                                 self.rng.random(), self.rng.random())
                with self.cv:
                    self.queue.append((due, data))
                    self.queued += len(data)
                    if lost:
                        r.retransmits += 1
                    self.cv.notify_all()
        except (OSError, ValueError):  # cut, or the other end went away
            pass
        with self.cv:
            self.eof = True
            self.cv.notify_all()

    def _write(self) -> None:
        r, clock = self.relay, self.relay.clock
        try:
            while True:
                with self.cv:
                    while not self.queue and not self.eof and not self.dead:
                        self.cv.wait(0.05)
                    if self.dead or (self.eof and not self.queue):
                        break
                    due, data = self.queue[0]
                wait = due - clock.monotonic()
                if wait > 0:
                    clock.sleep(min(wait, 0.05))
                    continue
                if not r._flowing.is_set():
                    clock.sleep(0.01)
                    continue
                # counted as the write begins: the other end may read the bytes before sendall()
                # returns, and a count it reads then must already hold them
                r._late(clock.monotonic() - due, len(data), self.up)
                self.dst.sendall(data)
                with self.cv:
                    self.queue.popleft()
                    self.queued -= len(data)
                    self.cv.notify_all()
        except (OSError, ValueError):
            pass
        self.dead = True
        r._pair_done(self.src, self.dst)


class TcpRelay:
    """Relays every connection made to ``(host, port)`` (port 0: the OS's choice) to ``target``, through
    ``model`` (default: a perfect link) in both directions."""

    def __init__(self, target: tuple[str, int], host: str = "127.0.0.1", port: int = 0,
                 model: LinkModel | None = None, buffer: int = 512 * 1024, seed: int = 0,
                 clock: Clock = WALL):
        self.target = target
        self.model = model or LinkModel()
        self.buffer = buffer
        self.clock = clock
        self._seed = seed
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._srv = socket.socket(family, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind((host, port))
        self._srv.listen(16)
        self.host, self.port = self._srv.getsockname()[:2]
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._dirs: list[_Direction] = []
        self._up = threading.Event()
        self._up.set()
        self._flowing = threading.Event()
        self._flowing.set()
        self._closed = False
        self.accepted = 0  #: connections relayed
        self.refused = 0  #: connections closed at once because the relay was cut
        self.bytes_up = 0  #: client → target (counted as each write begins)
        self.bytes_down = 0  #: target → client (counted as each write begins)
        self.retransmits = 0  #: chunks delayed by a modelled loss
        self.delivered = 0  #: chunks delivered
        self.late_total = 0.0  #: s, sum over the chunks of how much later than due they were written
        self.late_max = 0.0  #: s, the most (the relay's own queueing: a busy machine, a slow thread)
        self._thread = threading.Thread(target=self._accept, name="tcp-relay", daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        """The relay as a zenoh endpoint, ``tcp/<host>:<port>``."""
        return f"tcp/{self.host}:{self.port}"

    @property
    def connections(self) -> int:
        with self._lock:
            return len(self._pairs)

    # -- the fault -------------------------------------------------------------------------------
    def cut(self) -> None:
        """Close every relayed connection at both ends and refuse new ones until :meth:`restore`."""
        self._up.clear()
        with self._lock:
            pairs, self._pairs = self._pairs, []
            dirs, self._dirs = self._dirs, []
        for d in dirs:
            d.dead = True
        for pair in pairs:
            _close(*pair)

    def stall(self) -> None:
        """Stop moving bytes (the connections stay open) until :meth:`restore`."""
        self._flowing.clear()

    def restore(self) -> None:
        """Accept and relay again; stalled bytes flow on."""
        self._up.set()
        self._flowing.set()

    def close(self) -> None:
        self._closed = True
        self.cut()
        try:
            self._srv.close()
        except OSError:
            pass

    def __enter__(self) -> TcpRelay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the threads -----------------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._srv.accept()
            except OSError:
                return  # closed
            if not self._up.is_set():
                self.refused += 1
                _close(conn)
                continue
            try:
                up = socket.create_connection(self.target, timeout=2.0)
                up.settimeout(None)
            except OSError:
                _close(conn)  # the target is not there (yet): the dialler will try again
                continue
            for s in (conn, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                if not self._up.is_set():
                    _close(conn, up)
                    continue
                self._pairs.append((conn, up))
                self.accepted += 1
                n = self.accepted
                dirs = (_Direction(self, conn, up, True, self._seed * 1000 + 2 * n),
                        _Direction(self, up, conn, False, self._seed * 1000 + 2 * n + 1))
                self._dirs += dirs
            for d in dirs:
                d.start()

    def _late(self, late: float, nbytes: int, up: bool) -> None:
        with self._lock:
            self.delivered += 1
            if up:
                self.bytes_up += nbytes
            else:
                self.bytes_down += nbytes
            self.late_total += late
            self.late_max = max(self.late_max, late)

    def _pair_done(self, a: socket.socket, b: socket.socket) -> None:
        with self._lock:
            for pair in ((a, b), (b, a)):
                if pair in self._pairs:
                    self._pairs.remove(pair)
            for d in self._dirs:
                if {d.src, d.dst} == {a, b}:
                    d.dead = True
            self._dirs = [d for d in self._dirs if not d.dead]
        _close(a, b)


def _close(*socks: socket.socket) -> None:
    for s in socks:
        try:
            s.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            s.close()
        except OSError:
            pass


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT")
    return host.strip("[]"), int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_hw.tcp_relay", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", type=_hostport, required=True, metavar="HOST:PORT")
    p.add_argument("--target", type=_hostport, required=True, metavar="HOST:PORT")
    p.add_argument("--delay", type=float, default=0.0, help="s, one way (0)")
    p.add_argument("--jitter", type=float, default=0.0, help="s, uniform +- around the delay (0)")
    p.add_argument("--bandwidth", type=float, default=0.0, help="bytes/s each way (0: unlimited)")
    p.add_argument("--loss", type=float, default=0.0, help="segment loss probability (0)")
    p.add_argument("--rto", type=float, default=0.2, help="s a lost segment arrives late (0.2)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        model = LinkModel(delay=a.delay, jitter=a.jitter, bandwidth=a.bandwidth, loss=a.loss, rto=a.rto)
        relay = TcpRelay(a.target, host=a.listen[0], port=a.listen[1], model=model, seed=a.seed)
    except (ValueError, OSError) as e:
        print(f"tcp_relay: {e}", file=sys.stderr)
        return 2
    print(f"relay listening {relay.host}:{relay.port}", flush=True)
    try:
        for line in sys.stdin:
            cmd = line.strip()
            if cmd in ("cut", "stall", "restore"):
                getattr(relay, cmd)()
                print(f"{cmd} {WALL.time_ns()}", flush=True)
            elif cmd == "stats":
                late = relay.late_total / relay.delivered if relay.delivered else 0.0
                print(f"stats accepted {relay.accepted} refused {relay.refused} up {relay.bytes_up} "
                      f"down {relay.bytes_down} retransmits {relay.retransmits} chunks {relay.delivered} "
                      f"late_mean_ms {late * 1e3:.2f} late_max_ms {relay.late_max * 1e3:.2f}", flush=True)
            elif cmd == "quit":
                break
            elif cmd:
                print(f"unknown {cmd}", flush=True)
    finally:
        relay.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
