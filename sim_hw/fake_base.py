"""What the fake bases share: one loop thread over their links, started and stopped the same way.

A fake (:class:`~sim_hw.fake_pioneer.FakePioneer`, :class:`~sim_hw.fake_rover.FakeRover`) sets
``world``, ``links`` (:class:`~sim_hw.faults.FaultyLink` s) and ``log``, and implements ``_run``: the loop,
which runs while :attr:`_running` is set and must never block on its peer (the links' ``send`` drops
what a full line cannot take), so that :meth:`stop` ends it within one poll period whatever the client
does (a client that stopped reading, or stopped altogether, included).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Self

from sim_hw.links import PtyLink, TcpServerLink

__all__ = ["FakeBase"]

STOP_JOIN_TIMEOUT = 2.0  #: s :meth:`FakeBase.stop` waits for the loop (it polls every 10 ms)


class FakeBase:
    """The life cycle of a fake base: :meth:`start`, :meth:`stop` (also :meth:`close`), ``with``."""

    thread_name = "fake-base"
    world: Any
    links: list[Any]
    log: Callable[[str], None]

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._running = threading.Event()  #: the loop runs while this is set

    def _on_start(self) -> None:
        """Called in :meth:`start` just before the loop thread starts."""

    def _run(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ where it serves
    def where(self) -> str:
        """Human-readable list of what it serves."""
        return ", ".join(lk.description for lk in self.links)

    @property
    def pty_path(self) -> str | None:
        """Where a client opens the serial port (symlink if one was asked for, else the slave device)."""
        for lk in self.links:
            if isinstance(lk.inner, PtyLink):
                return lk.inner.path
        return None

    @property
    def tcp_port(self) -> int | None:
        for lk in self.links:
            if isinstance(lk.inner, TcpServerLink):
                return lk.inner.port
        return None

    # ------------------------------------------------------------------ life cycle
    @property
    def running(self) -> bool:
        """True while the loop thread is alive."""
        th = self._thread
        return th is not None and th.is_alive()

    def start(self) -> Self:
        """Start the loop thread (once; a second call does nothing). Returns the fake."""
        if self._thread is not None:
            return self
        self._on_start()
        self._running.set()
        self.log(f"serving {self.where()}")
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, stop the robot and close the links. Safe to call twice."""
        self._running.clear()
        th = self._thread
        if th is not None:
            th.join(timeout=STOP_JOIN_TIMEOUT)
            if th.is_alive():
                self.log(f"loop did not stop within {STOP_JOIN_TIMEOUT:g} s; closing its links anyway")
            else:
                self._thread = None
        self.world.stop()
        for lk in self.links:
            lk.close()

    close = stop

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
