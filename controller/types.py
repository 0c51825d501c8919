"""The values the controller consumes and produces.

Frames: ``e_goal`` is a unit 3-vector in the goal robot body frame (REP 103: x forward, y left, z up)
pointing from the goal to the current position; ``e_current`` is a unit 3-vector in the current body
frame pointing from the current position to the goal. Angles in rad, times in ns since the Unix epoch
or in s where the name says so.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

#: The values of :attr:`Measurement.quality`.
QUALITIES = ("good", "short_baseline", "too_few_features", "lost")
#: Qualities that make a measurement unusable (zero command, phase held).
INVALID_QUALITIES = ("too_few_features", "lost")


@dataclass(frozen=True)
class Measurement:
    """One epipolar measurement from the vision pipeline (or the in-process study)."""

    stamp_ns: int  #: frame time, ns since the Unix epoch
    y1: float  #: rad, y1 = wrap(y2 + theta - pi/2)
    y2: float  #: rad, y2 = atan2(x, y) (bearing of the robot seen from the goal)
    e_goal: tuple[float, float, float]  #: unit, goal body frame, goal -> current position
    e_current: tuple[float, float, float]  #: unit, current body frame, current position -> goal
    s: float  #: rad on the sphere, robust mean of the features' arc lengths on their epipolar circles
    s_px: float  #: the same in pixels
    inliers: int  #: number of inlier correspondences
    quality: str  #: one of QUALITIES
    latency_s: float  #: s, from frame time to publication


class Phase(enum.StrEnum):
    """Phases of the servo: start -> (rotate) -> step1 -> (align) -> step2 -> done (or -> blocked)."""

    START = "start"
    ROTATE = "rotate"  #: preliminary rotation in place
    STEP1 = "step1"  #: zero the epipoles (paper Sec. IV)
    ALIGN = "align"  #: rotate in place to zero the heading error (robust mode)
    STEP2 = "step2"  #: translate along the goal axis (paper Sec. V)
    DONE = "done"
    BLOCKED = "blocked"  #: the driver's obstacle guard held the robot for blocked_timeout s: run ended


@dataclass(frozen=True)
class Command:
    """A velocity command for the base.

    ``u1`` forward speed (m/s), ``u2`` yaw rate (rad/s, counter-clockwise positive), both already
    limited by the common-factor saturation; ``d_hat`` the distance estimate (m) of step 1; ``scale``
    the saturation factor applied (1 = none); ``reason`` why the command is what it is ("ok",
    "no_measurement", "stale", "invalid", "degenerate", "done", "blocked").
    """

    u1: float
    u2: float
    phase: Phase
    d_hat: float
    scale: float = 1.0
    reason: str = "ok"

    @property
    def is_zero(self) -> bool:
        return self.u1 == 0.0 and self.u2 == 0.0
