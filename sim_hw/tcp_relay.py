"""A TCP relay a test can cut: the link between a process and the bus, made breakable from outside.

A process that is told to connect to the relay's port instead of its peer's gets the same bytes both
ways, until the test calls :meth:`TcpRelay.cut` (every relayed connection is closed at both ends, as a
pulled cable or a lost radio link ends in a reset, and new connections are refused until
:meth:`TcpRelay.restore`) or :meth:`TcpRelay.stall` (the connections stay open but nothing moves: the
bytes wait in the kernel's buffers and arrive late, in one burst, at :meth:`TcpRelay.restore`, as over a
radio link that fades and comes back). Nothing in the process under test knows about it.

One thread accepts; one thread per relayed connection moves the bytes. Loopback by default.
"""

from __future__ import annotations

import select
import socket
import threading
import time


class TcpRelay:
    """Relays every connection made to ``(host, port)`` (port 0: the OS's choice) to ``target``."""

    def __init__(self, target: tuple[str, int], host: str = "127.0.0.1", port: int = 0):
        self.target = target
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind((host, port))
        self._srv.listen(16)
        self.host, self.port = self._srv.getsockname()[:2]
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._up = threading.Event()
        self._up.set()
        self._flowing = threading.Event()
        self._flowing.set()
        self._closed = False
        self.accepted = 0  #: connections relayed
        self.refused = 0  #: connections closed at once because the relay was cut
        self.bytes_up = 0  #: client → target
        self.bytes_down = 0  #: target → client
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
            threading.Thread(target=self._pump, args=(conn, up), name="tcp-relay-pump", daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                if not self._flowing.is_set():
                    time.sleep(0.01)
                    if a.fileno() < 0 or b.fileno() < 0:
                        return
                    continue
                readable, _, _ = select.select([a, b], [], [], 0.05)
                for s in readable:
                    if not self._flowing.is_set():
                        break
                    data = s.recv(65536)
                    if not data:
                        return
                    if s is a:
                        b.sendall(data)
                        self.bytes_up += len(data)
                    else:
                        a.sendall(data)
                        self.bytes_down += len(data)
        except (OSError, ValueError):  # cut, or the other end went away
            return
        finally:
            with self._lock:
                if (a, b) in self._pairs:
                    self._pairs.remove((a, b))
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
