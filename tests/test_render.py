"""The fake omnicamera against the camera model: bright markers placed in the scene are found in the
rendered image where ``vision.camera`` projects them (sub-pixel), for several poses and cameras.

The renderer traces rays off the paraboloid with its own code; ``vision.camera`` is only imported here,
as the independent reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_hw.omnicam import CameraConfigError, MirrorCamera, OmniRenderer, reflect_off_paraboloid
from sim_hw.scene import Scene
from vision.camera import load_calibration

CAMERAS = Path(__file__).resolve().parent.parent / "config" / "cameras"
BG, FG = 40, 250  # grey levels of the flat scene and of the markers

# A camera that exercises every part of the lens model: mounting yaw, skew, fx != fy, distortion.
ODD_CAMERA = {
    "model": "unified",
    "xi": 1.0,
    "fx": 160.0,
    "fy": 152.0,
    "skew": 0.8,
    "cx": 322.3,
    "cy": 236.9,
    "distortion": [-0.02, 0.004, 0.0015, -0.001],
    "width": 640,
    "height": 480,
    "valid_annulus": {"r_min": 30.0, "r_max": 236.0},
    "mounting": {"yaw": 0.4, "height": 0.62},
    "mirror": {"type": "paraboloid", "a": 0.0334},
}

ROOM = {"x": [-4.0, 4.0], "y": [-4.0, 4.0], "height": 3.0}
BOXES = [{"x": [1.5, 2.3], "y": [-2.5, -1.7], "z": [0.0, 0.8]}]
CYLS = [{"centre": [-2.0, 2.0], "radius": 0.25, "z": [0.0, 3.0]}]
#: marker centres on walls (below and above the horizon), floor, ceiling, the box's faces and top, the pillar
MARKER_POINTS = [
    (4.0, 0.0, 1.2),
    (4.0, 1.6, 0.3),
    (4.0, -2.6, 2.2),
    (-4.0, -1.0, 0.9),
    (-4.0, 0.8, 2.4),
    (0.6, 4.0, 2.0),
    (-1.2, 4.0, 0.4),
    (2.5, 4.0, 1.0),
    (-1.0, -4.0, 0.2),
    (1.0, -4.0, 2.6),
    (-2.8, -4.0, 1.4),
    (1.1, -0.6, 0.0),
    (-1.5, 0.9, 0.0),
    (2.0, 2.0, 0.0),
    (-3.0, -3.0, 3.0),
    (1.5, -2.1, 0.4),
    (1.9, -1.7, 0.45),
    (1.9, -2.1, 0.8),
    (2.3, -2.2, 0.3),
    (-2.0 + 0.25 * math.cos(-0.6), 2.0 + 0.25 * math.sin(-0.6), 1.1),
    (-2.0 + 0.25 * math.cos(0.2), 2.0 + 0.25 * math.sin(0.2), 0.5),
]
POSES = [(0.3, -0.2, 0.7), (-0.8, 1.1, -2.4), (1.0, 1.5, math.pi / 2)]


def _world_to_body(pose, pts, height):
    x, y, th = pose
    d = np.asarray(pts, float) - np.array([x, y, height])
    c, s = math.cos(th), math.sin(th)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)


def _centroid(img, u, v, half=8):
    u0, v0 = int(round(u)), int(round(v))
    win = img[v0 - half : v0 + half + 1, u0 - half : u0 + half + 1].astype(float) - BG
    w = np.clip(win, 0, None)
    jj, ii = np.meshgrid(np.arange(u0 - half, u0 + half + 1), np.arange(v0 - half, v0 + half + 1))
    return (w * jj).sum() / w.sum(), (w * ii).sum() / w.sum(), w.sum(), win


def _disc_outline(point, radius, n=720):
    """Points (n, 3) on the outline of a marker disc painted on its surface (walls, floor, ceiling, the
    box's faces: planar; the pillar: wrapped around it)."""
    x, y, z = point
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    u, w = radius * np.cos(a), radius * np.sin(a)
    (cx, cy), cr = CYLS[0]["centre"], CYLS[0]["radius"]
    if abs(math.hypot(x - cx, y - cy) - cr) < 1e-6:
        phi = math.atan2(y - cy, x - cx) + u / cr
        return np.column_stack([cx + cr * np.cos(phi), cy + cr * np.sin(phi), z + w])
    b = BOXES[0]
    if z in (0.0, 3.0) or (b["x"][0] <= x <= b["x"][1] and b["y"][0] <= y <= b["y"][1] and z == b["z"][1]):
        return np.column_stack([x + u, y + w, np.full(n, z)])
    if x in (4.0, -4.0, *b["x"]):
        return np.column_stack([np.full(n, x), y + u, z + w])
    return np.column_stack([x + u, np.full(n, y), z + w])


def _polygon_centroid(p):
    """Area centroid of a closed polygon (n, 2)."""
    x, y = p[:, 0], p[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2
    return np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6 * area)


def _marker_scene(pose):
    """Markers of radius ~ 2.5 % of their distance from ``pose``: blobs of similar size in the image."""
    markers = []
    for p in MARKER_POINTS:
        dist = math.dist(p, (pose[0], pose[1], 0.5))
        elev = math.asin((p[2] - 0.5) / dist)  # the image stretches radially by 1 / (1 - sin(elevation))
        markers.append({"point": list(p), "radius": 0.025 * dist * (1 - 0.8 * math.sin(elev)), "value": FG})
    cfg = {
        "texture": {"kind": "flat", "value": BG},
        "texel": 0.004,
        "room": ROOM,
        "boxes": BOXES,
        "cylinders": CYLS,
        "markers": markers,
    }
    return Scene.from_config(cfg, source="test")


@pytest.fixture(scope="module")
def marker_scenes():
    return [_marker_scene(p) for p in POSES]


@pytest.fixture(scope="module")
def marker_scene(marker_scenes):
    return marker_scenes[0]


@pytest.fixture(scope="module")
def cameras(tmp_path_factory, marker_scene):
    """name -> (camera YAML path, renderer in the first marker scene): the ray tables are built once."""
    odd = tmp_path_factory.mktemp("cam") / "odd.yaml"
    odd.write_text(yaml.safe_dump(ODD_CAMERA))
    out = {}
    for name in ("sim_paraboloid_640", "sim_paraboloid_1280", "odd"):
        path = odd if name == "odd" else CAMERAS / f"{name}.yaml"
        out[name] = (path, OmniRenderer(path, marker_scene))
    return out


@pytest.mark.parametrize("camera", ["sim_paraboloid_640", "sim_paraboloid_1280", "odd"])
def test_markers_render_where_the_camera_model_projects_them(marker_scenes, cameras, camera):
    path, renderer = cameras[camera]
    model = load_calibration(path)
    zoom = model.fx / 150.0  # blobs grow with the focal length: so do the windows
    half = int(round(8 * zoom))
    errors, centre_errors = [], []
    for pose, scene in zip(POSES, marker_scenes, strict=True):
        renderer = renderer.for_scene(scene)
        img = renderer.render(pose)
        body = _world_to_body(pose, MARKER_POINTS, model.mounting.height)
        px, ok = model.project_body(body)
        _, vis = renderer.project_points(pose, MARKER_POINTS)
        r = np.hypot(px[:, 0] - model.cx, px[:, 1] - model.cy)
        # markers well inside the annulus and not hidden by an object
        use = ok & vis & (r > model.r_min + half + 1) & (r < model.r_max - half - 1)
        # and not overlapping another marker's window
        for i in np.flatnonzero(use):
            others = np.delete(px[use], np.flatnonzero(np.flatnonzero(use) == i), axis=0)
            if len(others) and np.min(np.max(np.abs(others - px[i]), axis=1)) < 2 * half + 2:
                use[i] = False
        assert use.sum() >= 8, f"pose {pose}: only {use.sum()} markers to check"
        for i in np.flatnonzero(use):
            cu, cv, mass, win = _centroid(img, *px[i], half=half)
            assert mass > 3 * zoom**2 * (FG - BG), (
                f"marker {MARKER_POINTS[i]} not visible at {px[i]} from {pose}"
            )
            border = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
            assert border.max() < 0.1 * (FG - BG), f"marker {MARKER_POINTS[i]}: blob larger than its window"
            # the blob is the disc's image: its centroid is the area centroid of the projected outline
            # (the projection of the disc's centre differs from it by the perspective of a finite disc)
            radius = scene.markers[i].radius
            out_px, out_ok = model.project_body(
                _world_to_body(pose, _disc_outline(MARKER_POINTS[i], radius), model.mounting.height)
            )
            assert out_ok.all()
            expected = _polygon_centroid(out_px)
            errors.append(math.hypot(cu - expected[0], cv - expected[1]))
            centre_errors.append(math.hypot(cu - px[i, 0], cv - px[i, 1]))
    errors = np.array(errors)
    print(
        f"{camera}: {len(errors)} markers, centroid error median {np.median(errors):.3f} px, "
        f"max {errors.max():.3f} px (against the projected centre: max {max(centre_errors):.3f} px)"
    )
    # the largest errors are floor markers seen at grazing angles (isotropic mip-map blur)
    assert errors.max() < 0.1 + 0.1 * zoom, f"max centroid error {errors.max():.3f} px"
    assert np.median(errors) < 0.03 * zoom, f"median centroid error {np.median(errors):.3f} px"
    assert max(centre_errors) < 0.5 * zoom


@pytest.mark.parametrize("camera", ["sim_paraboloid_640", "sim_paraboloid_1280", "odd"])
def test_project_points_agrees_with_the_camera_model(cameras, camera):
    path, renderer = cameras[camera]
    model = load_calibration(path)
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-4, 4, 400), rng.uniform(-4, 4, 400), rng.uniform(0, 3, 400)])
    for pose in POSES:
        uv, _ = renderer.project_points(pose, pts)
        px, ok = model.project_body(_world_to_body(pose, pts, model.mounting.height))
        assert ok.sum() > 100
        np.testing.assert_allclose(uv[ok], px[ok], atol=1e-6)


def test_occluded_marker_is_hidden_and_the_occluder_is_seen():
    # a marker on the east wall straight behind the box, seen from the origin; one on the box's face
    pose = (0.0, 0.0, 0.0)
    box = {"x": [1.5, 2.3], "y": [-1.2, -0.5], "z": [0.0, 0.8]}
    # the pixel of the wall point, with and without the box
    free = Scene.from_config(
        {
            "texture": {"kind": "flat", "value": BG},
            "room": ROOM,
            "markers": [{"point": [4.0, -1.5, 0.25], "radius": 0.08, "value": FG}],
        }
    )
    blocked = Scene.from_config(
        {
            "texture": {"kind": "flat", "value": BG},
            "room": ROOM,
            "boxes": [box],
            "markers": [
                {"point": [4.0, -1.5, 0.25], "radius": 0.08, "value": FG},
                {"point": [1.5, -0.85, 0.4], "radius": 0.03, "value": FG},
            ],
        }
    )
    cam = CAMERAS / "sim_paraboloid_640.yaml"
    r_free, r_blocked = OmniRenderer(cam, free), OmniRenderer(cam, blocked)
    uv, vis = r_free.project_points(pose, [(4.0, -1.5, 0.25)])
    assert vis[0]
    uv_b, vis_b = r_blocked.project_points(pose, [(4.0, -1.5, 0.25), (1.5, -0.85, 0.4)])
    assert not vis_b[0] and vis_b[1]
    u, v = np.round(uv[0]).astype(int)
    assert r_free.render(pose)[v, u] > 200
    img_b = r_blocked.render(pose)
    assert abs(int(img_b[v, u]) - BG) <= 2
    cu, cv, _, _ = _centroid(img_b, *uv_b[1])
    assert math.hypot(cu - uv_b[1][0], cv - uv_b[1][1]) < 0.3


def test_outside_the_annulus_is_black_and_inside_is_scene(marker_scene):
    cam = MirrorCamera.from_yaml(CAMERAS / "sim_paraboloid_640.yaml")
    plain = Scene.from_config({"texture": {"kind": "flat", "value": BG}, "room": ROOM})
    img = OmniRenderer(cam, plain).render((0.2, 0.1, 1.0))
    vv, uu = np.mgrid[0:480, 0:640]
    r = np.hypot(uu - cam.cx, vv - cam.cy)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert np.all(img[(r < cam.r_min) | (r > cam.r_max)] == 0)
    inside = img[(r >= cam.r_min) & (r <= cam.r_max)]
    assert np.all(np.abs(inside.astype(int) - BG) <= 1)


@settings(max_examples=60)
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.005, 0.08))
def test_paraboloid_reflection_law_and_single_viewpoint(xn, yn, a):
    pts, d = reflect_off_paraboloid(np.array([a * xn]), np.array([a * yn]), a)
    p, d = pts[0], d[0]
    assert abs(p[2] + a / 2 - (p[0] ** 2 + p[1] ** 2) / (2 * a)) < 1e-12  # on the mirror
    n = np.array([p[0] / a, p[1] / a, -1.0])
    n /= np.linalg.norm(n)
    d0 = np.array([0.0, 0.0, 1.0])
    assert abs(np.linalg.norm(d) - 1) < 1e-12
    assert abs(d @ n + d0 @ n) < 1e-12  # angle of incidence = angle of reflection
    assert abs(np.cross(d0, n) @ d) < 1e-12  # in the plane of incidence
    # the reflected ray leaves the mirror along the line from the focus (single viewpoint) ...
    assert np.linalg.norm(np.cross(p, d)) < 1e-12 * max(1.0, np.linalg.norm(p))
    assert p @ d > 0
    # ... and the mirror point is where the focus ray meets the paraboloid: |p| = a / (1 - Z)
    assert abs(np.linalg.norm(p) - a / (1 - d[2])) < 1e-9 * max(1.0, np.linalg.norm(p))
    # the image point is gamma * (X, Y) / (1 - Z) with gamma = f a (here f = 1 / a: normalised units)
    assert abs(xn - d[0] / (1 - d[2])) < 1e-9 * max(1, abs(xn)) and abs(yn - d[1] / (1 - d[2])) < 1e-9 * max(
        1, abs(yn)
    )


def test_renderer_reports_a_central_camera():
    plain = Scene.from_config({"texture": "flat", "room": ROOM})
    assert OmniRenderer(CAMERAS / "sim_paraboloid_1280.yaml", plain).central_error < 1e-12


def test_horizon_is_the_circle_of_radius_fx_and_up_is_outside():
    """Convention pin: a level ray lands at radius fx (xi = 1); rays above the horizon land outside it;
    the robot's forward direction is +u and its left is -v (mounting yaw 0)."""
    plain = Scene.from_config({"texture": "flat", "room": ROOM})
    r = OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", plain)
    pts = [(3.0, 0.0, 0.5), (0.0, 3.0, 0.5), (3.0, 0.0, 1.5), (3.0, 0.0, 0.0)]
    uv, vis = r.project_points((0.0, 0.0, 0.0), pts)
    assert vis.all()
    np.testing.assert_allclose(uv[0], (319.5 + 150.0, 239.5), atol=1e-9)
    np.testing.assert_allclose(uv[1], (319.5, 239.5 - 150.0), atol=1e-9)
    assert uv[2][0] - 319.5 > 150 > uv[3][0] - 319.5


def test_camera_yaml_errors_name_the_file_and_field(tmp_path):
    base = yaml.safe_load((CAMERAS / "sim_paraboloid_640.yaml").read_text())
    cases = [
        ({**base, "xi": 0.8}, "'xi'"),
        ({k: v for k, v in base.items() if k != "fx"}, "'fx'"),
        ({**base, "fy": "wide"}, "'fy'"),
        ({**base, "valid_annulus": {"r_min": 300, "r_max": 200}}, "valid_annulus"),
        ({**base, "mounting": {"yaw": 0.0}}, "mounting.height"),
        ({**base, "distortion": [0.1]}, "distortion"),
        ({**base, "model": "pinhole"}, "'model'"),
    ]
    for i, (d, field) in enumerate(cases):
        p = tmp_path / f"cam{i}.yaml"
        p.write_text(yaml.safe_dump(d))
        with pytest.raises(CameraConfigError) as exc:
            MirrorCamera.from_yaml(p)
        assert str(p) in str(exc.value) and field in str(exc.value)
    plain = Scene.from_config({"texture": "flat", "room": {"x": [-1, 1], "y": [-1, 1], "height": 0.4}})
    with pytest.raises(CameraConfigError, match="mounting.height"):
        OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", plain)


def test_pose_outside_the_room_or_in_an_object_is_refused(marker_scene):
    r = OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", marker_scene)
    for pose in [(5.0, 0.0, 0.0), (1.9, -2.1, 0.0), (-2.0, 2.0, 1.0), (float("nan"), 0.0, 0.0)]:
        with pytest.raises(ValueError, match="pose"):
            r.render(pose)


def test_azimuth_windows_change_nothing():
    """Objects are intersected only over the rays inside their azimuth window: the image is the same
    as when every ray is tested against every object."""
    from sim_hw.scenario import load_scenario

    sc = load_scenario("paper_section6")
    r = OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", sc.scene())
    brute = r.for_scene(r.scene)
    brute._windows = lambda obj, ox, oy, theta: [(0, brute._n)]
    # close to a crate's corner, to a pillar, under nothing in particular; then random poses
    for pose in [(5.55, 4.95, 0.3), (4.0, 6.7, 1.0), (-7.1, -1.6, -2.0)]:
        assert np.array_equal(r.render(pose), brute.render(pose)), pose
    rng = np.random.default_rng(1)
    n = 0
    while n < 6:
        pose = (rng.uniform(-7.5, 7.5), rng.uniform(-7.5, 7.5), rng.uniform(-np.pi, np.pi))
        if not r.scene.contains_free(pose[0], pose[1], 0.05):
            continue
        assert np.array_equal(r.render(pose), brute.render(pose)), pose
        n += 1


def test_camera_yaml_with_huge_or_non_finite_numbers_is_refused(tmp_path):
    base = yaml.safe_load((CAMERAS / "sim_paraboloid_640.yaml").read_text())
    for i, (key, value) in enumerate(
        [
            ("fx", 10**400),
            ("cy", float("inf")),
            ("width", 10**9),
            ("distortion", [0, 0, 10**400, 0]),
            ("distortion", [0, float("nan"), 0, 0]),
        ]
    ):
        p = tmp_path / f"c{i}.yaml"
        p.write_text(yaml.safe_dump({**base, key: value}))
        with pytest.raises(CameraConfigError, match=f"{p}: field '{key}'"):
            MirrorCamera.from_yaml(p)
    p = tmp_path / "bytes.yaml"
    p.write_bytes(b"\x80\xff" + (CAMERAS / "sim_paraboloid_640.yaml").read_bytes())
    with pytest.raises(CameraConfigError, match="cannot read"):
        MirrorCamera.from_yaml(p)
