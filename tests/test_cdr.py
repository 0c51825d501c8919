"""omniservo.cdr, the fast CDR codec, against mcap_ros2's (the reference implementation): the same bytes
out for every message type, the same values back, and bad bytes refused with a clear error."""

from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from omniservo import cdr
from omniservo import messages as M


def _value(hint, rng: np.random.Generator, name: str):
    origin = typing.get_origin(hint)
    if hint is float:
        k = rng.integers(0, 10)
        return [0.0, -0.0, math.inf, -math.inf, 1e-300, -1e300][k] if k < 6 else float(rng.normal(0, 100))
    if hint is bool:
        return bool(rng.integers(0, 2))
    if hint is int:
        if name in ("stamp", "cmd_stamp", "cmd_sent", "measurement_stamp"):
            return int(rng.integers(0, 2**31)) * 1_000_000_000 + int(rng.integers(0, 10**9))
        if name in ("seq",):
            return int(rng.integers(0, 2**62))
        if name in ("commands_sent", "inliers", "readings", "invalid", "stale", "pid"):
            return int(rng.integers(0, 2**31))
        return int(rng.integers(0, 200))  # fits every integer field (uint8 bit masks among them)
    if hint is str:
        n = int(rng.integers(0, 12))
        return "".join(rng.choice(list("abcxyz_/é° 0")) for _ in range(n))
    if hint is bytes:
        return rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
    if origin is tuple:
        args = typing.get_args(hint)
        n = 3 if (len(args) == 3 and args[-1] is not Ellipsis) else int(rng.integers(0, 40))
        inner = args[0]
        if name in ("goal_uv", "current_uv"):
            n -= n % 2
        return tuple(_value(inner, rng, "") for _ in range(n))
    raise AssertionError(f"no generator for {hint!r} ({name})")


def _random_message(cls, rng):
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in ("goal_uv", "current_uv"):
            continue
        kw[f.name] = _value(hints[f.name], rng, f.name)
    if cls is M.EpipolarMeasurement:  # float32 pixels, the same count in both views, and their mask
        kw["quality"] = str(rng.choice(M.EpipolarMeasurement.QUALITIES))
        n = int(rng.integers(0, 400))
        kw["goal_uv"] = tuple(float(np.float32(v)) for v in rng.uniform(0, 640, 2 * n))
        kw["current_uv"] = tuple(float(np.float32(v)) for v in rng.uniform(0, 640, 2 * n))
        kw["inlier_mask"] = tuple(int(v) for v in rng.integers(0, 2, n))
    if cls is M.Range:
        for k in ("field_of_view", "min_range", "max_range", "range"):
            kw[k] = float(np.float32(rng.uniform(0, 5)))
    if "values" in kw and "counters" in kw:  # Heartbeat: one value per counter name
        kw["values"] = tuple(float(v) for v in rng.normal(0, 10, len(kw["counters"])))
    return cls(**kw)


@pytest.mark.parametrize("name", sorted(M.TYPES))
def test_the_same_bytes_as_mcap_ros2_and_the_same_values_back(name):
    cls = M.TYPES[name]
    ref_enc = serialize_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type]
    ref_dec = generate_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type]
    fast = cdr.Codec(cls.ros_type, cls.schema_text)
    rng = np.random.default_rng(sum(map(ord, name)))
    for _ in range(60):
        msg = _random_message(cls, rng)
        try:
            ros = msg._to_ros()
        except ValueError:  # the message's own check (e.g. an infinite heading has no quaternion)
            continue
        ref = ref_enc(ros)
        assert fast.encode(ros) == ref, msg
        a = cls._from_ros(fast.decode(ref), msg.seq)
        b = cls._from_ros(ref_dec(ref), msg.seq)
        assert M.encode(a) == M.encode(b)  # bit for bit (NaN != NaN, so compare the bytes)
        assert a == b or any(isinstance(v, float) and math.isnan(v) for v in dataclasses.astuple(a))


def test_messages_go_through_the_fast_codec():
    m = M.EpipolarMeasurement(stamp=5, seq=7, y1=0.1, y2=-0.2, e_goal=(1.0, 0.0, 0.0),
                              e_current=(0.0, 1.0, 0.0),
                              s=0.01, s_px=2.0, inliers=3, quality="good", latency_s=0.02,
                              goal_uv=(1.5, 2.5), current_uv=(3.5, 4.5), inlier_mask=(1,))
    data = M.encode(m)
    assert isinstance(M._codec(type(m))[0], cdr.Codec)
    assert M.decode("EpipolarMeasurement", data) == m


def test_a_schema_default_fills_a_missing_field():
    c = cdr.Codec("geometry_msgs/msg/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n")
    assert c.decode(c.encode({"x": 0.5})).w == 1.0


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(M.TYPES)), st.binary(max_size=400))
def test_bad_bytes_are_refused_as_a_message_error_never_anything_else(name, data):
    try:
        M.decode(name, data)
    except M.MessageError as e:
        assert M.TYPES[name].ros_type in str(e)


@pytest.mark.parametrize("name", sorted(M.TYPES))
def test_every_truncation_of_a_real_message_is_refused(name):
    cls = M.TYPES[name]
    data = M.encode(_random_message(cls, np.random.default_rng(3)))
    for cut in range(0, len(data) - 1, max(1, len(data) // 40)):
        with pytest.raises(M.MessageError):
            M.decode(name, data[:cut])
