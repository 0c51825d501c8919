"""The node runtime shared by every process (omniservo/nodes/_node.py), without a bus."""

from __future__ import annotations

import gc
import threading

from omniservo.nodes._node import Node


class _Bus:
    def __init__(self) -> None:
        self.sent: list[tuple[str, dict]] = []

    def send(self, topic, _cls, **fields) -> None:
        self.sent.append((topic, fields))


def _node() -> Node:
    n = object.__new__(Node)  # the runtime's state without opening a zenoh session
    n.name, n.stop, n.stop_reason, n.counters = "x", threading.Event(), "", {"frames": 3.0}
    n._last_hb, n._hb_state, n.bus = 0.0, "starting", _Bus()
    n._work_until, n._work_thread = None, None
    return n


def test_going_running_freezes_the_start_up_heap_once():
    """Once set up, a node's start-up objects leave the garbage collector's walk (no full-collection
    pauses over them in the loop); only the first "running" heartbeat does it."""
    gc.unfreeze()
    try:
        n = _node()
        n.heartbeat(force=True)
        assert gc.get_freeze_count() == 0  # still starting
        n.heartbeat("running", force=True)
        frozen = gc.get_freeze_count()
        assert frozen > 1000
        junk = [[i] for i in range(2000)]
        n.heartbeat("running", force=True)
        assert gc.get_freeze_count() == frozen  # not again: later objects stay collectable
        del junk
        assert [t for t, _ in n.bus.sent] == ["heartbeat/x"] * 3
        assert [f["state"] for _, f in n.bus.sent] == ["starting", "running", "running"]
        assert n.bus.sent[-1][1]["counters"] == ("frames",) and n.bus.sent[-1][1]["values"] == (3.0,)
    finally:
        gc.unfreeze()


def test_a_long_call_of_the_main_loop_keeps_the_heartbeat_going_up_to_its_limit():
    """A vision frame that waits seconds for a starved core is not a hung process: inside ``working()``
    a helper thread heartbeats; past ``limit_s`` (a hung call) it does not, and after the call neither."""
    import time

    n = _node()
    n._hb_state = "running"
    t0 = time.monotonic()
    with n.working(limit_s=5.0):
        assert n._working_at(t0 + 4.9)
        assert not n._working_at(time.monotonic() + 5.0)  # a call longer than its limit: no heartbeat
        deadline = t0 + 30.0
        while not n.bus.sent and time.monotonic() < deadline:  # the main loop is busy here
            time.sleep(0.05)
    assert n.bus.sent and n.bus.sent[0][0] == "heartbeat/x"
    assert not n._working_at(time.monotonic())  # the call is over: only the main loop beats
    n.stop.set()
    n._work_thread.join(timeout=5.0)
    assert not n._work_thread.is_alive()
