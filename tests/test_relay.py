"""The link relay (sim_hw.tcp_relay): the pure schedule of delay, jitter, bandwidth and loss, then real
sockets through it (bytes intact and in order, never earlier than the link allows), and the process form
the multi-host tests put between two network namespaces."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_hw.tcp_relay import LinkModel, LinkState, TcpRelay, loss_probability, schedule

models = st.builds(
    LinkModel,
    delay=st.floats(0, 0.5),
    jitter=st.floats(0, 0.1),
    bandwidth=st.one_of(st.just(0.0), st.floats(1e3, 1e8)),
    loss=st.floats(0, 0.5),
    rto=st.floats(0, 1.0),
)
chunks = st.lists(st.tuples(st.floats(0, 0.2), st.integers(1, 65536), st.floats(0, 0.999999),
                            st.floats(0, 0.999999)), min_size=1, max_size=40)


@given(models, chunks)
@settings(max_examples=200, deadline=None)
def test_the_schedule_keeps_order_and_never_delivers_before_the_link_allows(model, items):
    state, t, due_prev, total = LinkState(), 0.0, -math.inf, 0
    t0 = None
    for gap, n, uj, ul in items:
        t += gap
        t0 = t if t0 is None else t0
        due, lost, state = schedule(model, state, t, n, uj, ul)
        total += n
        assert due >= due_prev  # TCP: in order, nothing overtakes
        assert due >= t + max(0.0, model.delay - model.jitter) - 1e-12
        if lost:
            assert due >= t + model.rto - 1e-12 and model.loss > 0
        if model.bandwidth > 0:  # the bytes so far cannot have crossed faster than the bandwidth
            assert due >= t0 + total / model.bandwidth - 1e-9
        due_prev = due


@given(st.floats(0, 0.9), st.integers(1, 10**6))
def test_a_longer_chunk_is_more_likely_to_lose_a_segment(loss, n):
    m = LinkModel(loss=loss)
    p1, p2 = loss_probability(m, n), loss_probability(m, 2 * n + m.mss)
    assert 0.0 <= p1 <= p2 <= 1.0
    assert loss_probability(LinkModel(), n) == 0.0
    assert loss_probability(m, m.mss) == pytest.approx(loss)


def test_the_same_draws_give_the_same_schedule():
    m = LinkModel(delay=0.02, jitter=0.005, bandwidth=1e6, loss=0.01)
    a = schedule(m, LinkState(), 1.0, 5000, 0.3, 0.001)
    assert a == schedule(m, LinkState(), 1.0, 5000, 0.3, 0.001)
    assert a[1] is True and a[0] == pytest.approx(1.0 + 0.005 + 0.02 + 0.005 * (0.6 - 1) + 0.2)


def test_bad_link_parameters_are_refused_by_name():
    for kw, word in (({"delay": -1}, "delay"), ({"loss": 1.0}, "loss"), ({"jitter": math.nan}, "jitter"),
                     ({"mss": 0}, "mss")):
        with pytest.raises(ValueError, match=word):
            LinkModel(**kw)


class Echo:
    def __init__(self):
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while True:
            try:
                c, _ = self.srv.accept()
            except OSError:
                return
            threading.Thread(target=self._echo, args=(c,), daemon=True).start()

    @staticmethod
    def _echo(c):
        with c:
            while data := c.recv(65536):
                c.sendall(data)


def _roundtrip(port: int, payload: bytes) -> tuple[bytes, float]:
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        t0 = time.monotonic()
        got = b""
        sender = threading.Thread(target=s.sendall, args=(payload,), daemon=True)
        sender.start()
        while len(got) < len(payload):
            data = s.recv(65536)
            assert data, "the relay closed the connection"
            got += data
        return got, time.monotonic() - t0


def test_bytes_cross_intact_in_order_and_no_sooner_than_the_delay_and_the_bandwidth():
    echo = Echo()
    payload = bytes(range(256)) * 800  # 200 kB
    with TcpRelay(("127.0.0.1", echo.port), model=LinkModel(delay=0.05, jitter=0.01, bandwidth=1e6)) as r:
        got, dt = _roundtrip(r.port, payload)
    assert got == payload
    # out and back: at least 2 x (delay - jitter), and 200 kB at 1 MB/s each way (the two directions
    # overlap, so once): lower bounds, which a loaded machine cannot break
    assert dt >= 2 * 0.04 + len(payload) / 1e6 - 0.01
    assert r.bytes_up == r.bytes_down == len(payload)


def test_lost_segments_arrive_late_and_intact():
    echo = Echo()
    payload = b"".join(i.to_bytes(4, "big") for i in range(50_000))
    with TcpRelay(("127.0.0.1", echo.port), model=LinkModel(loss=0.2, rto=0.05), seed=3) as r:
        got, dt = _roundtrip(r.port, payload)
    assert got == payload  # TCP loses nothing: a loss is a late retransmission
    assert r.retransmits >= 1 and dt >= 0.05


def test_a_cut_closes_the_connections_and_refuses_new_ones_until_restored():
    echo = Echo()
    with TcpRelay(("127.0.0.1", echo.port)) as r:
        s = socket.create_connection(("127.0.0.1", r.port), timeout=5)
        s.sendall(b"x")
        assert s.recv(1) == b"x"
        r.cut()
        assert s.recv(1) == b""  # closed at our end too
        s2 = socket.create_connection(("127.0.0.1", r.port), timeout=5)
        assert s2.recv(1) == b"" and r.refused >= 1
        r.restore()
        assert _roundtrip(r.port, b"back")[0] == b"back"


def test_the_relay_process_obeys_cut_and_restore_on_its_standard_input():
    echo = Echo()
    p = subprocess.Popen([sys.executable, "-m", "sim_hw.tcp_relay", "--listen", "127.0.0.1:0", "--target",
                          f"127.0.0.1:{echo.port}", "--delay", "0.01"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline().split()
        assert first[:2] == ["relay", "listening"]
        port = int(first[2].rsplit(":", 1)[1])
        assert _roundtrip(port, b"hello")[0] == b"hello"
        t = time.time_ns()
        p.stdin.write("cut\n")
        p.stdin.flush()
        word, ns = p.stdout.readline().split()
        assert word == "cut" and int(ns) >= t
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        assert s.recv(1) == b""
        p.stdin.write("restore\nstats\n")
        p.stdin.flush()
        assert p.stdout.readline().startswith("restore ")
        stats = p.stdout.readline().split()
        assert stats[:5] == ["stats", "accepted", "1", "refused", "1"]
        fields = dict(zip(stats[1::2], stats[2::2], strict=True))
        # "hello" out and back: two chunks delivered, each no sooner than due (lateness >= 0)
        assert fields["chunks"] == "2" and float(fields["late_max_ms"]) >= float(fields["late_mean_ms"]) >= 0
        p.stdin.write("quit\n")
        p.stdin.flush()
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()


def test_the_relay_process_refuses_a_bad_model_in_one_line():
    p = subprocess.run([sys.executable, "-m", "sim_hw.tcp_relay", "--listen", "127.0.0.1:0", "--target",
                        "127.0.0.1:9", "--loss", "1.5"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    assert p.stderr.strip() == "tcp_relay: link loss 1.5: expected a probability in [0, 1)"
