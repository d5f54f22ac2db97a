"""Numpy dtypes for fixed-layout CDR messages, derived from their ros2msg definition.

A message whose fields all have a fixed size, except strings that are constant within a
topic (``frame_id``), has the same byte layout in every message of that topic. Given the
definition and one sample message (to read the string lengths), :func:`cdr_dtype` builds a
structured dtype with CDR alignment, so a whole topic decodes with one ``np.frombuffer``.
Tested against mcap-ros2-support's generic decoder.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from sovkit.errors import SchemaError
from sovkit.schemas.registry import PRIMITIVES, msg_text

SIZES = {
    "bool": ("u1", 1),
    "byte": ("u1", 1),
    "char": ("u1", 1),
    "int8": ("i1", 1),
    "uint8": ("u1", 1),
    "int16": ("<i2", 2),
    "uint16": ("<u2", 2),
    "int32": ("<i4", 4),
    "uint32": ("<u4", 4),
    "float32": ("<f4", 4),
    "int64": ("<i8", 8),
    "uint64": ("<u8", 8),
    "float64": ("<f8", 8),
}
HEADER = 4  # CDR encapsulation; alignment counts from here


class NotFixedLayout(SchemaError):
    """The message has a variable-length field, so no fixed dtype exists."""


@dataclass(frozen=True)
class _Field:
    type_name: str  # base type, package-qualified for nested
    name: str
    count: int | None  # None: scalar; n: fixed array; -1: unbounded sequence


def _fields(type_name: str) -> list[_Field]:
    package = type_name.split("/", maxsplit=1)[0]
    out = []
    for raw in msg_text(type_name).splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue
        ftype, fname = line.split()[:2]
        count: int | None = None
        if "[" in ftype:
            ftype, bracket = ftype.split("[", 1)
            inner = bracket.rstrip("]")
            count = int(inner) if inner.isdigit() else -1
        if ftype not in PRIMITIVES:
            ftype = "std_msgs/Header" if ftype == "Header" else (ftype if "/" in ftype else f"{package}/{ftype}")
        out.append(_Field(ftype, fname, count))
    return out


def cdr_dtype(schema_name: str, sample: bytes) -> np.dtype[np.void]:
    """Structured dtype of ``schema_name`` messages laid out like ``sample``.

    Nested fields are flattened with dotted names (``header.stamp.sec``). Raises
    NotFixedLayout for sequences (``uint8[]``) and other variable-size fields.
    """
    parts = schema_name.split("/")
    type_name = f"{parts[0]}/{parts[-1]}"
    names: list[str] = []
    formats: list[object] = []
    offsets: list[int] = []
    pos = HEADER

    def align(n: int) -> None:
        nonlocal pos
        pos += (-(pos - HEADER)) % n

    def walk(tname: str, prefix: str) -> None:
        nonlocal pos
        for f in _fields(tname):
            full = f"{prefix}{f.name}"
            if f.count == -1:
                raise NotFixedLayout(f"{schema_name}: field {full} is a sequence")
            if f.type_name == "string":
                if f.count is not None:
                    raise NotFixedLayout(f"{schema_name}: field {full} is a string array")
                align(4)
                if pos + 4 > len(sample):
                    raise SchemaError(f"{schema_name}: sample message too short at {full}")
                (length,) = struct.unpack_from("<I", sample, pos)
                names.append(f"{full}.__len")
                formats.append("<u4")
                offsets.append(pos)
                pos += 4
                names.append(full)
                formats.append(f"S{length}")
                offsets.append(pos)
                pos += length
            elif f.type_name in SIZES:
                fmt, size = SIZES[f.type_name]
                align(size)
                names.append(full)
                formats.append((fmt, (f.count,)) if f.count else fmt)
                offsets.append(pos)
                pos += size * (f.count or 1)
            elif f.count is not None:
                for i in range(f.count):
                    walk(f.type_name, f"{full}[{i}].")
            else:
                walk(f.type_name, f"{full}.")

    walk(type_name, "")
    extra = len(sample) - pos
    if not 0 <= extra < 8:  # some serializers pad the end to 4 or 8 bytes
        raise SchemaError(f"{schema_name}: sample is {len(sample)} bytes, the layout {pos}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": len(sample)})


def stamp_ns(arr: np.ndarray, field: str = "header.stamp") -> np.ndarray:
    """int64 ns from the ``sec``/``nanosec`` fields of a decoded array."""
    return arr[f"{field}.sec"].astype(np.int64) * 1_000_000_000 + arr[f"{field}.nanosec"].astype(np.int64)
