"""The messages of the bus, read from their ``.msg`` definitions, and their ROS 2 CDR codec.

The definitions in ``blindswitch/msg/`` are copies of the repository's ``schemas/msg/``
(a test of the Rust contract keeps them byte-identical). Each becomes a dataclass at import
time, so a field added to a ``.msg`` file is a field here with no code to change.

Wire format, as the Rust side writes it (``schemas/src/codec.rs``): the 4-byte encapsulation
header ``00 01 00 00`` (little-endian plain CDR), then the fields in order, each primitive
aligned to its own size counted from the end of the header; strings and unbounded sequences
carry a ``uint32`` length first (a string's counts its closing NUL). Decoding is as strict as
Rust's: fixed arrays must be complete and at most 3 zero bytes of padding may follow.
"""

from __future__ import annotations

import dataclasses
import struct
from importlib import resources
from typing import Any, ClassVar

import numpy as np

#: Encapsulation header of little-endian plain CDR.
CDR_LE_HEADER = b"\x00\x01\x00\x00"

#: The package of every message type: ``blindswitch_msgs/msg/<Name>``.
TYPE_PREFIX = "blindswitch_msgs/msg/"

# (struct code, size, numpy dtype) of each primitive.
_PRIMITIVES = {
    "bool": ("?", 1, np.bool_),
    "uint8": ("B", 1, np.uint8),
    "int8": ("b", 1, np.int8),
    "uint16": ("H", 2, np.uint16),
    "int16": ("h", 2, np.int16),
    "uint32": ("I", 4, np.uint32),
    "int32": ("i", 4, np.int32),
    "uint64": ("Q", 8, np.uint64),
    "int64": ("q", 8, np.int64),
    "float32": ("f", 4, np.float32),
    "float64": ("d", 8, np.float64),
}


class MsgDefError(ValueError):
    """A line of a ``.msg`` file could not be parsed."""


class DecodeError(ValueError):
    """A payload is not a valid message of the expected type; says which field."""


@dataclasses.dataclass(frozen=True)
class Field:
    """One field of a definition: ``float64[16] position_rad``."""

    name: str
    primitive: str
    #: None for a single value, -1 for an unbounded sequence ``T[]``, else the fixed length.
    length: int | None


def parse_msg(text: str) -> tuple[list[Field], dict[str, int | float | str]]:
    """The fields (in wire order) and constants of a ``.msg`` definition."""
    fields, constants = [], {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) != 2:
            raise MsgDefError(f"line {number}: expected `type name`: `{raw}`")
        ty, rest = parts[0], parts[1].strip()
        length = None
        if "[" in ty:
            ty, dims = ty.split("[", 1)
            if not dims.endswith("]"):
                raise MsgDefError(f"line {number}: unclosed `[`: `{raw}`")
            dims = dims[:-1]
            length = -1 if dims == "" else int(dims)
        if ty not in _PRIMITIVES and ty != "string":
            raise MsgDefError(f"line {number}: `{ty}` is not a primitive type: `{raw}`")
        if "=" in rest:
            name, value = (s.strip() for s in rest.split("=", 1))
            constants[name] = value if ty == "string" else (float(value) if "float" in ty else int(value))
        else:
            fields.append(Field(rest, ty, length))
    return fields, constants


class Message:
    """What every generated message type has besides its fields."""

    #: ``blindswitch_msgs/msg/<Name>``.
    TYPE_NAME: ClassVar[str]
    #: The ``.msg`` text it was made from.
    DEFINITION: ClassVar[str]
    FIELDS: ClassVar[list[Field]]

    def __post_init__(self):
        # Arrays given as lists (or of another dtype) become arrays of the field's type, so a
        # message reads the same whether it was built here or decoded.
        for f in self.FIELDS:
            if f.length is not None and f.primitive != "string":
                setattr(self, f.name, np.asarray(getattr(self, f.name), dtype=_PRIMITIVES[f.primitive][2]))

    def encode(self) -> bytes:
        """This message as CDR with its encapsulation header."""
        return encode(self)

    @classmethod
    def decode(cls, payload: bytes):
        """A message of this type from a CDR payload; :class:`DecodeError` names the field."""
        return decode(cls, payload)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain Python values (arrays as lists), as ``topic echo`` prints them."""
        out = {}
        for f in self.FIELDS:
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def _default(f: Field):
    if f.length is None:
        return "" if f.primitive == "string" else _PRIMITIVES[f.primitive][2](0).item()
    if f.primitive == "string":
        return [""] * max(f.length, 0)
    return np.zeros(max(f.length, 0), dtype=_PRIMITIVES[f.primitive][2])


def _make_type(name: str, text: str) -> type:
    fields, constants = parse_msg(text)
    spec = [(f.name, Any, dataclasses.field(default_factory=lambda f=f: _default(f))) for f in fields]
    namespace = {"TYPE_NAME": TYPE_PREFIX + name, "DEFINITION": text, "FIELDS": fields, **constants}
    cls = dataclasses.make_dataclass(name, spec, bases=(Message,), namespace=namespace, eq=False)
    cls.__module__ = "blindswitch.messages"
    cls.__doc__ = next((line[1:].strip() for line in text.splitlines() if line.startswith("#")), name)
    return cls


def load_types() -> dict[str, type]:
    """Every message type of the package's ``msg/`` folder, by short name (``HandState``)."""
    types = {}
    for entry in sorted(resources.files("blindswitch").joinpath("msg").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".msg"):
            name = entry.name[: -len(".msg")]
            types[name] = _make_type(name, entry.read_text(encoding="utf-8"))
    return types


class _Writer:
    def __init__(self):
        self.out = bytearray()

    def align(self, n: int):
        self.out += b"\x00" * (-len(self.out) % n)

    def put(self, code: str, size: int, *values):
        self.align(size)
        self.out += struct.pack("<" + code * len(values), *values)


def stamp_of(payload: bytes) -> int | None:
    """The ``stamp_ns`` of a payload without decoding it (every message's first field is its
    ``uint64`` stamp, right after the header), or None for one too short to hold it."""
    return int.from_bytes(payload[4:12], "little") if len(payload) >= 12 else None


def encode(message: Message) -> bytes:
    """``message`` as CDR with its encapsulation header."""
    w = _Writer()
    for f in message.FIELDS:
        v = getattr(message, f.name)
        if f.primitive == "string":
            items = [v] if f.length is None else list(v)
            if f.length == -1:
                w.put("I", 4, len(items))
            elif f.length is not None and len(items) != f.length:
                raise ValueError(f"{message.TYPE_NAME}: field `{f.name}` has {len(items)} strings, the type has {f.length}")
            for s in items:
                b = s.encode("utf-8")
                w.put("I", 4, len(b) + 1)
                w.out += b + b"\x00"
            continue
        code, size, dtype = _PRIMITIVES[f.primitive]
        if f.length is None:
            w.put(code, size, v)
            continue
        a = np.asarray(v, dtype=dtype)
        if f.length == -1:
            w.put("I", 4, a.size)
        elif a.size != f.length:
            raise ValueError(f"{message.TYPE_NAME}: field `{f.name}` has {a.size} values, the type has {f.length}")
        if a.size:
            w.align(size)
            w.out += a.astype(np.dtype(dtype).newbyteorder("<"), copy=False).tobytes()
    return CDR_LE_HEADER + bytes(w.out)


def decode(cls: type, payload: bytes):
    """A ``cls`` from a CDR payload, as strictly as the Rust decoder."""
    name = cls.TYPE_NAME
    if len(payload) < 4:
        raise DecodeError(f"{name}: payload of {len(payload)} bytes is shorter than the 4-byte CDR header")
    if payload[0:2] != CDR_LE_HEADER[0:2]:
        raise DecodeError(f"{name}: CDR header {payload[:4].hex()} is not little-endian CDR (00 01 xx xx)")
    body = memoryview(payload)[4:]
    pos = 0
    values = {}

    def take(field: str, size: int, align: int) -> memoryview:
        nonlocal pos
        pos += -pos % align
        if pos + size > len(body):
            raise DecodeError(f"{name}: payload ends inside field `{field}` ({len(payload)} bytes in all)")
        chunk = body[pos : pos + size]
        pos += size
        return chunk

    def string(field: str) -> str:
        (n,) = struct.unpack("<I", take(field, 4, 4))
        raw = bytes(take(field, n, 1))
        if n == 0 or raw[-1] != 0:
            raise DecodeError(f"{name}: field `{field}` is invalid: a string without its closing NUL")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError as e:
            raise DecodeError(f"{name}: field `{field}` is invalid: {e}") from None

    for f in cls.FIELDS:
        if f.primitive == "string":
            if f.length is None:
                values[f.name] = string(f.name)
            else:
                n = f.length if f.length >= 0 else struct.unpack("<I", take(f.name, 4, 4))[0]
                values[f.name] = [string(f"{f.name}[{i}]") for i in range(n)]
            continue
        code, size, dtype = _PRIMITIVES[f.primitive]
        if f.length is None:
            (v,) = struct.unpack("<" + code, take(f.name, size, size))
            if f.primitive == "bool" and body[pos - 1] > 1:
                raise DecodeError(f"{name}: field `{f.name}` is invalid: {body[pos - 1]} is not a bool")
            values[f.name] = v
            continue
        n = f.length if f.length >= 0 else struct.unpack("<I", take(f.name, 4, 4))[0]
        if n * size > len(body) - pos:
            raise DecodeError(f"{name}: payload ends inside field `{f.name}` ({len(payload)} bytes in all)")
        raw = take(f.name, n * size, size if n else 1)
        a = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).astype(dtype)
        if f.primitive == "bool" and n and np.frombuffer(raw, dtype=np.uint8).max() > 1:
            raise DecodeError(f"{name}: field `{f.name}` is invalid: a value is not a bool")
        values[f.name] = a
    extra = bytes(body[pos:])
    if len(extra) > 3 or any(extra):
        raise DecodeError(
            f"{name}: {len(extra)} bytes left over after the message (it is not a {name}, or an array is too long)"
        )
    return cls(**values)
