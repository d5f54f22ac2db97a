"""Export throughput and the streamed loader from a local S3 server beside the local loader.

Prints:
  1. export MB/s (pair bytes: JPEG + windows + index row, per second) of ``sov dataset export``
     webdataset to a local directory, webdataset to S3, and hf (Parquet) to a local directory;
  2. loader images/s for the ``tiny`` and ``paper`` image sizes (each config's crop and size, batch 32,
     0 workers, full decode + crop + resize + normalise, windows through the tactile path): the
     local directory (PairBatches, bench_vtsyn.py's figure), the streamed loader over the
     shards in a local directory, and over the same shards on the S3 server; ratios to the local loader.

The S3 server is moto in server mode in its own process on 127.0.0.1 (requests over HTTP through
s3fs, as to AWS; the server's own CPU shares this machine). The dataset is bench_vtsyn.py's
(1280x720 JPEGs) unless --dataset is given.

Run: python benchmarks/bench_export.py [--dataset DIR] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from sovkit.alignment.dataset import PairedDataset
from sovkit.alignment.export_hf import export_hf
from sovkit.alignment.export_wds import export_webdataset, sample_members
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.data import BatchAssembly, PairBatches, make_loader
from sovkit.vtsyn.training.stream import ShardIndex, StreamedBatches, stream_loader

sys.path.insert(0, str(Path(__file__).parent))
from bench_vtsyn import dataset as bench_dataset


def moto_server() -> tuple[subprocess.Popen[bytes], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench", AWS_DEFAULT_REGION="us-east-1",  # noqa: S106 - the local test server's
                      AWS_ENDPOINT_URL=url)  # fmt: skip
    import boto3

    for _ in range(200):
        try:
            boto3.client("s3", endpoint_url=url).create_bucket(Bucket="bench")
            return proc, "s3://bench"
        except Exception:  # not listening yet
            time.sleep(0.1)
    raise RuntimeError("moto server did not start")


def pair_megabytes(ds: Path) -> float:
    base = PairedDataset(ds)
    return sum(len(d) for i in range(len(base)) for _, d in sample_members(base[i])) / 1e6


def rate(loader: object) -> float:
    t0, n = time.perf_counter(), 0
    for batch in loader:  # type: ignore[attr-defined]
        n += len(batch["image"])
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ds = args.dataset or bench_dataset()
    n = len(PairedDataset(ds))
    mb = pair_megabytes(ds)
    server, bucket = moto_server()
    tmp = Path(tempfile.mkdtemp(prefix="bench-export-"))
    try:
        print(f"dataset {ds}: {n} pairs, {mb:.1f} MB of pairs")
        print("\nexport MB/s")
        for name, run in (
            ("webdataset -> local directory", lambda: export_webdataset(ds, str(tmp / "wds"), shard_mb=16)),
            ("webdataset -> S3 (moto, 127.0.0.1)", lambda: export_webdataset(ds, f"{bucket}/wds", shard_mb=16)),
            ("hf Parquet -> local directory", lambda: export_hf(ds, str(tmp / "hf"))),
        ):
            t0 = time.perf_counter()
            run()
            print(f"  {name:<36} {mb / (time.perf_counter() - t0):8.1f} MB/s")
        for config in ("tiny", "paper"):
            d = load_config(config)[0].data
            look = {"tactile": True, "images": True, "crop_top": d.crop_top, "image_size": d.image_size}
            local = rate(make_loader(PairBatches(ds, None, **look), n, 32, shuffle=False, workers=0))
            print(f"\nloader images/s, {config} ({d.image_size[0]}x{d.image_size[1]}), batch 32, 0 workers")
            print(f"  {'local directory (PairBatches)':<36} {local:8.1f}")
            for name, url in (("shards, local directory", str(tmp / "wds")), ("shards, S3 (moto, 127.0.0.1)",
                                                                             f"{bucket}/wds")):  # fmt: skip
                index = ShardIndex(url)
                parts = [StreamedBatches(index, s, 32, BatchAssembly(**look).from_pairs, shuffle=False,
                                         drop_last=False) for s in index.index["splits"]]  # fmt: skip
                t0, k = time.perf_counter(), 0
                for p in parts:
                    for batch in stream_loader(p, 0):
                        k += len(batch["image"])
                r = k / (time.perf_counter() - t0)
                print(f"  {name:<36} {r:8.1f}   ({r / local:.2f}x local)")
    finally:
        server.terminate()
        server.wait()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
