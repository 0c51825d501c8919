"""The time a component reads: the wall clock in live processes, a simulated clock in lockstep runs.

A component that stamps, times out or waits takes a ``clock`` argument (default :data:`WALL`) and reads
time only through it, never through :mod:`time` directly:

* ``clock.monotonic()`` — seconds, for timeouts, periods and ages (``time.monotonic`` live);
* ``clock.time_ns()`` — ns since the Unix epoch, for message stamps (``time.time_ns`` live);
* ``clock.sleep(s)`` — wait ``s`` seconds (``time.sleep`` live).

In a lockstep run (:mod:`omniservo.lockstep`) every component of the loop gets the same simulated clock:
time moves only when the scheduler moves it, so a run is the same whatever the machine does, and runs
faster than real time. ``clock.simulated`` says which one a component has (a log records it).

Standard library only: every package may import this module.
"""

from __future__ import annotations

import time

__all__ = ["WALL", "Clock"]


class Clock:
    """The wall clock. A simulated clock subclasses it and overrides all three methods."""

    simulated = False

    def monotonic(self) -> float:
        """Seconds on a clock that never goes back (its origin is arbitrary)."""
        return time.monotonic()

    def time_ns(self) -> int:
        """Nanoseconds since the Unix epoch (a message stamp)."""
        return time.time_ns()

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` (nothing when it is not positive)."""
        if seconds > 0:
            time.sleep(seconds)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


#: The wall clock: the default of every component.
WALL = Clock()
