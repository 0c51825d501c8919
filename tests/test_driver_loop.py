"""The driver loop's safety layer against an in-memory base on a simulated clock: limits applied last,
command timeout, e-stop latch, refused commands, keep-alive, reconnect with back-off and no stale
command, signal handling."""

from __future__ import annotations

import math
import os
import signal
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot_driver.base import Base, BaseDisconnected, BaseError, BaseInfo, BaseStatus, Limits, Odometry
from robot_driver.driver import DriverLoop, install_signal_handlers, limit_command

LIM = Limits(max_v=0.75, max_w=math.radians(100), max_acc_v=0.3, max_acc_w=math.radians(100))


class MemBase(Base):
    """Records what the loop sends; ``fail_poll`` / ``fail_connect`` inject link faults."""

    def __init__(self):
        self.sent: list[tuple[float, float]] = []
        self.estops = 0
        self.closed = 0
        self.connects = 0
        self.fail_poll = False
        self.fail_connect = 0
        self.connect_calls = 0

    def connect(self, timeout=10.0):
        self.connect_calls += 1
        if self.fail_connect:
            self.fail_connect -= 1
            raise BaseError("mem: no answer")
        self.connects += 1
        self.fail_poll = False
        return BaseInfo("mem", "m", "c", "s")

    def send_velocity(self, u1, u2):
        self.sent.append((u1, u2))

    def poll(self, timeout=0.0):
        if self.fail_poll:
            raise BaseDisconnected("mem: port gone")
        return True

    @property
    def odometry(self):
        return Odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def status(self):
        return BaseStatus(stamp_ns=0, connected=not self.fail_poll)

    @property
    def keepalive_period(self):
        return 0.5

    def stop(self):
        self.send_velocity(0.0, 0.0)

    def estop(self):
        self.estops += 1

    def close(self):
        self.closed += 1


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    base, clock = MemBase(), Clock()
    return base, clock, DriverLoop(base, LIM, cmd_timeout=0.5, clock=clock, backoff_min=0.25, backoff_max=2.0)


def steps(loop, clock, seconds, dt=0.02, u=None):
    out = []
    for _ in range(round(seconds / dt)):
        clock.t += dt
        if u is not None:
            loop.command(*u)
        out.append(loop.step())
    return out


def test_speed_and_acceleration_limits_apply_last(rig):
    base, clock, loop = rig
    loop.step()
    res = steps(loop, clock, 4.0, u=(5.0, -9.0))  # far beyond the limits
    u1 = [r.u1 for r in res]
    assert u1[0] == pytest.approx(0.3 * 0.02)  # one step of max_acc_v
    assert max(u1) == pytest.approx(0.75) and min(r.u2 for r in res) == pytest.approx(-LIM.max_w)
    d = [b - a for a, b in zip(u1, u1[1:], strict=False)]
    assert max(d) <= 0.3 * 0.02 + 1e-12
    assert all(abs(a) <= 0.75 + 1e-12 and abs(b) <= LIM.max_w + 1e-12 for a, b in base.sent)


def test_stall_in_the_loop_does_not_allow_a_jump(rig):
    base, clock, loop = rig
    loop.step()
    clock.t += 5.0
    loop.command(0.7, 0.0)
    r = loop.step()
    assert r.u1 == pytest.approx(0.3 * 0.1)  # dt capped at 0.1 s


def test_command_timeout_stops_at_once(rig):
    base, clock, loop = rig
    steps(loop, clock, 3.0, u=(0.5, 0.2))
    assert loop.output == pytest.approx((0.5, 0.2))
    res = steps(loop, clock, 1.0)
    first = next(i for i, r in enumerate(res) if r.timed_out)
    assert (first + 1) * 0.02 == pytest.approx(0.52)  # the first step past cmd_timeout
    assert res[first].u1 == 0.0 and res[first].u2 == 0.0 and res[first].sent
    assert all(r.u1 == 0 for r in res[first:])


def test_no_command_at_all_means_zero_and_keepalive(rig):
    base, clock, loop = rig
    res = steps(loop, clock, 2.0)
    assert all(r.timed_out and r.u1 == 0 for r in res)
    sends = [i for i, r in enumerate(res) if r.sent]
    gaps = [(b - a) * 0.02 for a, b in zip(sends, sends[1:], strict=False)]
    assert max(gaps) <= 0.25 + 0.02 + 1e-9 and len(sends) >= 7  # re-sent at half the keep-alive period


def test_estop_latches_until_cleared(rig):
    base, clock, loop = rig
    steps(loop, clock, 1.0, u=(0.3, 0.0))
    loop.estop()
    assert base.estops == 1
    res = steps(loop, clock, 1.0, u=(0.3, 0.0))
    assert all(r.estopped and r.u1 == 0 for r in res)
    loop.clear_estop()
    res = steps(loop, clock, 0.2, u=(0.3, 0.0))
    assert res[-1].u1 > 0 and not res[-1].estopped


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf)])
def test_non_finite_commands_are_refused(rig, bad):
    base, clock, loop = rig
    assert not loop.command(*bad)
    assert loop.rejected == 1
    assert loop.step().u1 == 0


def test_stale_stamp_is_refused(rig):
    base, clock, loop = rig
    assert not loop.command(0.3, 0.0, stamp_ns=time.time_ns() - 2_000_000_000)
    assert loop.command(0.3, 0.0, stamp_ns=time.time_ns())
    assert loop.rejected == 1


def test_lost_link_backoff_and_no_stale_replay(rig):
    base, clock, loop = rig
    steps(loop, clock, 2.0, u=(0.5, 0.0))
    base.fail_poll = True
    base.fail_connect = 3
    r = steps(loop, clock, 0.02, u=(0.5, 0.0))[0]
    assert not r.connected and r.event.startswith("disconnected") and r.u1 == 0 and base.closed == 1
    loop.command(0.5, 0.0)  # a command while disconnected: must not be replayed
    res = steps(loop, clock, 4.0)
    attempts = [i for i, r in enumerate(res) if r.event.startswith("reconnect")]
    times = [(i + 2) * 0.02 for i in attempts]
    assert len(attempts) == 4 and res[attempts[-1]].event == "reconnected"
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert gaps == pytest.approx([0.5, 1.0, 2.0], abs=0.03)  # doubling back-off, capped at 2 s
    n_before = len(base.sent)
    steps(loop, clock, 0.5)
    assert base.sent[n_before:] and all(u == (0.0, 0.0) for u in base.sent[n_before:])
    steps(loop, clock, 0.2, u=(0.5, 0.0))
    assert base.sent[-1][0] == pytest.approx(0.3 * 0.2, abs=0.007)  # ramps again from zero


def test_shutdown_stops_then_closes(rig):
    base, clock, loop = rig
    steps(loop, clock, 1.0, u=(0.5, 0.0))
    loop.shutdown()
    assert base.sent[-1] == (0.0, 0.0) and base.closed == 1


def test_sigterm_requests_a_stop_and_run_stops_the_base():
    base = MemBase()
    loop = DriverLoop(base, LIM)
    restore = install_signal_handlers(loop.request_stop)
    try:
        loop.command(0.3, 0.0)
        os.kill(os.getpid(), signal.SIGTERM)
        loop.run(period=0.01, until=time.monotonic() + 2.0)
    finally:
        restore()
    assert loop.stop_requested and base.sent[-1] == (0.0, 0.0) and base.closed == 1
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@given(
    st.lists(
        st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(0.0, 0.3)), min_size=1, max_size=60
    )
)
def test_limiter_property(seq):
    prev = (0.0, 0.0)
    for u1, u2, dt in seq:
        out = limit_command((u1, u2), prev, LIM, dt)
        assert abs(out[0]) <= LIM.max_v + 1e-12 and abs(out[1]) <= LIM.max_w + 1e-12
        dtc = min(dt, 0.1)
        assert abs(out[0] - prev[0]) <= LIM.max_acc_v * dtc + 1e-12
        assert abs(out[1] - prev[1]) <= LIM.max_acc_w * dtc + 1e-12
        prev = out


def test_halt_zeroes_now_and_needs_a_new_command(rig):
    base, clock, loop = rig
    steps(loop, clock, 2.0, u=(0.5, 0.0))
    loop.halt()
    assert base.sent[-1] == (0.0, 0.0) and loop.output == (0.0, 0.0)
    res = steps(loop, clock, 0.2)
    assert all(r.u1 == 0 for r in res)
