"""A fast CDR codec for this project's ROS 2 message definitions (little-endian XCDR1, as ROS 2 writes).

:mod:`mcap_ros2` serialises field by field and element by element through Python calls; a measurement
with 400 feature pixels took 1 ms to encode and 0.65 ms to decode, on every frame, in the vision
process's path to the controller and in every reader of a log. This codec reads the same schema text
(with mcap_ros2's own parser), plans each type once, and moves primitive arrays in one ``struct`` call.
It writes the same bytes as mcap_ros2 and reads them back to the same values — tests/test_cdr.py checks
both on every message type, against mcap_ros2 as the reference implementation.

``Codec(ros_type, schema_text)``: ``encode(value) -> bytes`` takes nested mappings (or objects) like
mcap_ros2's encoder, missing fields taking the schema's defaults; ``decode(data)`` returns nested
objects with attribute access (arrays as lists, ``uint8[]`` as bytes), raising on short or bad input.
"""

from __future__ import annotations

import struct
from typing import Any

from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef

__all__ = ["Codec"]

#: ROS 2 primitive → (struct code, size)
_PRIM = {
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8),
    "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}
_FLOATS = {"float32", "float64"}
_STRINGS = {"string", "wstring"}
_U32 = struct.Struct("<I")
_HEADER = b"\x00\x01\x00\x00"  # CDR_LE


class _Obj:
    """A decoded message: attributes named after its fields."""

    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)

    def __repr__(self) -> str:
        return f"_Obj({', '.join(f'{k}={v!r}' for k, v in self.__dict__.items())})"


def _get(obj: Any, name: str) -> Any:
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def _coerce(t: str, v: Any, default: Any) -> Any:
    if v is None:
        v = default
    if t in _FLOATS:
        return 0.0 if v is None else float(v)
    if t == "bool":
        return False if v is None else bool(v)
    return 0 if v is None else int(v)


class Codec:
    """Encoder and decoder of one ROS 2 type (see the module docstring)."""

    def __init__(self, ros_type: str, schema_text: str) -> None:
        defs: dict[str, Any] = {"builtin_interfaces/Time": TimeDefinition,
                                "builtin_interfaces/Duration": TimeDefinition}

        def keep(name: str, short: str, msgdef: Any) -> None:
            defs[name] = msgdef
            defs[short] = msgdef

        _for_each_msgdef(ros_type, schema_text, keep)
        self.ros_type = ros_type
        self._plans: dict[str, list[tuple]] = {}
        self._plan = self._make_plan(defs[ros_type], defs)

    # -- planning -------------------------------------------------------------------------------
    def _make_plan(self, msgdef: Any, defs: dict[str, Any]) -> list[tuple]:
        plan: list[tuple] = []
        for f in msgdef.fields:
            t = f.type
            fixed = t.array_size if t.is_array and t.is_fixed_size_array() else None
            bound = t.array_size if t.is_array and t.is_upper_bound else None
            default = f.default_value
            if t.is_primitive_type():
                name = t.type
                if name in _STRINGS:
                    kind = "strings" if t.is_array else "string"
                    plan.append((kind, f.name, None, None, fixed, bound, default))
                else:
                    code, size = _PRIM[name]
                    kind = "prims" if t.is_array else "prim"
                    plan.append((kind, f.name, name, (code, size), fixed, bound, default))
            else:
                sub = defs.get(f"{t.pkg_name}/{t.type}")
                if sub is None:
                    raise ValueError(f"{self.ros_type}: no definition for {t.pkg_name}/{t.type} "
                                     f"(field {f.name})")
                key = f"{t.pkg_name}/{t.type}"
                if key not in self._plans:
                    self._plans[key] = self._make_plan(sub, defs)
                kind = "nesteds" if t.is_array else "nested"
                plan.append((kind, f.name, key, None, fixed, bound, None))
        if not plan:
            plan.append(("empty", "", None, None, None, None, None))
        return plan

    # -- encoding -------------------------------------------------------------------------------
    def encode(self, value: Any) -> bytes:
        buf = bytearray(_HEADER)
        self._enc(self._plan, value, buf)
        return bytes(buf)

    def _enc(self, plan: list[tuple], value: Any, buf: bytearray) -> None:
        for kind, name, t, cs, fixed, bound, default in plan:
            if kind == "empty":
                buf.append(0)
                continue
            v = _get(value, name)
            if kind == "prim":
                code, size = cs
                if size > 1:
                    buf += b"\0" * (-(len(buf) - 4) % size)
                buf += struct.pack("<" + code, _coerce(t, v, default))
            elif kind == "string":
                self._string(buf, v if v is not None else (default if default is not None else ""))
            elif kind == "prims":
                code, size = cs
                if isinstance(v, bytes | bytearray | memoryview) and t in ("uint8", "byte"):
                    data = bytes(v)
                    if fixed is not None:
                        data = data[:fixed].ljust(fixed, b"\0")
                    else:
                        if bound is not None:
                            data = data[:bound]
                        buf += b"\0" * (-(len(buf) - 4) % 4)
                        buf += _U32.pack(len(data))
                    buf += data
                    continue
                items = list(v) if v is not None else []
                if fixed is not None:
                    items = (items + [None] * fixed)[:fixed]
                else:
                    if bound is not None:
                        items = items[:bound]
                    buf += b"\0" * (-(len(buf) - 4) % 4)
                    buf += _U32.pack(len(items))
                if items:
                    if size > 1:
                        buf += b"\0" * (-(len(buf) - 4) % size)
                    dflt = default if not isinstance(default, list) else None
                    if t in _FLOATS:
                        vals = [0.0 if x is None else float(x) for x in items]
                    else:
                        vals = [_coerce(t, x, dflt) for x in items]
                    buf += struct.pack(f"<{len(vals)}{code}", *vals)
            elif kind == "strings":
                items = list(v) if v is not None else []
                if fixed is not None:
                    items = (items + [""] * fixed)[:fixed]
                else:
                    if bound is not None:
                        items = items[:bound]
                    buf += b"\0" * (-(len(buf) - 4) % 4)
                    buf += _U32.pack(len(items))
                for s in items:
                    self._string(buf, "" if s is None else s)
            elif kind == "nested":
                self._enc(self._plans[t], v if v is not None else {}, buf)
            else:  # nesteds
                items = list(v) if v is not None else []
                if fixed is not None:
                    items = (items + [{}] * fixed)[:fixed]
                else:
                    if bound is not None:
                        items = items[:bound]
                    buf += b"\0" * (-(len(buf) - 4) % 4)
                    buf += _U32.pack(len(items))
                sub = self._plans[t]
                for item in items:
                    self._enc(sub, item if item is not None else {}, buf)

    @staticmethod
    def _string(buf: bytearray, s: Any) -> None:
        data = str(s).encode("utf-8")
        buf += b"\0" * (-(len(buf) - 4) % 4)
        buf += _U32.pack(len(data) + 1)
        buf += data
        buf.append(0)

    # -- decoding -------------------------------------------------------------------------------
    def decode(self, data: bytes) -> Any:
        data = bytes(data)
        if len(data) < 4:
            raise ValueError(f"{len(data)} bytes: shorter than the 4-byte CDR header")
        if data[1] != 1:
            raise ValueError(f"CDR header {data[:4].hex()}: only little-endian CDR (00 01) is read here")
        obj, _ = self._dec(self._plan, data, 4)
        return obj

    def _dec(self, plan: list[tuple], data: bytes, off: int) -> tuple[Any, int]:
        out: dict[str, Any] = {}
        n = len(data)
        for kind, name, t, cs, fixed, _bound, _default in plan:
            if kind == "empty":
                off += 1
                continue
            if kind == "prim":
                code, size = cs
                off += -(off - 4) % size
                if off + size > n:
                    raise ValueError(f"field {name}: data ends at byte {n}, {size} bytes needed at {off}")
                out[name] = struct.unpack_from("<" + code, data, off)[0]
                off += size
            elif kind == "string":
                out[name], off = self._read_string(data, off, name)
            elif kind == "prims":
                code, size = cs
                if fixed is not None:
                    count = fixed
                else:
                    off, count = self._count(data, off, name)
                if t in ("uint8", "byte"):
                    if off + count > n:
                        raise ValueError(f"field {name}: {count} bytes announced, {n - off} left")
                    out[name] = data[off:off + count]
                    off += count
                    continue
                if count:
                    off += -(off - 4) % size
                    if off + count * size > n:
                        raise ValueError(f"field {name}: {count} elements announced, {n - off} bytes left")
                    out[name] = list(struct.unpack_from(f"<{count}{code}", data, off))
                    off += count * size
                else:
                    out[name] = []
            elif kind == "strings":
                if fixed is not None:
                    count = fixed
                else:
                    off, count = self._count(data, off, name)
                if count > n:
                    raise ValueError(f"field {name}: {count} strings announced in {n} bytes")
                items = []
                for _ in range(count):
                    s, off = self._read_string(data, off, name)
                    items.append(s)
                out[name] = items
            elif kind == "nested":
                out[name], off = self._dec(self._plans[t], data, off)
            else:
                if fixed is not None:
                    count = fixed
                else:
                    off, count = self._count(data, off, name)
                if count > n:
                    raise ValueError(f"field {name}: {count} elements announced in {n} bytes")
                sub = self._plans[t]
                items = []
                for _ in range(count):
                    item, off = self._dec(sub, data, off)
                    items.append(item)
                out[name] = items
        return _Obj(**out), off

    @staticmethod
    def _count(data: bytes, off: int, name: str) -> tuple[int, int]:
        off += -(off - 4) % 4
        if off + 4 > len(data):
            raise ValueError(f"field {name}: data ends before its length at byte {off}")
        return off + 4, _U32.unpack_from(data, off)[0]

    def _read_string(self, data: bytes, off: int, name: str) -> tuple[str, int]:
        off, length = self._count(data, off, name)
        if off + length > len(data):
            raise ValueError(f"field {name}: a string of {length} bytes announced, {len(data) - off} left")
        if length <= 1:  # serializers differ on whether "" is length 0 or 1
            return "", off + length
        return data[off:off + length - 1].decode("utf-8"), off + length
