"""ROS1 messages (MCAP ``ros1msg`` schema, ``ros1`` message encoding) without ROS.

Foxglove reads this encoding natively. A ROS1 message is its fields in schema order, little
endian, no padding: scalars as themselves, a fixed-size array ``float32[3]`` as three values with
no length prefix, a ``string`` as a uint32 length and its UTF-8 bytes, a variable-length array
(``companion/VoSample[] vo``, ``float32[] x``) as a uint32 element count and its elements. A
schema is a ROS1 *full* message definition: the message's own fields, then each type it uses
after a line of ``=`` and a ``MSG: package/Name`` line (as ``rosbag`` and Foxglove write them).

`Layout` turns a list of ``(ros type, count, name)`` fields into the schema text and a precompiled
`struct.Struct` (then strings, then variable-length arrays of nested `Layout` messages, so one
``pack`` does all the fixed part); `decoder_from_schema` builds the reader of a message from the
schema text stored in the file (so a file is read by its own schema, never by the code's current
one): nested types, single or in variable-length arrays, and variable-length primitive arrays.
"""

from __future__ import annotations

import struct
from typing import Any, Callable, Iterable, Sequence

#: ROS1 primitive type -> struct format character
FORMATS = {"bool": "?", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i", "uint32": "I",
           "int64": "q", "uint64": "Q", "float32": "f", "float64": "d", "char": "B", "byte": "b"}
#: the separator line before each dependent type of a full message definition
SEPARATOR = "=" * 80
#: nesting deeper than this is refused (a schema from a file is not trusted)
MAX_DEPTH = 8

Field = tuple[str, int, str]  # (ros type, count: 0 = scalar, name)


class SchemaError(ValueError):
    """A ``ros1msg`` schema this reader does not handle (unknown types, string arrays, cycles)."""


class Layout:
    """One message type: fixed fields (``count`` 0 = scalar, N = fixed array), then strings, then
    variable-length arrays of other `Layout` messages (``arrays``: ``(layout, name)``).

    ``encode(values, strings, arrays)`` takes the fixed fields' values flattened in order (a tuple
    or list), the strings, and per array the elements already encoded (``layout.encode(...)``
    bytes); the schema text lists the fields in the same order, after any ``constants``
    (``"uint8 WIRE_VERSION=2"``: ROS1 constants, in the text only), then the dependent types.
    """

    def __init__(self, name: str, fields: Sequence[Field], strings: Sequence[str] = (), comment: str = "",
                 constants: Sequence[str] = (), arrays: Sequence[tuple["Layout", str]] = ()) -> None:
        for t, _, n in fields:
            if t not in FORMATS:
                raise SchemaError(f"{name}.{n}: type {t!r} is not a ROS1 primitive ({sorted(FORMATS)})")
        self.name = name
        self.fields = tuple(fields)
        self.strings = tuple(strings)
        self.arrays = tuple(arrays)
        self.struct = struct.Struct("<" + "".join(f"{c if c else ''}{FORMATS[t]}" for t, c, _ in fields))
        self.n_values = sum(max(c, 1) for _, c, _ in fields)
        lines = [f"# {line}" for line in comment.splitlines()] + list(constants)  # "uint8 NAME=value": not serialised
        lines += [f"{t}[{c}] {n}" if c else f"{t} {n}" for t, c, n in fields]
        lines += [f"string {s}" for s in self.strings]
        lines += [f"{sub.name}[] {n}" for sub, n in self.arrays]
        self.own_text = "\n".join(lines) + "\n"
        deps: dict[str, Layout] = {}
        self._dependencies(deps)
        self.schema_text = self.own_text + "".join(f"{SEPARATOR}\nMSG: {d.name}\n{d.own_text}" for d in deps.values())
        self.schema_bytes = self.schema_text.encode()

    def _dependencies(self, out: dict) -> None:
        for sub, _ in self.arrays:
            if sub.name not in out:
                out[sub.name] = sub
                sub._dependencies(out)

    def encode(self, values: Sequence[Any], strings: Iterable[str] = (), arrays: Sequence[Sequence[bytes]] = ()) -> bytes:
        out = self.struct.pack(*values)
        if not self.strings and not self.arrays:
            return out
        parts = [out]
        for s in strings:
            b = s.encode()
            parts.append(len(b).to_bytes(4, "little"))
            parts.append(b)
        for elements in arrays:
            parts.append(len(elements).to_bytes(4, "little"))
            parts.extend(elements)
        return b"".join(parts)


def split_definitions(text: str) -> tuple[str, dict[str, str]]:
    """A full message definition -> (the main message's text, {dependent type name: its text})."""
    blocks, current, name = {}, [], None
    main = None
    for raw in text.splitlines():
        line = raw.strip()
        if line and set(line) == {"="}:
            if name is None:
                main = "\n".join(current)
            else:
                blocks[name] = "\n".join(current)
            current, name = [], ""
            continue
        if name == "" and line.startswith("MSG:"):
            name = line[4:].strip()
            if not name:
                raise SchemaError(f"{raw.strip()!r}: a MSG: line without a type name")
            continue
        current.append(raw)
    if name is None:
        return "\n".join(current), {}
    if name == "":
        raise SchemaError("a separator line not followed by a MSG: line")
    blocks[name] = "\n".join(current)
    return main or "", blocks


def parse_schema(text: str) -> list[tuple[str, int, str]]:
    """``(type, count, name)`` of each field of one message's text (``count`` 0: scalar, N: fixed
    array, -1: string, -2: variable-length array); ``type`` is a primitive or a message type name."""
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("MSG:"):
            raise SchemaError(f"{raw.strip()!r}: a MSG: line without the separator line before it")
        typ, _, name = line.partition(" ")
        name = name.strip()
        if "=" in name:  # a constant: not in the serialised message
            continue
        if not name or " " in name:
            raise SchemaError(f"{raw.strip()!r}: not a 'type name' field line")
        count = 0
        if typ.endswith("]"):
            typ, _, n = typ[:-1].partition("[")
            count = int(n) if n else -2
            if count == 0 or count < -2:
                raise SchemaError(f"{raw.strip()!r}: an array of {n} elements")
        if typ == "string":
            if count:
                raise SchemaError(f"{raw.strip()!r}: string arrays are not supported")
            count = -1
        out.append((typ, count, name))
    return out


def _resolve(typ: str, package: str, defs: dict[str, str]) -> str:
    if typ in defs:
        return typ
    if "/" not in typ and f"{package}/{typ}" in defs:  # ROS1: a bare name is of the same package
        return f"{package}/{typ}"
    raise SchemaError(f"type {typ!r} is neither a ROS1 primitive nor defined in the schema ({sorted(defs)})")


def _build(text: str, package: str, defs: dict[str, str], stack: tuple[str, ...]) -> Callable:
    """decode(data, p) -> (dict, new p) for one message's text."""
    if len(stack) > MAX_DEPTH:
        raise SchemaError(f"types nested deeper than {MAX_DEPTH}: {' > '.join(stack)}")
    steps: list[tuple[str, Any, Any]] = []  # ("s", Struct, [(name, count)]) | ("str", name) | ("var"/"one", name, ...)
    fmt, names = "", []

    def close() -> None:
        nonlocal fmt, names
        if fmt:
            steps.append(("s", struct.Struct("<" + fmt), names))
            fmt, names = "", []

    for typ, count, name in parse_schema(text):
        if typ in FORMATS and count >= 0:
            fmt += f"{count if count else ''}{FORMATS[typ]}"
            names.append((name, count))
            continue
        close()
        if count == -1:
            steps.append(("str", name, None))
        elif typ in FORMATS:  # count -2: a variable-length primitive array
            steps.append(("prim", name, struct.Struct("<" + FORMATS[typ])))
        else:
            full = _resolve(typ, package, defs)
            if full in stack:
                raise SchemaError(f"type {full!r} contains itself ({' > '.join(stack + (full,))})")
            sub = _build(defs[full], full.partition("/")[0], defs, stack + (full,))
            steps.append(("var" if count == -2 else "one", name, (sub, count)))
    close()

    def decode(data: bytes, p: int) -> tuple[dict[str, Any], int]:
        out: dict[str, Any] = {}
        size = len(data)
        for kind, a, b in steps:
            if kind == "s":
                if p + a.size > size:
                    raise ValueError(f"{size} bytes, the schema needs at least {p + a.size}")
                vals = a.unpack_from(data, p)
                p += a.size
                i = 0
                for name, count in b:
                    if count:
                        out[name] = list(vals[i:i + count])
                        i += count
                    else:
                        out[name] = vals[i]
                        i += 1
                continue
            if kind == "one":
                out[a], p = b[0](data, p)
                continue
            if p + 4 > size:
                raise ValueError(f"the length of {a!r} runs past the message's end")
            n = int.from_bytes(data[p:p + 4], "little")
            p += 4
            if kind == "str":
                if p + n > size:
                    raise ValueError(f"string {a!r} runs past the message's end")
                out[a] = bytes(data[p:p + n]).decode("utf-8", "replace")
                p += n
            elif kind == "prim":
                if p + n * b.size > size:
                    raise ValueError(f"array {a!r} of {n} elements runs past the message's end")
                out[a] = list(struct.unpack_from(f"<{n}{b.format[-1]}", data, p))
                p += n * b.size
            else:  # var: every element takes at least one byte unless it is empty, so n is bounded by the data
                if n > size - p and n > 0:
                    raise ValueError(f"array {a!r} declares {n} elements, {size - p} bytes are left")
                items = []
                for _ in range(n):
                    item, q = b[0](data, p)
                    if q == p:
                        raise ValueError(f"array {a!r}: an element of 0 bytes")
                    items.append(item)
                    p = q
                out[a] = items
        return out, p

    return decode


def decoder_from_schema(text: str, name: str = "") -> Callable[[bytes], dict[str, Any]]:
    """A function that decodes one message into ``{name: value}`` (arrays as lists, nested messages
    as dicts, arrays of them as lists of dicts). ``name``: the schema's type name (its package
    resolves bare type names). Raises `SchemaError` for a schema it cannot read; the decoder
    raises ValueError on short or long data."""
    main, defs = split_definitions(text)
    top = _build(main, name.partition("/")[0], defs, (name or "<main>",))

    def decode(data: bytes) -> dict[str, Any]:
        out, p = top(data, 0)
        if p != len(data):
            raise ValueError(f"{len(data) - p} bytes after the last field")
        return out

    return decode
