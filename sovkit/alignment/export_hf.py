"""``sov dataset export --format hf``: Parquet files that ``datasets.load_dataset(DEST)`` loads unchanged.

```
DEST/
  README.md                          dataset card: YAML header (configs, features), Table I, parameters, sources
  manifest.json                      the dataset's manifest, byte for byte
  data/<split>-00000-of-0000N.parquet  one row per pair: the index columns, image, tactile [, road]
```

The Parquet files are written by ``datasets`` itself, so their schema metadata carries the
features: ``image`` an ``Image`` (the JPEG bytes as recorded, never re-encoded), ``tactile``
(and ``road`` with ``channels: both``) an ``Array2D((3, L), "float32")`` in m/s². The
file names follow the Hub's ``data/<split>-NNNNN-of-NNNNN.parquet`` pattern and the card's
``configs`` header names them, so each dataset split becomes one ``datasets`` split.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from sovkit.alignment.card import render_card
from sovkit.alignment.dataset import PairedDataset
from sovkit.alignment.destination import Destination
from sovkit.errors import LogExistsError

CARD = "README.md"
ROWS_PER_FILE = 20_000  # a few hundred MB of JPEGs at the paper's image size


def features(ds: PairedDataset) -> Any:
    """The ``datasets.Features`` of an export: index columns by their Arrow types, image, windows."""
    import datasets
    import pyarrow.parquet as pq

    gen = ds.root / "current" if (ds.root / "current").is_symlink() else ds.root
    schema = pq.read_schema(gen / "index.parquet")
    feats = datasets.Features.from_arrow_schema(schema)
    length = int(ds.tactile.shape[2])
    feats["image"] = datasets.Image()
    feats["tactile"] = datasets.Array2D(shape=(3, length), dtype="float32")
    if ds.road is not None:
        feats["road"] = datasets.Array2D(shape=(3, length), dtype="float32")
    return feats


def card_text(dataset: str | Path, splits: dict[str, int]) -> str:
    """The dataset's card (:func:`sovkit.alignment.card.render_card`) with the Hub's ``configs`` header."""
    files = [{"split": k, "path": f"data/{k}-*.parquet"} for k in splits]
    return render_card(dataset, front_matter={"configs": [{"config_name": "default", "data_files": files}]})


def _rows(ds: PairedDataset, progress: Callable[[int], None] | None) -> Iterator[dict[str, Any]]:
    for i in range(len(ds)):
        item = ds[i]
        item["image"] = {"bytes": item["image"], "path": None}
        if progress is not None:
            progress(1)
        yield item


def export_hf(dataset: str | Path, dest: str, *, progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Write the Parquet files, the manifest and the card; returns pairs per split."""
    import datasets

    base = PairedDataset(dataset)
    out = Destination(dest)
    if out.exists(CARD):
        raise LogExistsError(f"{dest} already holds an export ({CARD}), not overwriting")
    feats = features(base)
    out.remove("data")
    counts: dict[str, int] = {}
    bars = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()  # the export has its own bar (per pair); restored below
    with contextlib.ExitStack() as stack:
        stack.callback(lambda: datasets.enable_progress_bars() if bars else None)
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="sov-hf-"))
        for split in sorted({r["split"] for r in base.rows}):
            part = PairedDataset(dataset, split)
            table = datasets.Dataset.from_generator(
                _rows, gen_kwargs={"ds": part, "progress": progress}, features=feats, cache_dir=tmp
            )
            n = max(1, -(-len(part) // ROWS_PER_FILE))
            for k in range(n):
                local = Path(tmp) / f"{split}-{k}.parquet"
                table.shard(n, k, contiguous=True).to_parquet(str(local))
                out.put(local, f"data/{split}-{k:05d}-of-{n:05d}.parquet")
            counts[split] = len(part)
    out.write_bytes("manifest.json", (base.root / "manifest.json").read_bytes())
    out.write_bytes(CARD, card_text(dataset, counts).encode())
    return counts
