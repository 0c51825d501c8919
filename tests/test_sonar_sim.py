"""The fakes' range sensors and bumpers (sim_hw.sonar): rays against walls, boxes and pillars, the beam's
nearest echo, noise and limits, contact bits, the firing order, moving obstacles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_hw import sonar as sn
from sim_hw.scene import Scene


def _obs(**kw):
    return sn.Obstacles(room=(-4.0, 4.0, -4.0, 4.0), **kw)


def test_ray_hits_wall_box_and_pillar():
    o = _obs(boxes=[(1.0, 1.5, -0.2, 0.2)], cylinders=[(0.0, 2.0, 0.25)])
    assert sn.ray_distance(o, 0, 0.0, 0.0, 0.0) == pytest.approx(1.0)
    assert sn.ray_distance(o, 0, 0.0, 0.0, math.pi / 2) == pytest.approx(1.75)
    assert sn.ray_distance(o, 0, 0.0, 0.0, math.pi) == pytest.approx(4.0)
    assert sn.ray_distance(o, 0, 1.2, 0.0, 0.0) == 0.0  # from inside the box


def test_beam_reads_nearest_echo_over_its_width_and_no_echo_is_max_range():
    o = sn.Obstacles(boxes=[(1.0, 1.2, 0.2, 0.5)])  # off the axis, inside a 30° cone (tan 15° = 0.27)
    r = sn.beam_range(o, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.radians(30), 0.1, 5.0)
    assert 1.0 <= r < 1.05
    assert sn.beam_range(o, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.radians(10), 0.1, 5.0) == 5.0
    near = sn.Obstacles(boxes=[(0.05, 0.1, -0.1, 0.1)])
    assert sn.beam_range(near, 0, (0, 0, 0), (0, 0, 0), 0.5, 0.1, 5.0) == 0.1  # clipped to min_range


def test_sonar_on_a_turned_robot_and_noise_stays_within_limits():
    o = _obs()
    pose = (0.0, 0.0, math.pi / 2)  # facing +y: the front sonar 3 sees the north wall
    unit = (0.166, 0.027, math.radians(10))
    r = sn.beam_range(o, 0, pose, unit, math.radians(2), 0.1, 5.0, rays=1)
    assert r == pytest.approx((4.0 - 0.166) / math.cos(math.radians(10)), abs=0.01)
    rng = np.random.default_rng(0)
    vals = [sn.beam_range(o, 0, pose, unit, 0.0, 0.1, 5.0, 0.05, rng, rays=1) for _ in range(200)]
    assert 0.02 < np.std(vals) < 0.08 and max(vals) <= 5.0


def test_table_above_the_ring_is_not_seen():
    sc = Scene.from_config({"room": {"x": [-3, 3], "y": [-3, 3], "height": 3.0},
                            "boxes": [{"x": [1, 2], "y": [-1, 1], "z": [0.7, 0.78]},
                                      {"x": [-2, -1], "y": [-1, 1], "z": [0.0, 0.5]}]}, textures=False)
    o = sn.Obstacles.from_scene(sc)
    assert o.boxes == [(-2.0, -1.0, -1.0, 1.0)]


def test_contact_presses_the_segment_in_front_and_clearance():
    fp = (0.21, 0.301, 0.425)
    o = sn.Obstacles(boxes=[(0.212, 0.5, 0.1, 0.3)])  # touching the left part of the front edge
    f, r = sn.contact_bumpers(o, 0, (0, 0, 0), fp)
    assert f and not r and f & 0b10000 and not f & 0b00001  # bit 4 = leftmost, bit 0 = rightmost
    assert sn.footprint_clearance(o, 0, (0, 0, 0), fp) == pytest.approx(0.002)
    back = sn.Obstacles(boxes=[(-0.6, -0.3, -0.1, 0.1)])
    assert sn.contact_bumpers(back, 0, (0, 0, 0), fp)[1] == 0b01110  # 20 cm wide: three of five segments
    assert sn.contact_bumpers(sn.Obstacles(boxes=[(1.0, 2.0, -1, 1)]), 0, (0, 0, 0), fp) == (0, 0)


def test_cycler_fires_both_banks_in_order():
    c = sn.SonarCycler()
    assert c.due(0.0) == []
    assert c.due(0.1) == [0, 8, 1, 9]  # 100 ms: two transducers of each bank (40 ms each)
    assert c.due(0.2) == [2, 10, 3, 11, 4, 12]  # the 20 ms left over carries on: 3 more each
    c2 = sn.SonarCycler()
    c2.due(0.0)
    seen = []
    for k in range(1, 40):
        seen += c2.due(0.1 * k)
    assert seen[:16] == [0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15]


def test_moving_box_appears_moves_and_goes():
    (b,) = sn.parse_moving_obstacles([{"x": [1, 1.2], "y": [0, 0.2], "appear": 1, "remove": 5,
                                       "velocity": [0, 0.5], "stop_after": 2}], "s.yaml")
    assert b.at(0.5) is None and b.at(1.0) == (1, 1.2, 0, 0.2)
    assert b.at(4.0) == pytest.approx((1, 1.2, 1.0, 1.2)) and b.at(5.0) is None
    with pytest.raises(ValueError, match=r"s\.yaml: obstacles\[0\]: remove"):
        sn.parse_moving_obstacles([{"x": [1, 2], "y": [0, 1], "appear": 3, "remove": 2}], "s.yaml")
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.x: expected \[a, b\]"):
        sn.parse_moving_obstacles([{"x": [1], "y": [0, 1]}], "s.yaml")
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.remove: expected a number of seconds >= 0, got an "
                                         r"integer of 401 digits"):  # found by the scenario fuzzing
        sn.parse_moving_obstacles([{"x": [1, 2], "y": [0, 1], "remove": 10**400}], "s.yaml")


def _clearance_every_box(o, pose, fp):
    """Reference: the distance between the footprint's outline and every box's outline, every pair of
    edges, no box skipped (0 where two edges cross; else two rectangles are nearest at a corner of one
    and an edge of the other)."""
    front, rear, width = fp
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    local = [(front, width / 2), (front, -width / 2), (-rear, -width / 2), (-rear, width / 2)]
    robot = [(x + c * a - s * b, y + s * a + c * b) for a, b in local]

    def seg(p, a, b):
        ab = np.subtract(b, a)
        u = np.clip(np.dot(np.subtract(p, a), ab) / np.dot(ab, ab), 0.0, 1.0)
        return float(np.hypot(*(np.subtract(p, a) - u * ab)))

    def cross(a, b, p, q):  # do the segments a-b and p-q cross?
        def side(u, v, w):
            return np.sign((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))
        return side(a, b, p) * side(a, b, q) < 0 and side(p, q, a) * side(p, q, b) < 0

    best = math.inf
    for x0, x1, y0, y1 in o.boxes:
        box = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        edges = [(i, k) for i in range(4) for k in range(4)]
        if any(cross(robot[i], robot[(i + 1) % 4], box[k], box[(k + 1) % 4]) for i, k in edges):
            return 0.0
        for pts, other in ((robot, box), (box, robot)):
            for q in pts:
                for k in range(4):
                    best = min(best, seg(q, other[k], other[(k + 1) % 4]))
    return best


def _in_footprint(pose, fp, px, py):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    bx, by = c * (px - pose[0]) + s * (py - pose[1]), -s * (px - pose[0]) + c * (py - pose[1])
    return -fp[1] <= bx <= fp[0] and abs(by) <= fp[2] / 2


@pytest.mark.parametrize("seed", range(6))
def test_clearance_skipping_far_boxes_equals_the_full_computation(seed):
    """The fake asks the clearance at every step and skips boxes that cannot be nearer than the best so
    far: the answer must still be the smallest distance to any box (a skip that dropped the nearest box
    would let the robot drive through it)."""
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(8):
        cx, cy = rng.uniform(-3, 3, 2)
        w, h = rng.uniform(0.1, 0.8, 2)
        boxes.append((cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2))
    o = sn.Obstacles(None, boxes)
    fp = sn.FOOTPRINTS["p3dx"]
    for _ in range(10):
        pose = (*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi))
        got = sn.footprint_clearance(o, 0.0, pose, fp)
        ref = _clearance_every_box(o, pose, fp)
        if got > 0:
            assert got == pytest.approx(ref, abs=1e-9)
        else:  # overlap: the outlines cross (distance 0), or one outline holds the other
            held = any(b[0] <= pose[0] <= b[1] and b[2] <= pose[1] <= b[3]
                       or _in_footprint(pose, fp, (b[0] + b[1]) / 2, (b[2] + b[3]) / 2) for b in boxes)
            assert ref < 1e-9 or held
