"""The in-process closed loop: an ideal unicycle, the servo controller, and a measurement model.

World frame = the goal robot frame of the paper (goal pose (0, 0, pi/2)), metres and radians; z up,
floor at z = 0. Body frame REP 103. Measurements are taken at ``meas_rate`` (Hz) of the pose at frame time,
delivered ``latency`` (s) later with that frame time as stamp; the controller runs on each delivery and its
command is held until the next. Deterministic for a given seed.

Measurement models:

* ``exact`` — y1, y2 and the epipoles from the true pose, s from the true rays of the landmarks (mean
  angle between the rotation-compensated goal and current rays), no noise. Fast.
* ``vision`` — landmarks -> body-frame rays -> pixels through the camera (``vision.camera``) with Gaussian
  pixel noise sigma -> lifted rays -> ``vision.epipolar.estimate_relative_pose`` (planar) -> epipoles,
  y1, y2 -> s = robust mean of the inliers' arc lengths. The goal image is taken once, with noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.config import ControllerConfig
from controller.law import wrap
from controller.servo import ServoController
from controller.types import Command, Measurement, Phase

GOAL = (0.0, 0.0, math.pi / 2.0)
_T0_NS = 1_750_000_000_000_000_000  # an arbitrary epoch for the simulated clock (ns)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_landmarks(n: int, rng: np.random.Generator, room: float = 8.0, height: float = 3.0) -> np.ndarray:
    """``n`` landmark points (n, 3), m: on and near the walls of a square room of half-size ``room`` around
    the goal (distance 0.6-1.0 x room from the goal), heights 0-``height`` m (non-planar)."""
    az = rng.uniform(-math.pi, math.pi, n)
    r = room * rng.uniform(0.6, 1.0, n)
    z = rng.uniform(0.0, height, n)
    return np.stack([r * np.cos(az), r * np.sin(az), z], axis=1)


def body_rays(points: np.ndarray, pose: tuple[float, float, float], cam_height: float) -> np.ndarray:
    """Unit rays (n, 3) in the body frame of a robot at ``pose`` from its camera centre (``cam_height`` m)."""
    x, y, th = pose
    d = points - np.array([x, y, cam_height])
    b = d @ _rz(th)  # rows Rz(th)^T d
    return b / np.linalg.norm(b, axis=1, keepdims=True)


@dataclass
class SimConfig:
    """Parameters of one closed-loop run (units in the names/comments)."""

    measurement: str = "exact"  #: "exact" or "vision"
    meas_rate: float = 10.0  #: Hz
    latency: float = 0.05  #: s, frame time -> delivery
    dt: float = 0.01  #: s, integration step (<= 1/meas_rate)
    t_max: float = 120.0  #: s, a run not done by then fails
    noise_px: float = 0.5  #: px, pixel noise sigma (vision model)
    n_landmarks: int = 30
    room: float = 6.0  #: m, landmarks 0.6-1.0 x this from the goal
    camera: str = "sim_paraboloid_640"  #: camera configuration (vision model)
    blowup_ratio: float = 50.0  #: abort when the distance exceeds this x the start distance
    pos_tol: float = 0.01  #: m, success bound on the final position error
    heading_tol_deg: float = 0.5  #: success bound on the final heading error
    goal_frames: int = 10  #: the goal view is the mean of this many frames (vision model)
    record: bool = False  #: keep the time series (for plots)


@dataclass
class RunResult:
    """Outcome of one run, in the units of the field names."""

    start: tuple[float, float, float]
    success: bool
    done: bool
    reason: str
    final_pose: tuple[float, float, float]
    final_position_error_m: float
    final_heading_error_rad: float
    time_s: float
    path_length_m: float
    max_distance_ratio: float
    peak_u1: float
    peak_u2: float
    refinements: int = 0
    series: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "start": [float(v) for v in self.start],
            "success": bool(self.success),
            "done": bool(self.done),
            "reason": self.reason,
            "final_pose": [float(v) for v in self.final_pose],
            "final_position_error_m": float(self.final_position_error_m),
            "final_heading_error_rad": float(self.final_heading_error_rad),
            "time_s": float(self.time_s),
            "path_length_m": float(self.path_length_m),
            "max_distance_ratio": float(self.max_distance_ratio),
            "peak_u1": float(self.peak_u1),
            "peak_u2": float(self.peak_u2),
            "refinements": int(self.refinements),
            "blew_up": bool(self.blew_up),
        }

    @property
    def blew_up(self) -> bool:
        """Diverged, or went farther than 10 x its start distance from the goal."""
        return self.reason == "diverged" or self.max_distance_ratio > 10.0


class ExactModel:
    """Measurements from the true pose, no noise."""

    def __init__(self, landmarks: np.ndarray, cam_height: float = 0.5, gamma_px: float = 150.0):
        self.landmarks = landmarks
        self.h = cam_height
        self.gamma = gamma_px
        self.goal_rays = body_rays(landmarks, GOAL, cam_height)

    def measure(self, pose: tuple[float, float, float], stamp_ns: int, latency: float) -> Measurement:
        x, y, th = pose
        d = math.hypot(x, y)
        y2 = math.atan2(x, y) if d > 0 else 0.0
        y1 = wrap(y2 + th - math.pi / 2)
        if d > 1e-12:
            e_goal = (y / d, -x / d, 0.0)
            t = -(_rz(th).T @ np.array([x, y, 0.0]))
            e_cur = tuple(float(v) for v in t / d)
        else:
            e_goal, e_cur = (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
        cur = body_rays(self.landmarks, pose, self.h)
        R = _rz(math.pi / 2 - th)  # x2 = R x1 + t between the goal and the current body frames
        g = self.goal_rays @ R.T  # rows R x1
        s_i = np.arctan2(np.linalg.norm(np.cross(g, cur), axis=1), np.sum(g * cur, axis=1))
        s = float(np.mean(s_i))
        return Measurement(
            stamp_ns=stamp_ns, y1=y1, y2=y2, e_goal=e_goal, e_current=e_cur, s=s, s_px=s * self.gamma,
            inliers=len(s_i), quality="good", latency_s=latency,
        )


class VisionModel:
    """Measurements through the camera model and the epipolar estimator (see the module docstring)."""

    def __init__(self, landmarks: np.ndarray, camera: Any, noise_px: float, rng: np.random.Generator,
                 goal_frames: int = 1):
        self.landmarks = landmarks
        self.cam = camera
        self.noise = noise_px
        self.rng = rng
        self.h = float(camera.mounting.height)
        self.side = 1.0  #: which half of the goal axis the last good epipole was on
        # the goal view: the mean of ``goal_frames`` noisy frames taken at the goal
        obs = [self._observe(GOAL) for _ in range(max(1, goal_frames))]
        rays = np.mean([o[0] for o in obs], axis=0)
        self.goal_ok = np.all([o[1] for o in obs], axis=0)
        self.goal_rays = rays / np.linalg.norm(np.where(np.isfinite(rays), rays, 1.0), axis=1, keepdims=True)

    def _observe(self, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        rays = body_rays(self.landmarks, pose, self.h)
        px, ok = self.cam.project_body(rays)
        px = px + self.rng.normal(0.0, self.noise, px.shape) if self.noise > 0 else px
        ok &= self.cam.in_annulus(px)
        lifted, ok2 = self.cam.lift_body(np.where(np.isfinite(px), px, 0.0))
        return lifted, ok & ok2

    def reset(self) -> None:
        self.side = 1.0

    def measure(self, pose: tuple[float, float, float], stamp_ns: int, latency: float) -> Measurement:
        from vision.epipolar import arc_lengths, estimate_relative_pose, robust_mean, servo_outputs

        cur, ok = self._observe(pose)
        both = ok & self.goal_ok
        n = int(both.sum())
        nan3 = (math.nan, math.nan, math.nan)
        if n < 12:
            return Measurement(stamp_ns, math.nan, math.nan, nan3, nan3, math.nan, math.nan, n,
                               "too_few_features", latency)
        g, c = self.goal_rays[both], cur[both]
        try:
            rp = estimate_relative_pose(g, c, method="planar", rng=self.rng)
            q = rp.quality.value if hasattr(rp.quality, "value") else str(rp.quality)
            if not np.all(np.isfinite(rp.R)):
                raise ValueError("no rotation")
            y1, y2 = servo_outputs(rp.e1, rp.e2)
            inl = np.asarray(rp.inliers, dtype=bool)
            toward = np.asarray(rp.e1, dtype=float)  # goal frame, toward the current position
            if q == "good" and inl.sum() >= 12:
                self.side = 1.0 if toward[0] >= 0.0 else -1.0
            else:
                # short baseline: the epipoles are noise, the rotation is still good; arcs over all
                # features, signed along the half of the goal's axis last seen (the robot is on it by then)
                q, inl = "short_baseline", np.ones(len(g), dtype=bool)
                toward = np.array([self.side, 0.0, 0.0])
            # signed arcs (positive = moved away from ``toward``), so that pixel noise averages out
            s_i = arc_lengths(g[inl], c[inl], rp.R, toward=toward)
        except ValueError:
            return Measurement(stamp_ns, math.nan, math.nan, nan3, nan3, math.nan, math.nan, n, "lost",
                               latency)
        s = float(robust_mean(s_i))  # signed: negative once past the goal along the axis
        return Measurement(
            stamp_ns=stamp_ns, y1=float(y1), y2=float(y2), e_goal=tuple(float(v) for v in rp.e1),
            e_current=tuple(float(v) for v in rp.e2), s=s, s_px=s * float(self.cam.fx),
            inliers=int(rp.n_inliers), quality=q, latency_s=latency,
        )


def make_model(sim: SimConfig, seed: int) -> ExactModel | VisionModel:
    """The measurement model of ``sim`` with its landmarks drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    lm = make_landmarks(sim.n_landmarks, rng, room=sim.room)
    if sim.measurement == "exact":
        return ExactModel(lm)
    if sim.measurement == "vision":
        from omniservo.paths import resolve_config
        from vision.camera import load_calibration

        cam = load_calibration(resolve_config(sim.camera, "cameras"))
        return VisionModel(lm, cam, sim.noise_px, rng, sim.goal_frames)
    raise ValueError(f"SimConfig.measurement: expected 'exact' or 'vision', got {sim.measurement!r}")


Pose = tuple[float, float, float]


def _integrate(pose: Pose, u1: float, u2: float, dt: float) -> Pose:
    """Exact unicycle motion over ``dt`` s with constant (u1 m/s, u2 rad/s)."""
    x, y, th = pose
    if abs(u2) < 1e-9:
        return x + u1 * dt * math.cos(th), y + u1 * dt * math.sin(th), th
    th2 = th + u2 * dt
    r = u1 / u2
    return x + r * (math.sin(th2) - math.sin(th)), y - r * (math.cos(th2) - math.cos(th)), wrap(th2)


def run(
    start: tuple[float, float, float],
    ctrl_cfg: ControllerConfig,
    sim: SimConfig,
    seed: int = 0,
    model: ExactModel | VisionModel | None = None,
) -> RunResult:
    """One closed-loop run from ``start`` = (x m, y m, theta rad) to the goal (0, 0, pi/2)."""
    model = model if model is not None else make_model(sim, seed)
    if hasattr(model, "reset"):
        model.reset()
    ctrl = ServoController(ctrl_cfg)
    pose = tuple(float(v) for v in start)
    d0 = math.hypot(pose[0], pose[1])
    period = 1.0 / sim.meas_rate
    n_steps = int(round(sim.t_max / sim.dt))
    steps_per_frame = max(1, int(round(period / sim.dt)))
    lat_steps = int(round(sim.latency / sim.dt))
    pending: list[tuple[int, Measurement]] = []
    cmd = Command(0.0, 0.0, Phase.START, ctrl_cfg.d_hat0, 0.0, "no_measurement")
    path = 0.0
    dmax = d0
    peak_u1 = peak_u2 = 0.0
    reason = "timeout"
    ser: dict[str, list] = {k: [] for k in ("t", "x", "y", "theta", "y1", "y2", "u1", "u2", "d_hat", "s",
                                            "phase", "d")}
    last_meas: Measurement | None = None
    t = 0.0
    for k in range(n_steps + 1):
        t = k * sim.dt
        now_ns = _T0_NS + int(round(t * 1e9))
        if k % steps_per_frame == 0:
            m = model.measure(pose, now_ns, sim.latency)
            pending.append((k + lat_steps, m))
        delivered = False
        while pending and pending[0][0] <= k:
            last_meas = pending.pop(0)[1]
            delivered = True
        if delivered:
            cmd = ctrl.update(last_meas, now_ns)
            if sim.record:
                ser["t"].append(t)
                ser["x"].append(pose[0])
                ser["y"].append(pose[1])
                ser["theta"].append(pose[2])
                ser["y1"].append(last_meas.y1)
                ser["y2"].append(last_meas.y2)
                ser["u1"].append(cmd.u1)
                ser["u2"].append(cmd.u2)
                ser["d_hat"].append(cmd.d_hat)
                ser["s"].append(last_meas.s)
                ser["phase"].append(str(cmd.phase.value))
                ser["d"].append(math.hypot(pose[0], pose[1]))
            if ctrl.phase is Phase.DONE:
                reason = "done"
                break
        peak_u1 = max(peak_u1, abs(cmd.u1))
        peak_u2 = max(peak_u2, abs(cmd.u2))
        new = _integrate(pose, cmd.u1, cmd.u2, sim.dt)
        path += math.hypot(new[0] - pose[0], new[1] - pose[1])
        pose = new
        d = math.hypot(pose[0], pose[1])
        dmax = max(dmax, d)
        if not all(math.isfinite(v) for v in pose) or d > sim.blowup_ratio * max(d0, 1e-3):
            reason = "diverged"
            break
    pos_err = math.hypot(pose[0], pose[1])
    head_err = abs(wrap(pose[2] - math.pi / 2))
    done = reason == "done"
    success = done and pos_err <= sim.pos_tol and head_err <= math.radians(sim.heading_tol_deg)
    return RunResult(
        start=tuple(start), success=success, done=done, reason=reason, final_pose=pose,
        final_position_error_m=pos_err, final_heading_error_rad=head_err, time_s=t, path_length_m=path,
        max_distance_ratio=dmax / d0 if d0 > 0 else math.inf, peak_u1=peak_u1, peak_u2=peak_u2,
        refinements=ctrl.refinements, series=ser if sim.record else {},
    )


def random_starts(n: int, seed: int, d_min: float = 0.3, d_max: float = 5.0) -> list[Pose]:
    """``n`` starts all around the goal: distance uniform in [d_min, d_max] m, bearing and heading uniform."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(d_min, d_max, n)
    b = rng.uniform(-math.pi, math.pi, n)
    th = rng.uniform(-math.pi, math.pi, n)
    return [(float(di * math.cos(bi)), float(di * math.sin(bi)), float(ti)) for di, bi, ti in zip(d, b, th,
                                                                                                 strict=True)]
