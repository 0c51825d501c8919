"""The lockstep scheduler and its wires: simulated time that code written for a real clock runs under.

Pure: no processes, no ports, no wall clock. What each test would catch is in its docstring.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.lockstep.lines import Line
from omniservo.lockstep.scheduler import NS, SIM_EPOCH_NS, Scheduler, to_ns


def test_events_run_in_time_then_scheduling_order_and_the_clock_follows():
    """Events at the same instant keep the order they were scheduled in (a heap keyed on time alone
    would reorder them and make a run differ from the next one)."""
    s = Scheduler()
    seen = []
    s.at(to_ns(0.2), lambda: seen.append(("b", s.t)))
    s.at(to_ns(0.1), lambda: seen.append(("a", s.t)))
    for k in range(5):
        s.at(to_ns(0.2), lambda k=k: seen.append((k, s.t)))
    s.run_until(to_ns(1.0))
    assert [x for x, _ in seen] == ["a", "b", 0, 1, 2, 3, 4]
    assert [t for _, t in seen] == [0.1, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]
    assert s.t == 1.0 and s.monotonic() == 1.0
    assert s.time_ns() == SIM_EPOCH_NS + NS
    assert s.simulated


def test_an_event_never_runs_in_the_past():
    """Scheduling before now runs at now: time never goes backwards."""
    s = Scheduler()
    s.run_until(to_ns(2.0))
    got = []
    s.at(to_ns(1.0), lambda: got.append(s.t))
    s.run_until(to_ns(3.0))
    assert got == [2.0]


def test_a_blocking_wait_inside_an_event_lets_the_others_run():
    """A driver's handshake writes and then waits for the answer: while it waits, the other side must get
    its turn in simulated time (a wait that only moved the clock would time out every handshake)."""
    s = Scheduler()
    box: list[str] = []
    out = {}

    def handshake():
        s.after(0.3, lambda: box.append("reply"))  # the other end answers 0.3 s later
        out["got"] = s.wait_for(lambda: bool(box), timeout=1.0)
        out["at"] = s.t
        out["late"] = s.wait_for(lambda: False, timeout=0.5)
        out["after"] = s.t

    s.at(0, handshake)
    s.run_until(to_ns(5.0))
    assert out == {"got": True, "at": pytest.approx(0.3), "late": False, "after": pytest.approx(0.8)}


def test_sleep_runs_what_is_due_meanwhile():
    s = Scheduler()
    seen = []
    s.at(to_ns(0.5), lambda: seen.append(s.t))
    s.sleep(1.0)
    assert seen == [0.5] and s.t == 1.0


def test_a_process_timer_waits_while_the_process_is_inside_a_blocking_call():
    """A single-threaded process cannot run its loop while it is inside a call: its periodic step that
    falls due during the call runs once when the call returns (not during it, not twice)."""
    s = Scheduler()
    p = s.process("driver")
    ticks = []
    p.every(0.1, lambda: ticks.append(round(s.t, 3)), first_s=0.1)

    def blocking():
        s.sleep(0.35)  # e.g. a base.close() that waits 0.35 s

    p.at(to_ns(0.15), blocking, timer=False)
    s.run_until(to_ns(0.75))
    # 0.1 runs; 0.2 falls inside the call (0.15-0.50): held until it returns, then, late, followed at once
    # by the next (as the live camera loop does), and on at the period from there; never the 0.3 and 0.4
    # ticks the call swallowed
    assert ticks == [0.1, 0.5, 0.5, 0.6, 0.7]


def test_a_periodic_step_that_is_late_does_not_burst():
    s = Scheduler()
    p = s.process("camera")
    ticks = []

    def slow():
        ticks.append(round(s.t, 3))
        if len(ticks) == 2:
            s.sleep(0.25)  # one step takes 2.5 periods

    p.every(0.1, slow)
    s.run_until(to_ns(0.65))
    assert ticks == [0.0, 0.1, 0.35, 0.45, 0.55, 0.65]


def test_an_event_that_raises_marks_its_process_failed_and_the_run_goes_on():
    """A crashed process is reported (which one and why) and runs no more; the others go on (like a
    process that died: the run's owner decides what happens next)."""
    s = Scheduler()
    p = s.process("vision")
    q = s.process("camera")
    seen = []
    p.every(0.1, lambda: 1 / 0)
    q.every(0.1, lambda: seen.append(s.t))
    s.run_until(to_ns(0.3))
    assert p.failed and not q.failed
    assert s.failures[0][0] == "vision" and "ZeroDivisionError" in s.failures[0][1]
    assert len(s.failures) == 1
    assert len(seen) == 4


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 200), min_size=1, max_size=20), st.sampled_from([None, 9600, 115200]),
       st.floats(0.0, 0.01))
def test_a_serial_line_delivers_every_byte_in_order_no_sooner_than_the_wire_allows(sizes, baud, latency):
    """Bytes keep their order, none is lost, and at a baud rate a burst takes 10 bits a byte one after
    the other (a line that delivered writes in parallel would hide a driver that floods the port)."""
    s = Scheduler()
    line = Line(s, "t", latency_s=latency, baud=baud)
    sent = b""
    for i, n in enumerate(sizes):
        chunk = bytes([i % 256]) * n
        sent += chunk
        line.to_driver(chunk)
    got = b""
    last_t = 0.0
    while len(got) < len(sent):
        assert line.wait_readable(10.0)
        got += line.read(1 << 16)
        last_t = s.t
    assert got == sent
    min_t = latency + (len(sent) * 10 / baud if baud else 0.0)
    assert min_t - 1e-9 <= last_t <= min_t + (len(sizes) + 1) * 1e-9  # whole ns: each write rounded up


def test_a_line_reaches_the_fake_base_and_wakes_it():
    s = Scheduler()
    woke = []
    line = Line(s, "t", latency_s=0.001, on_arrival=lambda: woke.append(s.t))
    line.to_base(b"\xfa\xfb\x03\x00\x00\x00")
    assert line.base.poll(0.0) == []
    s.run_until(to_ns(0.01))
    evs = line.base.poll(0.0)
    assert [e.kind for e in evs] == ["data"] and evs[0].data == b"\xfa\xfb\x03\x00\x00\x00"
    assert woke == [pytest.approx(0.001)]


def test_a_datagram_line_keeps_write_boundaries():
    s = Scheduler()
    line = Line(s, "u", latency_s=0.0003, datagrams=True)
    line.to_driver(b"abc")
    line.to_driver(b"de")
    s.run_until(to_ns(0.01))
    assert line.read(1 << 16) == b"abc"
    assert line.read(1 << 16) == b"de"
    assert line.read(1 << 16) == b""


def test_bad_line_parameters_are_refused():
    s = Scheduler()
    with pytest.raises(ValueError, match="latency"):
        Line(s, "x", latency_s=-1)
    with pytest.raises(ValueError, match="baud"):
        Line(s, "x", baud=0)
