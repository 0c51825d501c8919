"""What every node process shares: bus arguments, heartbeat, log lines, orderly stop on signals."""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable

from omniservo import messages as M
from omniservo.bus import Bus, add_bus_args, config_from_args

HEARTBEAT_PERIOD = 0.2  #: s
#: s, the longest one call of a main loop may last (inside :meth:`Node.working`) with the heartbeat going on
WORK_LIMIT_S = 10.0


class Node:
    """A node's runtime: its bus, a stop flag set by SIGINT/SIGTERM, heartbeat and log helpers.

    ``counters`` are reported in every heartbeat (numbers only). Call :meth:`tick` from the main loop.
    """

    def __init__(self, name: str, args: argparse.Namespace):
        # ``--node-name``: a second process of one kind in a run (``recorder.robot``: a recorder per host)
        self.name = getattr(args, "node_name", None) or name
        self.args = args
        self.stop = threading.Event()
        self.stop_reason = ""
        self.counters: dict[str, float] = {}
        self._last_hb = 0.0
        self._hb_state = "starting"
        self._work_until: float | None = None  #: monotonic end of the current :meth:`working` call
        self._work_thread: threading.Thread | None = None
        relay_signals((signal.SIGTERM, signal.SIGINT), self._on_signal)
        self.bus: Bus = Bus(config_from_args(args))
        self.bus.wait_for_peers(1, timeout=10.0)
        self._parent = os.getppid()
        threading.Thread(target=self._watch_parent, name="parent-watch", daemon=True).start()

    def _watch_parent(self) -> None:
        """A node started by a launcher stops when the launcher is gone (killed outright)."""
        if os.environ.get("OMNISERVO_LAUNCHED") != "1":
            return
        while not self.stop.is_set():
            if os.getppid() != self._parent:
                self.stop_reason = "launcher gone"
                self.stop.set()
                return
            time.sleep(0.2)

    def _on_signal(self, signum: int, frame: object) -> None:
        """Runs in the signal-relay thread (see :func:`relay_signals`), not in the signal handler."""
        self.stop_reason = signal.Signals(signum).name
        self.stop.set()

    def log(self, text: str, level: int = 20) -> None:
        print(f"{self.name}: {text}", file=sys.stderr, flush=True)
        try:
            self.bus.send("log", M.Log, level=level, node=self.name, text=text)
        except Exception:  # the bus may be closing; stderr has the line
            pass

    @contextlib.contextmanager
    def working(self, limit_s: float = WORK_LIMIT_S):
        """The main loop is inside one call that may take long when the machine is loaded (a vision frame
        waiting for its re-match thread on a starved core took 2.8 s of wall time for 60 ms of CPU): a
        helper thread goes on heartbeating meanwhile, for at most ``limit_s`` s, so a hung call is still
        a silent process. What the call publishes is unchanged (a late measurement is stale for the
        controller, which then stops the robot)."""
        if self._work_thread is None:
            self._work_thread = threading.Thread(target=self._work_beat, name="work-heartbeat", daemon=True)
            self._work_thread.start()
        self._work_until = time.monotonic() + limit_s
        try:
            yield
        finally:
            self._work_until = None

    def _working_at(self, now: float) -> bool:
        """Inside a :meth:`working` call that has not outlasted its limit at monotonic time ``now``."""
        until = self._work_until
        return until is not None and now < until

    def _work_beat(self) -> None:
        while not self.stop.is_set():
            if self._working_at(time.monotonic()):
                self.heartbeat()
            time.sleep(HEARTBEAT_PERIOD / 2)

    def heartbeat(self, state: str | None = None, force: bool = False) -> None:
        if state == "running" and self._hb_state != "running":
            # set-up is done: what exists now lives as long as the process, so the cyclic garbage
            # collector stops walking it (a full collection of the start-up heap took 5-17 ms, a pause
            # in the middle of a frame or a command)
            gc.collect()
            gc.freeze()
        if state is not None:
            self._hb_state = state
        now = time.monotonic()
        if not force and now - self._last_hb < HEARTBEAT_PERIOD:
            return
        self._last_hb = now
        names = tuple(self.counters)
        try:
            self.bus.send(
                f"heartbeat/{self.name}",
                M.Heartbeat,
                node=self.name,
                pid=os.getpid(),
                state=self._hb_state,
                period_s=HEARTBEAT_PERIOD,
                counters=names,
                values=tuple(float(self.counters[n]) for n in names),
            )
        except Exception:
            pass

    tick = heartbeat

    def close(self) -> None:
        self.heartbeat("stopped", force=True)
        time.sleep(0.05)
        self.bus.close()


def relay_signals(signums: tuple[int, ...], on_signal: Callable[[int, object], None]) -> None:
    """Make each signal of ``signums`` call ``on_signal(signum, None)`` from a thread of its own.

    Python runs a signal handler in the main thread between two bytecodes, possibly while that thread
    is inside ``event.wait()`` holding the event's internal lock (not reentrant): an ``event.set()`` in
    the handler then waits for itself forever and the process ignores SIGTERM until it is killed. So
    the handler only writes the signal number to a pipe; a daemon thread reads it and calls
    ``on_signal``, which may take any lock. Main thread only (a Python rule); once per process.
    """
    r, w = os.pipe()
    os.set_blocking(w, False)

    def relay() -> None:
        while data := os.read(r, 64):
            for signum in data:
                try:
                    on_signal(signum, None)
                except Exception:  # noqa: BLE001 - say it, and keep relaying the next signals
                    traceback.print_exc()

    threading.Thread(target=relay, name="signal-relay", daemon=True).start()

    def handler(signum: int, frame: object) -> None:
        try:
            os.write(w, bytes([signum]))
        except OSError:  # the pipe is full of signals already: the relay has enough to act on
            pass

    for s in signums:
        signal.signal(s, handler)


def parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m omniservo.nodes.{name}", description=description)
    add_bus_args(p)
    p.add_argument("--node-name", metavar=f"{name}.LABEL",
                   help=f"this process's name in the run (heartbeat, log lines; default {name})")
    return p


def main_guard(name: str, body: Callable[[], int]) -> int:
    """Run ``body``; an exception becomes one clear line on stderr (plus the traceback) and exit 1."""
    try:
        return int(body() or 0)
    except KeyboardInterrupt:
        return 130
    except SystemExit:
        raise
    except BaseException as e:  # noqa: BLE001 - the process boundary: say what failed
        traceback.print_exc()
        print(f"{name}: FAILED: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return 1
