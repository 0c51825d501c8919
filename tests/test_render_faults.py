"""Camera faults (dropped, black, frozen frames), image effects (noise, blur, exposure) and the
``sim camera`` command."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_hw.camera_faults import CameraFaultConfig, CameraFaultInjector
from sim_hw.omnicam import OmniRenderer
from sim_hw.render_cli import register_camera
from sim_hw.scene import Scene

CAMERAS = Path(__file__).resolve().parent.parent / "config" / "cameras"
ROOM = {"x": [-3.0, 3.0], "y": [-3.0, 3.0], "height": 2.8}


def frames(n):
    return [np.full((4, 5), i % 250 + 1, np.uint8) for i in range(n)]


def test_scheduled_faults_hit_exactly_their_windows():
    cfg = {
        "schedule": [
            {"kind": "freeze", "start": 1.0, "end": 1.5},
            {"kind": "black", "start": 2.0, "end": 2.2},
            {"kind": "drop", "start": 3.0, "end": 3.3},
        ]
    }
    inj = CameraFaultInjector(cfg)
    out = []
    for i, f in enumerate(frames(40)):
        t = i * 0.1
        out.append((t, f, *inj.apply(f, t)))
    for t, f, g, kind in out:
        if 1.0 <= t < 1.5 - 1e-9:
            assert kind == "freeze" and np.array_equal(g, out[9][1])  # the last frame before the freeze
        elif 2.0 - 1e-9 <= t < 2.2 - 1e-9:
            assert kind == "black" and g.shape == f.shape and not g.any()
        elif 3.0 - 1e-9 <= t < 3.3 - 1e-9:
            assert kind == "drop" and g is None
        else:
            assert kind is None and g is f
    assert inj.counts == {"freeze": 5, "black": 2, "drop": 3}


def test_random_faults_have_their_rates_and_are_deterministic():
    cfg = {"drop_rate": 0.1, "black_rate": 0.05, "freeze_rate": 0.02, "freeze_frames": 4, "seed": 9}
    runs = []
    for _ in range(2):
        inj = CameraFaultInjector(cfg)
        runs.append([inj.apply(f, i / 15)[1] for i, f in enumerate(frames(3000))])
    assert runs[0] == runs[1]
    kinds = runs[0]
    assert 230 < kinds.count("drop") < 380
    assert 100 < kinds.count("black") < 200
    assert 150 < kinds.count("freeze") < 400  # episodes of 4 frames
    inj = CameraFaultInjector({**cfg, "seed": 10})
    assert [inj.apply(f, i / 15)[1] for i, f in enumerate(frames(3000))] != kinds


def test_a_random_freeze_repeats_the_last_good_frame_for_its_length():
    inj = CameraFaultInjector(CameraFaultConfig(freeze_rate=1.0, freeze_frames=3))
    fs = frames(8)
    got = [inj.apply(f, 0.0) for f in fs]
    assert got[0][1] is None  # nothing to freeze on yet
    assert all(k == "freeze" and np.array_equal(g, fs[0]) for g, k in got[1:])


@pytest.mark.parametrize(
    "cfg,field",
    [
        ({"drop_rate": -0.1}, "drop_rate"),
        ({"black_rate": "x"}, "black_rate"),
        ({"freeze_frames": 0}, "freeze_frames"),
        ({"schedule": [{"kind": "melt", "start": 0, "end": 1}]}, "schedule[0].kind"),
        ({"schedule": [{"kind": "drop", "start": 2, "end": 1}]}, "schedule[0]"),
        ({"jitter": 1}, "unknown key"),
    ],
)
def test_fault_config_errors(cfg, field):
    with pytest.raises(ValueError) as exc:
        CameraFaultConfig.from_dict(cfg, source="run.yaml")
    assert "run.yaml" in str(exc.value) and field in str(exc.value)


@pytest.fixture(scope="module")
def textured():
    return OmniRenderer(CAMERAS / "sim_paraboloid_640.yaml", Scene.from_config({"seed": 2, "room": ROOM}))


def test_noise_blur_exposure_are_what_was_asked_and_deterministic(textured):
    pose = (0.4, -0.3, 1.0)
    clean = textured.render(pose)
    mask = textured.valid_mask
    noisy_r = textured.__class__(textured.camera, textured.scene, noise_std=4.0, seed=7)
    a, b, c = noisy_r.render(pose, 3), noisy_r.render(pose, 3), noisy_r.render(pose, 4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    diff = a.astype(float) - clean
    mid = mask & (clean > 20) & (clean < 235)
    assert diff[mid].std() == pytest.approx(4.0, rel=0.05) and abs(diff[mid].mean()) < 0.1
    assert np.all(a[~mask] == 0)
    dark = textured.__class__(textured.camera, textured.scene, exposure=0.5).render(pose)
    assert dark[mask].mean() == pytest.approx(clean[mask].mean() * 0.5, rel=0.02)
    blurred = textured.__class__(textured.camera, textured.scene, blur_sigma=1.5).render(pose)
    lap = [
        cv2.Laplacian(im, cv2.CV_64F)[mask & (np.hypot(*np.mgrid[-239.5:240.5, -319.5:320.5]) < 200)].std()
        for im in (clean, blurred)
    ]
    assert lap[1] < 0.5 * lap[0]
    jit = textured.__class__(textured.camera, textured.scene, exposure_jitter=0.1, seed=1)
    means = [jit.render(pose, k)[mask].mean() for k in range(4)]
    assert len(set(np.round(means, 3))) == 4 and jit.render(pose, 2)[mask].mean() == means[2]
    assert textured.render(pose, bgr=True).shape == (480, 640, 3)


def test_bad_effect_parameters_are_refused(textured):
    for kw in ({"noise_std": -1.0}, {"blur_sigma": float("nan")}, {"exposure": 0.0}, {"seed": -3}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            OmniRenderer(textured.camera, textured.scene, **kw)


def _cli():
    parser = argparse.ArgumentParser(prog="omniservo sim")
    register_camera(parser.add_subparsers(dest="what"))
    return parser


def test_sim_camera_command_writes_the_frame(tmp_path, capsys):
    out = tmp_path / "frame.png"
    args = _cli().parse_args(
        [
            "camera",
            "--pose",
            "1.0",
            "-0.5",
            "pi/3",
            "--out",
            str(out),
            "--scenario",
            "close_start",
            "--noise",
            "2",
            "--landmarks",
        ]
    )
    assert args.func(args) == 0
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    msg = capsys.readouterr().out
    assert "640x480" in msg and "close_start" in msg and str(out) in msg


def test_sim_camera_command_fails_clearly(tmp_path, capsys):
    cli = _cli()
    cases = [
        (["--pose", "20", "0", "0", "--out", str(tmp_path / "a.png")], "outside the room"),
        (["--pose", "0", "zero", "0", "--out", str(tmp_path / "a.png")], "--pose[1]"),
        (
            ["--pose", "0", "0", "0", "--out", str(tmp_path / "a.png"), "--camera", "nope"],
            "no cameras configuration",
        ),
        (["--pose", "0", "0", "0", "--out", str(tmp_path / "no" / "a.png")], "does not exist"),
    ]
    for argv, msg in cases:
        args = cli.parse_args(["camera", "--scenario", "close_start", *argv])
        assert args.func(args) == 2
        assert msg in capsys.readouterr().err


def test_omniservo_sim_camera_end_to_end(tmp_path, capsys):
    from omniservo.cli import main

    out = tmp_path / "neg.png"
    argv = [
        "sim",
        "camera",
        "--pose",
        "-1.0",
        "0.5",
        "(-pi/2)",
        "--out",
        str(out),
        "--scenario",
        "close_start",
    ]
    assert main(argv) == 0
    assert "theta=-1.5708 rad" in capsys.readouterr().out
    assert cv2.imread(str(out), cv2.IMREAD_GRAYSCALE).shape == (480, 640)
