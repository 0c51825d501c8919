"""The bus: real zenoh sessions on loopback; runs are isolated by their run id."""

from __future__ import annotations

import threading
import time

import pytest

from omniservo import messages as M
from omniservo.bus import BusError, free_port, key, open_bus


def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


@pytest.fixture
def hub():
    port = free_port()
    buses = []

    def make(run_id, listen=False):
        ep = f"tcp/127.0.0.1:{port}"
        b = open_bus(run_id, listen=[ep]) if listen else open_bus(run_id, connect=[ep])
        buses.append(b)
        return b

    yield make
    for b in buses:
        b.close()


def test_publish_subscribe_in_order_with_envelope(hub):
    launcher = hub("r1", listen=True)
    a, b = hub("r1"), hub("r1")
    assert a.wait_for_peers(1) and b.wait_for_peers(2)  # gossip: b reaches a directly, not via the launcher
    got, lock = [], threading.Lock()

    def cb(r):
        with lock:
            got.append(r)

    b.subscribe("controller/cmd_vel", cb)
    launcher.subscribe("**", lambda r: None)
    time.sleep(0.3)
    sent = [a.send("controller/cmd_vel", M.VelocityCommand, u1=0.01 * i, u2=-0.01 * i) for i in range(50)]
    assert _wait(lambda: len(got) == 50)
    assert [r.seq for r in got] == list(range(50))
    assert [r.decode() for r in got] == sent
    assert got[0].topic == "controller/cmd_vel" and got[0].type_name == "VelocityCommand"
    assert all(r.payload == M.encode(m) for r, m in zip(got, sent, strict=True))


def test_two_runs_on_one_machine_do_not_cross(hub):
    """Both runs share one zenoh network (worst case); keys keep them apart."""
    hub("A", listen=True)
    a_pub, a_sub = hub("A"), hub("A")
    b_pub, b_sub = hub("B"), hub("B")
    for bus in (a_pub, a_sub, b_pub, b_sub):
        assert bus.wait_for_peers(1)
    got_a, got_b = [], []
    a_sub.subscribe("**", got_a.append)
    b_sub.subscribe("**", got_b.append)
    time.sleep(0.3)
    for i in range(20):
        a_pub.send("base/odom", M.Odometry, x=float(i))
        b_pub.send("base/odom", M.Odometry, x=-float(i))
    assert _wait(lambda: len(got_a) == 20 and len(got_b) == 20)
    time.sleep(0.2)
    assert len(got_a) == 20 and len(got_b) == 20
    assert all(r.decode().x >= 0 for r in got_a) and all(r.decode().x <= 0 for r in got_b)


def test_keys_are_validated():
    assert key("run-1", "heartbeat/vision") == "omniservo/run-1/heartbeat/vision"
    with pytest.raises(BusError, match="run id"):
        key("a/b", "log")
    with pytest.raises(BusError, match="topic"):
        key("r", "bad topic")


def test_closed_bus_refuses_to_publish():
    b = open_bus("closed", listen=[f"tcp/127.0.0.1:{free_port()}"])
    b.close()
    with pytest.raises(BusError, match="closed"):
        b.send("log", M.Log, text="x")


def test_live_view_forwards_bus_topics_to_foxglove_channels():
    from omniservo.viz import LiveView

    port = free_port()
    src = open_bus("viz", listen=[f"tcp/127.0.0.1:{port}"])
    view = LiveView("viz", f"tcp/127.0.0.1:{port}", port=0)
    try:
        assert view.url.startswith("ws://127.0.0.1:")
        assert src.wait_for_peers(1)
        time.sleep(0.3)
        src.send("base/odom", M.Odometry, x=1.0)
        src.send("vision/measurement", M.EpipolarMeasurement, quality="good", goal_uv=(1.0, 2.0),
                 current_uv=(3.0, 4.0), inlier_mask=(1,))
        assert _wait(lambda: sorted(view._channels) == ["base/odom", "vision/measurement"])
    finally:
        view.close()
        src.close()


def test_live_view_features_are_image_annotations():
    import foxglove.messages

    from omniservo.viz import LiveView, feature_points

    m = M.EpipolarMeasurement(stamp=3_000_000_007, seq=0, quality="good", goal_uv=(1.0, 2.0, 5.0, 6.0),
                              current_uv=(3.0, 4.0, 7.0, 8.0), inlier_mask=(1, 1))
    assert feature_points(m) == ([(3.0, 4.0), (7.0, 8.0)], [(1.0, 2.0), (5.0, 6.0)])
    view = LiveView("viz-annot", None, port=0)
    try:
        a = view._annotations(m)
        assert isinstance(a, foxglove.messages.ImageAnnotations)
        view._features.log(a)  # the typed channel takes it
    finally:
        view.close()
