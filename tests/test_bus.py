"""The bus: real zenoh sessions on loopback; runs are isolated by their run id."""

from __future__ import annotations

import threading
import time

import pytest
from waits import until

from omniservo import messages as M
from omniservo.bus import BusError, free_port, key, open_bus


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
    assert until(lambda: len(got) == 50)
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
    assert until(lambda: len(got_a) == 20 and len(got_b) == 20)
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
        assert view.bus.wait_for_peers(1)  # the view is a client of src
        time.sleep(0.3)
        src.send("base/odom", M.Odometry, x=1.0)
        src.send("vision/measurement", M.EpipolarMeasurement, quality="good", goal_uv=(1.0, 2.0),
                 current_uv=(3.0, 4.0), inlier_mask=(1,))
        assert until(lambda: sorted(view.forwarded) == ["base/odom", "vision/measurement"])
        # the fixed topics' channels exist from the start (a client's first advertisement lists them)
        assert {"camera/image", "controller/state", "base/odom", "guard/state"} <= set(view._channels)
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


# -- a restarted peer, a cut link -------------------------------------------------------------------


def test_bus_config_modes_and_reconnect_settings_round_trip():
    import argparse
    import json

    from omniservo.bus import RETRY_MAX_MS, BusConfig, _zenoh_config, add_bus_args, config_from_args

    p = argparse.ArgumentParser()
    add_bus_args(p)
    peer = BusConfig(run_id="r", connect=("tcp/127.0.0.1:7000",))
    client = BusConfig(run_id="r", connect=("tcp/127.0.0.1:7001",), mode="client")
    assert client.listen == ()  # a client listens nowhere
    for cfg in (peer, client):
        assert config_from_args(p.parse_args(cfg.to_args())) == cfg
    assert "--listen" not in client.to_args() and client.to_args()[2:4] == ["--bus-mode", "client"]
    zc = _zenoh_config(client)
    assert json.loads(zc.get_json("mode")) == "client" and json.loads(zc.get_json("listen/endpoints")) == []
    retry = json.loads(_zenoh_config(peer).get_json("connect/retry"))
    assert retry["period_max_ms"] == RETRY_MAX_MS <= 1000  # well inside the launcher's heartbeat timeout
    with pytest.raises(BusError, match="bus mode 'mesh'"):
        BusConfig(run_id="r", mode="mesh")
    with pytest.raises(BusError, match="needs at least one endpoint"):
        BusConfig(run_id="r", mode="client")


def _stream(bus, topic, stop, period=0.02):
    def run():
        while not stop.is_set():
            bus.send(topic, M.Log, text="tick")
            time.sleep(period)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_a_peer_restarted_on_its_endpoint_is_dialled_again_and_keeps_its_subscriptions(hub):
    """The session the others dial goes away for 3.5 s and comes back on the same port: the peers keep
    talking to each other meanwhile (gossip made them direct), dial it again by themselves soon after
    its return (zenoh's own back-off would take up to 4 s), and its old subscription delivers again."""
    launcher = hub("rs", listen=True)
    a, b = hub("rs"), hub("rs")
    assert a.wait_for_peers(2) and b.wait_for_peers(2) and launcher.wait_for_peers(2)
    at_launcher, at_b = [], []
    launcher.subscribe("hb", lambda r: at_launcher.append(time.monotonic()))
    b.subscribe("hb", lambda r: at_b.append(time.monotonic()))
    stop = threading.Event()
    th = _stream(a, "hb", stop)
    try:
        assert until(lambda: at_launcher and at_b)
        done = threading.Event()
        result = {}

        def restart():
            result["down"] = launcher.restart(pause=3.5)
            result["back"] = time.monotonic()
            done.set()

        threading.Thread(target=restart, daemon=True).start()
        assert until(lambda: launcher.down, 2.0)
        with pytest.raises(BusError, match="restarting"):
            launcher.send("log", M.Log, text="while down")
        t_down = time.monotonic()
        assert done.wait(10.0)
        assert result["down"] >= 3.5
        during = [t for t in at_b if t_down < t < result["back"]]
        assert len(during) > 50, "the peers stopped talking to each other while the launcher was away"
        assert until(lambda: any(t > result["back"] for t in at_launcher), 5.0)
        first = min(t for t in at_launcher if t > result["back"])
        assert first - result["back"] < 2.0
        assert launcher.wait_for_peers(2) and launcher.send("log", M.Log, text="back").seq >= 0
    finally:
        stop.set()
        th.join(2.0)


def test_a_client_cut_off_by_its_link_gets_nothing_then_comes_back():
    """A client reaches the bus through one TCP link (a relay the test owns): while the link is cut it
    neither gets nor gives anything and publishing does not fail or block; after the link returns both
    directions flow again without any action by the client."""
    from omniservo.bus import Bus, BusConfig
    from sim_hw.tcp_relay import TcpRelay

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    launcher = open_bus("cut", listen=[ep])
    peer = open_bus("cut", connect=[ep])
    relay = TcpRelay(("127.0.0.1", port))
    client = Bus(BusConfig(run_id="cut", listen=(), connect=(relay.endpoint,), mode="client"))
    at_client, at_peer = [], []
    stop = threading.Event()
    ths = []
    try:
        assert client.wait_for_peers(1) and peer.wait_for_peers(1)
        client.subscribe("down", lambda r: at_client.append(time.monotonic()))
        peer.subscribe("up", lambda r: at_peer.append(time.monotonic()))
        time.sleep(0.3)
        ths = [_stream(peer, "down", stop), _stream(client, "up", stop)]
        assert until(lambda: at_client and at_peer)
        assert relay.accepted == 1  # everything the client does crosses that one link
        relay.cut()
        t_cut = time.monotonic()
        n_client, n_peer = len(at_client), len(at_peer)
        time.sleep(1.5)
        assert len(at_client) - n_client <= 1 and len(at_peer) - n_peer <= 1  # one may be in flight
        t_sent = time.monotonic()
        client.send("up", M.Log, text="into the void")  # neither raises nor blocks
        assert time.monotonic() - t_sent < 0.5
        relay.restore()
        t_back = time.monotonic()
        assert until(lambda: any(t > t_back for t in at_client) and any(t > t_back for t in at_peer), 5.0)
        assert min(t for t in at_client if t > t_back) - t_back < 2.0
        assert relay.refused + relay.accepted >= 2 and t_back - t_cut >= 1.5
    finally:
        stop.set()
        for th in ths:
            th.join(2.0)
        client.close()
        peer.close()
        launcher.close()
        relay.close()


def test_a_stalled_link_delivers_late_in_one_burst():
    """``stall`` keeps the connection open and moves nothing: what was sent arrives after ``restore``,
    late (what a radio fade does; the driver refuses a command older than its timeout on arrival)."""
    import socket

    from sim_hw.tcp_relay import TcpRelay

    srv = socket.create_server(("127.0.0.1", 0))
    relay = TcpRelay(srv.getsockname()[:2])
    try:
        c = socket.create_connection(("127.0.0.1", relay.port), timeout=5)
        s, _ = srv.accept()
        s.settimeout(5)
        c.sendall(b"a")
        assert s.recv(10) == b"a"
        relay.stall()
        time.sleep(0.1)
        c.sendall(b"bcd")
        s.settimeout(0.5)
        with pytest.raises(socket.timeout):
            s.recv(10)
        relay.restore()
        s.settimeout(5)
        assert s.recv(10) == b"bcd"
        relay.cut()
        assert s.recv(10) == b"" and relay.connections == 0
        c2 = socket.create_connection(("127.0.0.1", relay.port), timeout=5)
        c2.settimeout(5)
        assert c2.recv(10) == b""  # refused while cut
        assert relay.refused == 1
    finally:
        relay.close()
        srv.close()


def test_never_block_makes_every_publication_drop_under_congestion(hub):
    """The driver's session: its publications (odometry, status, heartbeat, log) drop when zenoh's send
    queue is full instead of holding up the loop that stops the base; other sessions keep blocking for
    control topics and dropping only frames."""
    import zenoh

    hub("r9", listen=True)
    drv, other = hub("r9"), hub("r9")
    assert drv._publisher("base/status").congestion_control == zenoh.CongestionControl.BLOCK
    drv.never_block()  # publishers declared before are declared again, dropping
    for topic in ("base/status", "base/odom", "heartbeat/driver", "log"):
        assert drv._publisher(topic).congestion_control == zenoh.CongestionControl.DROP, topic
    assert other._publisher("controller/cmd_vel").congestion_control == zenoh.CongestionControl.BLOCK
    assert other._publisher("camera/image").congestion_control == zenoh.CongestionControl.DROP
    got = []
    other.subscribe("base/status", got.append)
    time.sleep(0.3)
    drv.send("base/status", M.BaseStatus, protocol="arcos")
    assert until(lambda: len(got) == 1)  # still delivered when the link is free


def test_the_stop_and_the_measurement_to_command_path_go_first_and_frames_last(hub):
    """Every topic's zenoh priority (the send queues and the links between hosts go by it): the e-stop
    first, then measurements, commands and restart requests (express: not held for batching), the
    supervision after them, the telemetry, the frames last and dropped under congestion. The control
    priorities are the ones the control link between hosts carries (1-3), nothing else is."""
    import zenoh

    from omniservo import bus as B

    P = zenoh.Priority
    assert B.topic_qos("estop") == B.TopicQos(P.REAL_TIME, express=True)
    for t in ("vision/measurement", "controller/cmd_vel", "controller/restart"):
        assert B.topic_qos(t) == B.TopicQos(P.INTERACTIVE_HIGH, express=True), t
    for t in ("heartbeat/driver", "heartbeat/recorder.robot", "guard/state"):
        assert B.topic_qos(t) == B.TopicQos(P.DATA_HIGH), t
    for t in ("base/odom", "base/status", "base/range/sonar_0", "controller/state", "log",
              "sim/ground_truth"):
        assert B.topic_qos(t) == B.TopicQos(P.DATA), t
    assert B.topic_qos("camera/image") == B.TopicQos(P.DATA_LOW, drop=True)
    order = [P.REAL_TIME, P.INTERACTIVE_HIGH, P.INTERACTIVE_LOW, P.DATA_HIGH, P.DATA, P.DATA_LOW,
             P.BACKGROUND]  # zenoh's numbers 1-7
    lo, hi = (int(x) for x in B.CONTROL_PRIOS.split("-"))
    on_control = {t for t in ("estop", "vision/measurement", "controller/cmd_vel", "controller/restart",
                              "heartbeat/driver", "guard/state", "base/odom", "camera/image")
                  if lo <= order.index(B.topic_qos(t).priority) + 1 <= hi}
    assert on_control == {"estop", "vision/measurement", "controller/cmd_vel", "controller/restart"}
    assert B.BULK_PRIOS == f"{hi + 1}-7"
    ep = "tls/10.0.0.2:7447"
    assert B.priority_links(ep) == (f"{ep}?prio=1-3", f"{ep}?prio=4-7")
    with pytest.raises(BusError, match="expected no '\\?' metadata"):
        B.priority_links("tls/10.0.0.2:7447?prio=1-7")
    # and the publishers are declared so
    hub("r10", listen=True)
    b = hub("r10")
    assert b._publisher("estop").priority == P.REAL_TIME
    assert b._publisher("camera/image").priority == P.DATA_LOW
    b.never_block()
    assert b._publisher("controller/cmd_vel").priority == P.INTERACTIVE_HIGH
