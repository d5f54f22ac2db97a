"""The DDP check of tests/test_dataset_stream.py: which pairs each rank's streamed loader yields.

Each of ``world`` processes (forked from the test, which has torch imported already, so a process
costs no imports) joins a gloo process group the way ``sov train --nproc`` does under torchrun
(``make_context`` reads RANK, WORLD_SIZE, MASTER_ADDR/PORT) and takes its batches from the loader
the trainer builds (``StreamedBatches`` with the config's seed and buffer), for two epochs, with and
without ``drop_last``; rank 0 writes every rank's dataset ids to OUT (JSON).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch.distributed as dist

from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.data import BatchAssembly
from sovkit.vtsyn.training.distributed import make_context, shutdown
from sovkit.vtsyn.training.stream import ShardIndex, StreamedBatches, stream_loader


def probe(rank: int, world: int, port: int, shards: str, out: str) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))  # fmt: skip
    cfg = load_config("tiny")[0]
    ctx = make_context(cfg, quiet=True)
    index = ShardIndex(shards)
    seen: dict[str, list[object]] = {}
    for drop_last in (True, False):
        for epoch in (0, 1):
            part = StreamedBatches(index, cfg.data.train_split, 16, BatchAssembly().from_pairs, seed=cfg.seed,
                                   epoch=epoch, rank=ctx.rank, world=ctx.world, buffer=cfg.data.shuffle_buffer,
                                   drop_last=drop_last, images=False)  # fmt: skip
            ids = [int(i) for b in stream_loader(part, 0) for i in b["index"]]
            every: list[object] = [None] * ctx.world
            dist.all_gather_object(every, ids)
            seen[f"{epoch}-{'drop' if drop_last else 'all'}"] = every
    if ctx.is_main:
        Path(out).write_text(json.dumps({"world": ctx.world, "backend": dist.get_backend(), "seen": seen}))
    shutdown()
