"""Byte links the fake bases serve: a pseudo-terminal, a TCP server (one client at a time), UDP.

Each link is polled by its fake's loop: ``poll(timeout)`` waits up to ``timeout`` seconds and returns
:class:`LinkEvent` s (``"connected"``, ``"data"``, ``"lost"``); ``send(bytes)`` never blocks (bytes a
full pseudo-terminal cannot take are dropped and counted, as a serial line drops them).
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import termios
import tty
from pathlib import Path
from typing import NamedTuple

__all__ = ["Link", "LinkEvent", "PtyLink", "TcpServerLink", "UdpLink"]


class LinkEvent(NamedTuple):
    kind: str  #: "connected", "data" or "lost"
    data: bytes = b""
    peer: str = ""


class Link:
    """Common interface (see the module docstring)."""

    description = "link"
    dropped_tx = 0

    def fds(self) -> list[int]:
        raise NotImplementedError

    def poll(self, timeout: float) -> list[LinkEvent]:
        raise NotImplementedError

    def send(self, data: bytes) -> int:
        raise NotImplementedError

    @property
    def has_client(self) -> bool:
        raise NotImplementedError

    def drop_client(self) -> None:
        """Forget the current client (close its socket; on a pty flush what it has not read)."""

    def reopen(self) -> None:
        """Close the link and open it again (a USB serial adapter unplugged and replugged; a server
        restarting its socket): the client sees its port or socket fail."""

    def close(self) -> None:
        raise NotImplementedError


class PtyLink(Link):
    """A pseudo-terminal: the client opens ``slave_path`` (or ``symlink``) like ``/dev/ttyUSB0``.

    The fake keeps a slave descriptor open itself so that the port stays usable while no client has
    it open (a serial port does not know whether anybody listens): a departed client is noticed by
    its silence, as on a real serial line.
    """

    def __init__(self, symlink: str | os.PathLike[str] | None = None) -> None:
        self.symlink = Path(symlink) if symlink is not None else None
        self._master = -1
        self._slave = -1
        self.slave_path = ""
        self.dropped_tx = 0
        self._open()

    def _open(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        attrs = termios.tcgetattr(self._slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        os.set_blocking(self._master, False)
        self.slave_path = os.ttyname(self._slave)
        if self.symlink is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.symlink.is_symlink() or self.symlink.exists():
                    self.symlink.unlink()
            self.symlink.symlink_to(self.slave_path)
        self.description = f"pty {self.slave_path}" + (f" (link {self.symlink})" if self.symlink else "")

    @property
    def path(self) -> str:
        """Where a client should open the port: the symlink if any, else the slave device."""
        return str(self.symlink) if self.symlink is not None else self.slave_path

    def fds(self) -> list[int]:
        return [self._master] if self._master >= 0 else []

    @property
    def has_client(self) -> bool:
        return self._master >= 0

    def poll(self, timeout: float) -> list[LinkEvent]:
        if self._master < 0:
            return []
        r, _, _ = select.select([self._master], [], [], max(0.0, timeout))
        if not r:
            return []
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return []
        except OSError as exc:
            if exc.errno == errno.EIO:
                return []
            raise
        return [LinkEvent("data", data)] if data else []

    def send(self, data: bytes) -> int:
        if self._master < 0 or not data:
            return 0
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            n = 0
        self.dropped_tx += len(data) - n
        return n

    def drop_client(self) -> None:
        if self._slave >= 0:
            with contextlib.suppress(OSError):
                termios.tcflush(self._slave, termios.TCIOFLUSH)

    def reopen(self) -> None:
        self._close_fds()
        self._open()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def close(self) -> None:
        self._close_fds()
        if self.symlink is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.symlink.is_symlink():
                    self.symlink.unlink()


class TcpServerLink(Link):
    """A TCP server (like MobileSim on 8101 or ArduPilot SITL on 5760): one client at a time; a second
    client is accepted and closed at once. ``port=0`` picks a free port (see ``port``)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.host = host
        self._want_port = port
        self._client: socket.socket | None = None
        self._peer = ""
        self.dropped_tx = 0
        self.refused = 0
        self._listen()

    def _listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self._want_port))
        except OSError as exc:
            s.close()
            raise OSError(exc.errno, f"cannot listen on tcp {self.host}:{self._want_port}: {exc.strerror}") \
                from exc
        s.listen(4)
        s.setblocking(False)
        self._listener = s
        self.port = s.getsockname()[1]
        self._want_port = self.port
        self.description = f"tcp {self.host}:{self.port}"

    def fds(self) -> list[int]:
        out = [self._listener.fileno()] if self._listener is not None else []
        if self._client is not None:
            out.append(self._client.fileno())
        return out

    @property
    def has_client(self) -> bool:
        return self._client is not None

    def poll(self, timeout: float) -> list[LinkEvent]:
        fds = self.fds()
        if not fds:
            return []
        r, _, _ = select.select(fds, [], [], max(0.0, timeout))
        ev: list[LinkEvent] = []
        if self._listener is not None and self._listener.fileno() in r:
            try:
                conn, addr = self._listener.accept()
            except BlockingIOError:
                conn = None
            if conn is not None:
                if self._client is None:
                    conn.setblocking(False)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._client = conn
                    self._peer = f"{addr[0]}:{addr[1]}"
                    ev.append(LinkEvent("connected", peer=self._peer))
                else:
                    self.refused += 1
                    conn.close()
        if self._client is not None and self._client.fileno() in r:
            try:
                data = self._client.recv(65536)
            except BlockingIOError:
                return ev
            except OSError:
                data = b""
            if data:
                ev.append(LinkEvent("data", data, self._peer))
            else:
                ev.append(LinkEvent("lost", peer=self._peer))
                self.drop_client()
        return ev

    def send(self, data: bytes) -> int:
        if self._client is None or not data:
            return 0
        try:
            n = self._client.send(data)
        except BlockingIOError:
            n = 0
        except OSError:
            n = 0
        self.dropped_tx += len(data) - n
        return n

    def drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
        self._client = None
        self._peer = ""

    def reopen(self) -> None:
        self.drop_client()
        self._listener.close()
        self._listen()

    def close(self) -> None:
        self.drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()


class UdpLink(Link):
    """UDP. ``port`` given: listen on it and answer the last sender (a client uses
    ``udpout:127.0.0.1:PORT``). ``out=(host, port)`` given: send there (a ground station listening
    with ``udpin``) and take replies on our own socket. Both may be given."""

    def __init__(self, port: int | None = None, host: str = "127.0.0.1",
                 out: tuple[str, int] | None = None) -> None:
        if port is None and out is None:
            raise ValueError("UDP link: give a port to listen on, an out address, or both")
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, port or 0))
        except OSError as exc:
            s.close()
            raise OSError(exc.errno, f"cannot bind udp {host}:{port}: {exc.strerror}") from exc
        s.setblocking(False)
        self._sock = s
        self.port = s.getsockname()[1]
        self.host = host
        self._peer: tuple[str, int] | None = out
        self._fixed = out is not None
        self.dropped_tx = 0
        self.description = (f"udp {host}:{self.port}" if port is not None else "udp") + (
            f" → {out[0]}:{out[1]}" if out else "")

    def fds(self) -> list[int]:
        return [self._sock.fileno()]

    @property
    def has_client(self) -> bool:
        return self._peer is not None

    def poll(self, timeout: float) -> list[LinkEvent]:
        r, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        ev: list[LinkEvent] = []
        while r:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            if not self._fixed and addr != self._peer:
                self._peer = addr
                ev.append(LinkEvent("connected", peer=f"{addr[0]}:{addr[1]}"))
            ev.append(LinkEvent("data", data, f"{addr[0]}:{addr[1]}"))
        return ev

    def send(self, data: bytes) -> int:
        if self._peer is None or not data:
            return 0
        try:
            return self._sock.sendto(data, self._peer)
        except OSError:
            self.dropped_tx += len(data)
            return 0

    def drop_client(self) -> None:
        if not self._fixed:
            self._peer = None

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()
