"""``sov dataset export --format webdataset``: tar shards of a target size per split, an index written last.

```
DEST/
  manifest.json                 the dataset's manifest, byte for byte (parameters, sources with sha256)
  <split>/shard-000000.tar      <key>.jpg, <key>.tactile.npy, [<key>.road.npy], <key>.json per pair
  shards.json                   the index: per split its pairs and shards (name, pairs, bytes, sha256)
```

The key is the pair's ``id`` (eight digits, no dot: webdataset splits the key from the
extension at the first dot). Shards are plain POSIX tar (stdlib ``tarfile``, members with
zero mtime and owner, so an export of one dataset is byte-identical every time) and read with
any webdataset reader; a pair's members are adjacent. Each shard is published whole
(:class:`Destination`); ``shards.json`` comes last, so a killed export leaves no index, and
every shard an index lists is complete.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import tarfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from sovkit import __version__
from sovkit.alignment.dataset import CHANNELS, PairedDataset, sha256_file
from sovkit.alignment.destination import Destination
from sovkit.errors import LogExistsError

INDEX = "shards.json"
FORMAT = "sovkit-webdataset/1"
DEFAULT_SHARD_MB = 256.0


def key_of(pair_id: int) -> str:
    return f"{pair_id:08d}"


def npy_bytes(x: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(x, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()


def sample_members(item: dict[str, Any]) -> list[tuple[str, bytes]]:
    """The tar members of one pair (``PairedDataset`` item): JPEG as recorded, window(s), index row."""
    key = key_of(int(item["id"]))
    row = {k: v for k, v in item.items() if k not in ("image", "tactile", "road")}
    members = [(f"{key}.jpg", item["image"]), (f"{key}.tactile.npy", npy_bytes(item["tactile"]))]
    if "road" in item:
        members.append((f"{key}.road.npy", npy_bytes(item["road"])))
    members.append((f"{key}.json", json.dumps(row, sort_keys=True).encode()))
    return members


class _Hashing(io.RawIOBase):
    """A write-only stream that hashes and counts what passes to ``out``."""

    def __init__(self, out: IO[bytes]) -> None:
        self.out, self.sha, self.size = out, hashlib.sha256(), 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self.out.write(data)
        self.sha.update(data)
        self.size += len(data)
        return len(data)


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mode, info.mtime = len(data), 0o644, 0
    tar.addfile(info, io.BytesIO(data))


def tar_size(members: list[tuple[str, bytes]]) -> int:
    """Bytes these members take in a tar (512-byte header + data padded to 512)."""
    return sum(512 + -(-len(d) // 512) * 512 for _, d in members)


class _SplitWriter:
    """The shards of one split, written as the pairs come (a shard is never held in memory) and
    published when it reaches the target size."""

    def __init__(self, out: Destination, split: str) -> None:
        self.out, self.split = out, split
        self.shards: list[dict[str, Any]] = []
        self.pairs = self.size = 0
        self._stack: contextlib.ExitStack | None = None
        self._sink: _Hashing | None = None
        self._tar: tarfile.TarFile | None = None

    def add(self, members: list[tuple[str, bytes]]) -> None:
        if self._tar is None:
            self._stack = contextlib.ExitStack()
            f = self._stack.enter_context(self.out.publish(self.name))
            self._sink = _Hashing(f)
            tar = tarfile.open(fileobj=self._sink, mode="w|", format=tarfile.USTAR_FORMAT)  # type: ignore[call-overload]  # noqa: SIM115 - closed in flush
            self._tar = tar
        for member, data in members:
            _add(self._tar, member, data)  # type: ignore[arg-type]
        self.pairs += 1
        self.size += tar_size(members)

    @property
    def name(self) -> str:
        return f"{self.split}/shard-{len(self.shards):06d}.tar"

    def flush(self) -> None:
        """Finish the open shard and publish it (nothing when none is open)."""
        if self._tar is None or self._stack is None or self._sink is None:
            return
        self._tar.close()
        name = self.name
        self._stack.close()
        self.shards.append({"name": name, "pairs": self.pairs, "bytes": self._sink.size,
                            "sha256": self._sink.sha.hexdigest()})  # fmt: skip
        self._tar = self._stack = self._sink = None
        self.pairs = self.size = 0

    def abort(self) -> None:
        """Drop the open shard (its temporary file is removed)."""
        if self._stack is not None:
            self._stack.__exit__(RuntimeError, RuntimeError("export aborted"), None)
        self._tar = self._stack = self._sink = None


def export_webdataset(
    dataset: str | Path,
    dest: str,
    *,
    shard_mb: float = DEFAULT_SHARD_MB,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Write the shards and the index; returns the index. Refuses a destination that has an index."""
    if shard_mb <= 0:
        raise ValueError(f"shard size {shard_mb} MB: need > 0")
    ds = PairedDataset(dataset)
    out = Destination(dest)
    if out.exists(INDEX):
        raise LogExistsError(f"{dest} already holds an export ({INDEX}), not overwriting")
    target = int(shard_mb * 1e6)
    splits: dict[str, dict[str, Any]] = {}
    for split in sorted({r["split"] for r in ds.rows}):
        out.remove(split)  # what a killed export left (never listed: it had no index)
        part = PairedDataset(dataset, split)
        writer = _SplitWriter(out, split)
        try:
            for i in range(len(part)):
                members = sample_members(part[i])
                if writer.pairs and writer.size + tar_size(members) + 1024 > target:  # 1024: end-of-archive blocks
                    writer.flush()
                writer.add(members)
                if progress is not None:
                    progress(1)
            writer.flush()
        except BaseException:
            writer.abort()
            raise
        splits[split] = {"pairs": len(part), "shards": writer.shards}
    out.write_bytes("manifest.json", (ds.root / "manifest.json").read_bytes())
    index = {
        "format": FORMAT,
        "dataset_manifest_sha256": sha256_file(ds.root / "manifest.json"),
        "code_version": f"sovkit {__version__}",
        "length": int(ds.tactile.shape[2]),
        "channels": list(CHANNELS),
        "road": ds.road is not None,
        "splits": splits,
    }
    out.write_bytes(INDEX, json.dumps(index, indent=2).encode())
    return index
