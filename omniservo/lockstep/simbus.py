"""The bus of a lockstep run: the same messages and bytes as :class:`omniservo.bus.Bus`, on simulated time.

Each simulated process has its own :class:`SimBus` session on one :class:`SimNetwork`. A publication is
encoded once (the CDR bytes that would cross zenoh, with the publisher's seq and the message's stamp),
and every subscriber whose topic matches gets it ``latency_s`` later, decoded from those bytes as the
live bus decodes them, with ``receive_ns`` = the simulated arrival time. The recorder is a subscriber
like any other: a lockstep log holds the bytes that crossed this bus, at the times they arrived.
"""

from __future__ import annotations

from collections.abc import Callable

from omniservo import messages as M
from omniservo.bus import MessageBus, Received
from omniservo.lockstep.scheduler import Process, Scheduler, to_ns

__all__ = ["SimBus", "SimNetwork"]


def _matches(pattern: str, topic: str) -> bool:
    if pattern == "**":
        return True
    if pattern.endswith("/**"):
        base = pattern[:-3]
        return topic == base or topic.startswith(base + "/")
    return pattern == topic


class SimNetwork:
    """Delivers publications between the sessions of one run (see the module docstring)."""

    def __init__(self, scheduler: Scheduler, run_id: str, latency_s: float = 0.0005) -> None:
        if latency_s < 0:
            raise ValueError(f"bus latency must be >= 0 s, got {latency_s}")
        self.scheduler = scheduler
        self.run_id = run_id
        self.latency_ns = to_ns(latency_s)
        self._subs: list[tuple[str, SimBus, Callable[[Received], None]]] = []
        self.published = 0

    def session(self, name: str, process: Process | None = None) -> SimBus:
        return SimBus(self, name, process)

    def _deliver(self, sender: SimBus, topic: str, payload: bytes, seq: int, stamp: int,
                 type_name: str) -> None:
        self.published += 1
        t = self.scheduler.t_ns + self.latency_ns
        for pattern, session, cb in self._subs:
            if session.closed or not _matches(pattern, topic):
                continue

            def arrive(cb=cb, session=session) -> None:
                if session.closed:
                    return
                cb(Received(topic=topic, payload=payload, seq=seq, stamp=stamp, type_name=type_name,
                            receive_ns=self.scheduler.time_ns()))

            self.scheduler.at(t, arrive)


class SimBus(MessageBus):
    """One process's session: the part of :class:`omniservo.bus.Bus` the node cores use."""

    def __init__(self, network: SimNetwork, name: str, process: Process | None = None) -> None:
        self.network = network
        self.name = name
        self.process = process
        self.run_id = network.run_id
        self._seq = M.SeqCounter()
        self.closed = False

    def next_seq(self, topic: str) -> int:
        return self._seq.next(topic)

    def now_ns(self) -> int:
        return self.network.scheduler.time_ns()

    def publish_raw(self, topic: str, payload: bytes, seq: int, stamp: int, type_name: str) -> None:
        if self.closed:
            return
        self.network._deliver(self, topic, payload, seq, stamp, type_name)

    def subscribe(self, topic: str, callback: Callable[[Received], None]) -> None:
        self.network._subs.append((topic, self, callback))

    def log(self, node: str, text: str, level: int = 20) -> None:
        """A node's log line on the ``log`` topic, as :meth:`omniservo.nodes._node.Node.log` sends it."""
        self.send("log", M.Log, level=level, node=node, text=text)

    def never_block(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True
