"""``sov export``: one topic's decoded messages as a flat table (CSV or Parquet).

One row per message: ``log_time``, ``publish_time``, ``sequence`` (the MCAP record), then one
column per field, nested fields dotted (``linear_acceleration.x``), fixed arrays and
sequences indexed (``orientation_covariance.0``, ``status.0.name``). Byte payloads
(``uint8[]``: JPEGs, raw chunks) become ``<field>.size``: a table is not where images go.
Topics whose messages all have one fixed CDR layout (Imu, NavSatFix, ...) are decoded in
bulk with numpy (:func:`sovkit.schemas.cdr_layout.cdr_dtype`); the rest through the
generic decoder of mcap-ros2-support.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from sovkit.alignment.mcap_fast import TopicArrays, read_topics
from sovkit.errors import ConfigError, LogFormatError, SovError
from sovkit.schemas.cdr_layout import cdr_dtype
from sovkit.schemas.registry import decoder

FORMATS = ("csv", "parquet")
MAX_EXPAND = 64  # numeric arrays up to this length get a column per element


def _fast_columns(arr: TopicArrays) -> dict[str, list[Any]] | None:
    """Columns of a fixed-layout topic, or None when it has none."""
    if arr.fixed is None or not len(arr):
        return None
    try:
        dtype = cdr_dtype(arr.schema_name, arr.fixed[0].tobytes())
    except (SovError, ValueError, KeyError, TypeError):
        return None
    view = arr.view(dtype)
    out: dict[str, list[Any]] = {}
    for name in dtype.names or ():
        if name.endswith(".__len"):
            continue
        col = view[name]
        if col.dtype.kind == "S":
            out[name] = [v.decode("utf-8", "replace") for v in col.tolist()]
        elif col.ndim == 2:
            for i in range(col.shape[1]):
                out[f"{name}.{i}"] = col[:, i].tolist()
        else:
            out[name] = col.tolist()
    return out


def flatten(value: Any, prefix: str, row: dict[str, Any]) -> None:
    """Put the fields of a decoded message into ``row`` with dotted names."""
    if isinstance(value, SimpleNamespace):  # mcap-ros2-support's messages: slotted namespaces
        for key in getattr(value, "__slots__", None) or vars(value):
            flatten(getattr(value, key), f"{prefix}.{key}" if prefix else key, row)
    elif isinstance(value, bytes | bytearray | memoryview):
        row[f"{prefix}.size"] = len(value)
    elif isinstance(value, list | tuple | np.ndarray):
        items = list(value)
        if items and not isinstance(items[0], SimpleNamespace) and len(items) > MAX_EXPAND:
            row[f"{prefix}.size"] = len(items)
            return
        for i, v in enumerate(items):
            flatten(v, f"{prefix}.{i}", row)
    else:
        row[prefix] = value


def _generic_columns(arr: TopicArrays) -> dict[str, list[Any]]:
    dec = decoder(arr.schema_name)
    rows = []
    for payload in arr.payloads():
        row: dict[str, Any] = {}
        flatten(dec(payload), "", row)
        rows.append(row)
    names = list(dict.fromkeys(k for r in rows for k in r))  # union, first-seen order
    return {k: [r.get(k) for r in rows] for k in names}


def topic_table(paths: str | Path | Sequence[str | Path], topic: str) -> dict[str, list[Any]]:
    """The columns of ``topic`` over the parts of a log (one path or several, in order)."""
    parts = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    table: dict[str, list[Any]] = {}
    for path in parts:
        if not path.is_file():
            raise LogFormatError(f"{path}: no such log")
        log = read_topics(path, [topic])
        arr = log.topics.get(topic)
        if arr is None:
            known = ", ".join(sorted(c.topic for c in log.channels.values()))
            raise LogFormatError(f"{path}: no topic {topic!r} (topics: {known})")
        cols = _fast_columns(arr)
        if cols is None:
            cols = _generic_columns(arr)
        part = {
            "log_time": arr.log_time.tolist(),
            "publish_time": arr.publish_time.tolist(),
            "sequence": arr.sequence.tolist(),
            **cols,
        }
        n = len(table.get("log_time", []))
        for k in dict.fromkeys([*table, *part]):
            table.setdefault(k, [None] * n).extend(part.get(k, [None] * len(arr)))
    return table


def write_table(table: dict[str, list[Any]], out: str | Path, fmt: str) -> int:
    """Write the columns as CSV or Parquet; returns the number of rows."""
    import pyarrow as pa

    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    t = pa.table(table)
    if fmt == "csv":
        import pyarrow.csv as pcsv

        pcsv.write_csv(t, str(out))
    else:
        import pyarrow.parquet as pq

        pq.write_table(t, str(out))
    return int(t.num_rows)
