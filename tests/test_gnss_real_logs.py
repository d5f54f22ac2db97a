"""Every real receiver log (gpsd's captures) through the fake receiver and a pty into MCAP.

Each log is replayed by ``FakeGnss`` at its own epoch timing (50x faster) with a corrupted
checksum every 19th sentence, read by ``NmeaSerialDriver`` under the ``Recorder``, and the
log is compared with two independent decodings of the same file:

* a plain-Python parse written here (string splitting, its own XOR checksum; no pynmeagps,
  no sovkit parsing) that applies the merge rules of docs/protocols/gnss.md, and
* gpsd's own decoder output shipped with each log (the ``.chk`` TPV records).
"""

from __future__ import annotations

import datetime as dt
import functools
import gzip
import json
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.gnss.nmea import NmeaProtocol
from sovkit.schemas.registry import decoder
from sovkit.sim.fakes.gnss import FakeGnss, GnssFaults, split_bursts, strip_comments
from tests.gnss_helpers import config, decoded

DATA = Path(__file__).parent / "data" / "nmea"
LOGS = sorted(p.name for p in DATA.glob("*.log"))
BAD_EVERY = 19  # prime, shorter than most receivers' cycles: a different sentence each epoch
DAY = 86_400 * 10**9
KNOT = 1852.0 / 3600.0
TIMED = {"GGA": 1, "RMC": 1, "GNS": 1, "GST": 1, "ZDA": 1, "GLL": 5}  # field index of the UTC time
MODE_RANK = "RFDPAESMN"
MODE_QUALITY = {"R": 4, "F": 5, "D": 2, "P": 3, "A": 1, "E": 6, "S": 8, "M": 7, "N": 0}
GPSD_STATUS = {None: 1, 2: 2, 3: 4, 4: 5}  # gpsd TPV status -> GGA quality


# --- the independent parse ------------------------------------------------------------


@dataclass
class Ref:
    """One reference sentence."""

    index: int
    talker: str
    kind: str
    f: list[str]
    tod: int | None


@dataclass
class RefEpoch:
    tod: int
    sentences: list[Ref] = field(default_factory=list)
    corrupted: bool = False  # a sentence its fix depends on was corrupted
    ambiguous: bool = False  # next to a corrupted timed sentence: which epoch its VTG joins depends on timing


def _tod(text: str) -> int | None:
    m = re.fullmatch(r"(\d\d)(\d\d)(\d\d)(?:\.(\d{1,6}))?", text)
    if not m or int(m[1]) > 23 or int(m[2]) > 59 or int(m[3]) > 59:
        return None
    frac = int((m[4] or "0").ljust(6, "0"))
    return ((int(m[1]) * 60 + int(m[2])) * 60 + int(m[3])) * 10**9 + frac * 1000


def _deg(value: str, hemi: str) -> float | None:
    dot = value.find(".")
    if dot < 4:
        return None
    try:
        deg = round(abs(float(value[: dot - 2])) + float(value[dot - 2 :]) / 60, 10)
    except ValueError:
        return None
    return -deg if hemi in ("S", "W") else deg


def _num(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return math.nan


def _get(f: list[str], i: int) -> str:
    return f[i] if i < len(f) else ""


def reference(data: bytes, corrupted: set[int]) -> tuple[list[RefEpoch], int]:
    """Epochs of a log and the number of sentence candidates, parsed with plain Python."""
    data = re.sub(rb"(?m)^#[^\n]*\n", b"", data)
    epochs: list[RefEpoch] = []
    cur: RefEpoch | None = None
    loose: list[Ref] = []
    closed: int | None = None
    candidates = 0
    hit: set[int] = set()
    cut: list[int] = []
    for i, m in enumerate(re.finditer(rb"\$[^\r\n$]*", data)):
        raw = m.group()
        if not re.match(rb"\$[A-Z][A-Z0-9]{1,9}[,*]", raw):
            continue
        candidates += 1
        if i in corrupted:  # its epoch is not what gpsd saw: mark it (by its time, else the open one)
            f = raw.split(b"*")[0][1:].decode().split(",")
            kind = f[0][len(f[0][:1] if f[0][0] == "P" else f[0][:2]) :]
            tod = _tod(_get(f, TIMED[kind])) if kind in TIMED else None
            if kind not in ("GGA", "GNS", "RMC", "GLL", "VTG"):
                pass  # not a sentence gpsd's fix depends on
            elif tod is not None:
                hit.add(tod)
                cut.append(i)
            elif cur is not None:
                cur.corrupted = True
            continue
        end = re.search(rb"\*([0-9A-Fa-f]{2})$", raw)
        if not end or re.search(rb"[^\x20-\x7e]", raw) or m.end() == len(data) or data[m.end()] == 0x24:
            continue
        body = raw[1 : end.start()]
        if functools.reduce(lambda a, b: a ^ b, body, 0) != int(end[1], 16):
            continue
        f = body.decode().split(",")
        talker = f[0][:1] if f[0][0] == "P" else f[0][:2]
        kind = f[0][len(talker) :]
        s = Ref(i, talker, kind, f, _tod(_get(f, TIMED[kind])) if kind in TIMED else None)
        if s.tod is None:
            loose.append(s)
        elif s.tod == closed and (cur is None or cur.tod != s.tod):
            continue  # a late sentence of a closed epoch
        elif cur is None or s.tod != cur.tod:
            if cur is not None:
                cur.sentences += loose
                epochs.append(cur)
                closed = cur.tod
                loose = []
            cur = RefEpoch(s.tod, [*loose, s])
            loose = []
        else:
            cur.sentences += [*loose, s]
            loose = []
    if cur is not None:
        cur.sentences += loose
        epochs.append(cur)
    for e in epochs:
        e.corrupted = e.corrupted or e.tod in hit
    for c in cut:
        before = [e for e in epochs if e.sentences[0].index < c]
        after = [e for e in epochs if e.sentences[0].index > c]
        for e in before[-1:] + after[:1]:
            e.ambiguous = True
    return epochs, candidates


def _quality(s: Ref) -> int:
    if s.kind == "GGA":
        return int(s.f[6]) if _get(s.f, 6).isdigit() else 0
    mode = _get(s.f, 6) if s.kind == "GNS" else _get(s.f, {"RMC": 12, "GLL": 7}[s.kind])
    letters = [c for c in MODE_RANK if c in mode]
    if s.kind == "GNS":
        return MODE_QUALITY[letters[0]] if letters else 0
    if _get(s.f, {"RMC": 2, "GLL": 6}[s.kind]) != "A":
        return 0
    return MODE_QUALITY[letters[0]] if letters else 1


def _position(s: Ref) -> tuple[float, float] | None:
    i = {"GGA": 2, "GNS": 2, "RMC": 3, "GLL": 1}[s.kind]
    lat, lon = _deg(_get(s.f, i), _get(s.f, i + 1)), _deg(_get(s.f, i + 2), _get(s.f, i + 3))
    return None if lat is None or lon is None else (lat, lon)


def solution(epoch: RefEpoch) -> dict[str, Any] | None:
    """Quality, position and speed of an epoch by the documented rules; None without a position sentence."""
    by = {k: [s for s in epoch.sentences if s.kind == k] for k in ("GGA", "GNS", "RMC", "GLL", "VTG")}
    ggas = [s for s in by["GGA"] if s.tod is not None] + [s for s in by["GGA"] if s.tod is None]
    primary = next((s for s in ggas if s.talker == "GN" and s.tod is not None), ggas[0] if ggas else None)
    primary = primary or next((by[k][0] for k in ("GNS", "RMC", "GLL") if by[k]), None)
    if primary is None:
        return None
    q = _quality(primary)
    out: dict[str, Any] = {
        "tod": epoch.tod,
        "quality": q,
        "lat": math.nan,
        "lon": math.nan,
        "speed": math.nan,
        "speed_from_rmc": False,
        "corrupted": epoch.corrupted,
        "ambiguous": epoch.ambiguous,
    }
    if q <= 0:
        return out
    pos = next(
        (p for s in [primary, *(x for k in ("GGA", "GNS", "RMC", "GLL") for x in by[k])] if (p := _position(s))), None
    )
    if pos:
        out["lat"], out["lon"] = pos
    rmc = next((s for s in by["RMC"] if _get(s.f, 2) == "A" and not math.isnan(_num(_get(s.f, 7)))), None)
    if rmc:
        out["speed"], out["speed_from_rmc"] = _num(rmc.f[7]) * KNOT, True
    else:
        vtg = next((s for s in by["VTG"] if _get(s.f, 9) != "N"), None)
        if vtg:
            kmh = _num(_get(vtg.f, 7))
            out["speed"] = kmh / 3.6 if not math.isnan(kmh) else _num(_get(vtg.f, 5)) * KNOT
    return out


def gpsd_fixes(name: str) -> dict[int, dict[str, Any]]:
    """gpsd's last TPV of each epoch with a 2D/3D fix, by UTC time of day (ns)."""
    last: dict[str, dict[str, Any]] = {}
    with gzip.open(DATA / f"{name}.chk.gz", "rt") as f:
        for line in f:
            if '"class":"TPV"' in line:
                tpv = json.loads(line)
                if "time" in tpv:
                    last[tpv["time"]] = tpv
    out = {}
    for text, tpv in last.items():
        if tpv.get("mode", 0) >= 2 and "lat" in tpv:
            t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
            out[round(t.timestamp() * 1000) * 1_000_000 % DAY] = tpv
    return out


# --- the test ---------------------------------------------------------------------------


def record_log(name: str, tmp_path: Path) -> tuple[Any, Recorder, Path]:
    link, out = tmp_path / "gnss", tmp_path / f"{name}.mcap"
    fake = FakeGnss(
        link,
        nmea_log=DATA / name,
        speed=50.0,
        max_gap_s=0.2,
        faults=GnssFaults(bad_checksum_every=BAD_EVERY),
        settle_s=0.1,
    )
    reports: list[Any] = []
    fake_thread = threading.Thread(target=lambda: reports.append(fake.run()))
    fake_thread.start()
    while not link.exists():
        time.sleep(0.005)
    rig = parse_rig(
        {
            "rig": "replay",
            "output": {"flush_seconds": 0.5},
            "devices": {"gnss": {"kind": "nmea-serial", "port": str(link), "week_rollover": False}},
        }
    )
    recorder = Recorder(rig, out)
    results: list[Any] = []
    rec_thread = threading.Thread(target=lambda: results.append(recorder.run()))
    rec_thread.start()
    fake_thread.join(60)
    time.sleep(0.1)
    recorder.request_stop("test")
    rec_thread.join(30)
    assert results, "the recorder did not finish"
    return reports[0], recorder, out


@pytest.mark.parametrize("name", LOGS)
def test_real_log_through_fake_receiver_and_pty_matches_independent_parses(name: str, tmp_path: Path) -> None:
    report, recorder, out = record_log(name, tmp_path)
    assert all(b["delivered"] for b in report.epochs), "the fake could not deliver every burst"
    stats = recorder.drivers[0].stats()
    assert "failure" not in stats, stats.get("failure")

    ref_epochs, candidates = reference((DATA / name).read_bytes(), set(report.corrupted))
    expected = [s for e in ref_epochs if (s := solution(e)) is not None]
    reader = LogReader(out)
    msgs = {t: [m for _, m in LogReader(out).messages([t])] for t in ("/gnss/fix", "/gnss/quality", "/gnss/nmea")}
    fixes = [decoder("sensor_msgs/msg/NavSatFix")(m.data) for m in msgs["/gnss/fix"]]
    quals = [decoder("sov_msgs/msg/GnssQuality")(m.data) for m in msgs["/gnss/quality"]]
    sentences = [decoder("nmea_msgs/msg/Sentence")(m.data) for m in msgs["/gnss/nmea"]]
    assert not reader.contents.truncated

    # one /gnss/fix per epoch with a position sentence; valid ones exactly where the reference has a fix
    assert len(fixes) == len(quals) == len(expected) > 0
    valid = [e for e in expected if e["quality"] > 0 and not math.isnan(e["lat"])]
    assert sum(f.status.status >= 0 for f in fixes) == len(valid)
    for e, fix, q in zip(expected, fixes, quals, strict=True):
        assert q.utc_ns % DAY == e["tod"]
        assert q.quality == e["quality"], f"{name} {e['tod'] / 1e9:.2f}"
        if e["quality"] > 0 and not math.isnan(e["lat"]):
            assert abs(fix.latitude - e["lat"]) < 1e-9 and abs(fix.longitude - e["lon"]) < 1e-9
        else:
            assert fix.status.status == -1 and math.isnan(fix.latitude)
        if not (e["ambiguous"] and not e["speed_from_rmc"]):
            assert (math.isnan(q.speed_mps) and math.isnan(e["speed"])) or abs(q.speed_mps - e["speed"]) < 1e-9

    # every sentence logged; the corrupted ones flagged and counted, nothing else rejected
    bad = [s for s in sentences if s.header.frame_id == "gnss_bad_checksum"]
    assert len(sentences) == candidates
    assert len(bad) == stats["crc_errors"] == len(report.corrupted) > 0
    assert stats["rejected"] == 0 and int(stats["disconnects"]) <= 1  # the fake ending

    # gpsd agrees on position, fix type and speed wherever both decoded the same sentences
    ours = {e["tod"]: (e, f, q) for e, f, q in zip(expected, fixes, quals, strict=True)}
    clean = {s["tod"] for e in reference((DATA / name).read_bytes(), set())[0] if (s := solution(e))}
    compared = 0
    for tod, tpv in gpsd_fixes(name).items():
        assert tod in clean, "gpsd and the reference parse see the same epochs"
        if tod not in ours or ours[tod][0]["corrupted"]:
            continue  # a corrupted checksum took a sentence of this epoch away
        e, fix, q = ours[tod]
        compared += 1
        assert abs(fix.latitude - tpv["lat"]) < 1e-8 and abs(fix.longitude - tpv["lon"]) < 1e-8
        assert q.quality == GPSD_STATUS.get(tpv.get("status"), q.quality)
        if "speed" in tpv:  # gpsd prints 3 decimals and reads VTG knots where we read km/h
            assert abs(q.speed_mps - tpv["speed"]) < (0.0015 if e["speed_from_rmc"] else 0.006)
    assert compared > 0 or name in ("hemi.log",)


@pytest.mark.parametrize("name", LOGS)
def test_real_log_through_the_protocol_object_agrees_with_gpsd_on_every_fix(name: str) -> None:
    """Uncorrupted, burst by burst at the log's own timing: every gpsd fix is ours, the reference parse too."""
    proto = NmeaProtocol(config(week_rollover=False))
    records: list[Any] = []
    host = base = 1_797_000_000_000_000_000
    bursts = split_bursts(strip_comments((DATA / name).read_bytes()))
    first = next(b.tod_ns for b in bursts if b.tod_ns is not None)
    for burst in bursts:
        if burst.tod_ns is not None:
            host = base + 40_000_000 + burst.tod_ns - first  # arrives 40 ms after its epoch
        records += proto.feed(b"".join(burst.data), host)
    records += proto.flush(host + 1)
    out = decoded(records)
    expected = [s for e in reference((DATA / name).read_bytes(), set())[0] if (s := solution(e)) is not None]
    assert [q.quality for q in out["/gnss/quality"]] == [e["quality"] for e in expected]
    ours = {q.utc_ns % DAY: (f, q) for f, q in zip(out["/gnss/fix"], out["/gnss/quality"], strict=True)}
    gpsd = gpsd_fixes(name)
    for tod, tpv in gpsd.items():
        fix, q = ours[tod]
        assert abs(fix.latitude - tpv["lat"]) < 1e-8 and abs(fix.longitude - tpv["lon"]) < 1e-8
        assert q.quality == GPSD_STATUS.get(tpv.get("status"), q.quality)
    assert proto.stats()["crc_errors"] == proto.stats()["rejected"] == 0
    # the clock model follows the log; one reset where the date first came from the (2026) host clock
    assert proto.stats()["resets"] == (out["/gnss/quality"][0].date_source == "host")
    # a constant 40 ms latency is indistinguishable from a clock offset: the stamps are the arrival times
    # (output_latency_ms subtracts a known one); any jitter would be gone
    stamps = [r.publish_time - r.log_time for r in records if r.topic == "/gnss/fix"]
    assert max(abs(d) for d in stamps) < 1000, max(abs(d) for d in stamps)
