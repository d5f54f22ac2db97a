"""NMEA throughput: sovkit's NmeaProtocol beside bare pynmeagps on the same bytes.

Two streams: the 15 real receiver logs of tests/data/nmea (comment lines removed; GSV-heavy,
one log with binary UBX/RTCM mixed in) and a generated 20 Hz RTK stream (GGA, RMC, VTG,
GST, ZDA). Each is timed through

* ``pynmeagps.NMEAReader`` over a BytesIO (decodes every sentence, nothing else),
* ``NMEAReader.parse`` on just the sentence types NmeaProtocol decodes (the same parsing work),
* ``NmeaProtocol.feed``, one read per burst as a serial port delivers it, with host times at the
  receiver's epoch rate: framing, checksums of every sentence, decoding of the 8
  types it merges, epochs, UTC, clock model, and the CDR encoding of every /gnss/nmea, /gnss/raw,
  /gnss/fix, /gnss/velocity and /gnss/quality message.

Run: python benchmarks/bench_nmea.py [--repeat N]
"""

from __future__ import annotations

import argparse
import io
import re
import time
from collections.abc import Callable
from pathlib import Path

from pynmeagps import NMEAReader

from sovkit.drivers.gnss.config import NmeaSerialConfig
from sovkit.drivers.gnss.epoch import DECODED
from sovkit.drivers.gnss.nmea import NmeaProtocol, SentenceFramer, decode_sentence
from sovkit.drivers.gnss.time import DAY_NS
from sovkit.sim.fakes.gnss import split_bursts, strip_comments
from sovkit.sim.world.nmea import GnssEpoch, epoch_sentences

ROOT = Path(__file__).resolve().parents[1]
LINE = re.compile(rb"\$[^\r\n$]*\r?\n")


Chunks = list[tuple[bytes, int]]  # (bytes of one read, host receive time)


def real_logs() -> Chunks:
    """Each log's bursts, one read per burst, arriving at the log's own epoch timing."""
    chunks: Chunks = []
    host = 1_797_000_000_000_000_000
    for path in sorted((ROOT / "tests/data/nmea").glob("*.log")):
        bursts = split_bursts(strip_comments(path.read_bytes()))
        prev: int | None = None
        for b in bursts:
            if b.tod_ns is not None:
                host += min((b.tod_ns - prev) % DAY_NS, 2_000_000_000) if prev is not None else 1_000_000_000
                prev = b.tod_ns
            chunks.append((b"".join(b.data), host + 30_000_000))
    return chunks


def rtk_stream(seconds: float = 300.0, rate: float = 20.0) -> Chunks:
    """A 20 Hz RTK receiver, one read per epoch, 30 ms after the epoch."""
    period = round(1e9 / rate)
    t0 = 1_797_000_000_000_000_000
    return [
        (
            epoch_sentences(
                GnssEpoch(
                    t0 + k * period,
                    31.2 + k * 1e-7,
                    121.4 + k * 2e-7,
                    10.0,
                    12.5,
                    63.0,
                    4,
                    std_lat_m=0.01,
                    std_lon_m=0.012,
                    std_alt_m=0.02,
                    age_s=1.0,
                )
            ),
            t0 + k * period + 30_000_000,
        )
        for k in range(int(seconds * rate))
    ]


def bare_reader(data: bytes) -> int:
    return sum(1 for _ in NMEAReader(io.BytesIO(data), quitonerror=0))


def bare_parse_used(data: bytes) -> int:
    n = 0
    for m in LINE.finditer(data):
        raw = m.group()
        addr = raw[1 : raw.find(b",")]
        if addr[2:].decode(errors="replace") in DECODED:
            try:
                NMEAReader.parse(raw)
            except Exception:  # noqa: S112 - the baseline skips what it cannot parse
                continue
        n += 1
    return n


def framing_and_decode(chunks: Chunks) -> int:
    """The wrapper alone: sovkit's framer, checksum verdicts and pynmeagps decoding, no epochs."""
    framer, n = SentenceFramer(), 0
    for data, host in chunks:
        for raw, complete in framer.feed(data):
            n += decode_sentence(raw, complete, host) is not None
    return n


def ours(chunks: Chunks) -> int:
    proto = NmeaProtocol(NmeaSerialConfig(kind="nmea-serial", port="loop://", week_rollover=False))
    for data, host in chunks:
        proto.feed(data, host)
    proto.flush(chunks[-1][1] + 1)
    return proto.sentences


def best(fn: Callable[[bytes], int], data: bytes, repeat: int) -> tuple[float, int]:
    times, count = [], 0
    for _ in range(repeat):
        t = time.perf_counter()
        count = fn(data)
        times.append(time.perf_counter() - t)
    return min(times), count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    for name, chunks in (("real receiver logs", real_logs()), ("generated 20 Hz RTK", rtk_stream())):
        data = b"".join(c for c, _ in chunks)
        t_bare, n_bare = best(bare_reader, data, args.repeat)
        t_used, _ = best(bare_parse_used, data, args.repeat)
        t_wrap, _ = best(lambda _, c=chunks: framing_and_decode(c), data, args.repeat)  # type: ignore[misc]
        t_ours, n_ours = best(lambda _, c=chunks: ours(c), data, args.repeat)  # type: ignore[misc]
        epochs = sum(1 for _ in split_bursts(data))
        print(f"{name}: {len(data) / 1e6:.2f} MB, {n_ours} sentences in ~{epochs} epochs (NMEAReader finds {n_bare})")
        rows = [
            ("pynmeagps NMEAReader (decodes every sentence)", n_bare, t_bare),
            ("pynmeagps parse, only the 8 types sovkit decodes", n_ours, t_used),
            ("sovkit framing + checksums + decode (no epochs)", n_ours, t_wrap),
            ("sovkit NmeaProtocol.feed (everything, 4-5 topics)", n_ours, t_ours),
        ]
        for label, n, t in rows:
            print(f"  {label:52s} {n / t:9.0f} sentences/s  {t / n * 1e6:6.1f} us/sentence")
        rate = n_bare / t_bare
        print(
            f"  ratio to NMEAReader: wrapper {n_ours / t_wrap / rate:.2f}x, "
            f"full pipeline {n_ours / t_ours / rate:.2f}x; the full pipeline costs "
            f"{(t_ours - t_wrap) / epochs * 1e6:.0f} us per epoch on top of decoding"
        )


if __name__ == "__main__":
    main()
