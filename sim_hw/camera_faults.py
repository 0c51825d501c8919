"""Camera faults for reliability tests: dropped, black and frozen frames.

A :class:`CameraFaultInjector` sits between the renderer and whatever publishes frames. For each frame
(with its time ``t`` in seconds since the run started) it returns the frame to deliver — the rendered
one, a black one, a copy of the last delivered one (frozen camera), or ``None`` (dropped) — and the
name of the fault applied. Random faults are deterministic in ``seed`` and the frame count; scheduled
faults are windows ``[start, end)`` in seconds.

Configuration (the ``camera_faults:`` section of a scenario)::

    seed: 3
    drop_rate: 0.05          # probability per frame
    black_rate: 0.01         # probability per frame
    freeze_rate: 0.01        # probability per frame that a freeze starts
    freeze_frames: 10        # frames a random freeze lasts
    schedule:                # windows, seconds since the start of the run
      - {kind: freeze, start: 4.0, end: 6.0}
      - {kind: black, start: 9.0, end: 9.5}
      - {kind: drop, start: 12.0, end: 13.0}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

KINDS = ("drop", "black", "freeze")


@dataclass(frozen=True)
class FaultWindow:
    """A scheduled fault: ``kind`` in ``KINDS`` during ``start <= t < end`` (s)."""

    kind: str
    start: float
    end: float


@dataclass(frozen=True)
class CameraFaultConfig:
    """Rates are probabilities per frame in [0, 1]; ``freeze_frames`` ≥ 1."""

    drop_rate: float = 0.0
    black_rate: float = 0.0
    freeze_rate: float = 0.0
    freeze_frames: int = 10
    schedule: tuple[FaultWindow, ...] = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop_rate", "black_rate", "freeze_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                raise ValueError(f"CameraFaultConfig.{name} must be a probability in [0, 1], got {v!r}")
        if (
            isinstance(self.freeze_frames, bool)
            or not isinstance(self.freeze_frames, int)
            or self.freeze_frames < 1
        ):
            raise ValueError(
                f"CameraFaultConfig.freeze_frames must be an integer >= 1, got {self.freeze_frames!r}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"CameraFaultConfig.seed must be a non-negative integer, got {self.seed!r}")

    @property
    def active(self) -> bool:
        return bool(self.drop_rate or self.black_rate or self.freeze_rate or self.schedule)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "camera faults") -> CameraFaultConfig:
        """From a mapping; errors name ``source`` and the field."""
        if not d:
            return cls()
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a mapping, got {type(d).__name__}")
        known = {"drop_rate", "black_rate", "freeze_rate", "freeze_frames", "schedule", "seed"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(
                f"{source}: unknown key(s) {', '.join(map(str, unknown))}; known: {', '.join(sorted(known))}"
            )
        windows = []
        sched = d.get("schedule") or []
        if not isinstance(sched, list):
            raise ValueError(f"{source}: schedule: expected a list of {{kind, start, end}}, got {sched!r}")
        for i, w in enumerate(sched):
            if not isinstance(w, dict) or set(w) != {"kind", "start", "end"}:
                raise ValueError(f"{source}: schedule[{i}]: expected {{kind, start, end}}, got {w!r}")
            if w["kind"] not in KINDS:
                raise ValueError(
                    f"{source}: schedule[{i}].kind: expected one of {', '.join(KINDS)}, got {w['kind']!r}"
                )
            s, e = w["start"], w["end"]
            ok = all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in (s, e)
            )
            if not ok or not 0 <= s < e:
                raise ValueError(f"{source}: schedule[{i}]: expected 0 <= start < end (s), got {w!r}")
            windows.append(FaultWindow(w["kind"], float(s), float(e)))
        rest = {k: v for k, v in d.items() if k != "schedule"}
        try:
            return cls(**rest, schedule=tuple(windows))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from exc


class CameraFaultInjector:
    """Applies a :class:`CameraFaultConfig` to a stream of frames."""

    def __init__(self, config: CameraFaultConfig | dict | None = None) -> None:
        self.config = config if isinstance(config, CameraFaultConfig) else CameraFaultConfig.from_dict(config)
        self._rng = np.random.default_rng([self.config.seed, 0xFA])
        self._last: np.ndarray | None = None
        self._freeze_left = 0
        self.counts = dict.fromkeys(KINDS, 0)  #: faults applied so far, by kind

    def apply(self, frame: np.ndarray, t: float) -> tuple[np.ndarray | None, str | None]:
        """The frame to deliver at time ``t`` (s since the run started) and the fault applied (or None)."""
        cfg = self.config
        kind = None
        for w in cfg.schedule:
            if w.start <= t < w.end:
                kind = w.kind
                break
        u = self._rng.random(3)  # drawn every frame so random faults do not depend on the schedule
        if kind is None:
            if self._freeze_left > 0:
                kind = "freeze"
                self._freeze_left -= 1
            elif u[0] < cfg.drop_rate:
                kind = "drop"
            elif u[1] < cfg.black_rate:
                kind = "black"
            elif u[2] < cfg.freeze_rate:
                kind = "freeze"
                self._freeze_left = cfg.freeze_frames - 1
        if kind == "freeze" and self._last is None:
            kind = None  # nothing delivered yet: nothing to freeze on
        if kind is None:
            self._last = frame
            return frame, None
        self.counts[kind] += 1
        if kind == "drop":
            return None, kind
        if kind == "black":
            return np.zeros_like(frame), kind
        return self._last.copy(), kind
