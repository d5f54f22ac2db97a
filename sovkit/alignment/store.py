"""Writing a paired dataset crash-safely, one log at a time, with bounded memory.

```
DATASET/
  manifest.json -> current/manifest.json     fixed relative symlinks: readers open these
  index.parquet -> current/index.parquet
  tactile.npy   -> current/tactile.npy
  road.npy      -> current/road.npy           with ``channels: both`` (the road residual)
  current -> .gen/000007                     the one thing a commit changes (atomic rename)
  .gen/000007/  manifest.json, index.parquet, tactile.npy of this generation
  images/<name>-<sha12>/<t0_ns>.jpg          immutable files (same log, same frame: same bytes)
  .staging/     what workers left for the next commit (per log: rows.parquet, tactile.f32)
  .lock         one writer at a time (flock)
```

A commit writes a complete new generation next to the current one, fsyncs it and swaps the
``current`` symlink with ``os.replace``: a kill at any instant leaves the previous dataset or
the new one. Images are written before the commit that references them (a kill leaves
unreferenced files, removed when the next writer opens the dataset). Rows are kept in a
canonical order (source path, then sha256; within a log by time), so a dataset depends only on
which logs it holds, not on the order in which workers finished. Sources are keyed by content
(sha256); their path is recorded, and a log whose file changed at the same path replaces its
older version. Old single-generation datasets (real files at the top) are converted in place.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from sovkit import __version__
from sovkit.alignment.dataset import (
    CHANNELS,
    COLUMNS,
    CONDITION_SPEED,
    FORMAT,
    SCHEMA_VERSION,
    DatasetError,
    SplitParams,
    params_hash,
    row_schema,
    split_column,
)

TOP = ("manifest.json", "index.parquet", "tactile.npy")
OWN = {
    *TOP,
    "road.npy",
    *(f"{n}.link-tmp" for n in TOP),
    "current",
    "current.tmp",
    ".gen",
    ".staging",
    ".lock",
    "images",
}
COPY_BLOCK = 8 << 20


@dataclass
class Staged:
    """What aligning one log left in the staging area (small: it crosses process boundaries)."""

    name: str  # file name
    path: str  # absolute path of the log
    sha256: str
    images: str  # images/<name>-<sha12>
    pairs: int = 0
    keyframes: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    odometry: dict[str, Any] = field(default_factory=dict)
    dir: str = ""  # staging directory with rows.parquet and tactile.f32
    error: str = ""


def image_dir(name: str, sha: str) -> str:
    """Images folder of a log: its file stem and the start of its sha256 (unique per content)."""
    return f"images/{Path(name).stem}-{sha[:12]}"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _copy_range(src: Path, offset: int, nbytes: int, dst_fd: int, dst_offset: int) -> None:
    """Copy bytes between files without holding them (copy_file_range where the OS has it)."""
    with src.open("rb") as f:
        fd = f.fileno()
        done = 0
        while done < nbytes:
            n = min(COPY_BLOCK, nbytes - done)
            try:
                got = os.copy_file_range(fd, dst_fd, n, offset + done, dst_offset + done)
            except (AttributeError, OSError):
                got = os.pwrite(dst_fd, os.pread(fd, n, offset + done), dst_offset + done)
            if got <= 0:
                raise DatasetError(f"{src}: ended {nbytes - done} bytes early while copying")
            done += got


class DatasetWriter:
    """Create or extend a dataset directory, one crash-safe commit per batch of logs.

    Use as a context manager: entering takes the dataset's lock, finishes an interrupted
    conversion and removes what an interrupted run left behind; leaving releases the lock.
    """

    def __init__(self, root: str | Path, params: dict[str, Any], length: int, splits: SplitParams) -> None:
        self.root = Path(root)
        self.params = params
        self.length = length
        self.splits = splits
        self.manifest: dict[str, Any] = {}
        self.stale: set[str] = set()  # sources whose rows lack columns of this schema (speed_t0_mps)
        self._lock_fd: int | None = None

    # opening --------------------------------------------------------------------------

    def __enter__(self) -> DatasetWriter:
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root} exists and is not a directory")
        foreign = [p.name for p in self.root.iterdir() if p.name not in OWN] if self.root.exists() else []
        if foreign and not (self.root / "manifest.json").exists():
            raise DatasetError(f"{self.root} exists and is not a dataset; not writing into it")
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            raise DatasetError(f"{self.root}: another `sov align` is writing this dataset") from exc
        self._lock_fd = fd
        try:
            self._recover()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        shutil.rmtree(self.root / ".staging", ignore_errors=True)
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    @property
    def staging(self) -> Path:
        """Where workers leave their results (on the dataset's file system)."""
        return self.root / ".staging"

    def _current(self) -> Path | None:
        link = self.root / "current"
        return self.root / os.readlink(link) if link.is_symlink() else None

    def _recover(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)
        (self.root / "current.tmp").unlink(missing_ok=True)
        if self._current() is None and (self.root / "manifest.json").is_file():
            self._convert_v1()
        gen = self._current()
        if gen is None:
            self.manifest = self._new_manifest()
        else:
            self.manifest = json.loads((gen / "manifest.json").read_text())
            if self.manifest.get("format") != FORMAT:
                raise DatasetError(f"{self.root}: not a {FORMAT} dataset")
            if self.manifest["length"] != self.length:
                have = self.manifest["length"]
                raise DatasetError(f"{self.root}: windows have {have} points, asked for {self.length}")
            self._link_top()
            self.stale = self._stale_sources(gen)
        gens = self.root / ".gen"
        for d in gens.iterdir() if gens.exists() else ():
            if gen is None or d.resolve() != gen.resolve():
                shutil.rmtree(d, ignore_errors=True)
        self._collect_images(set())

    def _stale_sources(self, gen: Path) -> set[str]:
        """All sources, when the index lacks ``speed_t0_mps`` (aligned before schema 3): they must be aligned again."""
        import pyarrow.parquet as pq

        if CONDITION_SPEED in pq.read_schema(gen / "index.parquet").names:
            return set()
        return set(self.manifest.get("sources", {}))

    def stale_names(self, keys: set[str] | None = None) -> list[str]:
        """Path (or name) of the stale sources (or of ``keys``), for messages."""
        src = self.manifest.get("sources", {})
        return sorted(src[k].get("path") or src[k].get("name", k) for k in (self.stale if keys is None else keys))

    def _new_manifest(self) -> dict[str, Any]:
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

    def _link_top(self) -> None:
        """The fixed top-level symlinks (a regular file left by a conversion is replaced)."""
        for name in TOP:
            top = self.root / name
            if not top.is_symlink():
                tmp = self.root / f"{name}.link-tmp"
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(f"current/{name}")
                os.replace(tmp, top)

    def _convert_v1(self) -> None:
        """A dataset of real files (schema 1, sources keyed by name) -> generation 1."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        old = json.loads((self.root / "manifest.json").read_text())
        if old.get("format") != FORMAT:
            raise DatasetError(f"{self.root}: not a {FORMAT} dataset")
        sources = {}
        for name, src in old.get("sources", {}).items():
            sources[src["sha256"]] = {**src, "name": name, "path": "", "images": f"images/{Path(name).stem}"}
        table = pq.read_table(self.root / "index.parquet")
        by_name = {name: src["sha256"] for name, src in old.get("sources", {}).items()}
        if "source_sha256" not in table.column_names:
            shas = [by_name.get(n, "") for n in table.column("source").to_pylist()]
            table = table.append_column("source_sha256", pa.array(shas, pa.string()))
        tmp = self.root / ".gen" / f"tmp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir(parents=True)
        os.link(self.root / "tactile.npy", tmp / "tactile.npy")
        pq.write_table(table, tmp / "index.parquet")
        manifest = {**old, "schema_version": SCHEMA_VERSION, "sources": sources}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        self._publish(tmp, 1)

    # writing --------------------------------------------------------------------------

    def arrays(self) -> list[str]:
        """The window arrays of this dataset: tactile, and road with ``channels: both``."""
        return ["tactile", "road"] if self.params.get("channels") == "both" else ["tactile"]

    def up_to_date(self, sha: str) -> bool:
        """True if the log with this content is in the dataset, aligned with these parameters."""
        src = self.manifest["sources"].get(sha)
        return bool(src and sha not in self.stale and src["params_hash"] == params_hash(self.params))

    def commit(self, batch: Sequence[Staged]) -> int:
        """Publish a new generation with the staged logs (replacing older versions of them)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        sources: dict[str, dict[str, Any]] = dict(self.manifest["sources"])
        new = {s.sha256: s for s in batch}
        paths = {s.path for s in batch}
        replaced = {k: v for k, v in sources.items() if k in new or (v.get("path") in paths and v.get("path"))}
        for k in replaced:
            del sources[k]
        kept_stale = self.stale & set(sources)
        if kept_stale:  # their rows have no speed_t0_mps: never mixed with rows that have it
            names = ", ".join(self.stale_names(kept_stale))
            raise DatasetError(
                f"{self.root}: {len(kept_stale)} logs were aligned by an older sovkit (no {CONDITION_SPEED} "
                f"column, schema < {SCHEMA_VERSION}): {names}; re-run `sov align` with all of them "
                "(they are aligned again) or into a new dataset"
            )
        for s in batch:
            sources[s.sha256] = {
                "name": s.name,
                "path": s.path,
                "sha256": s.sha256,
                "params_hash": params_hash(self.params),
                "pairs": s.pairs,
                "keyframes": s.keyframes,
                "rejected": s.rejected,
                "odometry": s.odometry,
                "images": s.images,
            }
        order = sorted(sources, key=lambda k: (sources[k].get("path", ""), k))
        gen = self._current()
        old_table = pq.read_table(gen / "index.parquet") if gen is not None else None
        old_at: dict[str, tuple[int, int]] = {}
        if old_table is not None and old_table.num_rows:
            shas = np.asarray(old_table.column("source_sha256").to_pylist(), dtype=object)
            keys, first, counts = np.unique(shas, return_index=True, return_counts=True)
            old_at = {str(k): (int(f), int(c)) for k, f, c in zip(keys, first, counts, strict=True)}
        row_bytes = 3 * self.length * 4
        tmp = self.root / ".gen" / f"tmp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir(parents=True)
        total = sum(new[k].pairs if k in new else old_at.get(k, (0, 0))[1] for k in order)
        arrays = self.arrays()
        fds, header, old_header = {}, {}, {}
        for name in arrays:
            arr = np.lib.format.open_memmap(
                tmp / f"{name}.npy", mode="w+", dtype=np.float32, shape=(total, 3, self.length)
            )
            del arr  # header written, file sized
            header[name] = int(np.load(tmp / f"{name}.npy", mmap_mode="r").offset)
            if gen is not None and (gen / f"{name}.npy").exists():
                old_header[name] = int(np.load(gen / f"{name}.npy", mmap_mode="r").offset)
            fds[name] = os.open(tmp / f"{name}.npy", os.O_WRONLY)
        parts = []
        pos = 0
        try:
            for k in order:
                if k in new:
                    s = new[k]
                    part = pq.read_table(Path(s.dir) / "rows.parquet")
                    n = s.pairs
                    srcs = {a: (Path(s.dir) / f"{a}.f32", 0) for a in arrays}
                else:
                    at, n = old_at.get(k, (0, 0))
                    if old_table is None or gen is None or not n:
                        continue
                    part = old_table.slice(at, n)
                    if any(a not in old_header for a in arrays):
                        raise DatasetError(f"{self.root}: built without {arrays[-1]}.npy; align into a new dataset")
                    srcs = {a: (gen / f"{a}.npy", old_header[a] + at * row_bytes) for a in arrays}
                if part.num_rows != n:
                    raise DatasetError(f"{self.root}: source {k[:12]} has {part.num_rows} rows, {n} windows")
                for a, (src, offset) in srcs.items():
                    _copy_range(src, offset, n * row_bytes, fds[a], header[a] + pos * row_bytes)
                parts.append(part.drop_columns([c for c in ("id", "split") if c in part.column_names]))
                pos += n
            for fd in fds.values():
                os.fsync(fd)
        finally:
            for fd in fds.values():
                os.close(fd)
        table = pa.concat_tables(parts, promote_options="default") if parts else _empty_table()
        window_m = float(self.params.get("d_far", 20.0)) - float(self.params.get("d_near", 0.6))
        split, segment = split_column(
            table.column("source_sha256").to_numpy(zero_copy_only=False),
            table.column("s0_m").to_numpy(zero_copy_only=False),
            self.splits,
            window_m,
        )
        table = table.set_column(table.column_names.index("segment"), "segment", pa.array(segment, pa.int64()))
        table = table.append_column("split", pa.array(split, pa.string()))
        table = table.add_column(0, "id", pa.array(np.arange(table.num_rows, dtype=np.int64)))
        table = table.select([c for c in COLUMNS if c in table.column_names])
        pq.write_table(table, tmp / "index.parquet")
        manifest = {
            **self.manifest,
            "sources": {k: sources[k] for k in order},
            "params": self.params,
            "split": asdict(self.splits),
            "pairs": table.num_rows,
            "code_version": f"sovkit {__version__}",
            "schema_version": SCHEMA_VERSION,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        seq = int(gen.name) + 1 if gen is not None and gen.name.isdigit() else 1
        self._publish(tmp, seq)
        self.manifest = manifest
        self.stale -= set(new) | set(replaced)
        if gen is not None and gen.exists():
            shutil.rmtree(gen, ignore_errors=True)
        for s in batch:
            shutil.rmtree(s.dir, ignore_errors=True)
        self._collect_images({v["images"] for v in replaced.values()}, table)
        return sum(s.pairs for s in batch)

    def _publish(self, tmp: Path, seq: int) -> None:
        """Make a fully written generation directory the current one (the commit point)."""
        for name in [*TOP, "road.npy"]:
            if (tmp / name).exists():
                _fsync(tmp / name)
        final = self.root / ".gen" / f"{seq:06d}"
        os.replace(tmp, final)
        _fsync(final.parent)
        for name in [*TOP, *(["road.npy"] if (final / "road.npy").exists() else [])]:
            top = self.root / name  # before the first `current` these dangle: no dataset yet
            if not top.is_symlink() and not top.exists():
                top.symlink_to(f"current/{name}")
        link = self.root / "current.tmp"
        link.unlink(missing_ok=True)
        link.symlink_to(f".gen/{final.name}")
        os.replace(link, self.root / "current")  # the commit
        _fsync(self.root)
        self._link_top()

    def _collect_images(self, dirs: set[str], table: Any = None) -> None:
        """Remove images no row references: in ``dirs`` after a commit, everywhere at opening."""
        images = self.root / "images"
        if not images.exists():
            return
        if table is None:
            gen = self._current()
            if gen is None:
                shutil.rmtree(images, ignore_errors=True)
                return
            import pyarrow.parquet as pq

            table = pq.read_table(gen / "index.parquet", columns=["image"])
            dirs = {f"images/{d.name}" for d in images.iterdir()}
        used = set(table.column("image").to_pylist())
        owned = {v["images"] for v in self.manifest["sources"].values()}
        for d in sorted(dirs):
            folder = self.root / d
            if not folder.is_dir():
                continue
            if d not in owned:
                shutil.rmtree(folder, ignore_errors=True)
                continue
            for f in folder.iterdir():
                if f"{d}/{f.name}" not in used:
                    f.unlink(missing_ok=True)


def _empty_table() -> Any:
    return row_schema().empty_table()
