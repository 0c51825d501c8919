"""The project's one YAML loader: safe types only, and no anchors, aliases or absurd documents.

Every configuration, calibration, scenario, goal and launch file, and every ``KEY=VALUE`` value given on
a command line, is parsed by :func:`load_yaml`. On top of PyYAML's safe loader it refuses, before it
builds anything:

* anchors (``&name``) and aliases (``*name``), merge keys ``<<: *name`` included: a few hundred bytes of
  nested aliases ("billion laughs") expand to billions of values in whatever walks the result, and no
  file of this project needs them;
* files larger than :data:`MAX_BYTES` (read no further than that), more than :data:`MAX_NODES` values,
  and collections nested deeper than :data:`MAX_DEPTH`.

The refusal is a :class:`RefusedYAMLError`, a :class:`yaml.YAMLError`, so every loader's existing
``except yaml.YAMLError`` turns it into its own error class; its message names the file, the line and
column, the field, and what was expected. Numbers in exponent notation read as YAML 1.2 reads them
(``2e-4`` is a float, not the text YAML 1.1 makes of it). Integers, floats and dates that do not convert
(an integer of more than 4300 digits, ``!!float abc``, month 13) become a ``yaml.YAMLError`` at their
line too, and bytes that are not UTF-8 a ``yaml.YAMLError`` naming their position, instead of a bare
``ValueError``. Mapping keys must be text (every key in this project is a field name): ``1:``, ``~:``,
``yes:`` or a date as a key is a ``yaml.YAMLError`` at its line, not a ``None`` or ``True`` key for a
parser to trip over.

It lives in ``robot_driver`` because that is the one pure package the dependency table already lets
another pure package import, and the module imports only PyYAML and the standard library, so
``vision``, ``controller`` and ``sim_hw`` share it (and ``omniservo`` with them) without pulling in
serial or MAVLink code and without any pure package importing the runtime.
"""

from __future__ import annotations

import io
import os
import re
import stat
from typing import Any

import yaml

#: Largest file (bytes; characters for text given directly). Shipped configurations are a few KiB.
MAX_BYTES = 4 * 1024 * 1024
#: Most nested mappings/lists. Shipped configurations nest 4 deep.
MAX_DEPTH = 32
#: Most values (scalars, mappings and lists) in one document. Shipped configurations have a few hundred.
MAX_NODES = 50_000

_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader) if yaml.__with_libyaml__ else yaml.SafeLoader
_STR = "tag:yaml.org,2002:str"
_KINDS = {"int": "an integer", "float": "a number", "null": "null", "bool": "a boolean",
          "timestamp": "a date", "seq": "a list", "map": "a mapping", "binary": "binary data"}
_NODE_EVENTS = (yaml.ScalarEvent, yaml.SequenceStartEvent, yaml.MappingStartEvent, yaml.AliasEvent)


class RefusedYAMLError(yaml.YAMLError):
    """A YAML document this project does not accept: not valid YAML, anchors or aliases, too large or
    too deep, a key that is not text or is given twice. The message is one line naming the file.

    ``where`` is the file (or the given name), ``line`` and ``column`` count from 1 (0 when the whole
    file is refused)."""

    def __init__(self, message: str, where: str, line: int = 0, column: int = 0):
        super().__init__(message)
        self.where, self.line, self.column = where, line, column


class _Constructor(_Loader):
    """The safe loader, with conversion failures (``ValueError``) reported at their node, and mapping
    keys that are not text, or given twice, refused at theirs."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)  # merged keys are checked too (flattening twice is a no-op)
            seen: dict[str, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _STR and isinstance(key_node, yaml.ScalarNode):
                    if key_node.value in seen:
                        # YAML itself keeps the last one silently: a setting given twice is a mistake
                        raise yaml.constructor.ConstructorError(
                            None, None,
                            f"field '{_clip(key_node.value)}' given twice (first at line "
                            f"{seen[key_node.value]}); expected each field once",
                            key_node.start_mark,
                        )
                    seen[key_node.value] = key_node.start_mark.line + 1
                if key_node.tag != _STR:
                    kind = key_node.tag.rsplit(":", 1)[-1]
                    shown = f"{_short(key_node.value)} " if isinstance(key_node, yaml.ScalarNode) else ""
                    raise yaml.constructor.ConstructorError(
                        None, None,
                        f"mapping key {shown}is {_KINDS.get(kind, kind)}; expected a text key (a field "
                        "name; quote it if it is meant as text)",
                        key_node.start_mark,
                    )
        return super().construct_mapping(node, deep)

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError) as exc:
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot convert the value {_short(getattr(node, 'value', ''))}: {exc}",
                node.start_mark,
            ) from None


# YAML 1.1 (PyYAML) reads a number in exponent notation without a decimal point or without the exponent's
# sign (``2e-4``, ``1e3``, ``1.5e3``) as text, so ``s_tol: 2e-4`` was refused as "not a number"; YAML 1.2
# and every engineer read it as a float. Those forms resolve to floats here (this loader only).
_Constructor.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _clip(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _short(value: Any, n: int = 40) -> str:
    return _clip(repr(value) if isinstance(value, str) else str(value), n)


def _field(stack: list[list]) -> str:
    """The dotted field of the node about to start under ``stack`` (``limits.max_v``, ``start[0]``)."""
    out = ""
    for is_map, expecting_key, key, index in stack:
        if not is_map:
            out += f"[{index}]"
        elif expecting_key:
            return f"a key of {out!r}" if out else "a key at the top level"
        else:
            out += ("." if out else "") + key
    return f"field {_short(out, 120)}" if out else "the top level"


def _done(stack: list[list], value: str | None) -> None:
    """A node under the top frame of ``stack`` is complete (``value``: a scalar's text, else None)."""
    if not stack:
        return
    top = stack[-1]
    if not top[0]:
        top[3] += 1
    elif top[1]:
        top[1], top[2] = False, ("<key>" if value is None else _clip(value))
    else:
        top[1] = True


def _scan(events, where: str, max_depth: int, max_nodes: int) -> None:
    """Walk the parser's events once, refusing anchors, aliases, deep nesting and too many values."""
    stack: list[list] = []  # one frame per open collection: [is_map, expecting_key, key, index]
    nodes = 0
    merge_key = False  # the previous event was the plain scalar '<<' in key position
    for ev in events:
        if isinstance(ev, _NODE_EVENTS):
            mark = ev.start_mark
            at = f"{where}, line {mark.line + 1}, column {mark.column + 1}"

            def refuse(what: str, expected: str, _mark=mark, _at=at) -> None:
                raise RefusedYAMLError(
                    f"{_at}: {_field(stack)}: {what}; expected {expected}", where, _mark.line + 1,
                    _mark.column + 1,
                )

            plain = "(anchors '&' and aliases '*' are not accepted)"
            if isinstance(ev, yaml.AliasEvent):
                name = _clip(ev.anchor)
                if merge_key:
                    refuse(f"merge key '<<: *{name}' refused", f"the merged fields written out {plain}")
                refuse(f"alias '*{name}' refused", f"the value written out in place {plain}")
            if ev.anchor is not None:
                name = _clip(ev.anchor)
                refuse(f"anchor '&{name}' refused", f"a plain value {plain}")
            nodes += 1
            if nodes > max_nodes:
                refuse(f"more than {max_nodes} values", f"at most {max_nodes} values in one file")
            in_key = bool(stack) and stack[-1][0] and stack[-1][1]
            merge_key = isinstance(ev, yaml.ScalarEvent) and in_key and ev.value == "<<" and ev.implicit[0]
            if isinstance(ev, yaml.ScalarEvent):
                _done(stack, ev.value)
            else:
                if len(stack) >= max_depth:
                    refuse(f"nested more than {max_depth} deep", f"at most {max_depth} nested mappings/lists")
                stack.append([isinstance(ev, yaml.MappingStartEvent), True, "", 0])
        elif isinstance(ev, yaml.CollectionEndEvent):
            merge_key = False
            stack.pop()
            _done(stack, None)


def load_yaml(
    path: str | os.PathLike[str],
    text: str | bytes | None = None,
    *,
    max_bytes: int = MAX_BYTES,
    max_depth: int = MAX_DEPTH,
    max_nodes: int = MAX_NODES,
) -> Any:
    """The one YAML document in the file ``path`` (or in ``text``, then ``path`` only names it).

    Raises :class:`RefusedYAMLError` (see the module docstring) or another :class:`yaml.YAMLError`
    naming the file, line and column; :class:`OSError` if the file cannot be read. An empty document is
    ``None``, as with ``yaml.safe_load``.
    """
    where = str(path)
    data: str | bytes
    if text is None:
        data, size = _read(path, max_bytes)
    else:
        data, size = text, len(text)
    if size > max_bytes:
        unit = "characters" if isinstance(data, str) else "bytes"
        raise RefusedYAMLError(
            f"{where}: more than {max_bytes} {unit}; expected a YAML file of at most {max_bytes} {unit}",
            where,
        )

    def stream():
        s = io.StringIO(data) if isinstance(data, str) else io.BytesIO(data)
        s.name = where  # the parser's own messages then name the file
        return s

    try:
        scanner = _Loader(stream())
        try:
            _scan(_events(scanner), where, max_depth, max_nodes)
        finally:
            scanner.dispose()
        loader = _Constructor(stream())
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.reader.ReaderError as e:  # bytes that are not the text they claim to be
        raise RefusedYAMLError(f"{where}, position {e.position}: not valid text ({e.reason})", where
                               ) from None
    except yaml.MarkedYAMLError as e:  # one line, as the refusals: the file, the line, what is wrong
        mark = e.problem_mark
        what = " ".join(x for x in (e.context, e.problem) if x) or str(e).splitlines()[0]
        if mark is None:
            raise RefusedYAMLError(f"{where}: {what}", where) from None
        raise RefusedYAMLError(f"{where}, line {mark.line + 1}, column {mark.column + 1}: {what}", where,
                               mark.line + 1, mark.column + 1) from None


def _read(path: str | os.PathLike[str], max_bytes: int) -> tuple[bytes, int]:
    """``(the file's bytes, its size)``. A regular file larger than ``max_bytes`` is not read at all;
    anything else is read in small pieces and no further than ``max_bytes + 1``."""
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        if stat.S_ISREG(st.st_mode) and st.st_size > max_bytes:
            return b"", st.st_size
        chunks, n = [], 0
        while n <= max_bytes:
            chunk = f.read(min(1 << 16, max_bytes + 1 - n))
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
    return b"".join(chunks), n


def _events(loader):
    while loader.check_event():
        yield loader.get_event()


__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_NODES", "RefusedYAMLError", "load_yaml"]
