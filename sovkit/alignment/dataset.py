"""The paired dataset on disk: index table, JPEG files, one memory-mappable tactile array.

```
DATASET/
  manifest.json   format, parameters, code/schema version, every source log with its sha256
  index.parquet   one row per pair (id, source, t0, s0, speeds, road type, lighting, fix, image, split)
  images/<log stem>-<sha12>/<t0_ns>.jpg   the camera's JPEG bytes, copied, never re-encoded
  tactile.npy     float32 [N, 3, L] (radial, tangential, lateral) on the distance grid
```

pandas/pyarrow read ``index.parquet``, HF ``datasets`` reads it with ``load_dataset("parquet")``,
``np.load("tactile.npy", mmap_mode="r")`` maps the windows, and :class:`PairedDataset`
(and the torch wrapper in ``sovkit.vtsyn.training.data``) joins them. The files are written by
:mod:`sovkit.alignment.store` (crash-safe generations). Splits are by drive or by
road segment, never by random pair: neighbouring frames share most of their window.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.errors import SovError

FORMAT = "sovkit-paired/1"
SCHEMA_VERSION = 3  # 2: sources keyed by sha256 with their path; generations (see store.py); 3: speed_t0_mps
CHANNELS = ("radial", "tangential", "lateral")
COLUMNS = (
    "id", "source", "source_sha256", "t0_ns", "t1_ns", "t2_ns", "s0_m", "speed_t0_mps", "speed_mps", "samples",
    "road_type", "lighting", "fix_quality", "odometry", "image", "segment", "split",
)  # fmt: skip
# speed_t0_mps: RTK speed at the frame's exposure t0 (odometry.speed_at_exposure), what live prediction
#   has; the model's speed condition.
# speed_mps: mean speed over [t1, t2], the road the wheel crosses after the frame: future
#   information, for statistics and checks, never a model input.
CONDITION_SPEED = "speed_t0_mps"


def row_schema() -> Any:
    """pyarrow schema of the index columns a log's rows carry (all but id and split)."""
    import pyarrow as pa

    i64, f64, text = pa.int64(), pa.float64(), pa.string()
    types = {
        "source": text, "source_sha256": text, "t0_ns": i64, "t1_ns": i64, "t2_ns": i64, "s0_m": f64,
        "speed_t0_mps": f64, "speed_mps": f64, "samples": i64, "road_type": text, "lighting": text, "fix_quality": i64,
        "odometry": text, "image": text, "segment": i64,
    }  # fmt: skip
    return pa.schema([(c, types[c]) for c in COLUMNS if c in types])


class DatasetError(SovError):
    """A dataset directory is missing, damaged or was built with other parameters."""


def condition_speed(row: dict[str, Any]) -> float:
    """The speed a model is conditioned on for an index row: ``speed_t0_mps``, known at the frame.

    Raises :class:`DatasetError` for rows of datasets aligned before schema 3, which lack it.
    """
    value = row.get(CONDITION_SPEED)
    if value is None:
        raise DatasetError(
            f"index row has no {CONDITION_SPEED!r} (the RTK speed at the frame, schema {SCHEMA_VERSION}): "
            "the dataset was aligned by an older sovkit; re-run `sov align` on its logs"
        )
    return float(value)


def sha256_file(path: str | Path, block: int = 1 << 20) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def params_hash(params: dict[str, Any]) -> str:
    """Stable hash of alignment parameters (a log is re-aligned when they change)."""
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class LogPairs:
    """What aligning one log produced (built in a worker, merged by the parent)."""

    source: str  # log file name
    sha256: str
    rows: list[dict[str, Any]]  # COLUMNS except id, split
    tactile: npt.NDArray[np.float32]  # [n, 3, L]
    jpegs: list[bytes]
    rejected: dict[str, int] = field(default_factory=dict)
    keyframes: int = 0
    odometry: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    road: npt.NDArray[np.float32] | None = None  # [n, 3, L] with channels: both


@dataclass(frozen=True)
class SplitParams:
    """How pairs are assigned to splits."""

    by: str = "drive"  # drive | segment
    segment_m: float = 200.0
    val: float = 0.1
    test: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.by not in ("drive", "segment"):
            raise ValueError(f"split by {self.by!r}: allowed drive, segment")
        if not (self.val >= 0 and self.test >= 0 and self.val + self.test < 1):
            raise ValueError("split fractions: need val, test >= 0 and val + test < 1")


def _bucket(key: str, sp: SplitParams) -> str:
    u = int(hashlib.sha256(f"{sp.seed}:{key}".encode()).hexdigest()[:8], 16) / 2**32
    return "test" if u < sp.test else "val" if u < sp.test + sp.val else "train"


def split_column(
    sha: npt.NDArray[Any], s0_m: npt.NDArray[np.float64], sp: SplitParams, window_m: float
) -> tuple[list[str], npt.NDArray[np.int64]]:
    """Split and segment of every row (rows given by their log's sha256 and s0).

    By drive: one split per log. By segment: a window straddling segments of different
    splits is 'excluded', so no road appears in two splits.
    """
    s0 = np.asarray(s0_m, dtype=np.float64)
    first = np.floor_divide(s0, sp.segment_m).astype(np.int64)
    if sp.by == "drive":
        cache: dict[str, str] = {}  # one hash a log, not a row (setdefault's default is always computed)
        for h in set(sha.tolist()):
            cache[h] = _bucket(h, sp)
        return list(map(cache.__getitem__, sha.tolist())), np.zeros(len(s0), np.int64)
    last = np.floor_divide(s0 + window_m, sp.segment_m).astype(np.int64)
    seg_cache: dict[tuple[str, int], str] = {}
    out = []
    for h, a, b in zip(sha.tolist(), first.tolist(), last.tolist(), strict=True):
        names = set()
        for g in range(a, b + 1):
            name = seg_cache.get((h, g))
            if name is None:
                name = seg_cache[(h, g)] = _bucket(f"{h}:{g}", sp)
            names.add(name)
        out.append(names.pop() if len(names) == 1 else "excluded")
    return out, first


def assign_splits(pairs: LogPairs, sp: SplitParams, window_m: float) -> list[str]:
    """Split of every row of one log (sets each row's ``segment``)."""
    s0 = np.array([r["s0_m"] for r in pairs.rows], dtype=np.float64)
    split, segment = split_column(np.array([pairs.sha256] * len(s0), dtype=object), s0, sp, window_m)
    for row, g in zip(pairs.rows, segment.tolist(), strict=True):
        row["segment"] = g
    return split


class PairedDataset:
    """Read a dataset: ``ds[i]`` -> dict(image=JPEG bytes, tactile=[3, L] float32, **row).

    Datasets aligned with ``channels: both`` also give ``road`` [3, L] (``road.npy``: the
    tactile signal minus its wheel-synchronous average); with ``channels: road`` the tactile
    array itself holds the road residual (``manifest.params.channels``).
    """

    def __init__(self, root: str | Path, split: str | None = None) -> None:
        import pyarrow.parquet as pq

        self.root = Path(root)
        if not (self.root / "manifest.json").exists():
            raise DatasetError(f"{self.root}: no manifest.json, not a dataset")
        link = self.root / "current"  # one generation for all three files, even while a writer commits
        gen = self.root / os.readlink(link) if link.is_symlink() else self.root
        self.manifest = json.loads((gen / "manifest.json").read_text())
        table = pq.read_table(gen / "index.parquet")
        self.rows: list[dict[str, Any]] = table.to_pylist()
        self.tactile = np.load(gen / "tactile.npy", mmap_mode="r")
        self.road = np.load(gen / "road.npy", mmap_mode="r") if (gen / "road.npy").exists() else None
        if len(self.rows) != len(self.tactile):
            raise DatasetError(f"{self.root}: index has {len(self.rows)} rows, tactile.npy {len(self.tactile)}")
        self.indices = [i for i, r in enumerate(self.rows) if split is None or r["split"] == split]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, Any]:
        j = self.indices[i]
        row = self.rows[j]
        item = {**row, "image": (self.root / row["image"]).read_bytes(), "tactile": np.asarray(self.tactile[j])}
        if self.road is not None:
            item["road"] = np.asarray(self.road[j])
        return item

    def table_one(self) -> dict[str, dict[str, int]]:
        """Pairs per road type x lighting (the paper's Table I)."""
        out: dict[str, dict[str, int]] = {}
        for j in self.indices:
            r = self.rows[j]
            cell = out.setdefault(r["road_type"] or "unknown", {})
            cell[r["lighting"] or "unknown"] = cell.get(r["lighting"] or "unknown", 0) + 1
        return out


def iter_sources(manifest: dict[str, Any]) -> Iterable[tuple[str, dict[str, Any]]]:
    """(key, entry) of every source log in a manifest (key: sha256; entry: name, path, counts)."""
    sources: dict[str, dict[str, Any]] = manifest.get("sources", {})
    return sources.items()
