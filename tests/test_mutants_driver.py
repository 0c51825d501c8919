"""The driver loop's documented behaviour (robot_driver/driver.py), pinned where the mutation check
(benchmarks/mutation.py) found single-line bugs that no other test caught: an in-memory base on a
simulated clock, no real time."""

from __future__ import annotations

import math

import pytest

from robot_driver.base import Base, BaseInfo, BaseStatus, Limits, Odometry
from robot_driver.driver import DriverLoop

LIM = Limits(max_v=0.75, max_w=math.radians(100), max_acc_v=0.3, max_acc_w=math.radians(100))


class RecordingBase(Base):
    """Records every call the loop makes; ``fail`` makes the next calls of that name raise."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.fail: dict[str, BaseException] = {}

    def _call(self, name: str, *args: object) -> None:
        self.calls.append((name, *args))
        if name in self.fail:
            raise self.fail[name]

    def connect(self, timeout=10.0):
        self._call("connect", timeout)
        return BaseInfo("mem", "m", "c", "s")

    def send_velocity(self, u1, u2):
        self._call("send_velocity", u1, u2)

    def poll(self, timeout=0.0):
        self._call("poll", timeout)
        return True

    @property
    def odometry(self):
        return Odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def status(self):
        return BaseStatus(stamp_ns=0, connected=True)

    @property
    def keepalive_period(self):
        return 0.5

    def stop(self):
        self._call("stop")

    def estop(self):
        self._call("estop")

    def close(self):
        self._call("close")

    def sent(self) -> list[tuple[float, float]]:
        return [c[1:] for c in self.calls if c[0] == "send_velocity"]


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rig():
    base, clock = RecordingBase(), Clock()
    return base, clock, DriverLoop(base, LIM, cmd_timeout=0.5, clock=clock)


def run(loop, clock, seconds, dt=0.02, u=None):
    out = []
    for _ in range(round(seconds / dt)):
        clock.t += dt
        if u is not None:
            loop.command(*u)
        out.append(loop.step())
    return out


def test_clear_estop_does_not_replay_the_command_received_during_the_estop(rig):
    # "motion needs a new command": a command that arrived while the e-stop was latched is not one
    base, clock, loop = rig
    run(loop, clock, 1.0, u=(0.3, 0.2))
    loop.estop()
    clock.t += 0.02
    assert loop.command(0.3, 0.2)  # taken (and held back by the latch)
    assert loop.step().u1 == 0.0
    loop.clear_estop()
    n = len(base.sent())
    res = run(loop, clock, 0.3)  # well within cmd_timeout of that command
    assert all(r.u1 == 0.0 and r.u2 == 0.0 and not r.estopped for r in res)
    assert all(s == (0.0, 0.0) for s in base.sent()[n:])
    res = run(loop, clock, 0.2, u=(0.3, 0.2))  # only a command after the clear moves it
    assert res[-1].u1 > 0.0 and res[-1].u2 > 0.0
