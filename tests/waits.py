"""Waiting in the tests for what another thread or process makes true: poll a condition, with a limit.

``until`` returns whether the condition came true (for an ``assert`` with its own message);
``wait_for`` fails the test naming what it waited for, with the last lines of the runs' outputs."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any


def until(pred: Callable[[], Any], timeout: float = 5.0, *, poll: Callable[[], Any] | None = None,
          interval: float = 0.02) -> bool:
    """Call ``pred`` (after ``poll``, if given: something that must run for it to come true) until it is
    true or ``timeout`` s have passed; its last value, as a bool."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if pred():
            return True
        time.sleep(interval)
    if poll is not None:
        poll()
    return bool(pred())


def wait_for(pred: Callable[[], Any], timeout: float, what: str, *outputs: Sequence[str]) -> None:
    """:func:`until`, and an AssertionError naming ``what`` if it did not come true, with the last 15
    lines of each of ``outputs`` (the runs' progress lines) to say why."""
    if until(pred, timeout):
        return
    tails = "\n---\n".join("\n".join(list(o)[-15:]) for o in outputs)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}"
                         + (f"\n{tails}" if tails else ""))
