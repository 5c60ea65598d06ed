"""Fixed-layout ROS1 messages (MCAP ``ros1msg`` schema, ``ros1`` message encoding) without ROS.

Foxglove reads this encoding natively. A ROS1 message is its fields in schema order, little
endian, no padding: scalars as themselves, a fixed-size array ``float32[3]`` as three values with
no length prefix, a ``string`` as a uint32 length and its UTF-8 bytes. `Layout` turns a list of
``(ros type, count, name)`` fields into the schema text and a precompiled `struct.Struct`
(strings last, so one ``pack`` does all the fixed part); `decoder_from_schema` builds the reader
of a message from the schema text stored in the file (so a file is read by its own schema, never
by the code's current one). No nested types, no variable-length arrays: the recorder needs none.
"""

from __future__ import annotations

import struct
from typing import Any, Callable, Iterable, Sequence

#: ROS1 primitive type -> struct format character
FORMATS = {"bool": "?", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i", "uint32": "I",
           "int64": "q", "uint64": "Q", "float32": "f", "float64": "d", "char": "B", "byte": "b"}

Field = tuple[str, int, str]  # (ros type, count: 0 = scalar, name)


class SchemaError(ValueError):
    """A ``ros1msg`` schema this reader does not handle (nested types, variable arrays)."""


class Layout:
    """One message type: fixed fields (``count`` 0 = scalar, N = fixed array), then strings.

    ``encode(values, strings)`` takes the fixed fields' values flattened in order (a tuple or list)
    and the strings; the schema text lists the fields in the same order, after any ``constants``
    (``"uint8 WIRE_VERSION=2"``: ROS1 constants, in the text only).
    """

    def __init__(self, name: str, fields: Sequence[Field], strings: Sequence[str] = (), comment: str = "",
                 constants: Sequence[str] = ()) -> None:
        for t, _, n in fields:
            if t not in FORMATS:
                raise SchemaError(f"{name}.{n}: type {t!r} is not a ROS1 primitive ({sorted(FORMATS)})")
        self.name = name
        self.fields = tuple(fields)
        self.strings = tuple(strings)
        self.struct = struct.Struct("<" + "".join(f"{c if c else ''}{FORMATS[t]}" for t, c, _ in fields))
        self.n_values = sum(max(c, 1) for _, c, _ in fields)
        lines = [f"# {line}" for line in comment.splitlines()] + list(constants)  # "uint8 NAME=value": not serialised
        lines += [f"{t}[{c}] {n}" if c else f"{t} {n}" for t, c, n in fields]
        lines += [f"string {s}" for s in self.strings]
        self.schema_text = "\n".join(lines) + "\n"
        self.schema_bytes = self.schema_text.encode()

    def encode(self, values: Sequence[Any], strings: Iterable[str] = ()) -> bytes:
        out = self.struct.pack(*values)
        if not self.strings:
            return out
        parts = [out]
        for s in strings:
            b = s.encode()
            parts.append(len(b).to_bytes(4, "little"))
            parts.append(b)
        return b"".join(parts)


def parse_schema(text: str) -> list[tuple[str, int, str]]:
    """``(type, count, name)`` of each field of a ``ros1msg`` text (``count`` 0: scalar, -1: string)."""
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("MSG:") or line.startswith("==="):
            raise SchemaError("nested message definitions are not supported")
        typ, _, name = line.partition(" ")
        name = name.strip()
        if "=" in name:  # a constant: not in the serialised message
            continue
        count = 0
        if typ.endswith("]"):
            typ, _, n = typ[:-1].partition("[")
            if not n:
                raise SchemaError(f"{raw.strip()!r}: variable-length arrays are not supported")
            count = int(n)
        if typ == "string":
            if count:
                raise SchemaError(f"{raw.strip()!r}: string arrays are not supported")
            count = -1
        elif typ not in FORMATS:
            raise SchemaError(f"{raw.strip()!r}: {typ!r} is not a ROS1 primitive")
        out.append((typ, count, name))
    return out


def decoder_from_schema(text: str) -> Callable[[bytes], dict[str, Any]]:
    """A function that decodes one message into ``{name: value}`` (arrays as lists). Raises
    `SchemaError` for a schema it cannot read; the decoder raises ValueError on short data."""
    steps: list[tuple[Any, list[tuple[str, int]]]] = []  # (Struct, [(name, count)]) or (None, [(name, -1)])
    fmt, names = "", []
    for typ, count, name in parse_schema(text):
        if count == -1:
            if fmt:
                steps.append((struct.Struct("<" + fmt), names))
                fmt, names = "", []
            steps.append((None, [(name, -1)]))
            continue
        fmt += f"{count if count else ''}{FORMATS[typ]}"
        names.append((name, count))
    if fmt:
        steps.append((struct.Struct("<" + fmt), names))

    def decode(data: bytes) -> dict[str, Any]:
        out: dict[str, Any] = {}
        p = 0
        for st, fields in steps:
            if st is None:
                if p + 4 > len(data):
                    raise ValueError("a string length runs past the message's end")
                n = int.from_bytes(data[p:p + 4], "little")
                if p + 4 + n > len(data):
                    raise ValueError("a string runs past the message's end")
                out[fields[0][0]] = bytes(data[p + 4:p + 4 + n]).decode("utf-8", "replace")
                p += 4 + n
                continue
            if p + st.size > len(data):
                raise ValueError(f"{len(data)} bytes, the schema needs at least {p + st.size}")
            vals = st.unpack_from(data, p)
            p += st.size
            i = 0
            for name, count in fields:
                if count:
                    out[name] = list(vals[i:i + count])
                    i += count
                else:
                    out[name] = vals[i]
                    i += 1
        if p != len(data):
            raise ValueError(f"{len(data) - p} bytes after the last field")
        return out

    return decode
