"""Datasets beyond one disk (issue 32): webdataset shards and HF Parquet exports, training streamed from shards.

The S3 server is moto in server mode, a real HTTP server on 127.0.0.1 started by the test: the
export and the trainer reach it through s3fs/botocore exactly as they would reach AWS (the
endpoint from ``AWS_ENDPOINT_URL``); nothing in the client library is mocked.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import tarfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from sovkit.alignment.dataset import PairedDataset, sha256_file
from sovkit.alignment.export_hf import export_hf
from sovkit.alignment.export_wds import INDEX, export_webdataset
from sovkit.errors import LogExistsError
from sovkit.vtsyn.training.api import train
from sovkit.vtsyn.training.data import BatchAssembly
from sovkit.vtsyn.training.stream import ShardIndex, StreamedBatches, epoch_plan, read_pairs, stream_loader
from tests.conftest import shared, sov_cmd
from tests.eval_data import make_eval_dataset

torch.set_num_threads(1)

CONFIG = """
name: stream-check
threads: 1
data: {workers: 0, shuffle: false}
vae:
  channels: [8, 8, 8, 8]
  strides: [2, 2, 2, 1]
  latent_channels: 4
  heads: 2
  train: {epochs: 1, batch_size: 32, lr: 3.0e-3, checkpoint_every: 1000}
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared(tmp_path_factory, "eval-dataset", make_eval_dataset) / "ds"


@pytest.fixture(scope="module")
def shards(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wds") / "wds"
    export_webdataset(dataset, str(out), shard_mb=0.2)
    return out


def _row(item: dict[str, object]) -> dict[str, object]:
    return {k: v for k, v in item.items() if k not in ("image", "tactile", "road")}


def test_webdataset_round_trip_index_and_loader(dataset: Path, shards: Path) -> None:
    """Every pair comes back byte for byte; the index counts and hashes the shards; the loader's epochs."""
    index = json.loads((shards / INDEX).read_text())
    assert (shards / "manifest.json").read_bytes() == (dataset / "manifest.json").read_bytes()
    assert index["dataset_manifest_sha256"] == sha256_file(dataset / "manifest.json")
    wds = ShardIndex(str(shards))
    for split, entry in index["splits"].items():
        ref = PairedDataset(dataset, split)
        assert entry["pairs"] == len(ref) == sum(s["pairs"] for s in entry["shards"])
        for s in entry["shards"]:
            assert sha256_file(shards / s["name"]) == s["sha256"]
            assert (shards / s["name"]).stat().st_size == s["bytes"]
        plan = epoch_plan(wds.shards(split), seed=0, epoch=0, rank=0, world=1, shuffle=False, drop_last=False)
        got = list(read_pairs(plan))
        assert len(got) == len(ref)
        for i, pair in enumerate(got):
            want = ref[i]
            assert pair["image"] == want["image"]
            assert pair["tactile"].dtype == np.float32
            np.testing.assert_array_equal(pair["tactile"], want["tactile"])
            assert pair["row"] == _row(want)
            assert pair["position"] == i
    assert len(index["splits"]["train"]["shards"]) >= 4  # 0.2 MB shards: the plan crosses shard borders
    with pytest.raises(LogExistsError):
        export_webdataset(dataset, str(shards))

    # the loader: an epoch over 3 ranks has every pair once; epochs differ; resuming skips exactly what was seen
    train = PairedDataset(dataset, "train")
    train_ids = {train.rows[j]["id"] for j in train.indices}
    assembly = BatchAssembly()  # raw windows and ids, no images

    def epoch_ids(epoch: int, rank: int, world: int, skip: int = 0, workers: int = 0) -> list[int]:
        part = StreamedBatches(wds, "train", 8, assembly.from_pairs, seed=5, epoch=epoch, skip=skip, rank=rank,
                               world=world, buffer=16, drop_last=False, images=False)  # fmt: skip
        return [int(i) for b in stream_loader(part, workers) for i in b["index"]]

    ranks = [epoch_ids(0, r, 3) for r in range(3)]
    flat = [i for ids in ranks for i in ids]
    assert sorted(flat) == sorted(train_ids) and len(flat) == len(set(flat))
    assert max(map(len, ranks)) - min(map(len, ranks)) <= 1
    again, other = epoch_ids(0, 1, 3), epoch_ids(1, 1, 3)
    assert again == ranks[1] and other != ranks[1]
    assert epoch_ids(0, 1, 3, skip=2) == ranks[1][16:]  # two batches of 8 already trained on
    assert epoch_ids(0, 1, 3, workers=2) == ranks[1]  # the same order with two decoding workers
    shuffled = epoch_ids(0, 0, 1)
    assert sorted(shuffled) == sorted(train_ids) and shuffled != sorted(shuffled)


def test_hf_export_loads_with_datasets_row_for_row(dataset: Path, tmp_path: Path) -> None:
    import datasets

    out = tmp_path / "hf"
    counts = export_hf(dataset, str(out))
    loaded = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))
    assert set(loaded) == set(counts) == {r["split"] for r in PairedDataset(dataset).rows}
    length = PairedDataset(dataset).tactile.shape[2]
    for split, raw in loaded.items():
        assert isinstance(raw.features["image"], datasets.Image)
        assert raw.features["tactile"] == datasets.Array2D(shape=(3, length), dtype="float32")
        table = raw.cast_column("image", datasets.Image(decode=False))
        table = table.with_format("numpy", columns=["tactile"], output_all_columns=True)
        ref = PairedDataset(dataset, split)
        assert len(table) == len(ref) == counts[split]
        for i in range(len(ref)):
            got, want = table[i], ref[i]
            assert got["image"]["bytes"] == want["image"]
            np.testing.assert_array_equal(got.pop("tactile"), want["tactile"])
            assert {k: v for k, v in got.items() if k != "image"} == _row(want)
    card = (out / "README.md").read_text()
    assert "Table I" in card and "\nlicense: unknown\n" in card and "## Sources" in card and "configs:" in card
    assert (out / "manifest.json").read_bytes() == (dataset / "manifest.json").read_bytes()


@pytest.mark.timeout(600)  # a `sov` subprocess at SCHED_IDLE
def test_killed_export_leaves_only_complete_shards(dataset: Path, tmp_path: Path) -> None:
    """SIGKILL while a shard is half written: no index, and every file named .tar is a whole tar of whole pairs.

    The kill is made to land inside a shard: in a copy of the dataset one pair's JPEG is a FIFO, so the
    export blocks reading it with its third shard open (two pairs in it); opening the FIFO's write end
    without blocking succeeds only once the export has it open for reading, and then the test kills it.
    """
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds, symlinks=True)
    excluded = PairedDataset(ds, "excluded")  # the first split exported (sorted names)
    jpeg = ds / excluded.rows[excluded.indices[10]]["image"]
    jpeg.unlink()
    os.mkfifo(jpeg)
    out = tmp_path / "killed"
    cmd = sov_cmd("dataset", "export", str(ds), "--format", "webdataset", "--out", str(out), "--shard-mb", "0.045",
                  "-q")  # fmt: skip  # 4 pairs per shard: pair 10 is the third of shard 2
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while True:
        try:
            os.close(os.open(jpeg, os.O_WRONLY | os.O_NONBLOCK))  # ENXIO until the export opens it
            break
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, "the export never reached the FIFO"
            time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / INDEX).exists()
    tars = sorted(out.glob("*/*.tar"))
    assert tars, "killed before the first shard"
    for path in tars:
        assert path.read_bytes()[-1024:] == bytes(1024)  # POSIX end-of-archive: the tar was finished
        with tarfile.open(path) as tar:  # a cut-short tar raises ReadError here
            names = [m.name for m in tar.getmembers()]
            for m in tar.getmembers():
                assert len(tar.extractfile(m).read()) == m.size  # type: ignore[union-attr]
        keys = {n.split(".", 1)[0] for n in names}
        assert sorted(names) == sorted(f"{k}.{ext}" for k in keys for ext in ("jpg", "tactile.npy", "json"))
    assert all(p.name.endswith((".tar", ".partial")) for p in out.glob("*/*"))
    assert (out / "excluded" / "shard-000002.tar.partial").stat().st_size > 0  # the shard cut short, not listed
    # the export runs again over what the killed one left, and its index lists only what exists
    jpeg.unlink()
    shutil.copy(dataset / excluded.rows[excluded.indices[10]]["image"], jpeg)
    index = export_webdataset(ds, str(out), shard_mb=1.0)
    listed = {s["name"] for e in index["splits"].values() for s in e["shards"]}
    assert listed == {str(p.relative_to(out)) for p in out.glob("*/*")}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def s3(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A moto S3 server on 127.0.0.1 with bucket ``sov``; the endpoint and keys in the environment."""
    import boto3
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # no line per request
    port = _free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    url = f"http://127.0.0.1:{port}"
    for k, v in {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1",
                 "AWS_ENDPOINT_URL": url}.items():  # fmt: skip
        monkeypatch.setenv(k, v)
    boto3.client("s3", endpoint_url=url).create_bucket(Bucket="sov")
    try:
        yield "s3://sov"
    finally:
        import fsspec

        fsspec.filesystem("s3").clear_instance_cache()
        server.stop()


def _losses(run: Path) -> list[tuple[int, float]]:
    return [(r["step"], r["loss"]) for r in map(json.loads, (run / "losses.jsonl").read_text().splitlines())]


@pytest.mark.timeout(600)  # ~9 s of CPU; at SCHED_IDLE on a busy machine it has taken 95 s
def test_export_to_s3_and_train_streamed(dataset: Path, shards: Path, s3: str, tmp_path: Path) -> None:
    """Export to the local S3 server and train from it: the directory's first-step loss, an exact mid-epoch resume."""
    import s3fs

    export_webdataset(dataset, f"{s3}/eval", shard_mb=0.5)
    fs = s3fs.S3FileSystem()
    assert fs.exists("sov/eval/shards.json") and len(fs.ls("sov/eval/train")) >= 3
    config = tmp_path / "ordered.yaml"
    config.write_text(CONFIG)  # data.shuffle false: the order is defined (dataset order) for both

    local = train("vae", dataset, str(config), tmp_path / "local", stop_after=1, quiet=True)["vae"]
    whole = tmp_path / "whole"
    remote = train("vae", f"{s3}/eval", str(config), whole, quiet=True)["vae"]
    # same pairs in the same order, the same transform fit: only float summation order could differ
    assert remote["first_loss"] == pytest.approx(local["first_loss"], rel=1e-6)
    # resumed mid-epoch (on the same shards in a local directory: the same bytes, so the same losses)
    cut = tmp_path / "cut"
    train("vae", shards, str(config), cut, stop_after=2, quiet=True)  # 5 steps in the epoch
    train("vae", shards, str(config), cut, resume=True, quiet=True)
    assert _losses(cut) == _losses(whole) and len(_losses(whole)) == 5  # (with shuffling: the loader test)
    info = json.loads((whole / "run.json").read_text())
    assert info["dataset"] == f"{s3}/eval"
    assert info["dataset_manifest_sha256"] == sha256_file(dataset / "manifest.json")


def test_streamed_loader_under_ddp_sees_every_pair_once(dataset: Path, shards: Path, tmp_path: Path) -> None:
    """Two processes in a gloo group (as `sov train --nproc 2` on CPU): each epoch every train pair exactly once."""
    import torch.multiprocessing as mp

    from tests.stream_probe import probe

    out = tmp_path / "seen.json"
    mp.start_processes(probe, args=(2, _free_port(), str(shards), str(out)), nprocs=2, start_method="fork")
    report = json.loads(out.read_text())
    assert report["world"] == 2 and report["backend"] == "gloo"
    train = PairedDataset(dataset, "train")
    train_ids = sorted(train.rows[j]["id"] for j in train.indices)
    for name, per_rank in report["seen"].items():
        flat = [i for ids in per_rank for i in ids]
        assert len(flat) == len(set(flat)), f"{name}: a pair seen twice"
        if name.endswith("all"):
            assert sorted(flat) == train_ids, name
        else:  # drop_last: equal batches per rank, fewer than world x batch pairs left for the next epoch
            assert len(per_rank[0]) == len(per_rank[1]) and len(per_rank[0]) % 16 == 0
            assert 0 <= len(train_ids) - len(flat) < 2 * 16 and set(flat) <= set(train_ids)
    assert report["seen"]["0-all"] != report["seen"]["1-all"]


def test_every_stage_trains_from_shards_as_from_the_directory(dataset: Path, shards: Path, tmp_path: Path) -> None:
    """`sov train all` from shards: the VAE, condition and diffusion stages start at the directory's losses.

    The condition stage's classes and the diffusion stage's speeds come from the rows of the one
    pass over the train shards; with `data.shuffle: false` both loaders give the dataset's order.
    """
    import yaml

    from sovkit.vtsyn.training.config import packaged_config

    cfg = yaml.safe_load(packaged_config("tiny").read_text())
    for stage in ("vae", "condition", "diffusion"):
        cfg[stage]["train"]["epochs"] = 1
    cfg["data"].update(shuffle=False, workers=0)
    config = tmp_path / "tiny-1.yaml"
    config.write_text(yaml.safe_dump(cfg))
    local = train("all", dataset, str(config), tmp_path / "local", quiet=True)
    streamed = train("all", shards, str(config), tmp_path / "streamed", quiet=True)
    assert list(streamed) == ["vae", "condition", "diffusion"]
    for stage, r in local.items():
        assert streamed[stage]["first_loss"] == pytest.approx(r["first_loss"], rel=1e-6), stage
        assert streamed[stage]["steps"] == r["steps"], stage
