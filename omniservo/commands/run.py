"""``omniservo run --config FILE``: the servo on a real robot — camera, vision, controller, driver, recorder.

The launch file (``config/launch/robot.yaml``) names the base configuration and its port, the camera, the
goal folder, the controller (and optional vision) configuration; paths are relative to the launch file.
The run shows a live progress line, stops when the controller is done (or on Ctrl-C, or when a process
fails: the driver first, so the base is stopped before anything else), prints a summary and the paths of
the log and the report.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

KEYS = {
    "base": str,
    "port": (str, type(None)),
    "camera": (str, int),
    "goal": str,
    "controller": str,
    "vision": (str, type(None)),
    "cmd_timeout": (int, float),
    "timeout": (int, float),
    "out": str,
}
REQUIRED = ("base", "camera", "goal")


class LaunchError(ValueError):
    """A launch file is malformed; the message names the file and the field."""


def load_launch(path: str | Path) -> dict:
    import yaml

    from robot_driver.safe_yaml import load_yaml

    p = Path(path)
    try:
        data = load_yaml(p)
    except OSError as e:
        raise LaunchError(f"{p}: cannot read: {e.strerror}") from e
    except yaml.YAMLError as e:
        raise LaunchError(f"{p}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise LaunchError(f"{p}: expected a mapping of launch fields ({', '.join(KEYS)})")
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise LaunchError(f"{p}: unknown field(s) {', '.join(unknown)}; known: {', '.join(KEYS)}")
    for k in REQUIRED:
        if data.get(k) in (None, ""):
            raise LaunchError(f"{p}: field {k!r} is missing")
    for k, v in data.items():
        if not isinstance(v, KEYS[k]) or isinstance(v, bool):
            raise LaunchError(f"{p}: field {k!r}: unexpected value {v!r}")
    out = {
        "port": None,
        "controller": "robust",
        "vision": None,
        "cmd_timeout": 0.5,
        "timeout": 300.0,
        "out": "runs",
        **data,
    }

    def rel(v):
        q = Path(str(v)).expanduser()
        return str(q if q.is_absolute() else (p.parent / q))

    out["goal"] = rel(out["goal"])
    out["out"] = rel(out["out"])
    if out["vision"]:
        out["vision"] = rel(out["vision"])
    if (
        isinstance(out["camera"], str)
        and not out["camera"].startswith("/dev/")
        and not out["camera"].isdigit()
    ):
        out["camera"] = rel(out["camera"])
    for k in ("base", "controller"):
        cand = p.parent / str(out[k])
        if cand.is_file():
            out[k] = str(cand)
    if not Path(out["goal"]).is_dir():
        raise LaunchError(f"{p}: field 'goal': {out['goal']} is not a goal folder")
    if not out["cmd_timeout"] > 0 or not out["timeout"] > 0:
        raise LaunchError(f"{p}: fields 'cmd_timeout' and 'timeout' must be > 0 s")
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="the servo on a real robot (processes from a launch file)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--config", required=True, help="launch file (see config/launch/robot.yaml)")
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from omniservo import messages as M
    from omniservo.bus import new_run_id
    from omniservo.launcher import Launcher, ProcSpec
    from omniservo.paths import resolve_config

    try:
        cfg = load_launch(args.config)
        base_cfg = resolve_config(cfg["base"], "bases")
        ctrl_cfg = resolve_config(cfg["controller"], "controller")
    except (LaunchError, FileNotFoundError) as e:
        print(f"omniservo run: {e}", file=sys.stderr)
        return 2
    run_id = new_run_id()
    run_dir = Path(cfg["out"]) / run_id
    goal = Path(cfg["goal"])
    rec = [
        "--out",
        str(run_dir / "run.mcap"),
        "--meta",
        f"base={base_cfg.name}",
        "--meta",
        "mode=robot",
        "--attach",
        f"launch.yaml={args.config}",
        "--attach",
        f"base.yaml={base_cfg}",
        "--attach",
        f"controller.yaml={ctrl_cfg}",
        "--attach",
        f"camera.yaml={goal / 'camera.yaml'}",
        "--attach",
        f"goal.png={goal / 'image.png'}",
    ]
    vision = ["--goal", str(goal)] + (["--config", cfg["vision"]] if cfg["vision"] else [])
    driver = ["--base", str(base_cfg), "--cmd-timeout", str(cfg["cmd_timeout"])]
    if cfg["port"]:
        driver += ["--port", cfg["port"]]
    specs = [
        ProcSpec("recorder", "omniservo.nodes.recorder_node", rec),
        ProcSpec("camera", "omniservo.nodes.camera_node", ["--source", str(cfg["camera"])]),
        ProcSpec("vision", "omniservo.nodes.vision_node", vision),
        ProcSpec(
            "controller",
            "omniservo.nodes.controller_node",
            ["--config", str(ctrl_cfg), "--base-config", str(base_cfg)],
        ),
        ProcSpec("driver", "omniservo.nodes.driver_node", driver),
    ]
    state = {"phase": "-", "y1": math.nan, "y2": math.nan, "s": math.nan, "d_hat": math.nan, "done": None}

    def on_state(_t, m):
        state.update(phase=m.phase, y1=m.y1, y2=m.y2, s=m.s, d_hat=m.d_hat)
        if m.phase == "done" and state["done"] is None:
            state["done"] = time.monotonic()

    print(f"omniservo run: run {run_id}, folder {run_dir}", file=sys.stderr)
    outcome, failure = "", None
    t0 = time.monotonic()
    with Launcher(run_id, run_dir) as la:
        la.bus.subscribe_messages("controller/state", on_state)
        try:
            failure = la.start_all(specs)
            while failure is None:
                failure = la.check()
                if state["done"] is not None and time.monotonic() - state["done"] > 1.0:
                    outcome = "done"
                    break
                if time.monotonic() - t0 > cfg["timeout"]:
                    outcome = f"timeout after {cfg['timeout']:g} s"
                    break
                sys.stderr.write(
                    f"\r[{time.monotonic() - t0:6.1f} s] {state['phase']:<7} y1 {state['y1']:+.3f} "
                    f"y2 {state['y2']:+.3f} s {state['s']:+.4f} d̂ {state['d_hat']:.2f}\x1b[K"
                )
                sys.stderr.flush()
                time.sleep(0.2)
        except KeyboardInterrupt:
            outcome = "interrupted (Ctrl-C)"
        finally:
            lines = la.stop(str(failure) if failure else outcome)
        frames = int(la.counter("vision", "frames_processed"))
        dropped = int(la.counter("vision", "frames_dropped"))
        sent = int(la.counter("driver", "commands_sent"))
    sys.stderr.write("\n")
    for ln in lines:
        print(f"  {ln}", file=sys.stderr)
    if failure is not None:
        print(
            f"omniservo run: FAILED: {failure}\n  " + failure.log_tail.replace("\n", "\n  "), file=sys.stderr
        )
    report = "-"
    if not args.no_report and (run_dir / "run.mcap").exists():
        try:
            from omniservo.report import make_report

            report = str(make_report(run_dir / "run.mcap", run_dir / "report"))
        except Exception as e:  # the run's summary stands without the pictures
            report = f"not made: {type(e).__name__}: {e}"
    rows = [
        ("result", outcome or str(failure)),
        ("phase", state["phase"]),
        ("time", f"{time.monotonic() - t0:.1f} s"),
        ("frames", f"{frames} processed, {dropped} dropped"),
        ("commands sent", str(sent)),
        ("log", str(run_dir / "run.mcap")),
        ("report", report),
    ]
    for k, v in rows:
        print(f"{k:<14} {v}")
    del M
    return 0 if outcome == "done" else 1
