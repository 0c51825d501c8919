"""Fault injection for the fake bases: a faulty byte stream around a link, and timed events.

Byte-stream faults (:class:`FaultConfig`), applied in the chosen direction(s):

* ``corrupt_rate``: probability per byte of one flipped bit;
* ``drop_rate``: probability per byte that it is lost;
* ``latency``: seconds added to every byte's trip (order is kept).

Timed events (:class:`FaultEvent`, ``at`` seconds after the fake starts, lasting ``duration`` s or for
good when None):

* ``mute``: the base stops sending (it still listens and acts);
* ``reopen_link``: the link is closed and opened again (a pty gets a new device behind the same
  symlink; a TCP server drops its client and listens afresh);
* ``drop_client``: a TCP client's socket is closed by the base;
* ``stall``: a wheel stalls (``left`` / ``right``);
* ``bump``: bumpers pressed (``front`` / ``rear`` bit masks, bits 0..6);
* ``stop_button``: the robot's STOP button is pressed (Pioneer: motors disabled until ENABLE 1).

Everything is deterministic for a seed. Camera faults belong to the renderer.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np

from sim_hw.links import Link, LinkEvent

__all__ = ["ByteFaults", "FaultConfig", "FaultEvent", "FaultRunner", "FaultyLink"]

ACTIONS = ("mute", "reopen_link", "drop_client", "stall", "bump", "stop_button")
DIRECTIONS = ("both", "rx", "tx")


@dataclass(frozen=True)
class FaultEvent:
    """One timed fault; see the module docstring for the actions."""

    at: float  #: s after the fake starts
    action: str
    duration: float | None = None  #: s; None = until the end of the run
    left: bool = False  #: stall
    right: bool = False  #: stall
    front: int = 0  #: bump mask
    rear: int = 0  #: bump mask

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"fault event: action {self.action!r} unknown; expected one of "
                             f"{', '.join(ACTIONS)}")
        if not self.at >= 0.0:
            raise ValueError(f"fault event {self.action}: 'at' must be >= 0 s, got {self.at!r}")
        if self.duration is not None and not self.duration > 0.0:
            raise ValueError(f"fault event {self.action}: duration must be > 0 s or null, "
                             f"got {self.duration!r}")


@dataclass
class FaultConfig:
    """Per-run fault configuration. ``FaultConfig.from_dict`` reads the YAML form."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    latency: float = 0.0  #: s
    direction: str = "both"  #: "rx" (client → base), "tx" (base → client) or "both"
    seed: int = 0
    events: list[FaultEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        for name in ("corrupt_rate", "drop_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"faults: {name} must be a probability in [0, 1], got {v!r}")
        if not self.latency >= 0.0:
            raise ValueError(f"faults: latency must be >= 0 s, got {self.latency!r}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"faults: direction must be one of {', '.join(DIRECTIONS)}, "
                             f"got {self.direction!r}")
        self.events = [e if isinstance(e, FaultEvent) else _event(e, i) for i, e in enumerate(self.events)]

    @property
    def stream_faults(self) -> bool:
        return bool(self.corrupt_rate or self.drop_rate or self.latency)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "faults") -> FaultConfig:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from exc


def _event(d: Any, i: int) -> FaultEvent:
    if not isinstance(d, dict):
        raise ValueError(f"faults: events[{i}] must be a mapping, got {d!r}")
    known = {f.name for f in fields(FaultEvent)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"faults: events[{i}]: unknown key(s) {', '.join(unknown)}")
    try:
        return FaultEvent(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"events[{i}]: {exc}") from exc


class ByteFaults:
    """One direction of a faulty byte stream: drop, corrupt, delay. Pure apart from its seeded RNG."""

    def __init__(self, corrupt_rate: float, drop_rate: float, latency: float, rng: np.random.Generator):
        self.corrupt_rate = corrupt_rate
        self.drop_rate = drop_rate
        self.latency = latency
        self._rng = rng
        self._queue: deque[tuple[float, bytes]] = deque()
        self.dropped = 0
        self.corrupted = 0

    def mangle(self, data: bytes) -> bytes:
        """Drop and corrupt bytes (no delay)."""
        if not data or not (self.corrupt_rate or self.drop_rate):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if self.corrupt_rate:
            hit = self._rng.random(arr.size) < self.corrupt_rate
            n = int(hit.sum())
            if n:
                bits = self._rng.integers(0, 8, size=n).astype(np.uint8)
                arr[hit] ^= (np.uint8(1) << bits).astype(np.uint8)
                self.corrupted += n
        if self.drop_rate:
            keep = self._rng.random(arr.size) >= self.drop_rate
            self.dropped += int(arr.size - keep.sum())
            arr = arr[keep]
        return arr.tobytes()

    def push(self, data: bytes, now: float) -> None:
        data = self.mangle(data)
        if data:
            self._queue.append((now + self.latency, data))

    def pop_ready(self, now: float) -> bytes:
        out = bytearray()
        while self._queue and self._queue[0][0] <= now:
            out += self._queue.popleft()[1]
        return bytes(out)

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def clear(self) -> None:
        self._queue.clear()


class FaultyLink(Link):
    """A :class:`~sim_hw.links.Link` with byte faults and a mute switch; same interface."""

    def __init__(self, link: Link, config: FaultConfig | None = None, clock=time.monotonic) -> None:
        self.inner = link
        self.config = config or FaultConfig()
        self._clock = clock
        rng = np.random.default_rng(self.config.seed)
        c = self.config
        rx_on = c.direction in ("both", "rx")
        tx_on = c.direction in ("both", "tx")
        self.rx = ByteFaults(c.corrupt_rate if rx_on else 0.0, c.drop_rate if rx_on else 0.0,
                             c.latency if rx_on else 0.0, rng)
        self.tx = ByteFaults(c.corrupt_rate if tx_on else 0.0, c.drop_rate if tx_on else 0.0,
                             c.latency if tx_on else 0.0, rng)
        self.muted = False
        self._synthetic: list[LinkEvent] = []

    @property
    def description(self) -> str:  # type: ignore[override]
        return self.inner.description

    @property
    def dropped_tx(self) -> int:  # type: ignore[override]
        return self.inner.dropped_tx

    def fds(self) -> list[int]:
        return self.inner.fds()

    @property
    def has_client(self) -> bool:
        return self.inner.has_client

    def poll(self, timeout: float) -> list[LinkEvent]:
        now = self._clock()
        due = [t for t in (self.rx.next_due(), self.tx.next_due()) if t is not None]
        if due:
            timeout = min(timeout, max(0.0, min(due) - now))
        out: list[LinkEvent] = self._synthetic
        self._synthetic = []
        if out:
            timeout = 0.0
        for ev in self.inner.poll(timeout):
            if ev.kind == "data":
                self.rx.push(ev.data, self._clock())
            else:
                if ev.kind == "lost":
                    self.rx.clear()
                    self.tx.clear()
                out.append(ev)
        now = self._clock()
        ready = self.rx.pop_ready(now)
        if ready:
            out.append(LinkEvent("data", ready))
        self._flush(now)
        return out

    def _flush(self, now: float) -> None:
        ready = self.tx.pop_ready(now)
        if ready:
            self.inner.send(ready)

    def send(self, data: bytes) -> int:
        if self.muted:
            return len(data)
        if not self.config.stream_faults:
            return self.inner.send(data)
        now = self._clock()
        self.tx.push(data, now)
        self._flush(now)
        return len(data)

    def drop_client(self) -> None:
        had = self.inner.has_client
        self.rx.clear()
        self.tx.clear()
        self.inner.drop_client()
        if had:
            self._synthetic.append(LinkEvent("lost"))

    def reopen(self) -> None:
        self.rx.clear()
        self.tx.clear()
        self.inner.reopen()
        self._synthetic.append(LinkEvent("lost"))

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:  # slave_path, path, port, ...
        return getattr(self.inner, name)


class FaultTarget(Protocol):
    """What a fake offers to the fault runner."""

    links: list[FaultyLink]
    world: Any

    def set_stop_button(self, pressed: bool) -> None: ...


class FaultRunner:
    """Starts and ends the timed events of a :class:`FaultConfig` on a fake: call ``update(t)``."""

    def __init__(self, config: FaultConfig, target: FaultTarget, log=None) -> None:
        self._pending = sorted(config.events, key=lambda e: e.at)
        self._active: list[tuple[float, FaultEvent]] = []
        self.target = target
        self.log = log or (lambda msg: None)
        self.fired: list[tuple[float, str, str]] = []  #: (t, action, "start"|"end")

    def update(self, t: float) -> None:
        while self._pending and self._pending[0].at <= t:
            ev = self._pending.pop(0)
            self._apply(ev, True)
            self.fired.append((t, ev.action, "start"))
            if ev.duration is not None:
                self._active.append((ev.at + ev.duration, ev))
        for end, ev in list(self._active):
            if end <= t:
                self._active.remove((end, ev))
                self._apply(ev, False)
                self.fired.append((t, ev.action, "end"))

    def _apply(self, ev: FaultEvent, on: bool) -> None:
        tg = self.target
        self.log(f"fault {ev.action} {'start' if on else 'end'}")
        if ev.action == "mute":
            for lk in tg.links:
                lk.muted = on
        elif ev.action == "reopen_link" and on:
            for lk in tg.links:
                lk.reopen()
        elif ev.action == "drop_client" and on:
            for lk in tg.links:
                lk.drop_client()
        elif ev.action == "stall":
            tg.world.set_stall(ev.left and on, ev.right and on)
        elif ev.action == "bump":
            tg.world.bumpers_front = ev.front if on else 0
            tg.world.bumpers_rear = ev.rear if on else 0
        elif ev.action == "stop_button":
            tg.set_stop_button(on)
