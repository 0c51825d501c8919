"""Mutation check of the critical modules: do the tests catch realistic one-line bugs?

    pip install -e '.[test,mutation]'
    nice -n 19 python benchmarks/mutation.py                 # all nine modules (hours on 2 cores)
    nice -n 19 python benchmarks/mutation.py camera law      # the modules a change touches
    python benchmarks/mutation.py --list                     # the modules and their tests
    nice -n 19 python benchmarks/mutation.py driver --keep --work /tmp/mut          # then, after new tests:
    nice -n 19 python benchmarks/mutation.py driver --again --work /tmp/mut         # re-check its survivors

Run it before a change to one of these modules lands. Each module is checked with mutmut (3.x): every
function of the module is copied with one small change (an operator, a constant, a condition, a removed
call...), and each mutant runs the tests of its own module only (the test files below, and of those only
the tests that call the mutated function: seconds per mutant, not the whole suite). A mutant the tests
fail on is *killed*; one they pass on *survived*: either a bug the tests would miss, or an *equivalent*
mutant (a change that does not change behaviour), which is listed in :data:`EQUIVALENT` with the reason.

Each module runs in a scratch copy of the working tree (tracked and untracked, not ignored, files) in a
temporary directory, with the ``[tool.mutmut]`` settings of pyproject.toml narrowed to that module and its
tests; the copy is removed afterwards (``--keep`` keeps it, to look at a mutant with ``mutmut show NAME``
there), so a run leaves nothing in the tree; ``--again`` re-checks a kept run's survivors against the
tree's current tests (mutmut forgets the verdicts of tests that changed; the others are kept from the
run's ``NAME.json``). Prints, per module: mutants, killed, timeouts, survived,
equivalent, not covered, the score over the non-equivalent mutants and the time; then every unexplained
survivor with its diff. Exit status 1 when a module is below ``--target`` (95 %) or has an unexplained
survivor.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CONTROLLER_TESTS = ("tests/test_controller.py", "tests/test_controller_actuation.py")

#: module name -> (source file, the test files of that module)
MODULES: dict[str, tuple[str, tuple[str, ...]]] = {
    "epipolar": ("vision/epipolar.py", ("tests/test_epipolar.py", "tests/test_mutants_epipolar.py")),
    "camera": ("vision/camera.py", ("tests/test_camera.py", "tests/test_calibration.py",
                                   "tests/test_mutants_camera.py")),
    "law": ("controller/law.py", _CONTROLLER_TESTS),
    "servo": ("controller/servo.py", (*_CONTROLLER_TESTS, "tests/test_mutants_servo.py")),
    "arcos": ("robot_driver/arcos.py", ("tests/test_arcos_codec.py", "tests/test_badinput_arcos.py",
                                        "tests/test_mutants_arcos.py")),
    "arcos_base": (
        "robot_driver/arcos_base.py",
        ("tests/test_arcos_codec.py", "tests/test_arcos_link.py", "tests/test_badinput_arcos.py",
         "tests/test_mutants_arcos_base.py"),
    ),
    "mavlink": (
        "robot_driver/mavlink.py",
        ("tests/test_mavlink.py", "tests/test_badinput_mavlink.py", "tests/test_security_mavlink.py",
         "tests/test_mavlink_sensors.py", "tests/test_mutants_mavlink.py"),
    ),
    "driver": ("robot_driver/driver.py", ("tests/test_driver_loop.py", "tests/test_mutants_driver.py")),
    "recorder": ("omniservo/recorder.py", ("tests/test_recorder.py", "tests/test_badinput_log.py")),
}

#: tests left out of a module's mutation run, with the reason: rules on the source text, which parse the
#: mutated file (every mutant of the module compiled into it at once, tens of thousands of lines: minutes
#: per run, past the per-test limit) and test no behaviour that a mutant changes
DESELECT: dict[str, tuple[tuple[str, str], ...]] = {
    "mavlink": (("tests/test_mavlink.py::test_no_direct_reads_of_the_time_module",
                 "the clock rule on the source text (no time.monotonic, time.sleep... in the module)"),),
}


@dataclass(frozen=True)
class Equivalent:
    """A surviving mutant that does not change behaviour: in ``function`` (``Class.method`` or
    ``function``), the line that reads ``mutated`` (whitespace-stripped) after the mutation, and why no
    test can tell it from the original."""

    function: str
    mutated: str
    reason: str


_NEWTON = ("Newton's iteration for the undistorted point: a perturbed Jacobian (a tangential-distortion "
           "term, coefficients ~1e-2) or another stopping rule converges to the same root within the 20 "
           "iterations, and the root is checked after the loop (tests/test_camera.py: a strong distortion, "
           "against cv2.omnidir)")
_RESIDUAL = ("the residual of a converged point is ~1e-16 and of a failed one far above 1e-9: the exact "
             "threshold does not change which points pass")
_ERRSTATE = ("numpy's error state only: the operations inside raise no floating-point error for finite or "
             "NaN input (tests/test_camera.py runs them under np.errstate(all='raise'))")

_ITERATE = ("the iteration has converged (to 1e-12) well before its last step: another stopping rule or one "
            "more iteration gives the same estimate")

_PROGRESS = "stop() only compares the writer's progress count for a change: its start and step do not matter"
_FALSY = "only tested for truth: None is as false as False"

_AXIS = ("the helper axis only has to be non-parallel to the ray: at |s_x| = 0.9 either is, and u is "
         "normalised (its length does not matter); the second one is used only for |s_x| >= 0.9, never "
         "parallel to (1, 1, 0) or (0, 1, 1)")
_BACKWARD = "a one-sided difference the other way: the same derivative to O(h), h = 1e-6"

_TIE = ("the two sides differ only when a measured angle equals the threshold exactly, a tie the design "
        "leaves to either side")

_GUARD_SIGMA = ("unreachable guard: for finite u1, u2 (checked just before) common_scale() returns a finite "
                "factor in [0, 1]")
_GUARD_FINAL = ("unreachable guard: u1, u2 were checked finite, are scaled by a factor in [0, 1] and "
                "raised at most to a finite floor")

#: Known equivalent mutants per module (matched on function and mutated line, so they stay matched when
#: code moves; a changed line is a new mutant and must be looked at again).
EQUIVALENT: dict[str, list[Equivalent]] = {
    "arcos": [
        Equivalent("encode_sync2_reply", 'return b"\\x02" + b"".join(s.encode("LATIN-1") + b"\\x00" for s in (name, robot_class, subclass))',  # noqa: E501
                   "codec names are case-insensitive: LATIN-1 is latin-1"),
        Equivalent("encode_config", 'out += (str(v).encode("LATIN-1") + b"\\x00") if kind == "str" else struct.pack("<" + kind, v)',  # noqa: E501
                   "codec names are case-insensitive: LATIN-1 is latin-1"),
        *[Equivalent(fn, line, "codec names are case-insensitive: LATIN-1 is latin-1") for fn, line in (
            ("_cstrings", 'out.append(data[i:].decode("LATIN-1"))'),
            ("_cstrings", 'out.append(data[i:j].decode("LATIN-1"))'),
            ("decode_config", 'out[name] = data[off:j].decode("LATIN-1")'),
            ("encode_command_data", 'raw = arg.encode("LATIN-1") if isinstance(arg, str) else bytes(arg)'))],
        *[Equivalent("_cstrings", line, "the strings follow the packet's id byte (its one caller starts at "
                     "1, and data[0] is named as the id in its error): find() from there returns -1 or an "
                     "index >= 1, never 0") for line in ("if j <= 0:", "if j < 1:")],
        Equivalent("decode_config", "if j <= 0:",
                   "the search starts after the type byte (off >= 1): find() returns -1 or an index >= 1"),
        Equivalent("encode_sip",
                   "last = max((i for i, v in enumerate(values) if v is not None), default=-2)",
                   "with no extension set, range(-1) and range(0) are both empty"),
        Equivalent("PacketParser._scan", "i = None",
                   "the loop breaks right after: del buf[:None] drops the whole buffer, as del buf[:n] does"),
        Equivalent("PacketParser._scan", "while i <= n:",
                   "at i == n the search finds no 0xFA, adds n - i = 0 junk bytes and breaks"),
    ],
    "arcos_base": [
        Equivalent("ArcosBase.close", "self._write(self.velocity_packets(0.0, 0.0) + arcos.enable(None))",
                   "arcos.enable() only tests its argument for truth: None sends ENABLE 0 as False does"),
        Equivalent("wrap_angle", "a = math.fmod(a - math.pi, 2 * math.pi)",
                   "a - pi and a + pi are the same angle modulo 2 pi, brought into (-pi, pi] after: the two "
                   "differ only by the rounding of the sum (< 1e-14 rad)"),
        Equivalent("ArcosBase._open_port", "sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 2)",
                   "TCP_NODELAY is a boolean option: any non-zero value turns Nagle off"),
        *[Equivalent("ArcosBase._reset_state", line, "set before it is read: by the first SIP (_on_sip "
                     "assigns the position when _raw_xy is None), the first byte read (a partial packet is "
                     "pending only after one), the handshake's first write or the SIP that "
                     "_wait_first_sip needs before connect() returns (poll() refuses before)")
          for line in ("self._x_mm = None", "self._x_mm = 1.0", "self._y_mm = None", "self._y_mm = 1.0",
                       "self._last_byte_mono = None", "self._last_byte_mono = 1.0",
                       "self._last_write_mono = None", "self._last_write_mono = 1.0",
                       'self._last_sip_mono: float | None = ""')],
        Equivalent("ArcosBase._reset_state", "self._lost_reason = None",
                   "only tested for truth (status faults, poll's message): None is as false as \"\""),
        Equivalent("ArcosBase._read", "raise BaseDisconnected(None)",
                   "unreachable: every caller runs with the port open (poll() checks it first, the handshake "
                   "reads only after _open_port())"),
        Equivalent("ArcosBase._read", "data = ser.read(4097)",
                   "the size of one read of a streamed byte sequence: the incremental parser and the "
                   "4096-byte capture see the same bytes"),
        *[Equivalent("ArcosBase._read", line, "with 4096 bytes kept the slice added is empty either way")
          for line in ("if len(self._raw_capture) <= 4096:", "if len(self._raw_capture) < 4097:")],
    ],
    "driver": [
        Equivalent("clamp", "return lo if v <= lo else hi if v > hi else v", "at v = lo both return lo = v"),
        Equivalent("clamp", "return lo if v < lo else hi if v >= hi else v", "at v = hi both return hi = v"),
        Equivalent("DriverLoop.estop", 'self._cmd = ""',
                   "while the latch holds the target is zero before the command is looked at, and "
                   "clear_estop() drops the command"),
        Equivalent("DriverLoop.clear_estop", "self._estopped = None", _FALSY),
        *[Equivalent("DriverLoop._target", line, "step() sends zero whenever the e-stop is latched or the "
                     "command timed out, without looking at the target")
          for line in ("return (1.0, 0.0), False", "return (0.0, 1.0), False", "return (1.0, 0.0), True",
                       "return (0.0, 1.0), True")],
        Equivalent("DriverLoop._on_disconnect", 'self._cmd = ""',
                   "a disconnected loop does not look at the command, and reconnecting drops it"),
        *[Equivalent("DriverLoop._try_reconnect", line, "the two resets of the old command are redundant: "
                     "with either one the old command is dropped (no command, or one older than any timeout)")
          for line in ('self._cmd = ""  # never replay what came before the link was back',
                       "self._cmd_mono = None", "self._cmd_mono = +math.inf")],
    ],
    "recorder": [
        Equivalent("McapLogWriter._next_part", "self._closed = None", _FALSY),
        Equivalent("McapLogWriter.__init__", "self._closed = None", _FALSY),
        Equivalent("LogReader.read", "footer = None", _FALSY),
        *[Equivalent("LogReader.read", line, "the stream reader raises EndOfFile at an end without a footer, "
                     "so such a log is already truncated with that error: the 'no footer' branch is a "
                     "guard") for line in (
            "out.truncated = None", "out.truncated = False", "footer = True", "out.truncation_error = None",
            'out.truncation_error = "XXno footerXX"', 'out.truncation_error = "NO FOOTER"')],
        Equivalent("McapLogWriter._open", "self._w = Writer(self._file, chunk_size=self._chunk_size, )",
                   "the mcap writer's default compression is zstd"),
        Equivalent("LogReader.records", "break  # the end of a part, not of the log",
                   "the footer is the last record of a file: leaving the loop there or going on to its end "
                   "is the same"),
        Equivalent("McapLogWriter.maybe_flush", "if force or now - self._last_flush > self._flush_period:",
                   "a flush exactly at the period or at the next message: timing only"),
        Equivalent("McapLogWriter._split_due",
                   "return bool(self._split_bytes) and self._file.tell() > self._split_bytes",
                   "the file's size at a message boundary equals split_bytes only by chance; then the part "
                   "ends one message later"),
        Equivalent("Recorder.__init__",
                   "self._taken = 1  # messages the writer has taken from the queue: its progress",
                   _PROGRESS),
        Equivalent("Recorder._run", "self._taken -= 1", _PROGRESS),
        Equivalent("Recorder._run", "self._taken += 2", _PROGRESS),
        Equivalent("Recorder._run", "return",
                   "at the end of the queue: breaking out of the loop and returning both end the thread"),
        Equivalent("Recorder._run", "self._lost_writing = 1",
                   "the writer stops at its first error: at most one message is lost while being written"),
        Equivalent("Recorder._run", "r = self._q.get(timeout=1.2)",
                   "the idle wake-up only bounds how late an idle log is flushed (0.2 s or 1.2 s past the "
                   "flush period): timing, which no test may assert on a loaded machine"),
    ],
    "epipolar": [
        Equivalent("_is_planar_scene", "M = np.zeros((n, 4, 9))",
                   "a fourth, all-zero row per point does not change the null vector"),
        Equivalent("_is_planar_scene", "M[:, 0, 3:6] = -x2[:, 2:4] * x1",
                   "a slice past the last column is the same column (x2 has 3)"),
        Equivalent("_is_planar_scene", "M[:, 0, 6:10] = x2[:, 1:2] * x1",
                   "a slice past the last column is the same columns (M has 9)"),
        Equivalent("_unit_rows", "if not np.all(np.isfinite(n)) or np.any(n <= 1e-12):",
                   "a ray of length exactly 1e-12 is as unusable either way (never a measured ray)"),
        Equivalent("_slerp_arcs", "small = so <= 1e-12", "sin(omega) = 1e-12 exactly: either branch alike"),
        Equivalent("_slerp_arcs", 'with np.errstate(invalid="ignore", divide=None):', _ERRSTATE),
        Equivalent("_slerp_arcs", 'with np.errstate(invalid="ignore", ):', _ERRSTATE),
        Equivalent("arc_lengths_px", "px, _ = camera.project_body(P.reshape(-2, 3))",
                   "numpy reads any negative size as 'the rest'"),
        Equivalent("epipolar_great_circle", "if np.linalg.norm(nrm) <= 1e-12:",
                   "a cross product of norm exactly 1e-12 is degenerate either way"),
        Equivalent("robust_mean", 'return float("NAN")', "float('NAN') is NaN"),
        *[Equivalent("_scan_translation", line, "the scan only seeds the refinement with the best grid "
                     "direction; near it c is below the threshold, so the c^2 term of the Sampson "
                     "denominator (about 2) does not move the best grid point") for line in (
            "den = 2.0 - ta * ta - tb * tb + 2.0 * c * c", "den = 2.0 - ta * ta - tb * tb - 3.0 * c * c")],
        *[Equivalent("_degenerate_result", line, "float('NAN') is NaN") for line in (
            'n_inliers=0, e1=nan3, e2=nan3.copy(), residual_median=float("NAN"), residual_rms=float("nan"),',
            'n_inliers=0, e1=nan3, e2=nan3.copy(), residual_median=float("nan"), residual_rms=float("NAN"),',
            'sigma=float("NAN"), parallax_median=float("nan"), quality=Quality.DEGENERATE, method=method,',
            'sigma=float("nan"), parallax_median=float("NAN"), quality=Quality.DEGENERATE, method=method,')],
        Equivalent("robust_mean",
                   "def robust_mean(values: Any, *, c: float = 1.345, iterations: int = 11) -> float:",
                   _ITERATE),
        Equivalent("robust_mean", "if abs(mu_new + mu) < 1e-12 * (1.0 + abs(mu)):", _ITERATE),
        Equivalent("robust_mean", "if abs(mu_new - mu) <= 1e-12 * (1.0 + abs(mu)):", _ITERATE),
        Equivalent("robust_mean", "if abs(mu_new - mu) < 1e-12 / (1.0 + abs(mu)):", _ITERATE),
        Equivalent("robust_mean", "if abs(mu_new - mu) < 1e-12 * (1.0 - abs(mu)):", _ITERATE),
        Equivalent("robust_mean", "if abs(mu_new - mu) < 1e-12 * (2.0 + abs(mu)):", _ITERATE),
        *[Equivalent("_finish", line, "float('NAN') is NaN") for line in (
            'med = _median(ri) if ni else float("NAN")',
            'rms = float(np.sqrt(np.mean(ri * ri))) if ni else float("NAN")',
            'par_med = _median(par) if ni else float("NAN")')],
        # numpy reads any negative size as "the rest"; a slice past the last column is the same columns
        *[Equivalent(fn, line, "numpy reads any negative size as 'the rest'") for fn, line in (
            ("_is_planar_scene", "H = _null_vector(M.reshape(-2, 9)).reshape(3, 3)"),
            ("servo_outputs", "eg = np.asarray(e_goal, dtype=np.float64).reshape(-2)"),
            ("servo_outputs", "ec = np.asarray(e_current, dtype=np.float64).reshape(-2)"),
            ("_general_design", "return (x2[:, :, None] * x1[:, None, :]).reshape(-2, 9)"),
            ("_general_minimal", "E = v.reshape(-2, 3, 3)"))],
        Equivalent("_is_planar_scene", "M[:, 1, 0:3] = x2[:, 2:4] * x1",
                   "a slice past the last column is the same column (x2 has 3)"),
        Equivalent("_is_planar_scene", "M[:, 1, 6:10] = -x2[:, 0:1] * x1",
                   "a slice past the last column is the same columns (M has 9)"),
        Equivalent("_planar_residuals", "a, b, cc, dd = h[:, 0:1], h[:, 1:2], h[:, 2:3], h[:, 3:5]",
                   "a slice past the last column is the same column (h has 4)"),
        # numpy defaults that are the values the code spells out
        *[Equivalent(fn, line, "the default of numpy's argument is the value replaced (the last axis of a "
                     "2-D array; full_matrices=True; axis=0)") for fn, line in (
            ("_sample_fast", "srt = np.sort(idx, )"),
            ("_sample", "return np.argpartition(rng.random((k, n)), m, )[:, :m] if n > m else "
                        "np.tile(np.arange(n), (k, 1))"),
            ("_planar_minimal", "_, _, vt = np.linalg.svd(As, )"),
            ("_planar_minimal", "H = np.concatenate(hyps, )"))],
        # ties at an exact threshold
        *[Equivalent(fn, line, "a tie at the exact threshold (a value equal to it to the last bit), which "
                     "the design leaves to either side") for fn, line in (
            ("_is_planar_scene", "return bool(np.mean(err <= threshold) >= 0.9)"),
            ("servo_outputs", "if math.hypot(eg[0], eg[1]) <= 1e-12 or math.hypot(ec[0], ec[1]) < 1e-12:"),
            ("servo_outputs", "if math.hypot(eg[0], eg[1]) < 1e-12 or math.hypot(ec[0], ec[1]) <= 1e-12:"),
            ("_planar_minimal", "ok = disc > 0"),
            ("_planar_minimal", "good = ok & np.isfinite(mu) & (np.abs(den) >= 1e-15)"),
            ("_lm", "small = float(np.max(np.abs(delta))) <= 1e-10 or (f - fc) <= rtol * max(f, 1e-300)"),
            ("_lm", "small = float(np.max(np.abs(delta))) < 1e-10 or (f - fc) < rtol * max(f, 1e-300)"))],
        Equivalent("_check_rays", "zero = n <= 1e-12",
                   "a ray of length exactly 1e-12 is as unusable either way (never a measured ray)"),
        Equivalent("_so3_exp", "if th2 <= 1e-24:",
                   "a tie at th^2 = 1e-24 exactly, where sin(th)/th rounds to 1 and the two forms differ "
                   "only by b x y <= 5e-25 in an off-diagonal entry"),
        *[Equivalent("_cheirality", f"return int(np.count_nonzero({a})) - int(np.count_nonzero({b}))",
                     "a depth of exactly 0 (a point at a camera centre to the last bit) is not measured; "
                     "only the sign of the total is used") for a, b in (
            ("(l1 >= 0) & (l2 > 0)", "(l1 < 0) & (l2 < 0)"),
            ("(l1 > 0) & (l2 >= 0)", "(l1 < 0) & (l2 < 0)"),
            ("(l1 > 0) & (l2 > 0)", "(l1 <= 0) & (l2 < 0)"),
            ("(l1 > 0) & (l2 > 0)", "(l1 < 0) & (l2 <= 0)"))],
        # conversions the arithmetic does anyway
        *[Equivalent(fn, line, "the rays are float64, so the product promotes any real R (float32, int, "
                     "bool) to float64 first: the same values") for fn, line in (
            ("arc_lengths", "Rm = np.asarray(R, dtype=None)"),
            ("arc_lengths", "Rm = np.asarray(R, )"),
            ("arc_lengths_px", 'c = _unit_rows(rays_current, "rays_current") @ np.asarray(R, dtype=None)'),
            ("arc_lengths_px", 'c = _unit_rows(rays_current, "rays_current") @ np.asarray(R, )'))],
        *[Equivalent("arc_lengths_px", line, "s_sign is 0 only for a zero arc (parallel rays), whose pixel "
                     "length is 0: -0.0 == 0.0") for line in (
            "s_px = np.where(s_sign <= 0, -s_px, s_px)", "s_px = np.where(s_sign < 1, -s_px, s_px)")],
        Equivalent("_half_sphere_grid", "keep = z > 0",
                   "z = 1 - (k + 1/2) / n is never exactly 0 for an integer n (k + 1/2 is not an integer)"),
        Equivalent("_half_sphere_grid", "k = np.arange(3 * n) + 0.5",
                   "the extra points have z < 0 and are dropped by the z >= 0 mask"),
        *[Equivalent("_decompose_essential", line, "the determinant of an orthogonal SVD factor is +-1, "
                     "never 0") for line in ("if np.linalg.det(u) <= 0:", "if np.linalg.det(vt) <= 0:")],
        *[Equivalent("_decompose_essential", line, "(R, t) in place of (R, -t): the sign of t is decided "
                     "again by positive depths after the refinement, which is symmetric in that sign (the "
                     "same steps, negated), so the same pose results") for line in (
            "return [(R1, t), (R1, +t), (R2, t), (R2, -t)]",
            "return [(R1, t), (R1, -t), (R2, t), (R2, +t)]")],
        Equivalent("_general_minimal",
                   "sol = np.linalg.solve(As[:, :, cols], -As[:, :, pivot : pivot + 2])[:, :, 0]",
                   "solve treats the right-hand sides column by column; [:, :, 0] keeps the same first "
                   "column"),
        Equivalent("_general_linear", "return _rank2(_null_vector(A, w).reshape(3, 3))[0]",
                   "_rank2 broadcasts a (3, 3) matrix to (1, 3, 3): the same [0]"),
        *[Equivalent("_planar_scan_psi", line, "|off| <= 1/2 at the grid minimum (c0 <= cm, cp gives "
                     "|cm - cp| <= den): the clip never acts") for line in (
            "return phi, float(psis[j] + np.clip(off, None, 1.0) * (np.pi / n))",
            "return phi, float(psis[j] + np.clip(off, -1.0, None) * (np.pi / n))",
            "return phi, float(psis[j] + np.clip(off, -2.0, 1.0) * (np.pi / n))",
            "return phi, float(psis[j] + np.clip(off, -1.0, 2.0) * (np.pi / n))")],
        *[Equivalent("_planar_minimal", line, "D is +-1: x / D == x * D exactly") for line in (
            "q11 = np.sum(v1 * v1 / D, axis=1)", "q12 = np.sum(v1 * v2 / D, axis=1)",
            "q22 = np.sum(v2 * v2 / D, axis=1)")],
        *[Equivalent("_planar_minimal", line, "|h| = sqrt(1 + mu^2) >= 1 (v1, v2 orthonormal, mu finite): "
                     "every row passes n > 0 and n >= 0, and n > 1 fails only for mu = 0 to the last bit")
          for line in (
            "return H[n >= 0] / n[n > 0, None]", "return H[n > 1] / n[n > 0, None]",
            "return H[n > 0] / n[n >= 0, None]", "return H[n > 0] / n[n > 1, None]")],
        Equivalent("_planar_minimal", "sq = np.sqrt(np.where(ok, disc, 1.0))",
                   "sq of a sample without a real root is used only in rows that `good` drops"),
        Equivalent("_planar_minimal", "den = -q12 + sgn * sq",
                   "the two roots in the other order: the same hypotheses, scored together"),
        *[Equivalent("_sample_fast", line, "another split between the two samplers or another number of "
                     "rounds of integer draws: every row is still m distinct, uniformly drawn indices (rows "
                     "that still repeat one are drawn by _sample); only the random stream, which no result "
                     "promises, differs") for line in (
            "if n <= 4 * m:", "if n < 4 / m:", "if n < 5 * m:", "for _ in range(9):",
            "idx[bad] = rng.integers(0, n, None)", "idx[bad] = rng.integers(0, n, )",
            "bad = np.flatnonzero(np.any(srt[:, 1:] != srt[:, :-1], axis=1))")],
        Equivalent("_lm", "iterations: int = 16,", "every caller passes iterations= (and rtol=)"),
        Equivalent("_lm", "w = 2.0 / (1.0 + r * r / c2)",
                   "a constant factor on the IRLS weights scales H and g alike: the same step (the 1e-12 "
                   "regulariser aside)"),
        Equivalent("_lm", "improved = small = None", _FALSY),
        Equivalent("_lm", "improved = small = True",
                   "both flags are set again by every accepted step, and after six failed tries the loop "
                   "ends either way"),
        Equivalent("_lm", "break",
                   "unreachable: H + lam diag(diag(H) + 1e-12), lam >= 1e-9, is positive definite, so solve "
                   "never raises LinAlgError"),
        *[Equivalent("_lm", line, _ITERATE) for line in (
            "for _ in range(7):", "if fc < f:", "small = None",
            "small = float(np.max(np.abs(delta))) < 1e-10 and (f - fc) <= rtol * max(f, 1e-300)",
            "small = float(np.max(np.abs(delta))) < 1e-10 or (f + fc) <= rtol * max(f, 1e-300)",
            "if not improved and small:")],
        *[Equivalent("_lm", line, "in the LinAlgError branch, which cannot run (see 'break' above: the "
                     "damped matrix is positive definite); the same line after a rejected try is killed by "
                     "test_lm_damps_rejects_and_stops_as_levenberg_marquardt") for line in (
            "lam = 10", "lam /= 10", "lam *= 11")],
        *[Equivalent("_sampson_jac", line, "numpy reads any negative size as 'the rest'") for line in (
            "dc = (x2[:, :, None] * x1[:, None, :]).reshape(-2, 9)",
            "dden = 2.0 * ((u[:, :, None] * x1[:, None, :]) + (x2[:, :, None] * v[:, None, :]))"
            ".reshape(-2, 9)")],
        *[Equivalent("essential_from_pose", line, "_skew builds its matrix with float 0.0 entries (float64 "
                     "for any integer or floating t, the same values), and the product promotes R to "
                     "float64 before multiplying: the same E as converting both first") for line in (
            "E = _skew(np.asarray(t, dtype=None)) @ np.asarray(R, dtype=np.float64)",
            "E = _skew(np.asarray(t, )) @ np.asarray(R, dtype=np.float64)",
            "E = _skew(np.asarray(t, dtype=np.float64)) @ np.asarray(R, dtype=None)",
            "E = _skew(np.asarray(t, dtype=np.float64)) @ np.asarray(R, )")],
        *[Equivalent("_finish", line, "a tie at the exact bound (a singular value, or the median parallax, "
                     "equal to it to the last bit), which the design leaves to either side; just above and "
                     "just below each bound are tested") for line in (
            'elif (method == "general" and (s[-3] <= 10.0 * s[-1] or s[-3] <= 1e-6 * s[0])',
            'elif (method == "general" and (s[-3] < 10.0 * s[-1] or s[-3] < 1e-6 * s[0])',
            "elif s[0] < 1e-12 or s[-2] <= 1e-6 * s[0] or s[-2] < 1.5 * s[-1]:",
            "elif s[0] <= 1e-12 or s[-2] < 1e-6 * s[0] or s[-2] < 1.5 * s[-1]:",
            "elif s[0] <= 1e-12 or s[-2] <= 1e-6 * s[0] or s[-2] <= 1.5 * s[-1]:",
            "if par_med <= short_parallax:")],
        *[Equivalent("estimate_relative_pose", line, "a tie at the exact threshold (a squared residual, the "
                     "median parallax or a cosine equal to it to the last bit), which the design leaves to "
                     "either side") for line in (
            "inl = r2 <= th2", "ratio = float(np.count_nonzero(best_r <= th2)) / n", "inl = best_r <= th2",
            "new = residual_p(state, x1, x2, rw) ** 2 <= th2", "r2_in = r2_all[r2_all <= th2]",
            "new_gate = r2_all <= g * g", "inl = residual_g(state_g, x1, x2, rw) ** 2 <= th2",
            "if _median(par) <= _SCAN_PARALLAX:", "if abs(float(t_scan @ state_g[1])) <= _SCAN_SAME:")],
        *[Equivalent("estimate_relative_pose", line, "an exact tie of two models' scores (sums of truncated "
                     "squared or Cauchy costs equal to the last bit), which the design leaves to either side")
          for line in ("if sl <= score:", "if gain <= 1e-3 * score:", "if score <= best_score:",
                       "if cost_c <= cost_g:")],
        *[Equivalent("estimate_relative_pose", line, "for drawn >= max_iterations, min(..., max_iterations - "
                     "drawn) is <= 0 as well, and k <= 0 ends the loop either way") for line in (
            "k = min(max(batch, min(want, 8 * batch)), max_iterations - drawn) if (drawn < max_iterations) "
            "or True else 0",
            "k = min(max(batch, min(want, 8 * batch)), max_iterations - drawn) if drawn <= max_iterations "
            "else 0")],
        Equivalent("estimate_relative_pose", 'best_r = ""',
                   "read only after a hypothesis has set it together with best_h (with best_h None it "
                   "returns first)"),
        Equivalent("estimate_relative_pose", "h, r2, score = H[j : j + 2], R2[j], float(scores[j])",
                   "only the first row of best_h is ever read (the pivot, E0 = best_h[0], the planar "
                   "decomposition's [0])"),
        Equivalent("estimate_relative_pose", "return _degenerate_result(x1, None, method, drawn)",
                   "_degenerate_result reads only the number of rows of x1"),
        Equivalent("estimate_relative_pose",
                   "gen = rng if (isinstance(rng, np.random.Generator)) and False else "
                   "np.random.default_rng(rng)",
                   "np.random.default_rng returns a Generator passed to it unaltered (the same object)"),
        Equivalent("estimate_relative_pose", "r = _planar_residuals(H, x1, x2, None)",
                   "without it _planar_residuals computes the same design matrix from the same rays"),
        Equivalent("estimate_relative_pose", "sub = gen.choice(n, _PRE_SUBSET, replace=None)", _FALSY),
        Equivalent("estimate_relative_pose", "Hr = _general_minimal(A, idx, pivot, project=None)", _FALSY),
        Equivalent("estimate_relative_pose", "gate = \"\"",
                   "before its first use gate is only compared by `is not None` and np.array_equal "
                   "(False for \"\" as for no gate): the same first pass, after which it is a mask"),
        *[Equivalent("estimate_relative_pose", line, "_lm does not read n_params (the parameters are dE's "
                     "columns)") for line in (
            "state = _lm(_planar_E, _planar_step, state, None, xa, xb, scale, wa, iterations=20, rtol=1e-9)",
            "state = _lm(_planar_E, _planar_step, state, 3, xa, xb, scale, wa, iterations=20, rtol=1e-9)",
            "st = _lm(E_g, apply_g, st, None, x1[gate], x2[gate], _FINAL_SCALE * threshold,",
            "st = _lm(E_g, apply_g, st, 6, x1[gate], x2[gate], _FINAL_SCALE * threshold,")],
        *[Equivalent("estimate_relative_pose", line, "the helper axis doubled: b1 = [t]x a is normalised, "
                     "and doubling (and the square root of 4 x) is exact in floating point: the same basis "
                     "to the bit") for line in (
            "a = np.array([2.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])",
            "a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 2.0, 0.0])")],
        *[Equivalent("estimate_relative_pose", line, "scores (R, -t) as (R, t): the same rotation is chosen "
                     "(the larger |depth count| of the two), t perhaps with the other sign, which is decided "
                     "again by positive depths after the refinement, symmetric in that sign (as for "
                     "_decompose_essential above)") for line in (
            "s0, s2 = _cheirality(*cands[1], xi1, xi2), _cheirality(*cands[2], xi1, xi2)",
            "s0, s2 = _cheirality(*cands[0], xi1, xi2), _cheirality(*cands[3], xi1, xi2)")],
        *[Equivalent("estimate_relative_pose", line, "a depth count of exactly 0 (as many inlier points in "
                     "front of both cameras as behind them, or no inliers) supports neither sign of t; the "
                     "design leaves that tie to either") for line in (
            "if _cheirality(R, t, x1[inl], x2[inl]) <= 0:", "if _cheirality(R, t, x1[inl], x2[inl]) < 1:")],
        Equivalent("estimate_relative_pose", "Rn = s[0] @ _so3_exp(d[:4])",
                   "_so3_exp reads only the first three components of the step"),
        Equivalent("estimate_relative_pose",
                   "a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) <= 0.9 else np.array([0.0, 1.0, 0.0])",
                   "a tie at |t_x| = 0.9 exactly, where either helper axis is far from parallel to t"),
        Equivalent("estimate_relative_pose",
                   "r2_all = np.minimum(residual_g(st, x1, x2, rw) ** 2, _FINAL_GATE * 2 * th2)",
                   "_FINAL_GATE is 2.0: 2.0 * 2 == 2.0 ** 2 exactly"),
    ],
    "camera": [
        Equivalent('UnifiedCamera._undistort', 'for _ in range(21):', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'dradial = 2.0 * k1 + 5.0 * k2 * r2  # d radial / d(r2) * 2', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j11 = radial + x * x * dradial + 2.0 * p1 * y - 6.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j11 = radial + x * x * dradial - 2.0 * p1 * y + 6.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j11 = radial + x * x * dradial + 3.0 * p1 * y + 6.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j11 = radial + x * x * dradial + 2.0 * p1 * y + 7.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j12 = x * y * dradial + 2.0 * p1 * x - 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j12 = x * y * dradial - 2.0 * p1 * x + 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j12 = x * y * dradial + 3.0 * p1 * x + 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j12 = x * y * dradial + 2.0 * p1 * x + 3.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j21 = x * y * dradial + 2.0 * p1 * x - 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j21 = x * y * dradial - 2.0 * p1 * x + 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j21 = x * y * dradial + 3.0 * p1 * x + 2.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j21 = x * y * dradial + 2.0 * p1 * x + 3.0 * p2 * y', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j22 = radial + y * y * dradial + 6.0 * p1 * y - 2.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j22 = radial + y * y * dradial - 6.0 * p1 * y + 2.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j22 = radial + y * y * dradial + 7.0 * p1 * y + 2.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'j22 = radial + y * y * dradial + 6.0 * p1 * y + 3.0 * p2 * x', _NEWTON),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'det = j11 * j22 + j12 * j21', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'with np.errstate(divide=None, invalid="ignore"):', _ERRSTATE),
        Equivalent('UnifiedCamera._undistort', 'with np.errstate(divide="ignore", invalid=None):', _ERRSTATE),
        Equivalent('UnifiedCamera._undistort', 'with np.errstate(invalid="ignore"):', _ERRSTATE),
        Equivalent('UnifiedCamera._undistort', 'with np.errstate(divide="ignore", ):', _ERRSTATE),
        Equivalent('UnifiedCamera._undistort', 'dx = (j22 * fx_ + j12 * fy_) / det', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'dy = (+j21 * fx_ + j11 * fy_) / det', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'if np.all(None):', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'if np.all(np.abs(dx) + np.abs(dy) <= 1e-15):', _NEWTON),
        Equivalent('UnifiedCamera._undistort', 'ok = np.isfinite(x) & np.isfinite(y) & (np.hypot(ex - xd, ey - yd) <= 1e-9 * (1.0 + np.hypot(xd, yd)))', _RESIDUAL),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'ok = np.isfinite(x) & np.isfinite(y) & (np.hypot(ex - xd, ey - yd) < 1e-9 / (1.0 + np.hypot(xd, yd)))', _RESIDUAL),  # noqa: E501
        Equivalent('UnifiedCamera._undistort', 'ok = np.isfinite(x) & np.isfinite(y) & (np.hypot(ex - xd, ey - yd) < 1e-9 * (2.0 + np.hypot(xd, yd)))', _RESIDUAL),  # noqa: E501
        Equivalent('UnifiedCamera.lift', 'ok &= np.isfinite(disc) | (disc >= 0.0)', "a negative discriminant is NaN through np.where, and the NaN norm marks the ray invalid anyway"),  # noqa: E501
        Equivalent('UnifiedCamera.lift', 'with np.errstate(invalid=None):', _ERRSTATE),
        Equivalent('UnifiedCamera.lift', 'with np.errstate(invalid=None, divide="ignore"):', _ERRSTATE),
        Equivalent('UnifiedCamera.lift', 'with np.errstate(invalid="ignore", divide=None):', _ERRSTATE),
        Equivalent('UnifiedCamera.lift', 'with np.errstate(divide="ignore"):', _ERRSTATE),
        Equivalent('UnifiedCamera.lift', 'with np.errstate(invalid="ignore", ):', _ERRSTATE),
        Equivalent('UnifiedCamera.lift', 'rays = rays * n[:, None]', "(eta x, eta y, eta - xi) is already a unit vector: n = 1 up to rounding"),  # noqa: E501
        Equivalent('UnifiedCamera.lift', 'ok &= np.isfinite(n) | (n > 0)', "n is NaN (invalid input) or 1: the two conditions agree"),  # noqa: E501
        Equivalent('UnifiedCamera.lift', 'ok &= np.isfinite(n) & (n >= 0)', "n is NaN (invalid input) or 1, never 0"),  # noqa: E501
        Equivalent('UnifiedCamera.lift', 'rays[~ok] = None', "None stored in a float array is NaN"),
        Equivalent('UnifiedCamera.project', 'ok = np.isfinite(n) | (n > 0)', "an infinite norm makes the unit ray NaN, refused by the Zs test next"),  # noqa: E501
        Equivalent('UnifiedCamera.project', 'ok = np.isfinite(n) & (n >= 0)', "a zero ray makes the unit ray NaN, refused by the Zs test next"),  # noqa: E501
        Equivalent('UnifiedCamera.project', 'with np.errstate(invalid="ignore", divide=None):', _ERRSTATE),
        Equivalent('UnifiedCamera.project', 'with np.errstate(invalid="ignore", ):', _ERRSTATE),
        Equivalent('UnifiedCamera.project', 'ok = s[:, 2] > zlim', "a zero, NaN or infinite ray gives a NaN unit ray, refused by the Zs test itself (differs only for a ray whose length overflows a double)"),  # noqa: E501
        Equivalent('UnifiedCamera.project', 'den = np.where(den >= 0, den, np.nan)', "den = 0 only at Zs = -xi, already refused by Zs > -min(xi, 1/xi)"),  # noqa: E501
        Equivalent('UnifiedCamera.project', 'ok &= np.isfinite(u) | np.isfinite(v)', "u is non-finite only with v (the same den), or where an earlier check already failed"),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'with np.errstate(invalid="ignore", divide=None):', _ERRSTATE),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'with np.errstate(invalid="ignore", ):', _ERRSTATE),
        Equivalent('UnifiedCamera.pixels_per_radian', 'a = np.where(np.abs(s[:, 0:1]) <= 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))', _AXIS),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'a = np.where(np.abs(s[:, 0:1]) < 0.9, np.array([[2.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))', _AXIS),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'a = np.where(np.abs(s[:, 0:1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 0.0]]))', _AXIS),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'a = np.where(np.abs(s[:, 0:1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 2.0, 0.0]]))', _AXIS),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'a = np.where(np.abs(s[:, 0:1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 1.0]]))', _AXIS),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'pu, _ = self.project(s - h * u)', _BACKWARD),  # noqa: E501
        Equivalent('UnifiedCamera.pixels_per_radian', 'pv, _ = self.project(s - h * v)', _BACKWARD),  # noqa: E501
        # the calibration files
        Equivalent("_int", 'shown = f"an integer of {len(str(abs(value)))} digits" if isinstance(value, int) '
                   'and value >= 2 * 31 \\',
                   "shown is made only for a refused value, and the only refused integers >= 62 are those "
                   ">= 2^31, where both conditions hold"),
        Equivalent("_opencv_matrix",
                   "r, c, n = int(rows.real()), int(cols.real()), 1 if (single) and False else data.size()",
                   "FileNode.size() of a scalar (real or int) node is 1"),
        *[Equivalent("_opencv_matrix", line, "FileNode.real() gives Python floats: numpy makes float64 of "
                     "them (and of an empty list) anyway")
          for line in ("return np.array(values, dtype=None).reshape(r, c * channels)",
                       "return np.array(values, ).reshape(r, c * channels)")],
        *[Equivalent("_from_opencv", line, "m is float64 already (from _opencv_matrix, or np.array of a "
                     "Python float)") for line in ("m = np.asarray(m, dtype=None)", "m = np.asarray(m, )")],
        Equivalent("_from_opencv", "fs = cv2.FileStorage(str(path), None)",
                   "OpenCV's Python binding takes None for an int flag as 0, which is FILE_STORAGE_READ"),
        Equivalent("_from_opencv", "return m.reshape(shape) if (shape is not None) or True else m",
                   "every call of mat() passes a shape"),
        Equivalent("load_calibration", "raw = f.read(MAX_BYTES + 2)  # no more than the YAML loader accepts",
                   "load_yaml refuses any text over MAX_BYTES, with the same message: one byte more read "
                   "changes nothing"),
        *[Equivalent("load_calibration", line, "UTF-8 is bytes.decode's default, and codec names are "
                     "case-insensitive")
          for line in ('head = raw.decode(errors="replace").lstrip()[:64]',
                       'head = raw.decode("UTF-8", errors="replace").lstrip()[:64]')],
        Equivalent("load_calibration", 'head = raw.decode("utf-8", errors="replace").lstrip()[:65]',
                   "head is only compared with prefixes of at most 15 characters"),
        *[Equivalent("load_calibration", line, "load_yaml then reads the same file itself, to the same "
                     "limit: the same text (it differs only if the file changes between the two reads)")
          for line in ("d = load_yaml(p, text=None)", "d = load_yaml(p, )")],
        *[Equivalent("save_calibration", f"Path(path).write_text(yaml.safe_dump(camera.to_dict(), "
                     f"sort_keys=False), {arg})",
                     "safe_dump writes ASCII only (allow_unicode is off: any other character is escaped), "
                     "the same bytes in UTF-8 or in the locale's encoding")
          for arg in ('encoding="UTF-8"', "encoding=None", "")],
        Equivalent("save_calibration",
                   'Path(path).write_text(yaml.safe_dump(camera.to_dict(), sort_keys=None), '
                   'encoding="utf-8")',
                   _FALSY),
    ],
    "servo": [
        *[Equivalent("ServoController._paper", line, _TIE) for line in (
            "if abs(y1) <= cfg.prelim_min_deg * DEG:", "if abs(err) >= cfg.rotate_tol_deg * DEG:",
            "if abs(y1) <= tau and abs(y2) < tau:", "if abs(y1) < tau and abs(y2) <= tau:",
            "if abs(m.s) <= cfg.s_tol:")],
        *[Equivalent("ServoController._paper", line, "the phase is done: update() sends zero whatever the "
                     "law returned") for line in ("return 1.0, 0.0, 0.0", "return 0.0, 1.0, 0.0",
                                                   "return 0.0, 0.0, 1.0")],
        Equivalent("ServoController._primed", "if self._half >= 0:", "the half is +1 or -1, never 0"),
        *[Equivalent("ServoController._primed", line, "turning by +pi or -pi is the same angle after wrap() "
                     "(to one rounding)") for line in ("return wrap(m.y1 + math.pi), wrap(m.y2 - math.pi)",
                                                       "return wrap(m.y1 - math.pi), wrap(m.y2 + math.pi)")],
        Equivalent("ServoController._begin", "if abs(y2p) <= cfg.y2_tol_deg * DEG:", _TIE),
        Equivalent("ServoController._rotate", "if err != 1.0:",
                   "differs only at an error of exactly 1 rad, where k_rot·err is far above any yaw "
                   "resolution"),
        Equivalent("ServoController._rotate", "self._floor = (1.0, self._quanta()[1])",
                   "u1 is zero in a rotation, and a zero command is never raised to a floor"),
        Equivalent("ServoController._robust", "self._half = 1 if abs(m.y2) < math.pi / 2.0 else -1", _TIE),
        Equivalent("ServoController._robust", "if abs(err) >= cfg.rotate_tol_deg * DEG:", _TIE),
        Equivalent("ServoController._paper",
                   "self._rot_target = math.copysign(cfg.prelim_rotation_deg * DEG, y1 if y1 != 0.0 else 2.0)",  # noqa: E501
                   "only the sign of copysign's second argument is used: 2.0 and 1.0 are both positive"),
        Equivalent("ServoController._check",
                   "if not isinstance(meas.quality, str) and meas.quality in INVALID_QUALITIES:",
                   "the next check refuses every quality but 'good' and 'short_baseline': the two differ "
                   "only for an object that is not a str and still compares equal to one of those two"),
        *[Equivalent("ServoController.reset", line, "every use of this field is preceded by its assignment "
                     "in the run: _begin() (called in the start phase, before step 1) for the step-1 "
                     "memory, the align -> step 2 transition for the step-2 latches, the start phase for the "
                     "half and the rotation target, update() before the law for the floor")
          for line in (
              "self._half = None  # +1: the goal axis ahead of the goal (y > 0); -1: the half behind it",
              "self._half = 2  # +1: the goal axis ahead of the goal (y > 0); -1: the half behind it",
              "self._rot_target = None", "self._rot_target = 1.0",
              'self._last_y2p: float | None = ""', 'self._y2_prev: float | None = ""',
              "self._y2_rate = None", "self._y2_rate = 1.0",
              "self._dir = None  # step-2 direction of u1, latched",
              "self._dir = 1  # step-2 direction of u1, latched",
              "self._s_min = None", "self._s_hist: list[float] = None", 'self._y2_f: float | None = ""',
              "self._rising = None", "self._rising = 1", "self._below = None", "self._below = 1",
              "self._flips = None", "self._flips = 1",
              "self._s_sign = None  # sign of s at the start of step 2 (s * this > 0 on the side it started "
              "from)",
              "self._s_sign = 2.0  # sign of s at the start of step 2 (s * this > 0 on the side it started "
              "from)",
              "self._floor = None  # |u1|, |u2| the current command must not fall below (base resolution)",
              "self._floor = (1.0, 0.0)  # |u1|, |u2| the current command must not fall below (base "
              "resolution)",
              "self._floor = (0.0, 1.0)  # |u1|, |u2| the current command must not fall below (base "
              "resolution)")],
        Equivalent("ServoController.reset", "self._final_align = None", _FALSY),
        *[Equivalent("ServoController.reset", line, "the first update after reset() has no time step "
                     "(_last_ns is None, dt = 0), so common_scale() ignores the previous command, and every "
                     "update then sets it (a command or a zero)")
          for line in ("self._prev = None", "self._prev = (1.0, 0.0)", "self._prev = (0.0, 1.0)")],
        Equivalent("ServoController._zero",
                   "d_hat = self.d_hat if (_finite(self.d_hat)) or True else self.config.d_hat0",
                   "d_hat is d_hat0 or a value update() accepted as finite: when it is not finite it is "
                   "d_hat0 itself"),
        *[Equivalent("ServoController.update", line, "common_scale() treats a time step <= 0 as none (speed "
                     "limits only), the same as dt=None")
          for line in ("sigma = common_scale(u1, u2, cfg.limits, self._prev, dt if (dt > 0.0) or True else None)",  # noqa: E501
                       "sigma = common_scale(u1, u2, cfg.limits, self._prev, dt if dt >= 0.0 else None)")],
        Equivalent("ServoController.update", "if not _finite(sigma) and sigma < 0.0:", _GUARD_SIGMA),
        *[Equivalent("ServoController.update", line, _GUARD_SIGMA + "; " + _GUARD_FINAL + " (the other "
                     "zero commands of update() with this line are killed by tests/test_mutants_servo.py)")
          for line in ("return self._zero(None)", 'return self._zero("XXdegenerateXX")',
                       'return self._zero("DEGENERATE")')],
        *[Equivalent("ServoController.update", line, _GUARD_FINAL)
          for line in ("if not _finite(u2):", "if not _finite(u1, ):")],
        *[Equivalent("ServoController.update", line, "at |u| equal to the floor, raising it to the floor "
                     "gives the same value") for line in ("if 0.0 < abs(u1) <= self._floor[0]:",
                                                          "if 0.0 < abs(u2) <= self._floor[1]:")],
        *[Equivalent("ServoController.update", line, "with d_rate = 0 or dt = 0 the log step is 0 and d_hat "
                     "* exp(0) = d_hat; d_hat is never <= 0 (d_hat0 > 0, and only a positive update is kept)")
          for line in ("if d_rate != 0.0 and dt > 0.0 or self.d_hat > 0.0:",
                       "if d_rate != 0.0 or dt > 0.0 and self.d_hat > 0.0:",
                       "if d_rate != 0.0 and dt >= 0.0 and self.d_hat > 0.0:",
                       "if d_rate != 0.0 and dt > 0.0 and self.d_hat >= 0.0:")],
        Equivalent("ServoController.update",
                   "return Command(u1=u1, u2=u2, phase=self._phase, d_hat=self.d_hat, scale=sigma, )",
                   'reason="ok" is the default of Command.reason'),
        *[Equivalent("ServoController._robust", line, _TIE) for line in (
            "and abs(y2p) <= cfg.tau_v_deg * DEG", "if abs(y2p) <= cfg.y2_tol_deg * DEG or crossed:",
            "elif abs(math.sin(y1p)) <= math.sin(cfg.sin_guard_deg * DEG):",
            "use_epi = m.quality in _STEER_QUALITIES and s >= cfg.steer_min_s", "if abs(err) >= tol:",
            "if s_f <= cfg.s_tol:", "if abs(phi) >= cfg.heading_tol_deg * DEG:", "elif s_f <= self._s_min:",
            "elif s_f >= 1.3 * self._s_min + cfg.s_flip_margin:",
            "toward = -1.0 if self._s_sign * s_mean <= 0.0 else 1.0")],
        Equivalent("ServoController._robust", "and (y2p >= 0.0) != (self._last_y2p > 0.0)",
                   "differs only at y2 = 0 exactly, where |y2| < y2_tol ends step 1 anyway"),
        Equivalent("ServoController._robust", "and (y2p > 0.0) != (self._last_y2p >= 0.0)",
                   "a last y2 of exactly 0 ended step 1 (|y2| < y2_tol), and step 1 is entered again only "
                   "through _begin(), which clears the last y2"),
        Equivalent("ServoController._robust",
                   "self._begin(None, y2p)  # y1 reached 0 before y2: rotate again (d_hat kept)",
                   "_begin() does not use its y1 argument"),
        *[Equivalent("ServoController._robust", line, "at equality the scaling factor is exactly 1")
          for line in ("if y2dot * period >= cfg.y2_step * abs(y2p):", "if abs(u1) >= v_stop:")],
        *[Equivalent("ServoController._robust", line, "the bound changes nothing when a is infinite (v_stop "
                     "= inf) or u1 = 0, and |sin y1| >= sin(sin_guard_deg) > 0 in that branch of step 1")
          for line in ("if math.isfinite(a) and u1 != 0.0 or sin1 > 0.0:",
                       "if math.isfinite(a) or u1 != 0.0 and sin1 > 0.0:",
                       "if math.isfinite(a) and u1 != 0.0 and sin1 >= 0.0:")],
        *[Equivalent("ServoController._robust", line, "the phase is done: update() sends zero whatever the "
                     "law returned (the refinement's return, phase start, is killed by "
                     "tests/test_mutants_servo.py)")
          for line in ("return 1.0, 0.0, 0.0", "return 0.0, 1.0, 0.0", "return 0.0, 0.0, 1.0")],
        Equivalent("ServoController._robust",
                   "self._s_min, self._rising, self._below, self._flips = math.inf, 1, 0, 0",
                   "s_min starts at inf, so the first step-2 measurement above tolerance sets the rising "
                   "count to 0 before it can be counted up"),
        *[Equivalent("ServoController._robust", line, "only the sign of _s_sign is used (toward)")
          for line in ("self._s_sign = -2.0 if m.s < 0.0 else 1.0",
                       "self._s_sign = -1.0 if m.s < 0.0 else 2.0")],
        Equivalent("ServoController._robust", "u1 = self._dir * cfg.k_t * s / toward",
                   "toward is +1 or -1: dividing by it is multiplying by it, exactly"),
        *[Equivalent("ServoController._robust", line, "_heading_target() reads y2 only when the epipoles "
                     "steer (use_epi), and then _y2_f has just been set")
          for line in ("y2p = self._y2_f if (use_epi and self._y2_f is not None) or True else 0.0",
                       "y2p = self._y2_f if (use_epi or self._y2_f is not None) else 0.0",
                       "y2p = self._y2_f if (use_epi and self._y2_f is not None) else 1.0")],
    ],
    "law": [
        Equivalent("wrap", "r = math.fmod(a - math.pi, TWO_PI)",
                   "a - pi and a + pi differ by 2 pi, which the next line adds back: the same angle up to "
                   "one rounding (< 2e-15 rad)"),
        Equivalent("odd_power",
                   "return math.copysign(abs(y) ** (beta / gamma), y) if (y != 0.0) or True else 0.0",
                   "at y = 0 the power is 0 too (0 ** p = 0, signed zero == 0)"),
        Equivalent("outputs_from_pose", "y2 = math.atan2(x, y) if (x != 0.0 or y != 0.0) or True else 0.0",
                   "math.atan2(0, 0) is 0.0, the value of the else branch"),
        Equivalent("outputs_from_pose", "y2 = math.atan2(x, y) if (x != 0.0 or y != 1.0) else 0.0",
                   "differs only at (0, 1), where atan2 is 0.0 as well"),
        Equivalent("step1_paper", "if abs(s1) <= sin_min:",
                   "at |sin y1| = sin_min the floor gives copysign(sin_min, s1) = s1"),
        Equivalent("step1_paper", "s1 = math.copysign(sin_min, s1 if s1 != 0.0 else 2.0)",
                   "only the sign of the second argument is used: 2.0 and 1.0 are both positive"),
        Equivalent("common_scale", "feasible = None", _FALSY),
        Equivalent("common_scale", "if feasible and lo_f < hi_f:",
                   "when the intervals meet in one point the fallback returns that point: it is a candidate "
                   "(an interval endpoint) and the only one with no violation"),
        Equivalent("common_scale", "cands = [1.0, hi]",
                   "1.0 is clipped to hi (already a candidate); 0 is still among the clipped endpoints "
                   "whenever it is the answer (the channel binding at 0 has an interval endpoint <= 0)"),
    ],
    "mavlink": [
        Equivalent("load_signing_key", "data = f.read(MAX_KEY_FILE_BYTES + 2)",
                   "one byte past the limit already tells a file too long: the read is still bounded and "
                   "refuses the same files"),
        Equivalent("load_signing_key", 'return parse_signing_key(value.encode("UTF-8", "replace"), '
                   'f"environment variable {key_env}")', "codec names are case-insensitive: UTF-8 is utf-8"),
        Equivalent("parse_signing_key", 'return bytes.fromhex(text.decode("ASCII"))',
                   "codec names are case-insensitive: ASCII is ascii"),
        Equivalent("_TcpLink.__init__", "self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 2)",
                   "TCP_NODELAY is a boolean option: any non-zero value switches it on"),
        *[Equivalent("MavlinkBase.from_config", f"sensors = parse_sensors(dict(config), where, {protocol}, "
                     "limits or Limits(1.0, 1.0, 1.0, 1.0))",
                     "parse_sensors() only tells 'arcos' (which needs a sonar ring) from any other protocol")
          for protocol in ("None", '"XXmavlinkXX"', '"MAVLINK"')],
        *[Equivalent("MavlinkBase.from_config", 'sensors = parse_sensors(dict(config), where, "mavlink", '
                     f"limits or Limits({speeds}, 1.0, 1.0))",
                     "of the stand-in limits (none in the file) parse_sensors() reads only the accelerations "
                     "(the guard's default decelerations), never max_v or max_w")
          for speeds in ("None, 1.0", "1.0, None", "2.0, 1.0", "1.0, 2.0")],
        *[Equivalent("MavlinkBase._not_armed", f"f\"{{self.mode or '{text}'}}, {{'armed' if self._armed else "
                     "'disarmed'}\"",
                     "_not_armed() runs only in the arming wait, which follows a vehicle heartbeat "
                     "(connect's _find_vehicle, resume's wait for one): the mode is never empty there")
          for text in ("XXno heartbeatXX", "NO HEARTBEAT")],
        *[Equivalent(function, "self._disarm(force=None)",
                     "_disarm() reads force only for truth (the magic number; True after a refusal): "
                     "None is as false as False")
          for function in ("MavlinkBase.resume", "MavlinkBase._abandon")],
        Equivalent("MavlinkBase._abandon", "self._engaged = None",
                   "read only for truth (the heartbeat handler, status.ready) until _close_link() at the "
                   "end of _abandon() sets it to False: None is as false as False"),
        *[Equivalent("MavlinkBase._disarm", f"self.send_velocity({u})",
                     "every caller has made the base not ready before (estop() latches its fault, close(), "
                     "_abandon() and resume() clear _engaged), and send_velocity() sends a zero setpoint "
                     "while the base is not ready") for u in ("1.0, 0.0", "0.0, 1.0")],
        *[Equivalent("MavlinkBase._disarm", line,
                     "no caller reads what _disarm() returns (estop, close, _abandon, resume): it says only "
                     "whether the vehicle acknowledged, which the caller learns from the heartbeat")
          for line in ("return True", "return False")],
        Equivalent("MavlinkBase._check_link",
                   "if self._last_vehicle_hb > -math.inf and silent >= self.link_timeout:",
                   "differs only for a check exactly link_timeout after the last heartbeat, a tie of two "
                   "clock readings: the link is declared lost at that check or at the next one"),
        Equivalent("MavlinkBase._on_heartbeat", "self._lost = None",
                   "_lost is only tested for truth (status, poll, _check_link, close, _abandon): None is as "
                   "false as False"),
        Equivalent("MavlinkBase._on_heartbeat", "self._guided_since = None",
                   "_guided_since is read only while the heartbeats show GUIDED (prearm_state and _probe "
                   "test the mode first), and the first GUIDED heartbeat sets it to its time: the value set "
                   "when they show another mode is never read"),
        *[Equivalent("MavlinkBase._arm_in_guided", f"mode_answered_for = arm_answered_for = {v}",
                     "compared (!=) only with the time of a request that was sent (an answer is looked for "
                     "only then), a finite number: None and +inf differ from it as -inf does")
          for v in ("None", "+math.inf")],
        Equivalent("MavlinkBase._arm_in_guided", "we_sent_arm = None",
                   "only tested for truth (arming_action's foreign check): None is as false as False"),
        *[Equivalent("MavlinkBase._arm_in_guided", f"phase = {v}",
                     "compared only with the phase's name (pre-arm wait, mode GUIDED): the first report "
                     "happens whatever other initial value it has") for v in ("None", '"XXXX"')],
        Equivalent("MavlinkBase._arm_in_guided", "next_report = None",
                   "read only once a phase was reported (the `or` after current != phase), which sets it"),
        *[Equivalent("MavlinkBase._arm_in_guided", line,
                     "before the first request for GUIDED (last_mode = -inf) an answer found is ignored: "
                     "mode_answered_for is -inf too until a request's answer is taken")
          for line in ("answer = self._answer(MAV_CMD_DO_SET_MODE, last_mode) if (last_mode > -math.inf) or "
                       "True else None",
                       "answer = self._answer(MAV_CMD_DO_SET_MODE, last_mode) if last_mode >= -math.inf else "
                       "None")],
        *[Equivalent("MavlinkBase._arm_in_guided", line,
                     "before the first ARM (last_arm = -inf) an answer found is ignored: arm_answered_for is "
                     "-inf too, and arming_action reads the answer only once an ARM was sent")
          for line in ("arm = self._answer(MAV_CMD_COMPONENT_ARM_DISARM, last_arm) if (last_arm > -math.inf) "
                       "or True else None",
                       "arm = self._answer(MAV_CMD_COMPONENT_ARM_DISARM, last_arm) if last_arm >= -math.inf "
                       "else None")],
        Equivalent("MavlinkBase._arm_in_guided", "self._command(MAV_CMD_REQUEST_MESSAGE, )",
                   "_command() pads the parameters with 0.0, and the message asked for, HEARTBEAT, is id 0: "
                   "the same COMMAND_LONG"),
        Equivalent("MavlinkBase._arm_in_guided", "arm_answer_time=+math.inf if arm is None else arm[1],",
                   "arming_action reads arm_answer_time only with an ACCEPTED arm_answer, i.e. when there is "
                   "an answer (arm is not None)"),
        Equivalent("MavlinkBase._arm_in_guided",
                   "last_disarm = self._command(MAV_CMD_COMPONENT_ARM_DISARM, )",
                   "_command() pads the parameters with 0.0: param1 0.0 is the disarm, the same "
                   "COMMAND_LONG"),
        Equivalent("MavlinkBase._arm_in_guided", "if current != phase or now > next_report:",
                   "differs only for a loop iteration exactly 1 s after the last report, a tie of clock "
                   "readings: that progress report comes then or one iteration (20 ms) later"),
        Equivalent("MavlinkBase._close_link", 'self._mav = ""',
                   "_mav is used only after _require_link(), which refuses a closed link by its _link (None) "
                   "first"),
        *[Equivalent("MavlinkBase._close_link", f"self._engaged = {v}",
                     "with the link closed nothing reads it before the next connect() resets it: "
                     "status.ready is false without a link, close() returns at once, send_velocity() and "
                     "resume() refuse a closed link") for v in ("None", "True")],
    ],
}


# ----------------------------------------------------------------------------------------------- running
def _scratch_copy(dest: Path) -> None:
    """The working tree's files (tracked, and untracked unless ignored) copied to ``dest``."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout
    for rel in out.decode().split("\0"):
        src = ROOT / rel
        if not rel or not src.is_file():  # deleted in the working tree
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"[tool.mutmut]: cannot write {v!r}")


def _narrowed_pyproject(text: str, source: str, tests: tuple[str, ...],
                        deselect: tuple[str, ...] = ()) -> str:
    """pyproject.toml with its ``[tool.mutmut]`` table narrowed to one module and its tests (without the
    test ids of ``deselect``)."""
    base = dict(tomllib.loads(text).get("tool", {}).get("mutmut", {}))
    base["only_mutate"] = [source]
    base["pytest_add_cli_args_test_selection"] = list(tests)
    base["pytest_add_cli_args"] = [*base.get("pytest_add_cli_args", []),
                                   *(a for t in deselect for a in ("--deselect", t))]
    kept, skipping = [], False
    for line in text.splitlines():
        if re.match(r"^\s*\[", line):
            skipping = line.strip() == "[tool.mutmut]"
        if not skipping:
            kept.append(line)
    table = "\n".join(f"{k} = {_toml_value(v)}" for k, v in base.items())
    return "\n".join(kept).rstrip() + "\n\n[tool.mutmut]\n" + table + "\n"


_PROGRESS_RE = re.compile(r"(\d+)/(\d+)\s+\S+ (\d+) \S+ (\d+)\s+\S+ (\d+)\s+\S+ (\d+)\s+\S+ (\d+)")


def _progress(log: Path) -> str:
    """The last progress line mutmut wrote to ``log``: done/total, killed, no tests, timeouts, survived."""
    tail = log.read_bytes()[-2000:].decode("utf-8", "replace") if log.is_file() else ""
    found = _PROGRESS_RE.findall(tail)
    if not found:
        return "preparing (copying, the module's tests once, then which test calls what)"
    done, total, killed, notests, timeouts, _, survived = found[-1]
    return (f"{done}/{total} mutants: {killed} killed, {timeouts} timeouts, {survived} survived, "
            f"{notests} no tests")


def _mutmut(args: list[str], cwd: Path, log: Path | None = None, every: float = 60.0) -> str:
    # fixtures that compute only third-party results (OpenCV's stereo calibration, seconds) keep them in
    # the scratch copy's folder instead of computing them again for every mutant (tests/test_epipolar.py)
    cache = cwd / ".test-cache"
    cache.mkdir(exist_ok=True)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMNISERVO_TEST_CACHE=str(cache))
    cmd = [sys.executable, "-m", "mutmut", *args]
    if log is not None:  # a run: its output to the log, its progress here every minute
        with open(log, "ab") as f:
            p = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT)
            t0 = time.monotonic()
            while True:
                try:
                    p.wait(timeout=every)
                    break
                except subprocess.TimeoutExpired:
                    print(f"    {time.monotonic() - t0:6.0f} s  {_progress(log)}", flush=True)
        if p.returncode != 0:
            shown = " ".join(args if len(args) <= 6 else [*args[:3], f"... {len(args) - 3} mutants"])
            raise RuntimeError(f"mutmut {shown} failed (exit {p.returncode}), see {log}")
        return ""
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"mutmut {' '.join(args)} failed (exit {p.returncode}): {p.stderr.strip()}")
    return p.stdout


@dataclass
class Survivor:
    name: str
    function: str
    status: str
    diff: str
    mutated: str
    reason: str = ""  #: the equivalence reason, "" when unexplained


@dataclass
class ModuleResult:
    name: str
    source: str
    statuses: dict[str, str] = field(default_factory=dict)
    survivors: list[Survivor] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, *status: str) -> int:
        return sum(1 for s in self.statuses.values() if s in status)

    @property
    def equivalent(self) -> int:
        return sum(1 for s in self.survivors if s.reason)

    @property
    def unexplained(self) -> list[Survivor]:
        return [s for s in self.survivors if not s.reason]

    @property
    def score(self) -> float:
        """Killed (timeouts included) over the mutants that are not equivalent, in %."""
        n = len(self.statuses) - self.equivalent
        return 100.0 * self.count("killed", "timeout", "caught by type check") / n if n else 100.0


_STATUS_LINE = re.compile(r"^\s*(\S+__mutmut_\d+): (.+)$")


def function_of(mutant: str, module: str) -> str:
    """``vision.camera.xǁUnifiedCameraǁin_annulus__mutmut_3`` -> ``UnifiedCamera.in_annulus``."""
    name = mutant.rsplit("__mutmut_", 1)[0]
    prefix = module.removesuffix(".py").replace("/", ".") + "."
    name = name.removeprefix(prefix)
    if name.startswith("xǁ"):
        return ".".join(p for p in name[2:].split("ǁ") if p)
    return name.removeprefix("x_")


def _mutated_lines(diff: str) -> str:
    plus = [ln[1:].strip() for ln in diff.splitlines() if ln.startswith("+") and not ln.startswith("+++")]
    return " / ".join(p for p in plus if p)


#: statuses of a mutant the tests did not kill ("no tests": no test of the module calls the function)
_NOT_KILLED = ("survived", "no tests", "suspicious", "segfault", "skipped")

_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
names, path = json.load(sys.stdin)
json.dump({n: get_diff_for_mutant(n, path=path) for n in names}, sys.stdout)
"""


def _diffs(names: list[str], source: str, scratch: Path) -> dict[str, str]:
    """The diff of each mutant (what ``mutmut show NAME`` prints), in one process."""
    if not names:
        return {}
    p = subprocess.run([sys.executable, "-c", _DIFFS], cwd=scratch, input=json.dumps([names, source]),
                       capture_output=True, text=True)
    if p.returncode == 0:
        return json.loads(p.stdout)
    # mutmut's internals moved: one `mutmut show` per mutant (slower, same text)
    return {n: _mutmut(["show", n], scratch).split("\n", 1)[-1] for n in names}


def _refresh_tests(scratch: Path) -> None:
    """The working tree's tests/ copied over a kept scratch copy's (and over mutmut's copy of it)."""
    for dest in (scratch / "tests", scratch / "mutants" / "tests"):
        if dest.is_dir():
            shutil.copytree(ROOT / "tests", dest, dirs_exist_ok=True)


def run_module(name: str, work: Path, keep: bool, verbose: bool, only: list[str], again: bool = False
               ) -> ModuleResult:
    """Mutate one module in ``work/name``. ``again``: re-check, in the scratch copy a ``--keep`` run left
    there, the mutants that were not killed (or those of ``only``) against the tree's current tests; the
    other verdicts are kept from that run (``work/name.json``)."""
    source, tests = MODULES[name]
    res = ModuleResult(name, source)
    scratch = work / name
    saved = work / f"{name}.json"
    before: dict[str, str] = {}
    deselect = tuple(t for t, _ in DESELECT.get(name, ()))
    if again:
        if not (scratch.is_dir() and saved.is_file()):
            raise RuntimeError(f"--again: no kept run of {name} in {work} (run it with --keep --work {work})")
        if (scratch / source).read_bytes() != (ROOT / source).read_bytes():
            raise RuntimeError(f"--again: {source} changed since the kept run in {work}: its mutants are of "
                               f"the old code; run {name} again from scratch")
        before = json.loads(saved.read_text())
        only = only or sorted(m for m, st in before.items() if st in _NOT_KILLED)
        _refresh_tests(scratch)
        # the module's test files as they are now (a file added to MODULES since the run counts)
        for pyproject in (scratch / "pyproject.toml", scratch / "mutants" / "pyproject.toml"):
            if pyproject.is_file():
                pyproject.write_text(_narrowed_pyproject((ROOT / "pyproject.toml").read_text(), source, tests,
                                                         deselect))
    else:
        if scratch.exists():
            shutil.rmtree(scratch)
        scratch.mkdir(parents=True)
        _scratch_copy(scratch)
        pyproject = scratch / "pyproject.toml"
        pyproject.write_text(_narrowed_pyproject(pyproject.read_text(), source, tests, deselect))
    log = work / f"{name}.log"
    log.unlink(missing_ok=True)
    t0 = time.monotonic()
    print(f"[{name}] mutating {source} against {' '.join(tests)} (log: {log})", flush=True)
    if not again or only:
        _mutmut(["run", "--max-children", "1", *only], scratch, log=log)
    res.seconds = time.monotonic() - t0
    for line in _mutmut(["results", "--all", "true"], scratch).splitlines():
        m = _STATUS_LINE.match(line)
        if not m:
            continue
        status = m.group(2).strip()
        if status == "not checked":  # not selected by --only, or reset by mutmut for changed tests
            status = before.get(m.group(1), status)
        if status != "not checked":
            res.statuses[m.group(1)] = status
    saved.write_text(json.dumps(res.statuses, indent=0, sort_keys=True))
    known = EQUIVALENT.get(name, [])
    looked_at = sorted(m for m, st in res.statuses.items() if st in _NOT_KILLED)
    diffs = _diffs(looked_at, source, scratch)
    for mutant in looked_at:
        fn = function_of(mutant, source)
        mutated = _mutated_lines(diffs[mutant])
        reason = next((e.reason for e in known if e.function == fn and e.mutated == mutated), "")
        res.survivors.append(Survivor(mutant, fn, res.statuses[mutant], diffs[mutant], mutated, reason))
    if keep:
        print(f"[{name}] kept the scratch copy: {scratch} (cd there; {sys.executable} -m mutmut show NAME)")
    else:
        shutil.rmtree(scratch, ignore_errors=True)
    if verbose:
        for s in res.survivors:
            print(f"--- {s.name} ({s.status}){' equivalent: ' + s.reason if s.reason else ''}\n{s.diff}")
    return res


def _stale_equivalents(results: list[ModuleResult]) -> list[tuple[str, Equivalent]]:
    """Equivalent entries of the modules run that no survivor matched any more (code changed)."""
    out = []
    for r in results:
        seen = {(s.function, s.mutated) for s in r.survivors if s.reason}
        out += [(r.name, e) for e in EQUIVALENT.get(r.name, []) if (e.function, e.mutated) not in seen]
    return out


def _table(results: list[ModuleResult]) -> str:
    head = ("module", "mutants", "killed", "timeout", "survived", "equivalent", "no tests", "score %",
            "time s", "s/mutant")
    rows = [head]
    for r in results:
        n = len(r.statuses)
        rows.append((
            r.source, str(n), str(r.count("killed", "caught by type check")), str(r.count("timeout")),
            str(len([s for s in r.survivors if s.status != "no tests"])), str(r.equivalent),
            str(r.count("no tests")), f"{r.score:.1f}", f"{r.seconds:.0f}", f"{r.seconds / max(n, 1):.2f}",
        ))
    w = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(row)) + " |" for row in rows]
    lines.insert(1, "|" + "|".join("-" * (x + 2) for x in w) + "|")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help=f"modules to check (default: all): {', '.join(MODULES)}")
    ap.add_argument("--list", action="store_true", help="print the modules and their tests, and exit")
    ap.add_argument("--target", type=float, default=95.0, help="%% of non-equivalent mutants to kill")
    ap.add_argument("--work", type=Path, help="folder for the scratch copies and logs (default: temporary)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copies (to inspect mutants)")
    ap.add_argument("--again", action="store_true",
                    help="with --work DIR of a --keep run: re-check its survivors against the current tests")
    ap.add_argument("--only", action="append", default=[], metavar="NAME",
                    help="only these mutants (names or globs: 'controller.law.x_wrap*'); repeatable")
    ap.add_argument("--json", type=Path, help="also write the results (statuses, survivors) to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="print each survivor's diff, equivalent too")
    a = ap.parse_args(argv)
    if a.list:
        for n, (src, tests) in MODULES.items():
            print(f"{n:11s} {src:28s} {' '.join(tests)}")
            for t, why in DESELECT.get(n, ()):
                print(f"{'':40s} without {t}: {why}")
        return 0
    if a.again and a.work is None:
        ap.error("--again needs the --work folder of a --keep run")
    unknown = [m for m in a.modules if m not in MODULES]
    if unknown:
        ap.error(f"unknown module(s) {', '.join(unknown)}: expected some of {', '.join(MODULES)}")
    try:
        import mutmut  # noqa: F401
    except ImportError:
        ap.error("mutmut is not installed: pip install -e '.[test,mutation]'")
    work = a.work or Path(tempfile.mkdtemp(prefix="omniservo-mutation-"))
    work.mkdir(parents=True, exist_ok=True)
    results = []
    for name in a.modules or list(MODULES):
        r = run_module(name, work, a.keep or a.again, a.verbose, a.only, a.again)
        results.append(r)
        print(_table([r]).splitlines()[-1], flush=True)
    print()
    print(_table(results))
    bad = False
    for r in results:
        for s in r.unexplained:
            bad = True
            print(f"\nSURVIVED {s.name} ({s.status}) in {s.function}:\n{s.diff}")
        if r.score < a.target:
            bad = True
            print(f"\n{r.source}: {r.score:.1f} % of the non-equivalent mutants killed, below {a.target:g} %")
    for mod, e in _stale_equivalents(results):
        print(f"\nnote: {mod}: equivalent mutant {e.function}: {e.mutated!r} not seen (the code changed?)")
    if a.json:
        a.json.write_text(json.dumps([
            {"module": r.source, "seconds": r.seconds, "statuses": r.statuses,
             "survivors": [s.__dict__ for s in r.survivors]} for r in results], indent=1))
    if a.work is None and not a.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
