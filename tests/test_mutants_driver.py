"""The driver loop's documented behaviour (robot_driver/driver.py), pinned where the mutation check
(benchmarks/mutation.py) found single-line bugs that no other test caught: an in-memory base on a
simulated clock, no real time."""

from __future__ import annotations

import math

import pytest

from robot_driver.base import Base, BaseDisconnected, BaseError, BaseInfo, BaseStatus, Limits, Odometry
from robot_driver.driver import DriverLoop, limit_command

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


def test_cmd_timeout_must_be_positive():
    for bad in (0, 0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match=r"cmd_timeout must be > 0 s, got"):
            DriverLoop(RecordingBase(), LIM, cmd_timeout=bad)


def test_a_command_is_valid_for_exactly_cmd_timeout(rig):
    base, clock, loop = rig
    loop.step()
    assert loop.command(0.1, 0.0, now=100.0)
    clock.t = 100.5
    r = loop.step()
    assert not r.timed_out and r.u1 > 0.0
    clock.t = 100.5 + 1e-9
    r = loop.step()
    assert r.timed_out and r.u1 == 0.0 and r.sent


def test_keepalive_resends_the_same_output_at_half_the_period_not_more_often(rig):
    base, clock, loop = rig
    res = run(loop, clock, 3.0, u=(0.0, 0.0))  # a valid command of zero: the output never changes
    sends = [i for i, r in enumerate(res) if r.sent]
    gaps = [b - a for a, b in zip(sends, sends[1:], strict=False)]
    assert sends[0] == 0 and len(gaps) >= 8 and set(gaps) == {13}  # 13 steps of 20 ms: 0.26 s >= 0.25 s
    assert all(not r.timed_out for r in res)


def test_estop_sends_the_estop_now_and_survives_a_failing_base(rig):
    base, clock, loop = rig
    run(loop, clock, 1.0, u=(0.5, 0.0))
    base.fail["estop"] = BaseError("mem: estop refused")
    loop.estop()
    assert ("estop",) in base.calls and loop.estopped and loop.output == (0.0, 0.0)
    assert loop.last_error == "mem: estop refused"
    r = loop.step()
    assert r.estopped and r.u1 == 0.0


def test_halt_when_the_link_fails_or_is_gone(rig):
    base, clock, loop = rig
    run(loop, clock, 1.0, u=(0.5, 0.0))
    base.fail["stop"] = BaseError("mem: refused")
    loop.halt()
    assert loop.last_error == "mem: refused" and loop.output == (0.0, 0.0)
    base.fail["stop"] = BaseDisconnected("mem: gone")
    loop.halt()
    assert loop.disconnects == 1 and loop.last_error == "mem: gone" and ("close",) in base.calls
    n = len(base.calls)
    loop.halt()  # disconnected: nothing sent to a base that is not there
    assert base.calls[n:] == []


def test_a_base_error_is_reported_and_the_loop_goes_on(rig):
    base, clock, loop = rig
    run(loop, clock, 0.2, u=(0.3, 0.0))
    base.fail["poll"] = BaseError("mem: checksum")
    clock.t += 0.02
    r = loop.step()
    assert r.event == "error: mem: checksum" and loop.last_error == "mem: checksum" and r.connected
    del base.fail["poll"]
    clock.t += 0.02
    loop.command(0.3, 0.0)
    assert loop.step().event == ""


def test_without_reconnect_a_lost_link_stays_lost():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock, reconnect=False)
    base.fail["poll"] = BaseDisconnected("mem: gone")
    clock.t += 0.02
    r = loop.step()
    assert r.event == "disconnected: mem: gone" and not r.connected
    assert (r.u1, r.u2) == (0.0, 0.0) and loop.output == (0.0, 0.0) and loop.disconnects == 1
    assert r.new_odometry is False and r.sent is False
    base.fail.clear()
    res = run(loop, clock, 3.0)
    assert all(not r.connected and r.timed_out and r.event == "" for r in res)
    assert all((r.u1, r.u2, r.sent, r.new_odometry, r.odometry) == (0.0, 0.0, False, False, None)
               for r in res)
    assert all(r.connected is False and r.estopped is False and r.status == base.status for r in res)
    loop.estop()  # an e-stop while the link is down is latched and reported
    assert loop.step().estopped is True
    assert not [c for c in base.calls if c[0] == "connect"]


def test_reconnect_after_the_minimum_backoff_then_from_a_clean_state():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock, backoff_min=0.3, backoff_max=5.0, connect_timeout=1.5)
    run(loop, clock, 0.5, u=(0.5, 0.0))
    base.fail["poll"] = BaseDisconnected("mem: gone")
    clock.t += 0.02
    t_lost = clock.t
    loop.step()
    del base.fail["poll"]
    base.fail["connect"] = BaseError("mem: no answer")
    res = []
    while not any(c[0] == "connect" for c in base.calls):
        clock.t += 0.01
        res.append(loop.step())
    assert clock.t - t_lost == pytest.approx(0.3, abs=0.011)
    assert res[-1].event == "reconnect failed: mem: no answer" and loop.last_error == "mem: no answer"
    assert ("connect", 1.5) in base.calls
    del base.fail["connect"]
    t_fail = clock.t
    while loop.reconnects == 0:
        clock.t += 0.01
        r = loop.step()
    assert clock.t - t_fail == pytest.approx(0.6, abs=0.011) and r.event == "reconnected"  # doubled
    assert r.u1 == 0.0 and r.timed_out
    clock.t += 0.5  # a long gap after reconnecting: no jump, and zero is sent at once
    r = loop.step()
    assert r.sent and r.u1 == 0.0
    loop.command(0.5, 0.0)
    clock.t += 0.02
    assert loop.step().u1 == pytest.approx(0.3 * 0.02)


def test_a_failing_odometry_or_status_is_reported_as_none(rig):
    class Flaky(RecordingBase):
        @property
        def odometry(self):
            raise BaseError("no odometry yet")

        @property
        def status(self):
            raise RuntimeError("no status yet")

    loop = DriverLoop(Flaky(), LIM, clock=Clock())
    r = loop.step()
    assert r.odometry is None and r.status is None and r.new_odometry and r.connected


def test_shutdown_after_a_lost_link_closes_without_stopping_and_never_raises(rig):
    base, clock, loop = rig
    run(loop, clock, 0.2, u=(0.3, 0.0))
    base.fail["poll"] = BaseDisconnected("mem: gone")
    clock.t += 0.02
    loop.step()
    base.calls.clear()
    base.fail = {"close": BaseError("mem: close failed"), "stop": BaseError("mem: stop failed")}
    loop.shutdown()
    assert base.calls == [("close",)] and loop.output == (0.0, 0.0)
    base2, clock2 = RecordingBase(), Clock()
    loop2 = DriverLoop(base2, LIM, clock=clock2)
    base2.fail = {"close": BaseError("x"), "stop": BaseError("y")}
    loop2.shutdown()  # connected: stop, then close, both failing quietly
    assert base2.calls == [("stop",), ("close",)]


def test_run_steps_until_the_stop_request_and_then_shuts_down():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock)
    seen = []

    def on_step(r):
        seen.append(r)
        clock.t += 0.02
        if len(seen) == 30:
            loop.request_stop()

    loop.command(0.3, 0.0, now=clock.t)
    loop.run(period=0.001, on_step=on_step)
    assert len(seen) == 30 and seen[10].u1 > 0.0
    assert base.calls[-2:] == [("stop",), ("close",)]
    base3, clock3 = RecordingBase(), Clock()
    loop3 = DriverLoop(base3, LIM, clock=clock3)
    n = []
    loop3.run(period=0.001, on_step=lambda r: (n.append(r), setattr(clock3, "t", clock3.t + 0.125)),
              until=clock3.t + 1.0)
    assert len(n) == 8 and base3.calls[-1] == ("close",)


def test_limit_command_never_moves_on_a_negative_time_step():
    assert limit_command((0.5, 0.5), (0.1, -0.1), LIM, -1.0) == (0.1, -0.1)
    assert limit_command((0.5, 0.5), (0.1, -0.1), LIM, 0.0) == (0.1, -0.1)
    out = limit_command((0.5, -5.0), (0.0, 0.0), LIM, 0.05)
    assert out == pytest.approx((0.3 * 0.05, -LIM.max_acc_w * 0.05))


def test_the_first_attempt_is_at_the_back_off_and_a_command_right_after_reconnecting_ramps_from_zero():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock, backoff_min=0.25)
    clock.t = 100.0
    loop.command(0.75, 0.5)
    loop.step()
    base.fail["poll"] = BaseDisconnected("mem: gone")
    clock.t = 100.5
    loop.step()  # lost at 100.5: the next attempt at 100.75 exactly
    del base.fail["poll"]
    clock.t = 100.75 - 1e-9
    loop.step()
    assert not [c for c in base.calls if c[0] == "connect"]
    clock.t = 100.75
    r = loop.step()
    assert r.event == "reconnected" and loop.reconnects == 1
    loop.command(0.75, 0.5)  # at once, before any other step
    clock.t += 0.02
    r = loop.step()
    assert (r.u1, r.u2) == (0.0, 0.0)  # the first step after the link came back has no time step: no move
    clock.t += 0.02
    r = loop.step()
    assert r.u1 == pytest.approx(0.3 * 0.02) and r.u2 == pytest.approx(LIM.max_acc_w * 0.02)  # from zero
    # a second loss and return: counted again
    base.fail["poll"] = BaseDisconnected("mem: gone again")
    clock.t += 0.02
    loop.step()
    del base.fail["poll"]
    clock.t += 0.25
    assert loop.step().event == "reconnected" and loop.reconnects == 2 and loop.disconnects == 2


def test_the_first_step_has_no_time_step_and_an_explicit_time_wins_over_the_clock():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock)
    loop.command(0.5, 0.5)
    r = loop.step()
    assert (r.u1, r.u2) == (0.0, 0.0) and r.sent  # nothing to integrate over yet: no move, zero sent
    r = loop.step(now=clock.t + 0.02)  # the clock has not moved; the time given has
    assert r.u1 == pytest.approx(0.3 * 0.02)
    r = loop.step(now=clock.t + 0.6)  # 0.6 s after the command, by the time given: timed out
    assert r.timed_out and r.u1 == 0.0


def test_an_estop_is_reported_as_estopped_not_as_a_timeout(rig):
    base, clock, loop = rig
    loop.estop()
    for u in (None, (0.3, 0.0)):
        res = run(loop, clock, 0.2, u=u)
        assert all(r.estopped and not r.timed_out and r.u1 == 0.0 for r in res)


def test_each_step_polls_without_blocking_and_reports_the_base_state(rig):
    base, clock, loop = rig
    res = run(loop, clock, 0.2, u=(0.3, 0.0))
    polls = [c for c in base.calls if c[0] == "poll"]
    assert len(polls) == len(res) and all(c == ("poll", 0.0) for c in polls)  # never waits in the loop
    assert all(r.odometry == base.odometry and r.status == base.status for r in res)
    assert res[-1].odometry is not None and res[-1].status is not None


def test_keepalive_at_half_the_period_exactly():
    base, clock = RecordingBase(), Clock()
    loop = DriverLoop(base, LIM, clock=clock)
    res = []
    for _ in range(9):  # 0.125 s steps: half the keep-alive period (0.25 s) is two steps, exactly
        loop.command(0.0, 0.0)
        res.append(loop.step())
        clock.t += 0.125
    assert [r.sent for r in res] == [True, False, True, False, True, False, True, False, True]
