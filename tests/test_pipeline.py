"""The vision pipeline on frames rendered by the fake omnicamera, against the true poses.

Accuracy (issue targets): median |y1|, |y2| error <= 0.5 deg at d >= 1 m and <= 1.5 deg at 0.3-1 m; the
quality flag marks the frames it cannot vouch for; never a wrong-sign epipole at d >= 0.3 m. Truths are
computed here from the poses (world frame = goal frame, goal at (0, 0, pi/2)), independently of
``vision.epipolar``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vision.camera import load_calibration
from vision.pipeline import GoalImage, PipelineConfig, VisionMeasurement, VisionPipeline

GOAL = (0.0, 0.0, math.pi / 2)


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def truth(x: float, y: float, th: float) -> dict:
    """Geometric truths: y1, y2, both epipoles, the rotation of x2 = R x1 + t, the heading change."""
    p = np.array([x, y, 0.0])
    d = max(float(np.linalg.norm(p)), 1e-12)
    y2 = math.atan2(x, y)
    return {
        "y1": wrap(y2 + th - math.pi / 2),
        "y2": y2,
        "e_goal": np.array([y, -x, 0.0]) / d,  # goal body frame, toward the current position
        "e_current": -(rz(th).T @ p) / d,  # current body frame, toward the goal
        # a goal-frame ray r1 is world ray Rz(pi/2) r1, and current-frame ray Rz(th)^T Rz(pi/2) r1
        "R": rz(th).T @ rz(math.pi / 2),
        "heading": wrap(th - math.pi / 2),
    }


@pytest.fixture(scope="module")
def scene():
    """The default room of the paper's scenario (built once: its textures take a while)."""
    from sim_hw.scenario import load_scenario

    return load_scenario("paper_section6").scene()


@pytest.fixture(scope="module")
def sim(scene):
    from omniservo.paths import resolve_config
    from sim_hw.omnicam import OmniRenderer

    cam_path = resolve_config("sim_paraboloid_640", "cameras")
    camera = load_calibration(cam_path)
    renderer = OmniRenderer(str(cam_path), scene, noise_std=2.0, seed=3)
    goal = GoalImage.from_image(renderer.render(GOAL), camera)
    return camera, renderer, goal


def poses(d: float, n: int, seed: int) -> list[tuple[float, float, float]]:
    """n poses at distance d (m) from the goal, at fixed pseudo-random bearings and headings."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, th = rng.uniform(-math.pi, math.pi, 2)
        out.append((d * math.cos(a), d * math.sin(a), float(th)))
    return out


def measure(sim, pose, k=0, config=None) -> VisionMeasurement:
    camera, renderer, goal = sim
    return VisionPipeline(camera, goal, config).process(renderer.render(pose, frame_index=k), 1_000 + k)


@pytest.mark.parametrize("band,distances,limit_deg", [
    ("far", (1.0, 1.5, 2.0, 3.0, 4.0, 5.0), 0.5),
    ("near", (0.3, 0.5, 0.7), 1.5),
])
def test_accuracy_on_rendered_poses(sim, band, distances, limit_deg):
    e1, e2, flagged_bad = [], [], []
    k = 0
    for i, d in enumerate(distances):
        for pose in poses(d, 8, seed=100 + i):
            k += 1
            m = measure(sim, pose, k)
            t = truth(*pose)
            assert m.quality != "lost", (pose, m.quality)
            err1 = math.degrees(abs(wrap(m.y1 - t["y1"])))
            err2 = math.degrees(abs(wrap(m.y2 - t["y2"])))
            e1.append(err1)
            e2.append(err2)
            # never a wrong-sign epipole at d >= 0.3 m
            assert float(m.e_goal @ t["e_goal"]) > 0.9, (pose, m.e_goal, t["e_goal"])
            assert float(m.e_current @ t["e_current"]) > 0.9, (pose, m.e_current, t["e_current"])
            # what the flag calls good is good: a frame 4x off the limit must be flagged
            if max(err1, err2) > 4 * limit_deg:
                flagged_bad.append((pose, m.quality, err1, err2))
    assert np.median(e1) <= limit_deg and np.median(e2) <= limit_deg, (band, np.median(e1), np.median(e2))
    assert all(q != "good" for _, q, _, _ in flagged_bad), flagged_bad


def test_conventions_pinned_against_the_poses(sim):
    """x2 = R x1 + t with R = Rz(pi/2 - theta) (goal-frame rays into the current frame), heading change
    theta - pi/2 counter-clockwise, e_goal = (y, -x, 0)/d, e_current = -Rz(theta)^T p / d."""
    for pose in [(1.0, 1.0, 0.3), (-1.2, 0.4, 2.5), (0.5, -1.5, -1.0)]:
        m = measure(sim, pose)
        t = truth(*pose)
        assert m.quality == "good"
        assert np.abs(m.R - t["R"]).max() < 0.01
        assert abs(wrap(m.heading_change_rad - t["heading"])) < math.radians(0.5)
        assert np.linalg.norm(m.e_goal - t["e_goal"]) < 0.02
        assert np.linalg.norm(m.e_current - t["e_current"]) < 0.02
        tt = -(rz(pose[2]).T @ np.array([pose[0], pose[1], 0.0]))
        assert np.linalg.norm(m.t - tt / np.linalg.norm(tt)) < 0.02


def test_near_the_goal_the_flag_says_short_baseline_and_s_is_still_reported(sim):
    for pose in [(0.0, 0.0, math.pi / 2), (0.03, -0.02, 1.2), (0.0, 0.08, math.pi / 2 + 0.05)]:
        m = measure(sim, pose)
        assert m.quality == "short_baseline", (pose, m.quality, m.parallax_deg)
        assert math.isfinite(m.s) and math.isfinite(m.s_px)
        assert abs(m.s) < 0.02 and m.inliers > 100
        assert abs(wrap(m.heading_change_rad - truth(*pose)["heading"])) < math.radians(0.3)
        assert len(m.s_i) == len(m.goal_px) == len(m.current_px)


def test_step_two_arc_lengths_sign_and_growth(sim):
    """On the goal's axis (after step 1): s > 0 ahead of the goal, s < 0 behind, |s| grows with distance."""
    s = {}
    for y in (-0.6, -0.3, -0.1, 0.1, 0.3, 0.6):
        m = measure(sim, (0.0, y, math.pi / 2))
        s[y] = (m.s, m.s_px)
        assert math.isfinite(m.s)
    assert s[0.1][0] > 0 and s[0.3][0] > s[0.1][0] and s[0.6][0] > s[0.3][0]
    assert s[-0.1][0] < 0 and s[-0.3][0] < s[-0.1][0] and s[-0.6][0] < s[-0.3][0]
    assert s[0.3][1] > 0 > s[-0.3][1]


def test_tracking_over_a_sequence(sim):
    """A 60-frame drive: tracked from frame to frame, matched to the goal only a few times, accurate."""
    camera, renderer, goal = sim
    pipe = VisionPipeline(camera, goal)
    errs = []
    for k in range(60):
        u = k / 59
        pose = (1.6 - 0.8 * u, 1.2 - 0.4 * u, 0.3 + 1.0 * u)  # 0.9-2 m from the goal, turning
        m = pipe.process(renderer.render(pose, frame_index=k), 10**18 + k * 66_666_667)
        t = truth(*pose)
        assert m.stamp_ns == 10**18 + k * 66_666_667
        assert m.quality == "good", (k, m.quality)
        errs.append(max(abs(wrap(m.y1 - t["y1"])), abs(wrap(m.y2 - t["y2"]))))
        assert set(m.timings_s) == {"track", "match", "estimate", "total"}
        assert m.latency_s == pytest.approx(m.timings_s["total"])
    assert pipe.redetections <= 12, pipe.redetections
    assert math.degrees(np.median(errs)) <= 0.5
    assert math.degrees(max(errs)) <= 2.0


def test_lost_and_bad_frames(sim):
    camera, renderer, goal = sim
    pipe = VisionPipeline(camera, goal)
    m = pipe.process(np.zeros((camera.height, camera.width), np.uint8), 5)
    assert m.quality == "lost" and math.isnan(m.y1) and math.isnan(m.s) and m.inliers == 0
    d = m.to_dict()
    assert d["y1"] is None and d["quality"] == "lost"
    json.dumps(d)
    noise = np.random.default_rng(0).integers(0, 256, (camera.height, camera.width), dtype=np.uint8)
    m = pipe.process(noise, 6)
    assert m.quality in ("lost", "too_few_features")
    with pytest.raises(ValueError, match="size 320x240 differs"):
        pipe.process(np.zeros((240, 320), np.uint8), 7)
    with pytest.raises(ValueError, match="unknown key"):
        PipelineConfig.from_dict({"min_trakcs": 3})
    with pytest.raises(ValueError, match="method"):
        PipelineConfig(method="homography")


def test_measurement_fields_and_json(sim):
    m = measure(sim, (1.0, 0.5, 1.0))
    d = m.to_dict(matches=True)
    for key in ("stamp_ns", "y1", "y2", "e_goal", "e_current", "s", "s_px", "inliers", "quality", "latency_s",
                "R", "t", "heading_change_rad", "s_mean", "goal_px", "current_px", "s_i"):
        assert key in d
    assert d["quality"] in ("good", "short_baseline", "too_few_features", "lost")
    assert len(d["goal_px"]) == len(d["s_i"]) == m.inliers
    assert np.asarray(d["R"]).shape == (3, 3)
    json.loads(json.dumps(d))


def test_general_method_agrees(sim):
    m = measure(sim, (1.2, -0.8, 2.0), config=PipelineConfig(method="general"))
    t = truth(1.2, -0.8, 2.0)
    assert m.quality == "good"
    # the general 5-DoF model is noisier than the planar one, but must land on the same answer
    assert abs(wrap(m.y1 - t["y1"])) < math.radians(3) and abs(wrap(m.y2 - t["y2"])) < math.radians(3)


def test_few_features_are_flagged(sim):
    """Only a narrow sector of the image visible: too few features (or lost), never "good"."""
    camera, renderer, goal = sim
    img = renderer.render((1.0, 0.5, 1.0))
    vv, uu = np.mgrid[0: camera.height, 0: camera.width]
    ang = np.degrees(np.arctan2(vv - camera.cy, uu - camera.cx))
    for width, expected in ((10, {"lost"}), (30, {"too_few_features"})):
        im = img.copy()
        im[~((ang > 0) & (ang < width))] = 0
        m = VisionPipeline(camera, goal).process(im, 0)
        assert m.quality in expected, (width, m.quality, m.n_tracks, m.inliers)


@pytest.mark.slow
def test_accuracy_at_1280x960(scene):
    from omniservo.paths import resolve_config
    from sim_hw.omnicam import OmniRenderer

    cam_path = resolve_config("sim_paraboloid_1280", "cameras")
    camera = load_calibration(cam_path)
    renderer = OmniRenderer(str(cam_path), scene, noise_std=2.0, seed=5)
    goal = GoalImage.from_image(renderer.render(GOAL), camera)
    errs = {"far": [], "near": []}
    for d, band in ((0.4, "near"), (0.8, "near"), (1.5, "far"), (3.0, "far")):
        for pose in poses(d, 3, seed=int(d * 10)):
            m = VisionPipeline(camera, goal).process(renderer.render(pose), 0)
            t = truth(*pose)
            assert m.quality == "good"
            errs[band].append(max(abs(wrap(m.y1 - t["y1"])), abs(wrap(m.y2 - t["y2"]))))
    assert math.degrees(np.median(errs["far"])) <= 0.5
    assert math.degrees(np.median(errs["near"])) <= 1.5


@pytest.mark.parametrize("effects", [{}, {"exposure_jitter": 0.05, "blur_sigma": 0.7}])
def test_step_two_approach_s_falls_smoothly_to_zero(scene, effects):
    """Step 2: driving along the goal's axis onto the goal, s (tracked) falls monotonically to 0, the flag
    turns from good to short_baseline near the goal, the tracks are never lost."""
    from omniservo.paths import resolve_config
    from sim_hw.omnicam import OmniRenderer

    cam_path = resolve_config("sim_paraboloid_640", "cameras")
    camera = load_calibration(cam_path)
    renderer = OmniRenderer(str(cam_path), scene, noise_std=2.0, seed=3, **effects)
    goal = GoalImage.from_image(renderer.render(GOAL), camera)
    pipe = VisionPipeline(camera, goal)
    s, quality = [], []
    for k in range(30):
        y = 0.9 * (1 - k / 29)
        m = pipe.process(renderer.render((0.0, y, math.pi / 2 + 0.01), frame_index=k), k)
        s.append(m.s)
        quality.append(m.quality)
        assert abs(wrap(m.heading_change_rad - 0.01)) < math.radians(0.3)
    assert quality[0] == "good" and quality[-1] == "short_baseline" and "lost" not in quality
    assert all(b < a for a, b in zip(s, s[1:], strict=False))
    assert s[0] > 0.05 and abs(s[-1]) < 0.001
    assert pipe.redetections == 1


def _drive(k: int) -> tuple[float, float, float]:
    u = k / 39
    return (1.6 - 0.9 * u, 1.2 - 0.5 * u, 0.3 + 1.2 * u)  # 0.8-2 m from the goal, turning


def test_a_deferred_rematch_runs_after_the_measurement_and_joins_at_the_next_frame(sim):
    """When enough tracks are left, a frame that needs a re-match is measured on its tracks, the matching
    runs after it (worker thread) and its matches join at the next frame; the first frame, which has no
    tracks, matches at once."""
    import threading

    camera, renderer, goal = sim
    # re-match whenever fewer than 95 % of the seeded tracks survive: several re-matches in 40 frames
    pipe = VisionPipeline(camera, goal, PipelineConfig(redetect_fraction=0.95))
    calls: list[tuple[int, str]] = []
    detect = pipe.detector.detect

    def spy(*a, **kw):
        calls.append((pipe.frames, threading.current_thread().name))
        return detect(*a, **kw)

    pipe.detector.detect = spy  # type: ignore[method-assign]
    with pipe:
        m0 = pipe.process(renderer.render(_drive(0), frame_index=0), 1)
        assert m0.redetected and calls == [(1, threading.current_thread().name)]  # no tracks: at once
        deferred = joined = 0
        for k in range(1, 40):
            before = len(calls)
            m = pipe.process(renderer.render(_drive(k), frame_index=k), 1 + k)
            assert len(calls) == before, "no matching inside a frame that has tracks to measure"
            assert m.quality == "good", (k, m.quality)
            joined += m.redetected
            if pipe.start_background():
                deferred += 1
                pipe.wait_background(timeout=30)
                assert calls[-1][1].startswith("goal-match")  # on the worker thread
                n_before = len(pipe.tracker)
                nxt = pipe.process(renderer.render(_drive(k), frame_index=100 + k), 1 + k)
                assert nxt.redetected and len(pipe.tracker) >= n_before  # the matches joined
                joined += 1
    assert deferred >= 2 and joined >= deferred
    assert pipe._executor is None  # closed by the with block


def test_deferred_rematch_gives_the_same_numbers_with_or_without_the_worker(sim):
    """Determinism: the matches of frame k join at frame k + 1 whether a worker thread or the next call
    did the matching, so a re-run of a log repeats the live measurements."""
    camera, renderer, goal = sim
    frames = [renderer.render(_drive(k), frame_index=k) for k in range(0, 40, 2)]
    out = {}
    for bg in (True, False):
        cfg = PipelineConfig(redetect_fraction=0.95, match_in_background=bg)
        with VisionPipeline(camera, goal, cfg) as pipe:
            ms = []
            for k, img in enumerate(frames):
                ms.append(pipe.process(img, k))
                started = pipe.start_background()
                assert started == (bg and pipe._pending is not None)
            out[bg] = (ms, pipe.redetections)
    (a, ra), (b, rb) = out[True], out[False]
    assert ra == rb >= 2
    for x, y in zip(a, b, strict=True):
        assert (x.quality, x.inliers, x.n_tracks, x.redetected) == (y.quality, y.inliers, y.n_tracks,
                                                                    y.redetected)
        assert x.y1 == y.y1 and x.y2 == y.y2 and x.s == y.s


def test_reset_forgets_a_deferred_rematch(sim):
    camera, renderer, goal = sim
    pipe = VisionPipeline(camera, goal, PipelineConfig(redetect_fraction=0.999, match_in_background=False))
    pipe.process(renderer.render(_drive(0), frame_index=0), 0)
    for k in range(1, 10):
        pipe.process(renderer.render(_drive(k), frame_index=k), k)
        if pipe._deferred is not None:
            break
    assert pipe._deferred is not None, "no re-match was deferred"
    pipe.reset()
    assert pipe._deferred is None and pipe._pending is None and len(pipe.tracker) == 0
    m = pipe.process(renderer.render(_drive(k + 1), frame_index=50), 99)
    assert m.redetected and m.quality == "good"  # matched afresh at once


def test_without_deferral_the_rematch_happens_in_the_frame(sim):
    camera, renderer, goal = sim
    pipe = VisionPipeline(camera, goal, PipelineConfig(redetect_fraction=0.95, deferred_match=False))
    seen = []
    for k in range(20):
        m = pipe.process(renderer.render(_drive(k), frame_index=k), k)
        assert not pipe.start_background()
        seen.append(m.redetected)
    assert sum(seen) >= 2 and pipe.redetections == sum(seen)
