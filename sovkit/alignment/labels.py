"""Road-type and lighting labels from a file (when a log has no ``/sov/labels``).

CSV with a header, or YAML (a list of mappings), one row per label that holds from its start
until the next row of the same log::

    log,start_s,road_type,lighting
    drive-0412.mcap,0,asphalt,day
    drive-0412.mcap,312.5,gravel,day
    ,0,asphalt,night            # an empty log applies to every log

``start_s`` counts from the log's first tactile sample; ``start_ns`` (host time) may be
given instead. Labels from a file replace the log's own.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import yaml

from sovkit.errors import ConfigError

ALLOWED = ("log", "start_s", "start_ns", "road_type", "lighting")


@dataclass(frozen=True)
class LabelRow:
    """One label of a labels file."""

    log: str
    start_s: float | None
    start_ns: int | None
    road_type: str
    lighting: str


def load_labels(path: str | Path) -> list[LabelRow]:
    """Read and check a labels file (CSV or YAML)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read labels file ({exc.strerror})") from exc
    if p.suffix in (".yaml", ".yml"):
        try:
            rows = yaml.safe_load(text) or []
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
        if not isinstance(rows, list):
            raise ConfigError(f"{p}: expected a list of labels")
    else:
        rows = list(csv.DictReader(io.StringIO(text)))
    out = []
    for i, row in enumerate(rows, start=1):
        where = f"{p}: label {i}"
        if not isinstance(row, dict):
            raise ConfigError(f"{where}: expected a mapping with {', '.join(ALLOWED)}")
        unknown = [k for k in row if k not in ALLOWED]
        if unknown:
            raise ConfigError(f"{where}: unknown column {unknown[0]!r}; allowed: {', '.join(ALLOWED)}")
        start_s, start_ns = row.get("start_s"), row.get("start_ns")
        try:
            s = float(start_s) if start_s not in (None, "") else None
            ns = int(start_ns) if start_ns not in (None, "") else None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: start_s must be a number, start_ns an integer") from exc
        if (s is None) == (ns is None):
            raise ConfigError(f"{where}: give exactly one of start_s and start_ns")
        out.append(
            LabelRow(str(row.get("log") or ""), s, ns, str(row.get("road_type") or ""), str(row.get("lighting") or ""))
        )
    return out


def labels_for(rows: list[LabelRow], log_name: str, log_start_ns: int) -> tuple[list[int], list[tuple[str, str]]]:
    """(start times in host ns, (road type, lighting)) of the rows that apply to ``log_name``."""
    mine = [r for r in rows if r.log in ("", log_name)]
    starts = [r.start_ns if r.start_ns is not None else log_start_ns + round((r.start_s or 0.0) * 1e9) for r in mine]
    order = sorted(range(len(mine)), key=lambda i: starts[i])
    return [starts[i] for i in order], [(mine[i].road_type, mine[i].lighting) for i in order]
