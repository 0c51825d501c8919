"""The scene: configuration errors, deterministic non-repeating textures, corners in rendered frames,
landmark points on the surfaces."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_hw.omnicam import OmniRenderer
from sim_hw.scenario import load_scenario
from sim_hw.scene import Scene, SceneConfigError

CAMERAS = Path(__file__).resolve().parent.parent / "config" / "cameras"
ROOM = {"x": [-3.0, 3.0], "y": [-2.0, 2.5], "height": 2.8}


def small(**extra):
    cfg = {
        "seed": 5,
        "texel": 0.01,
        "room": ROOM,
        "boxes": [{"x": [1.0, 1.6], "y": [-1.0, -0.4], "z": [0.0, 0.7]}],
        "cylinders": [{"centre": [-1.5, 1.2], "radius": 0.2, "z": [0.0, 2.8]}],
    }
    cfg.update(extra)
    return cfg


@pytest.mark.parametrize(
    "patch,field",
    [
        ({"room": {"x": [3, -3], "y": [-2, 2], "height": 2.8}}, "scene.room.x"),
        ({"room": {"x": [-3, 3], "y": [-2, 2]}}, "scene.room.height"),
        ({"boxes": [{"x": [1, 2], "y": [0, 1]}]}, "scene.boxes[0].z"),
        ({"boxes": [{"x": [1, 2], "y": [0, 1], "z": [0, 1], "colour": 3}]}, "scene.boxes[0]"),
        ({"cylinders": [{"centre": [0, 0], "radius": -1, "z": [0, 1]}]}, "scene.cylinders[0].radius"),
        ({"posters": [{"wall": "up", "centre": [0, 1], "size": [1, 1]}]}, "scene.posters[0].wall"),
        ({"markers": [{"point": [0, 0]}]}, "scene.markers[0].point"),
        ({"texel": 0.0}, "scene.texel"),
        ({"seed": -1}, "scene.seed"),
        ({"texture": "stripes"}, "scene.texture"),
        ({"landmarks": {"count": 2.5}}, "scene.landmarks.count"),
        ({"walls": 4}, "unknown key"),
    ],
)
def test_config_errors_name_the_source_and_field(patch, field):
    with pytest.raises(SceneConfigError) as exc:
        Scene.from_config(small(**patch), source="my_scene.yaml")
    assert "my_scene.yaml" in str(exc.value) and field in str(exc.value)


def test_objects_outside_the_room_and_stray_markers_are_refused():
    with pytest.raises(SceneConfigError, match="not inside the room"):
        Scene.from_config(small(boxes=[{"x": [2.5, 3.5], "y": [0, 1], "z": [0, 1]}]))
    with pytest.raises(SceneConfigError, match="lies on no surface"):
        Scene.from_config(small(markers=[{"point": [0.0, 0.0, 1.0]}]))


def test_textures_are_deterministic_in_the_seed():
    a, b, c = Scene.from_config(small()), Scene.from_config(small()), Scene.from_config(small(seed=6))
    assert np.array_equal(a.atlas, b.atlas)
    assert np.mean(a.atlas != c.atlas) > 0.5


def test_textures_do_not_repeat():
    """No tiling: a 48-texel patch of a wall matches nowhere else on any surface (normalised
    cross-correlation below 0.98 everywhere, typically below 0.85)."""
    sc = Scene.from_config(small())
    walls = sc.regions["walls"].image
    others = [sc.regions[n].image for n in ("floor", "ceiling", "box0.side", "cyl0.side")]
    rng = np.random.default_rng(0)
    best = []
    for _ in range(12):
        r = int(rng.integers(0, walls.shape[0] - 48))
        c = int(rng.integers(0, walls.shape[1] - 48))
        tpl = walls[r : r + 48, c : c + 48]
        ncc = cv2.matchTemplate(walls, tpl, cv2.TM_CCOEFF_NORMED)
        assert ncc[r, c] > 0.999
        ncc[max(0, r - 24) : r + 25, max(0, c - 24) : c + 25] = -1  # the patch itself and its overlaps
        best.append(
            max([ncc.max()] + [cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED).max() for img in others])
        )
    assert max(best) < 0.98 and np.median(best) < 0.85, best


def test_rendered_frames_are_rich_in_corners_all_around():
    sc = load_scenario("paper_section6")
    img = OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", sc.scene()).render(sc.start)
    corners = cv2.goodFeaturesToTrack(img, maxCorners=2000, qualityLevel=0.01, minDistance=5).reshape(-1, 2)
    assert len(corners) > 400
    az = np.arctan2(corners[:, 1] - 239.5, corners[:, 0] - 319.5)
    counts = np.histogram(az, bins=12, range=(-math.pi, math.pi))[0]
    assert counts.min() >= 15, counts  # no blind sector


def test_posters_are_high_contrast_rectangles_on_their_wall():
    sc = Scene.from_config(small(posters=[{"wall": "north", "centre": [0.0, 1.4], "size": [0.8, 0.6]}]))
    reg = sc.regions["walls"]
    s = sc._wall_s("north", 0.0)
    c0, r0 = int(round((s - 0.4) / sc.texel)), int(round((2.8 - 1.7) / sc.texel))
    patch = reg.image[r0 : r0 + 60, c0 : c0 + 80]
    assert patch[0].max() < 30 and patch[:, 0].max() < 30  # the black frame
    assert np.percentile(patch, 90) > 220  # the white field


def test_landmarks_lie_on_the_surfaces_and_are_deterministic():
    sc = Scene.from_config(small(landmarks={"count": 120}))
    again = Scene.from_config(small(landmarks={"count": 120}))
    assert sc.landmarks.shape == (120, 3)
    assert np.array_equal(sc.landmarks, again.landmarks)
    names = {sc.surface_coordinates(tuple(p))[0] for p in sc.landmarks}
    assert "walls" in names and any(n.startswith(("box", "cyl")) for n in names)
    pts = [[1.0, 2.5, 1.0], [-3.0, 0.0, 2.0]]
    assert np.array_equal(Scene.from_config(small(landmarks={"points": pts})).landmarks, np.array(pts))
    assert Scene.from_config(small()).landmarks.shape == (0, 3)


def test_visible_landmarks_project_inside_the_annulus():
    sc = Scene.from_config(small(landmarks={"count": 200}))
    r = OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", sc)
    uv, vis = r.project_points((0.0, 0.0, 0.3), sc.landmarks)
    assert 60 < vis.sum() < 200  # some are above the field of view or behind the box / pillar
    rr = np.hypot(uv[vis, 0] - 319.5, uv[vis, 1] - 239.5)
    assert rr.min() >= 30 and rr.max() <= 238


def test_free_floor():
    sc = Scene.from_config(small())
    assert sc.contains_free(0.0, 0.0, 0.5)
    assert not sc.contains_free(1.3, -0.7)  # in the box
    assert not sc.contains_free(-1.5, 1.35)  # in the pillar
    assert not sc.contains_free(2.9, 0.0, 0.2)  # too close to the wall


def test_huge_or_non_finite_numbers_are_refused():
    for patch, field in [
        ({"room": {"x": [-(10**400), 3], "y": [-2, 2], "height": 2.8}}, "scene.room.x"),
        ({"room": {"x": [-3, float("inf")], "y": [-2, 2], "height": 2.8}}, "scene.room.x"),
        ({"room": {"x": [-3, 3], "y": [-2, 2], "height": float("nan")}}, "scene.room.height"),
        ({"room": {"x": [-500, 500], "y": [-2, 2], "height": 2.8}}, "too large"),
        ({"cylinders": [{"centre": [0, 10**400], "radius": 0.2, "z": [0, 1]}]}, "scene.cylinders[0].centre"),
    ]:
        with pytest.raises(SceneConfigError, match=field.replace("[", r"\[")):
            Scene.from_config(small(**patch), source="s.yaml")


def test_geometry_only_scene_has_no_textures_and_cannot_be_rendered():
    geo = Scene.from_config(small(landmarks={"count": 50}), textures=False)
    assert geo.atlas is None and geo.landmarks.shape == (50, 3)
    assert geo.contains_free(0.0, 0.0) and not geo.contains_free(1.3, -0.7)
    with pytest.raises(ValueError, match="without textures"):
        OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", geo)


def test_painted_textures_are_kept_between_processes_and_equal_a_fresh_painting(tmp_path, monkeypatch):
    """The texture cache: the second build of a scene reads the first one's file (the same atlas bit for
    bit); another seed is another file; a damaged file is painted afresh and replaced; an empty
    OMNISERVO_CACHE switches the cache off."""
    from sim_hw import scene as scene_mod

    monkeypatch.setenv("OMNISERVO_CACHE", str(tmp_path))
    first = Scene.from_config(small())
    files = sorted((tmp_path / "scenes").glob("*.npz"))
    assert len(files) == 1
    painted = []
    real_paint = Scene._paint
    monkeypatch.setattr(Scene, "_paint", lambda self: (painted.append(1), real_paint(self))[1])
    again = Scene.from_config(small())
    assert not painted and np.array_equal(again.atlas, first.atlas)  # read, not painted
    Scene.from_config(small(seed=6))
    assert painted == [1] and len(list((tmp_path / "scenes").glob("*.npz"))) == 2
    good = files[0].read_bytes()
    files[0].write_bytes(b"not an npz file")
    damaged = Scene.from_config(small())
    assert painted == [1, 1] and np.array_equal(damaged.atlas, first.atlas)
    files[0].write_bytes(good[: len(good) // 2])  # cut short (a zip without its directory)
    Scene.from_config(small())
    assert painted == [1, 1, 1]
    assert files[0].stat().st_size > 1000  # written afresh
    monkeypatch.setenv("OMNISERVO_CACHE", "")
    assert scene_mod.texture_cache(first) is None
    Scene.from_config(small())
    assert painted == [1, 1, 1, 1]


def test_the_texture_cache_is_trimmed_the_files_used_longest_ago_first(tmp_path, monkeypatch):
    import os

    from sim_hw import scene as scene_mod

    monkeypatch.setenv("OMNISERVO_CACHE", str(tmp_path))
    first = Scene.from_config(small(seed=1))
    path = scene_mod.texture_cache(first)
    size = path.stat().st_size
    os.utime(path, (1.0, 1.0))  # long ago
    Scene.from_config(small(seed=2))
    monkeypatch.setattr(scene_mod, "TEXTURE_CACHE_MB", 1.5 * size / 1e6)  # room for one file and a half
    scene_mod._trim_cache(path.parent, scene_mod.TEXTURE_CACHE_MB)
    left = list((tmp_path / "scenes").glob("*.npz"))
    assert left == [scene_mod.texture_cache(Scene.from_config(small(seed=2)))]  # the older one went
