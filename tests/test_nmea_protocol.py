"""NmeaProtocol without a port: bytes in, records out; every fault the issue names."""

from __future__ import annotations

import math
import random
from typing import Any

import pytest
from pynmeagps.nmeahelpers import calc_checksum

from sovkit.drivers.gnss.nmea import NmeaProtocol
from sovkit.drivers.gnss.time import DAY_NS
from sovkit.sim.fakes.gnss import corrupt_checksum
from sovkit.sim.world.nmea import GnssEpoch, epoch_sentences
from tests.gnss_helpers import T0, bursts, config, decoded, epochs, run, stamp_ns

KNOT = 1852 / 3600


def test_generated_epochs_decode_to_what_was_sent() -> None:
    eps = epochs(12)
    proto = NmeaProtocol(config())
    out = decoded(run(proto, bursts(eps)))
    assert len(out["/gnss/fix"]) == len(out["/gnss/quality"]) == len(out["/gnss/velocity"]) == 12
    assert len(out["/gnss/nmea"]) == 12 * 5 and all(s.header.frame_id == "gnss" for s in out["/gnss/nmea"])
    for e, fix, q, vel in zip(eps, out["/gnss/fix"], out["/gnss/quality"], out["/gnss/velocity"], strict=True):
        assert fix.status.status == 2 and q.quality == 4  # RTK fixed = ground-based augmentation
        assert abs(fix.latitude - e.lat) < 2e-9 and abs(fix.longitude - e.lon) < 2e-9
        assert abs(fix.altitude - e.alt) < 1e-9
        assert q.utc_ns == e.utc_ns and q.date_source == "zda"
        assert fix.position_covariance_type == 2  # from GST
        assert list(fix.position_covariance[::4]) == pytest.approx([0.012**2, 0.01**2, 0.02**2])
        assert q.satellites == 20 and q.hdop == pytest.approx(0.6) and q.age_of_corrections_s == pytest.approx(1.0)
        assert abs(q.speed_mps - e.speed_mps) < 0.0003 and abs(q.course_deg - e.course_deg) < 0.006
        lin = vel.twist.twist.linear
        assert abs(lin.x - e.speed_mps * math.sin(math.radians(70))) < 0.001  # east
        assert abs(lin.y - e.speed_mps * math.cos(math.radians(70))) < 0.001  # north
        assert vel.twist.covariance[0] == -1.0  # NMEA reports no velocity accuracy
    stats = proto.stats()
    assert stats["epochs"] == stats["fixes"] == 12 and stats["crc_errors"] == stats["rejected"] == 0


def test_bad_checksums_are_logged_flagged_counted_and_never_merged() -> None:
    eps = epochs(6)
    chunks = []
    for k, (data, host) in enumerate(bursts(eps)):
        lines = data.splitlines(keepends=True)
        if k == 2:
            lines[0] = corrupt_checksum(lines[0])  # the GGA: quality must come from RMC now
        if k == 4:
            lines = [corrupt_checksum(ln) for ln in lines]  # nothing valid: no epoch at all
        chunks.append((b"".join(lines), host))
    proto = NmeaProtocol(config())
    out = decoded(run(proto, chunks))
    bad = [s for s in out["/gnss/nmea"] if s.header.frame_id == "gnss_bad_checksum"]
    assert len(bad) == 6 and proto.stats()["crc_errors"] == 6
    assert bad[0].sentence == corrupt_checksum(epoch_sentences(eps[2]).splitlines()[0]).decode()
    utcs = [q.utc_ns for q in out["/gnss/quality"]]
    assert utcs == [e.utc_ns for k, e in enumerate(eps) if k != 4]
    q2 = out["/gnss/quality"][2]
    assert q2.quality_source == "GNRMC" and q2.quality == 4  # RMC mode letter R
    assert math.isnan(q2.hdop) and q2.satellites == 0  # those were only in the rejected GGA


def test_truncated_sentences_and_missing_checksums_are_rejected() -> None:
    eps = epochs(5)
    chunks = []
    for k, (data, host) in enumerate(bursts(eps)):
        lines = data.splitlines(keepends=True)
        if k == 1:
            lines[1] = lines[1][:30]  # RMC cut short: the next '$' ends it
        if k == 3:
            lines[0] = lines[0].split(b"*")[0] + b"\r\n"  # GGA without checksum
        chunks.append((b"".join(lines), host))
    chunks.append((epoch_sentences(epochs(1, t0=eps[-1].utc_ns + 100_000_000)[0])[:40], eps[-1].utc_ns + 130_000_000))
    proto = NmeaProtocol(config())
    out = decoded(run(proto, chunks))
    malformed = [s.sentence for s in out["/gnss/nmea"] if s.header.frame_id == "gnss_malformed"]
    assert len(malformed) == 3 and proto.stats()["rejected"] == 3  # incl. the unfinished one at the end
    assert malformed[0] == epoch_sentences(eps[1]).splitlines()[1][:30].decode()
    assert [q.utc_ns for q in out["/gnss/quality"]] == [e.utc_ns for e in eps]
    assert out["/gnss/quality"][3].quality_source == "GNRMC"


def test_binary_garbage_between_sentences_is_counted_and_skipped() -> None:
    rng = random.Random(3)
    eps = epochs(20)
    chunks, junk_total = [], 0
    for data, host in bursts(eps):
        lines = data.splitlines(keepends=True)
        mixed = b""
        for line in lines:
            junk = bytes(rng.choice([b for b in range(256) if b not in b"$\r\n"]) for _ in range(rng.randint(0, 40)))
            junk_total += len(junk)
            mixed += junk + line
        chunks.append((mixed, host))
    # a UBX frame and an RTCM3 frame, whose bytes include '$' and a line end
    ubx = bytes.fromhex("b562013c2800") + b"$\x01\x02\n\x03"
    chunks.insert(5, (ubx + b"\xd3\x00\x13>\xd0\x00\x03$GP\x00\x00", eps[5].utc_ns))
    proto = NmeaProtocol(config())
    out = decoded(run(proto, chunks))
    assert len(out["/gnss/fix"]) == 20
    assert [q.utc_ns for q in out["/gnss/quality"]] == [e.utc_ns for e in eps]
    stats = proto.stats()
    assert int(stats["garbage_bytes"]) >= junk_total + len(ubx) - 2
    assert stats["crc_errors"] == 0


def test_receiver_that_switches_talker_ids() -> None:
    eps = epochs(9)
    talkers = ["GP", "GP", "GP", "GN", "GN", "GN", "GL", "GA", "GP"]
    chunks = [(epoch_sentences(e, talker=t), e.utc_ns + 30_000_000) for e, t in zip(eps, talkers, strict=True)]
    proto = NmeaProtocol(config())
    out = decoded(run(proto, chunks))
    assert [q.quality_source[:2] for q in out["/gnss/quality"]] == talkers
    for e, fix in zip(eps, out["/gnss/fix"], strict=True):
        assert abs(fix.latitude - e.lat) < 2e-9
    assert proto.stats()["talker_changes"] == 4
    assert out["/gnss/fix"][0].status.service == 1 and out["/gnss/fix"][6].status.service == 2  # GPS, GLONASS


def test_two_talkers_in_one_epoch_are_merged_into_one_fix() -> None:
    e = epochs(2)
    data = [
        (
            epoch_sentences(x, talker="GP") + epoch_sentences(x, talker="GA", sentences=("GGA", "RMC")),
            x.utc_ns + 30_000_000,
        )
        for x in e
    ]
    out = decoded(run(NmeaProtocol(config()), data))
    assert len(out["/gnss/fix"]) == 2 and out["/gnss/quality"][0].talkers == "GA,GP"
    assert out["/gnss/fix"][0].status.service == 1 | 8


@pytest.mark.parametrize("size", [1, 7, 64])
def test_epochs_split_across_reads_give_the_same_messages(size: int) -> None:
    stream = b"".join(d for d, _ in bursts(epochs(6)))
    whole = [r for r in run(NmeaProtocol(config()), [(stream, T0)]) if r.topic != "/gnss/raw"]
    pieces = [(stream[i : i + size], T0) for i in range(0, len(stream), size)]
    split = [r for r in run(NmeaProtocol(config()), pieces) if r.topic != "/gnss/raw"]
    assert [(r.topic, r.data, r.sequence) for r in split] == [(r.topic, r.data, r.sequence) for r in whole]
    assert len([r for r in whole if r.topic == "/gnss/fix"]) == 6


def test_midnight_rollover_with_and_without_a_date() -> None:
    t0 = (T0 // DAY_NS + 1) * DAY_NS - 1_500_000_000  # 23:59:58.5
    eps = epochs(8, rate=2.0, t0=t0)
    # 1) GGA only: the date is carried over from the host clock and advanced at midnight
    proto = NmeaProtocol(config())
    out = decoded(run(proto, bursts(eps, sentences=("GGA", "VTG"))))
    assert [q.utc_ns for q in out["/gnss/quality"]] == [e.utc_ns for e in eps]
    assert out["/gnss/quality"][0].date_source == "host" and out["/gnss/quality"][-1].date_source == "carried"
    assert proto.stats()["midnight_rollovers"] == 1 and proto.stats()["resets"] == 0
    # 2) an RMC whose date lags one epoch behind midnight (a known receiver quirk)
    chunks = bursts(eps, sentences=("RMC", "GGA"))
    data, host = chunks[3]  # 00:00:00.0 with the old day's date
    old = epoch_sentences(eps[2], sentences=("RMC",)).split(b",")[9]
    parts = data.split(b"\r\n")[0].split(b",")
    rmc = b",".join([*parts[:9], old, *parts[10:]]).split(b"*")[0]
    chunks[3] = (rmc + b"*" + calc_checksum(rmc[1:].decode()).encode() + b"\r\n" + data.split(b"\r\n", 1)[1], host)
    proto = NmeaProtocol(config())
    out = decoded(run(proto, chunks))
    assert [q.utc_ns for q in out["/gnss/quality"]] == [e.utc_ns for e in eps]
    assert out["/gnss/quality"][3].date_source == "carried" and proto.stats()["resets"] == 0


def test_rtk_fixed_float_none_fixed_transitions() -> None:
    plan = [4] * 3 + [5] * 3 + [0] * 3 + [4] * 3
    eps = epochs(len(plan))
    for e, q in zip(eps, plan, strict=True):
        e.quality = q
    e_gga_only = [(epoch_sentences(e, sentences=("GGA", "RMC", "VTG", "ZDA")), e.utc_ns + 30_000_000) for e in eps]
    proto = NmeaProtocol(config())
    out = decoded(run(proto, e_gga_only))
    fixes, qs = out["/gnss/fix"], out["/gnss/quality"]
    assert [q.quality for q in qs] == plan
    assert [f.status.status for f in fixes] == [2] * 6 + [-1] * 3 + [2] * 3
    assert all(math.isnan(f.latitude) and f.position_covariance_type == 0 for f in fixes[6:9])
    # no GST here: covariance from HDOP x UERE (2 cm fixed, 30 cm float)
    assert fixes[0].position_covariance_type == 1
    assert fixes[0].position_covariance[0] == pytest.approx((0.6 * 0.02) ** 2)
    assert fixes[3].position_covariance[0] == pytest.approx((0.6 * 0.3) ** 2)
    assert len(out["/gnss/velocity"]) == 9  # no speed without a fix
    stats = proto.stats()
    assert stats["quality_changes"] == 3 and stats["quality_counts"] == "0:3,4:6,5:3" and stats["fixes"] == 9


def test_gps_week_rollover_is_repaired_only_near_1024_weeks() -> None:
    e = epochs(3, t0=1_175_990_400_000_000_000)  # 2007-04-08, as an old receiver reports 2026-11-22
    host = e[0].utc_ns + 1024 * 7 * DAY_NS + 3_600_000_000_000
    chunks = [(epoch_sentences(x), host + k * 100_000_000) for k, x in enumerate(e)]
    out = decoded(run(NmeaProtocol(config()), chunks))
    assert [q.utc_ns for q in out["/gnss/quality"]] == [x.utc_ns + 1024 * 7 * DAY_NS for x in e]
    off = decoded(run(NmeaProtocol(config(week_rollover=False)), chunks))
    assert [q.utc_ns for q in off["/gnss/quality"]] == [x.utc_ns for x in e]
    far = [(d, h + 20 * DAY_NS) for d, h in chunks]  # 20 days away from the rollover: a real old date
    assert [q.utc_ns for q in decoded(run(NmeaProtocol(config()), far))["/gnss/quality"]] == [x.utc_ns for x in e]


def test_leading_untimed_sentence_joins_the_burst_it_arrived_in() -> None:
    """VTG first in each burst: the pause before it, not the sentence order, decides its epoch."""
    eps = epochs(6)
    for k, e in enumerate(eps):
        e.speed_mps = 1.0 + k
    chunks = []
    for e in eps:
        vtg, gga = (epoch_sentences(e, sentences=(s,)) for s in ("VTG", "GGA"))
        host = e.utc_ns + 30_000_000
        chunks += [(vtg, host), (gga, host + 3_000_000)]
    out = decoded(run(NmeaProtocol(config()), chunks))
    assert [round(q.speed_mps, 3) for q in out["/gnss/quality"]] == [1.0 + k for k in range(6)]
    # fed at one host time there is no pause to see: a second VTG in an epoch starts the next one
    flat = [(d, T0) for d, _ in chunks]
    speeds = [q.speed_mps for q in decoded(run(NmeaProtocol(config()), flat))["/gnss/quality"]]
    assert [round(s, 3) for s in speeds] == [1.0 + k for k in range(6)]
    # ... but without the first burst's VTG the stream is ambiguous, and each VTG lands one epoch early
    speeds = [q.speed_mps for q in decoded(run(NmeaProtocol(config()), flat[1:]))["/gnss/quality"]]
    assert [round(s, 3) for s in speeds[:-1]] == [2.0 + k for k in range(5)] and math.isnan(speeds[-1])


def test_epoch_end_sentence_and_timeout_close_epochs_early() -> None:
    eps = epochs(3)
    data = bursts(eps)
    proto = NmeaProtocol(config(epoch_end="ZDA"))
    first = proto.feed(*data[0])
    assert [r.topic for r in first].count("/gnss/fix") == 1  # closed by its own ZDA, not by the next epoch
    proto = NmeaProtocol(config(epoch_timeout_s=0.5))
    assert [r.topic for r in proto.feed(*data[0])].count("/gnss/fix") == 0
    assert [r.topic for r in proto.poll(data[0][1] + 400_000_000)].count("/gnss/fix") == 0
    assert [r.topic for r in proto.poll(data[0][1] + 600_000_000)].count("/gnss/fix") == 1
    late = epoch_sentences(eps[0], sentences=("GST",))
    proto.feed(late, data[0][1] + 700_000_000)
    assert proto.stats()["late_sentences"] == 1
    assert [r.topic for r in proto.flush(data[0][1] + 800_000_000)].count("/gnss/fix") == 0


def test_stamps_follow_the_lower_envelope_and_sequence_counts_missed_epochs() -> None:
    rng = random.Random(1)
    eps = epochs(200, rate=20.0)
    del eps[50:53]  # three epochs never arrive
    chunks = [(epoch_sentences(e), e.utc_ns + 15_000_000 + int(rng.expovariate(1 / 4e6))) for e in eps]
    proto = NmeaProtocol(config(hold_seconds=1.0, output_latency_ms=15.0))
    records = run(proto, chunks)
    fixes = [r for r in records if r.topic == "/gnss/fix"]
    err = [f.publish_time - e.utc_ns for f, e in zip(fixes, eps, strict=True)]
    assert max(abs(x) for x in err[20:]) < 1_000_000, "stamps within 1 ms of the epoch once settled"
    assert all(stamp_ns(m) == f.publish_time for m, f in zip(decoded(fixes)["/gnss/fix"], fixes, strict=True))
    assert all(f.log_time == h for f, (_, h) in zip(fixes, chunks, strict=True))
    seqs = [f.sequence for f in fixes]
    assert seqs[:50] == list(range(50)) and seqs[50] == 53 and proto.stats()["epochs_missed"] == 3
    assert decoded(fixes)["/gnss/fix"][0].header.frame_id == "gnss"


def test_no_fix_epochs_without_time_of_day_and_gnss_only_receivers() -> None:
    e = GnssEpoch(T0, 45.0, 7.0, 100.0, 2.0, 10.0, 1)
    only_gns = epoch_sentences(e, sentences=("GNS", "GSA", "VTG", "ZDA"))
    out = decoded(run(NmeaProtocol(config()), [(only_gns, T0)]))
    q = out["/gnss/quality"][0]
    assert q.quality_source == "GNGNS" and q.quality == 1 and q.fix_mode == 3 and q.pdop == pytest.approx(1.08)
    assert abs(out["/gnss/fix"][0].latitude - 45.0) < 1e-9 and q.speed_mps == pytest.approx(2.0, abs=3e-4)
    only_gll = epoch_sentences(e, sentences=("GLL",))
    assert decoded(run(NmeaProtocol(config()), [(only_gll, T0)]))["/gnss/quality"][0].date_source == "host"
    timeless = b"$GPGGA,,,,,,0,,,,M,,M,,*66\r\n$GPVTG,,T,,M,,N,,K,N*2C\r\n"
    proto = NmeaProtocol(config())
    assert "/gnss/fix" not in decoded(run(proto, [(timeless, T0)] * 3))
    assert proto.stats()["sentences"] == 6


def test_config_rejects_bad_values_with_the_field_path() -> None:
    from sovkit.acquisition.config import parse_rig
    from sovkit.errors import ConfigError

    def rig(**dev: object) -> dict[str, object]:
        return {"rig": "r", "devices": {"gnss": {"kind": "nmea-serial", "port": "/dev/ttyUSB0", **dev}}}

    assert parse_rig(rig(baud=921600, init_commands=["$PCAS02,50", "hex:B56206"])).devices["gnss"].baud == 921600
    cases: dict[str, dict[str, Any]] = {
        "baud 4800: expected 9600..921600": {"baud": 4800},
        "devices.gnss.epoch_end: expected one of": {"epoch_end": "GSV"},
        "not hex bytes": {"init_commands": ["hex:zz"]},
        "devices.gnss.ntrip.mountpoint: missing": {"ntrip": {"caster": "x"}},
        "devices.gnss.bogus: unknown key": {"bogus": 1},
        "devices.gnss.ntrip.version: expected one of 1, 2": {"ntrip": {"caster": "x", "mountpoint": "M", "version": 3}},
    }
    for message, dev in cases.items():
        with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
            parse_rig(rig(**dev))
    with pytest.raises(ConfigError, match=r"devices\.gnss\.port: missing"):
        parse_rig({"rig": "r", "devices": {"gnss": {"kind": "nmea-serial"}}})
