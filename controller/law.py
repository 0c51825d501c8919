"""The paper's two-step law and the common-factor saturation, as pure functions.

Conventions (the project's, see docs/design.md): world frame = goal robot frame, goal pose
(0, 0, pi/2); ``y2 = atan2(x, y)``, ``y1 = wrap(y2 + theta - pi/2)``; with these the paper's eqs.
(9)-(10) hold: dy1/dt = u2 - u1 sin(y1)/d, dy2/dt = -u1 sin(y1)/d. u1 in m/s (forward), u2 in rad/s
(counter-clockwise), d and d_hat in m, angles in rad.
"""

from __future__ import annotations

import math

from controller.config import SpeedLimits

TWO_PI = 2.0 * math.pi


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi] (rad)."""
    r = math.fmod(a + math.pi, TWO_PI)
    if r <= 0.0:
        r += TWO_PI
    return r - math.pi


def odd_power(y: float, beta: int, gamma: int) -> float:
    """``y^(beta/gamma)`` for odd beta, gamma: the real odd root, sign kept (terminal sliding mode)."""
    return math.copysign(abs(y) ** (beta / gamma), y) if y != 0.0 else 0.0


def outputs_from_pose(x: float, y: float, theta: float) -> tuple[float, float]:
    """Exact (y1, y2) of a pose (x, y in m, theta in rad) in the goal frame; (0, 0) at the goal."""
    y2 = math.atan2(x, y) if (x != 0.0 or y != 0.0) else 0.0
    return wrap(y2 + theta - math.pi / 2.0), y2


def step1_paper(
    y1: float, y2: float, d_hat: float, k1: float, k2: float, beta: int, gamma: int, sin_min: float = 1e-6
) -> tuple[float, float, float]:
    """Step 1, paper eqs. (16), (17) and (13): returns (u1, u2, d_hat rate).

    u1 = d_hat k2 y2^(b/g) / sin y1, u2 = -k1 y1 + k2 y2^(b/g), d_hat' = d_hat k2 y2^(b/g) / tan y1.
    |sin y1| is floored at ``sin_min`` (sign kept) so nothing divides by zero.
    """
    p = odd_power(y2, beta, gamma)
    s1 = math.sin(y1)
    if abs(s1) < sin_min:
        s1 = math.copysign(sin_min, s1 if s1 != 0.0 else 1.0)
    u1 = d_hat * k2 * p / s1
    u2 = -k1 * y1 + k2 * p
    d_rate = d_hat * k2 * p * math.cos(y1) / s1
    return u1, u2, d_rate


def step2_paper(s: float, e_forward: float, k_t: float) -> float:
    """Step 2, paper eq. (19): u1 = -k_t s e_y (u2 = 0, eq. 20).

    The paper's ``e_y`` is the epipole's component along the goal axis, positive when the robot is ahead
    of the goal; in the project's frames that is ``-e_current[0]`` (``e_current`` points to the goal), so
    u1 = k_t s e_current[0] with ``e_forward = e_current[0]``.
    """
    return k_t * s * e_forward


def _channel_interval(u_nom: float, u_prev: float, step: float) -> tuple[float, float] | None:
    """Scale factors sigma with |sigma u_nom - u_prev| <= step, or None when none exists."""
    if u_nom == 0.0:
        return (-math.inf, math.inf) if abs(u_prev) <= step else None
    a = (u_prev - step) / u_nom
    b = (u_prev + step) / u_nom
    return (min(a, b), max(a, b))


def common_scale(
    u1: float,
    u2: float,
    limits: SpeedLimits | None,
    prev: tuple[float, float] = (0.0, 0.0),
    dt: float | None = None,
) -> float:
    """The one factor sigma in [0, 1] that scales (u1, u2, d_hat') together.

    The closed loop of step 1 is driftless, so scaling all rates by one positive factor changes the
    speed along the path and not the path. sigma is the largest value that keeps |sigma u1| <= max_v and
    |sigma u2| <= max_w, and, when ``dt`` (s) is given, the change from ``prev`` within the acceleration
    limits. When no factor meets the acceleration limits (a reversal), the factor with the smallest
    relative violation is returned; the driver's own limits act last.
    """
    if limits is None:
        return 1.0
    hi = 1.0
    if abs(u1) > 0.0:
        hi = min(hi, limits.max_v / abs(u1))
    if abs(u2) > 0.0:
        hi = min(hi, limits.max_w / abs(u2))
    hi = max(hi, 0.0)
    if dt is None or dt <= 0.0 or (math.isinf(limits.max_acc_v) and math.isinf(limits.max_acc_w)):
        return hi
    steps = (limits.max_acc_v * dt, limits.max_acc_w * dt)
    lo_f, hi_f = 0.0, hi
    feasible = True
    for u_nom, u_prev, st in ((u1, prev[0], steps[0]), (u2, prev[1], steps[1])):
        if math.isinf(st):
            continue
        iv = _channel_interval(u_nom, u_prev, st)
        if iv is None:
            feasible = False
            break
        lo_f, hi_f = max(lo_f, iv[0]), min(hi_f, iv[1])
    if feasible and lo_f <= hi_f:
        return hi_f

    def violation(sig: float) -> float:
        v = 0.0
        for u_nom, u_prev, st in ((u1, prev[0], steps[0]), (u2, prev[1], steps[1])):
            if math.isinf(st) or st <= 0.0:
                continue
            v = max(v, (abs(sig * u_nom - u_prev) - st) / st)
        return v

    cands = [0.0, hi]
    for u_nom, u_prev, st in ((u1, prev[0], steps[0]), (u2, prev[1], steps[1])):
        if u_nom != 0.0 and not math.isinf(st):
            cands += [(u_prev - st) / u_nom, (u_prev + st) / u_nom]
    cands = [min(max(c, 0.0), hi) for c in cands]
    return min(cands, key=lambda c: (violation(c), -c))
