"""The vectorised MCAP reader agrees with mcap's own reader, on our logs and on other writers'."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from sovkit.acquisition.reader import LogReader
from sovkit.alignment.mcap_fast import read_topics
from sovkit.errors import LogFormatError
from sovkit.schemas.cdr_layout import NotFixedLayout, cdr_dtype, stamp_ns
from tests.test_writer import write_log

DATA = Path(__file__).parent / "data" / "mcap"
THIRD_PARTY = sorted(DATA.glob("*/*.mcap")) + sorted(DATA.glob("conformance/*/*.mcap"))


def reference(path: Path) -> dict[str, list[tuple[int, int, int, bytes]]]:
    reader = LogReader(path)
    out: dict[str, list[tuple[int, int, int, bytes]]] = {}
    for ch, m in reader.messages():
        out.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.sequence, m.data))
    return out


def ours(path: Path, topics: list[str] | None = None) -> dict[str, list[tuple[int, int, int, bytes]]]:
    log = read_topics(path, topics)
    return {
        t: list(zip(a.log_time.tolist(), a.publish_time.tolist(), a.sequence.tolist(), a.payloads(), strict=True))
        for t, a in log.topics.items()
        if len(a)
    }


@pytest.mark.parametrize("path", THIRD_PARTY, ids=lambda p: p.name)
def test_other_writers_logs_read_the_same(path: Path) -> None:
    assert ours(path) == reference(path)


def test_our_log_reads_the_same_and_fixed_topics_come_as_arrays(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_log(path, n=20_000, chunk_size=50_000)
    log = read_topics(path, ["/tire/fr/accel"])
    acc = log.topics["/tire/fr/accel"]
    assert acc.fixed is not None and acc.fixed.shape == (20_000, 324)
    assert ours(path) == reference(path)
    assert log.metadata["sov_session"] == {"rig": "test"} and not log.truncated


@pytest.mark.parametrize("fraction", [0.3, 0.61, 0.999])
def test_truncated_logs_read_up_to_the_cut(tmp_path: Path, fraction: float) -> None:
    path = tmp_path / "full.mcap"
    write_log(path, n=20_000, chunk_size=50_000)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    got = ours(cut)
    ref = reference(cut)
    assert got == ref and len(got["/tire/fr/accel"]) > 1000
    assert read_topics(cut).truncated == (fraction < 0.9)  # 0.999 cuts the summary, not the data


def test_not_an_mcap_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, this is not a log")
    with pytest.raises(LogFormatError, match="bad magic"):
        read_topics(bad)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty file"):
        read_topics(tmp_path / "empty.mcap")


def test_fixed_layout_dtypes_agree_with_the_generic_decoder_on_a_foreign_bag() -> None:
    path = DATA / "real" / "rosbag2_2025_09_10-13_03_56_0.mcap"
    log = read_topics(path)
    checked = 0
    with path.open("rb") as f:
        decoded = {
            ch.topic: msg
            for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        }
    for topic, arrays in log.topics.items():
        schema = arrays.schema_name
        if not schema.startswith(("sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/Temperature")):
            continue
        msgdef = next(s for s in log.schemas.values() if s.name == schema).data.decode()
        assert msgdef  # foreign writer's definitions are in the file; ours must match their layout
        sample = arrays.payloads()[-1]
        arr = np.frombuffer(sample, dtype=cdr_dtype(schema, sample))
        ref = decoded[topic]
        assert stamp_ns(arr)[0] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert arr["header.frame_id"][0].rstrip(b"\0").decode() == ref.header.frame_id
        if "Imu" in schema:
            assert arr["linear_acceleration.z"][0] == ref.linear_acceleration.z
            assert list(arr["orientation_covariance"][0]) == list(ref.orientation_covariance)
        if "NavSatFix" in schema:
            assert arr["latitude"][0] == ref.latitude and arr["status.status"][0] == ref.status.status
            assert list(arr["position_covariance"][0]) == list(ref.position_covariance)
        checked += 1
    assert checked >= 2


def test_variable_length_messages_have_no_fixed_layout() -> None:
    from sovkit.schemas.registry import encoder, header

    data = encoder("sensor_msgs/msg/CompressedImage")(
        {"header": header(5, "cam"), "format": "jpeg", "data": b"\xff\xd8"}
    )
    with pytest.raises(NotFixedLayout, match="data is a sequence"):
        cdr_dtype("sensor_msgs/msg/CompressedImage", data)


def test_decoded_columns_equal_the_generic_decoder_and_sov_labels_are_read(tmp_path: Path) -> None:
    from sovkit.acquisition.writer import LogWriter
    from sovkit.alignment.streams import label_series, stream_fields
    from sovkit.record import Record, TopicSpec
    from sovkit.schemas.registry import decoder, encoder, header

    path = tmp_path / "a.mcap"
    records = write_log(path, n=3000, chunk_size=20_000)
    log = read_topics(path, fields=stream_fields("fr"))
    cols = log.topics["/tire/fr/accel"].columns
    dec = decoder("sensor_msgs/msg/Imu")
    for i in (0, 1234, 2999):
        m = dec(records[i].data)
        assert cols["linear_acceleration.y"][i] == m.linear_acceleration.y
        assert cols["header.stamp.nanosec"][i] == m.header.stamp.nanosec
    labelled = tmp_path / "labels.mcap"
    enc = encoder("sov_msgs/msg/Label")
    with LogWriter(labelled) as w:
        w.register(TopicSpec("/sov/labels", "sov_msgs/msg/Label"))
        for t, road, light in ((200, "gravel", "night"), (100, "asphalt", "day")):
            data = enc({"header": header(t, ""), "distance_m": -1.0, "road_type": road, "lighting": light, "text": ""})
            w.write(Record("/sov/labels", t, t, data))
    t, labels = label_series(read_topics(labelled))
    assert t.tolist() == [100, 200] and labels == [("asphalt", "day"), ("gravel", "night")]


@pytest.mark.parametrize("group_bytes", [1, 64 << 20], ids=["chunk-by-chunk", "all-chunks-together"])
def test_a_channel_first_seen_mid_log_reads_the_same_in_any_chunk_grouping(
    tmp_path: Path, group_bytes: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Chunks are read in groups; a channel (and its schema) registered inside a later chunk is still found."""
    from mcap.writer import Writer

    from sovkit.alignment import mcap_fast

    path = tmp_path / "late.mcap"
    with path.open("wb") as f:
        w = Writer(f, chunk_size=4096)
        w.start("ros2", "test")
        s1 = w.register_schema("a/msg/A", "ros2msg", b"int32 x")
        c1 = w.register_channel("/a", "cdr", s1)
        for i in range(3000):
            w.add_message(c1, i, i.to_bytes(4, "little") * 3, i, i)
        s2 = w.register_schema("b/msg/B", "ros2msg", b"string s")
        c2 = w.register_channel("/b", "cdr", s2)  # inside the open chunk, after 3000 messages
        for i in range(3000, 6000):
            w.add_message(c1, i, i.to_bytes(4, "little") * 3, i, i)
            w.add_message(c2, i, b"x" * (i % 7 + 1), i, i)
        w.finish()
    monkeypatch.setattr(mcap_fast, "GROUP_BYTES", group_bytes)
    got = ours(path)
    assert got == reference(path) and len(got["/b"]) == 3000 and len(got["/a"]) == 6000
    # one topic asked: the other channel's index entries are skipped once it is known, also in the chunk
    # that registers /b (that chunk's messages of /a are then found by the scan of its gaps)
    assert ours(path, ["/b"]) == {"/b": reference(path)["/b"]}
    assert ours(path, ["/a"]) == {"/a": reference(path)["/a"]}


def _imu_log(path: Path, compression: str, indexed: bool) -> None:
    """Two Imu topics (one registered inside a later chunk, of another size) between variable-size messages."""
    from mcap.writer import CompressionType, IndexType, Writer

    from sovkit.schemas.imu import ImuCodec

    rng = np.random.default_rng(1)
    stamps = 1_700_000_000_000_000_000 + np.arange(4000, dtype=np.int64) * 2_000_000
    fr = ImuCodec("tire_fr").encode(stamps, rng.normal(size=(4000, 3)))
    rl = ImuCodec("tire_rear_left").encode(stamps, rng.normal(size=(4000, 3)))
    with path.open("wb") as f:
        w = Writer(
            f,
            chunk_size=8192,
            compression=CompressionType[compression.upper()],
            index_types=IndexType.ALL if indexed else IndexType.ALL & ~IndexType.MESSAGE,
        )
        w.start("ros2", "test")
        imu = w.register_schema("sensor_msgs/msg/Imu", "ros2msg", b"")
        other = w.register_schema("x/msg/X", "ros2msg", b"")
        c_fr, c_x = w.register_channel("/tire/fr/accel", "cdr", imu), w.register_channel("/x", "cdr", other)
        c_rl = -1
        for i, t in enumerate(stamps.tolist()):
            if i == 1500:
                c_rl = w.register_channel("/tire/rl/accel", "cdr", imu)  # inside the open chunk
            w.add_message(c_fr, t + 7, fr[i], t, i)
            if i % 3 == 0:
                w.add_message(c_x, t, b"x" * (i % 11 + 1), t, i)
            if c_rl >= 0 and i % 2:
                w.add_message(c_rl, t, rl[i], t + 1, i)
        w.finish()


@pytest.mark.parametrize("group_bytes", [1, 2 << 20], ids=["chunk-by-chunk", "grouped"])
@pytest.mark.parametrize("indexed", [True, False], ids=["indexed", "no-message-index"])
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_decoded_columns_equal_mcap_reader_in_every_chunk_layout(
    tmp_path: Path, compression: str, indexed: bool, group_bytes: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fields gathered from the decompressed chunks (reused buffer, groups) equal mcap's messages decoded whole."""
    from sovkit.alignment import mcap_fast

    monkeypatch.setattr(mcap_fast, "GROUP_BYTES", group_bytes)
    full = tmp_path / "imu.mcap"
    _imu_log(full, compression, indexed)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    tire = ["header.stamp.sec", "header.stamp.nanosec", "linear_acceleration.x", "linear_acceleration.z"]
    fields = {
        "/tire/fr/accel": [*tire, "linear_acceleration_covariance", "header.frame_id"],
        "/tire/rl/accel": tire,
    }
    for path in (full, cut):
        log = read_topics(path, ["/tire/*/accel", "/x"], fields=fields)
        ref = reference(path)
        assert set(log.topics) == {"/tire/fr/accel", "/tire/rl/accel", "/x"} and len(ref["/tire/rl/accel"]) > 100
        for topic, names in fields.items():
            got, rows = log.topics[topic], ref[topic]
            assert got.log_time.tolist() == [r[0] for r in rows] and got.log_time.dtype == np.int64
            assert got.publish_time.tolist() == [r[1] for r in rows] and got.publish_time.dtype == np.int64
            assert got.sequence.tolist() == [r[2] for r in rows] and got.sequence.dtype == np.uint32
            arr = np.concatenate([np.frombuffer(r[3], dtype=cdr_dtype("sensor_msgs/msg/Imu", r[3])) for r in rows])
            for name in names:
                col = got.columns[name]
                assert col.dtype == arr[name].dtype and col.shape == arr[name].shape
                assert np.array_equal(col, arr[name]), (topic, name)
        assert log.topics["/x"].payloads() == [r[3] for r in ref["/x"]]
        assert log.truncated == (path == cut)


@pytest.mark.parametrize("expect", [0, 5000, 10**6], ids=["no-guess", "guess-too-low", "guess-too-high"])
def test_a_column_built_by_appends_equals_the_parts_joined(expect: int) -> None:
    from sovkit.alignment.mcap_fast import _Column

    rng = np.random.default_rng(2)
    parts = [rng.normal(size=(int(k), 9)) for k in rng.integers(0, 3000, size=12)]
    col = _Column()
    for part in parts:
        col.append(part[:, ::2], expect)  # strided views, as the reader appends
    got = col.array(np.float64)
    want = np.concatenate([p[:, ::2] for p in parts])
    assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want)
    assert got.flags.c_contiguous and got.flags.owndata
    assert _Column().array(np.int64).dtype == np.int64 and len(_Column().array(np.int64)) == 0
