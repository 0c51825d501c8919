"""The simulated clock of a lockstep run: a discrete-event scheduler that is also a :class:`Clock`.

Time is an integer count of nanoseconds since the run began (``t_ns``), so event times add up exactly;
``time_ns()`` adds :data:`SIM_EPOCH_NS` (stamps in a lockstep log are simulated: 2000-01-01 + run time),
``monotonic()`` is ``t_ns`` in seconds. Nothing the run depends on reads the wall clock (with
``profile`` on, for benchmarks, each process adds up the CPU time of its events, for the table only).

Events are callables scheduled at a time; they run in (time, order of scheduling) order, one at a time,
on the caller's thread, so a run is the same however fast the machine is. An event may schedule more
events, and it may *wait*: ``clock.sleep(s)`` and :meth:`Scheduler.wait_for` run the events due in the
meantime and return when the time has come (or the condition holds). That is how code written for a
real clock — a driver's handshake that writes, then waits up to a second for an answer — runs unchanged
under simulated time: while it waits, the fake base on the other end of the line gets its turn.

A :class:`Process` groups the events of one simulated OS process: while one of its events waits, its
other *timer* events (periodic steps) are held back until that event returns, as a single-threaded
process cannot run its loop while it is inside a blocking call. Deliveries from the bus or a line run
anyway (they only fill the process's queues, like a subscriber thread).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from robot_driver.clock import Clock

__all__ = ["SIM_EPOCH_NS", "Event", "Process", "Scheduler", "SimulationError"]

#: Simulated stamps start here: 2000-01-01T00:00:00Z, a date no live log can have.
SIM_EPOCH_NS = 946_684_800 * 1_000_000_000
NS = 1_000_000_000


def to_ns(seconds: float) -> int:
    """Seconds → whole nanoseconds (rounded), for scheduling."""
    return int(round(seconds * NS))


def _wait_ns(seconds: float) -> int:
    """A wait of ``seconds`` > 0 in whole ns, rounded up and at least 1 ns: code that waits "the time
    left" in a loop (remaining = end - now) must see time pass, or it would spin at one instant."""
    return max(1, math.ceil(seconds * NS))


class SimulationError(RuntimeError):
    """The simulation cannot go on (an event raised, or time would run backwards)."""


@dataclass(order=True)
class Event:
    t_ns: int
    order: int
    fn: Callable[[], None] = field(compare=False)
    process: Process | None = field(default=None, compare=False)
    timer: bool = field(default=False, compare=False)
    cancelled: bool = field(default=False, compare=False)

    def cancel(self) -> None:
        self.cancelled = True


class Process:
    """The events of one simulated process (see the module docstring)."""

    def __init__(self, scheduler: Scheduler, name: str) -> None:
        self.scheduler = scheduler
        self.name = name
        self.depth = 0  #: > 0 while one of its events runs
        self.failed = False  #: one of its events raised: it runs no more events (a crashed process)
        self.cpu_s = 0.0  #: CPU time of its events when the scheduler's ``profile`` is on (benchmarks)
        self._held: list[Callable[[], None]] = []

    @property
    def busy(self) -> bool:
        return self.depth > 0

    def at(self, t_ns: int, fn: Callable[[], None], timer: bool = True) -> Event:
        return self.scheduler.at(t_ns, fn, process=self, timer=timer)

    def after(self, seconds: float, fn: Callable[[], None], timer: bool = True) -> Event:
        return self.scheduler.at(self.scheduler.t_ns + to_ns(seconds), fn, process=self, timer=timer)

    def every(self, period_s: float, fn: Callable[[], None], first_s: float = 0.0) -> Callable[[], None]:
        """Run ``fn`` every ``period_s`` from ``first_s`` (s from now) on, as a live loop does: a step that
        ran late is followed at once by the next, and the period counts on from there (no burst of
        catch-up steps); a tick that falls while the process is inside a blocking call runs when it
        returns. Returns a stopper."""
        period = to_ns(period_s)
        if period <= 0:
            raise ValueError(f"{self.name}: period must be > 0 s, got {period_s}")
        state = {"next": self.scheduler.t_ns + to_ns(first_s), "on": True, "ev": None}

        def tick() -> None:
            if not state["on"]:
                return
            fn()
            nxt = state["next"] + period
            now = self.scheduler.t_ns
            if nxt <= now:  # late: once at once, then on from there (no burst of catch-up ticks)
                nxt = now
            state["next"] = nxt
            state["ev"] = self.at(nxt, tick)

        state["ev"] = self.at(state["next"], tick)

        def stop() -> None:
            state["on"] = False
            if state["ev"] is not None:
                state["ev"].cancel()

        return stop

    def _call(self, fn: Callable[[], None]) -> None:
        self.depth += 1
        c0 = time.thread_time() if self.scheduler.profile and self.depth == 1 else None
        try:
            if not self.failed:
                fn()
        except Exception as e:  # noqa: BLE001 - the process "crashed": the run says which and why
            self.failed = True
            self.scheduler.fail(self.name, e)
        finally:
            self.depth -= 1
            if c0 is not None:  # benchmarks only: where the CPU goes (never read by the run itself)
                self.cpu_s += time.thread_time() - c0

    def _run(self, ev: Event) -> None:
        if ev.timer and self.depth > 0:
            self._held.append(ev.fn)
            return
        self._call(ev.fn)
        while self.depth == 0 and self._held:
            self._call(self._held.pop(0))


class Scheduler(Clock):
    """Discrete-event time (see the module docstring). ``Scheduler()`` starts at t = 0."""

    simulated = True

    def __init__(self, epoch_ns: int = SIM_EPOCH_NS) -> None:
        self.epoch_ns = int(epoch_ns)
        self.t_ns = 0
        self._heap: list[Event] = []
        self._order = 0
        self.events_run = 0
        self.stopped = False
        self.stop_reason = ""
        self.failures: list[tuple[str, str, str]] = []  #: (process, error, traceback) of crashed events
        self.profile = False  #: benchmarks: add up each process's CPU time (a nested event counts once)
        self.processes: list[Process] = []

    # -- the clock ------------------------------------------------------------------------------
    def monotonic(self) -> float:
        return self.t_ns / NS

    def time_ns(self) -> int:
        return self.epoch_ns + self.t_ns

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass, running what is due meanwhile."""
        if seconds > 0:
            self.run_until(self.t_ns + _wait_ns(seconds))

    @property
    def t(self) -> float:
        """Seconds since the run began."""
        return self.t_ns / NS

    # -- scheduling -----------------------------------------------------------------------------
    def process(self, name: str) -> Process:
        p = Process(self, name)
        self.processes.append(p)
        return p

    def at(self, t_ns: int, fn: Callable[[], None], process: Process | None = None,
           timer: bool = False) -> Event:
        """Run ``fn`` at ``t_ns`` (not before now)."""
        self._order += 1
        ev = Event(max(int(t_ns), self.t_ns), self._order, fn, process, timer)
        heapq.heappush(self._heap, ev)
        return ev

    def after(self, seconds: float, fn: Callable[[], None]) -> Event:
        return self.at(self.t_ns + to_ns(seconds), fn)

    def fail(self, process: str, error: BaseException) -> None:
        """A process's event raised: record it (the first one is the run's failure) and go on; the run's
        owner decides when to stop."""
        import traceback

        tb = "".join(traceback.format_exception(type(error), error, error.__traceback__, limit=-6))
        self.failures.append((process, f"{type(error).__name__}: {error}", tb))

    def stop(self, reason: str = "") -> None:
        """End :meth:`run_until` at once (the run is over)."""
        self.stopped = True
        self.stop_reason = self.stop_reason or reason

    # -- running --------------------------------------------------------------------------------
    def _step(self) -> None:
        ev = heapq.heappop(self._heap)
        if ev.cancelled:
            return
        self.t_ns = ev.t_ns
        self.events_run += 1
        if ev.process is not None:
            ev.process._run(ev)
        else:
            ev.fn()

    def run_until(self, t_ns: int, until: Callable[[], bool] | None = None) -> bool:
        """Run every event due up to ``t_ns``, then set the time to ``t_ns``; with ``until``, return as
        soon as it holds (checked before each event). True if ``until`` held (False without one)."""
        t_ns = int(t_ns)
        while True:
            if until is not None and until():
                return True
            if self.stopped:
                return False
            if not self._heap or self._heap[0].t_ns > t_ns:
                break
            self._step()
        if t_ns > self.t_ns:
            self.t_ns = t_ns
        return until() if until is not None else False

    def wait_for(self, until: Callable[[], bool], timeout: float) -> bool:
        """Run events until ``until()`` holds (True) or ``timeout`` s of simulated time passed (False)."""
        return self.run_until(self.t_ns + (_wait_ns(timeout) if timeout > 0 else 0), until)

    def pending(self) -> int:
        return sum(1 for e in self._heap if not e.cancelled)
