"""The paired dataset on disk: index table, JPEG files, one memory-mappable tactile array.

```
DATASET/
  manifest.json   format, parameters, code/schema version, every source log with its sha256
  index.parquet   one row per pair (id, source, t0, s0, speed, road type, lighting, fix, image, split)
  images/<log>/<t0_ns>.jpg   the camera's JPEG bytes, copied, never re-encoded
  tactile.npy     float32 [N, 3, L] (radial, tangential, lateral) on the distance grid
```

pandas/pyarrow read ``index.parquet``, HF ``datasets`` reads it with ``load_dataset("parquet")``,
``np.load("tactile.npy", mmap_mode="r")`` maps the windows, and :class:`PairedDataset`
(and the torch wrapper in ``sovkit.vtsyn.data``) joins them. Splits are by drive or by
road segment, never by random pair: neighbouring frames share most of their window.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit import __version__
from sovkit.errors import SovError

FORMAT = "sovkit-paired/1"
SCHEMA_VERSION = 1
CHANNELS = ("radial", "tangential", "lateral")
COLUMNS = (
    "id", "source", "t0_ns", "t1_ns", "t2_ns", "s0_m", "speed_mps", "samples",
    "road_type", "lighting", "fix_quality", "image", "segment", "split",
)  # fmt: skip


class DatasetError(SovError):
    """A dataset directory is missing, damaged or was built with other parameters."""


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
    rows: list[dict[str, Any]]  # COLUMNS except id, image, split
    tactile: npt.NDArray[np.float32]  # [n, 3, L]
    jpegs: list[bytes]
    rejected: dict[str, int] = field(default_factory=dict)
    keyframes: int = 0
    odometry: dict[str, float] = field(default_factory=dict)
    error: str = ""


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


def assign_splits(pairs: LogPairs, sp: SplitParams, window_m: float) -> list[str]:
    """Split of every row; a window straddling segments of different splits is 'excluded'."""
    if sp.by == "drive":
        return [_bucket(pairs.sha256, sp)] * len(pairs.rows)
    out = []
    for row in pairs.rows:
        first = int(row["s0_m"] // sp.segment_m)
        last = int((row["s0_m"] + window_m) // sp.segment_m)
        names = {_bucket(f"{pairs.sha256}:{seg}", sp) for seg in range(first, last + 1)}
        row["segment"] = first
        out.append(names.pop() if len(names) == 1 else "excluded")
    return out


class DatasetWriter:
    """Create or extend a dataset directory; every step replaces files atomically."""

    def __init__(self, root: str | Path, params: dict[str, Any], length: int) -> None:
        self.root = Path(root)
        self.params = params
        self.length = length
        self.manifest = self._load_or_new()

    def _load_or_new(self) -> dict[str, Any]:
        path = self.root / "manifest.json"
        if path.exists():
            manifest: dict[str, Any] = json.loads(path.read_text())
            if manifest.get("format") != FORMAT:
                raise DatasetError(f"{self.root}: not a {FORMAT} dataset")
            if manifest["length"] != self.length:
                raise DatasetError(f"{self.root}: windows have {manifest['length']} points, asked for {self.length}")
            return manifest
        if self.root.exists() and any(self.root.iterdir()):
            raise DatasetError(f"{self.root} exists and is not a dataset; not writing into it")
        return {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "code_version": f"sovkit {__version__}",
            "length": self.length,
            "channels": list(CHANNELS),
            "params": {},
            "sources": {},
            "pairs": 0,
        }

    def up_to_date(self, name: str, sha: str) -> bool:
        """True if ``name`` is in the dataset with the same content and parameters."""
        src = self.manifest["sources"].get(name)
        return bool(src and src["sha256"] == sha and src["params_hash"] == params_hash(self.params))

    def add(self, batch: Sequence[LogPairs], splits: SplitParams) -> int:
        """Append the pairs of several logs (replacing older versions of the same logs)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.root.mkdir(parents=True, exist_ok=True)
        names = {p.source for p in batch}
        old_table = pq.read_table(self.root / "index.parquet") if (self.root / "index.parquet").exists() else None
        old_tactile = (
            np.load(self.root / "tactile.npy", mmap_mode="r") if (self.root / "tactile.npy").exists() else None
        )
        keep = np.ones(0, dtype=bool)
        if old_table is not None:
            keep = ~np.isin(np.asarray(old_table.column("source").to_pylist(), dtype=object), list(names))
        n_old = int(keep.sum())
        n_new = sum(len(p.rows) for p in batch)
        window_m = float(self.params.get("d_far", 20.0)) - float(self.params.get("d_near", 0.6))
        tmp = self.root / "tactile.npy.tmp"
        arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n_old + n_new, 3, self.length))
        if old_tactile is not None and n_old:
            arr[:n_old] = old_tactile[keep]
        rows: list[dict[str, Any]] = []
        pos = n_old
        for p in batch:
            img_dir = self.root / "images" / Path(p.source).stem
            if img_dir.exists():
                shutil.rmtree(img_dir)
            img_dir.mkdir(parents=True)
            for row, split, jpeg in zip(p.rows, assign_splits(p, splits, window_m), p.jpegs, strict=True):
                name = f"images/{Path(p.source).stem}/{row['t0_ns']}.jpg"
                (self.root / name).write_bytes(jpeg)
                rows.append({**row, "image": name, "split": split})
            arr[pos : pos + len(p.rows)] = p.tactile
            pos += len(p.rows)
        arr.flush()
        del arr
        new_cols = {c: [r.get(c) for r in rows] for c in COLUMNS if c != "id"}
        new_table = pa.table(new_cols) if rows else None
        parts = [
            t for t in (old_table.filter(pa.array(keep)) if old_table is not None else None, new_table) if t is not None
        ]
        table = (
            pa.concat_tables(
                [t.drop_columns(["id"]) if "id" in t.column_names else t for t in parts], promote_options="default"
            )
            if parts
            else pa.table({c: [] for c in COLUMNS if c != "id"})
        )
        table = table.add_column(0, "id", pa.array(np.arange(table.num_rows, dtype=np.int64)))
        pq.write_table(table, self.root / "index.parquet.tmp")
        os.replace(tmp, self.root / "tactile.npy")
        os.replace(self.root / "index.parquet.tmp", self.root / "index.parquet")
        for p in batch:
            self.manifest["sources"][p.source] = {
                "sha256": p.sha256,
                "params_hash": params_hash(self.params),
                "pairs": len(p.rows),
                "keyframes": p.keyframes,
                "rejected": p.rejected,
                "odometry": p.odometry,
            }
        self.manifest["params"] = self.params
        self.manifest["split"] = asdict(splits)
        self.manifest["pairs"] = table.num_rows
        self.manifest["code_version"] = f"sovkit {__version__}"
        (self.root / "manifest.json.tmp").write_text(json.dumps(self.manifest, indent=2))
        os.replace(self.root / "manifest.json.tmp", self.root / "manifest.json")
        return n_new


class PairedDataset:
    """Read a dataset: ``ds[i]`` -> dict(image=JPEG bytes, tactile=[3, L] float32, **row)."""

    def __init__(self, root: str | Path, split: str | None = None) -> None:
        import pyarrow.parquet as pq

        self.root = Path(root)
        if not (self.root / "manifest.json").exists():
            raise DatasetError(f"{self.root}: no manifest.json, not a dataset")
        self.manifest = json.loads((self.root / "manifest.json").read_text())
        table = pq.read_table(self.root / "index.parquet")
        self.rows: list[dict[str, Any]] = table.to_pylist()
        self.tactile = np.load(self.root / "tactile.npy", mmap_mode="r")
        if len(self.rows) != len(self.tactile):
            raise DatasetError(f"{self.root}: index has {len(self.rows)} rows, tactile.npy {len(self.tactile)}")
        self.indices = [i for i, r in enumerate(self.rows) if split is None or r["split"] == split]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, Any]:
        j = self.indices[i]
        row = self.rows[j]
        return {**row, "image": (self.root / row["image"]).read_bytes(), "tactile": np.asarray(self.tactile[j])}

    def table_one(self) -> dict[str, dict[str, int]]:
        """Pairs per road type x lighting (the paper's Table I)."""
        out: dict[str, dict[str, int]] = {}
        for j in self.indices:
            r = self.rows[j]
            cell = out.setdefault(r["road_type"] or "unknown", {})
            cell[r["lighting"] or "unknown"] = cell.get(r["lighting"] or "unknown", 0) + 1
        return out


def iter_sources(manifest: dict[str, Any]) -> Iterable[tuple[str, dict[str, Any]]]:
    """(name, entry) of every source log in a manifest."""
    sources: dict[str, dict[str, Any]] = manifest.get("sources", {})
    return sources.items()
