"""LogWriter: ROS 2 schemas, compression, metadata, no overwrite, truncation, disk full."""

from __future__ import annotations

import io
import os
import resource
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory

from sovkit.acquisition.mcap_chunks import ChunkedWriter
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.writer import LogWriter
from sovkit.errors import LogExistsError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.imu import ImuCodec

T0 = 1_700_000_000_000_000_000


def write_log(path: Path, n: int = 1000, compression: str = "zstd", chunk_size: int = 1 << 20) -> list[Record]:
    codec = ImuCodec("tire_fr")
    stamps = T0 + np.arange(n, dtype=np.int64) * 2_000_000
    datas = codec.encode(stamps, np.random.default_rng(0).normal(size=(n, 3)))
    records = [
        Record("/tire/fr/accel", int(s) + 100, int(s), d, i) for i, (s, d) in enumerate(zip(stamps, datas, strict=True))
    ]
    with LogWriter(path, compression=compression, chunk_size=chunk_size) as w:
        w.register(TopicSpec("/tire/fr/accel", "sensor_msgs/msg/Imu"))
        w.add_metadata("sov_session", {"rig": "test"})
        w.add_attachment("rig.yaml", "application/yaml", b"rig: test\n", T0)
        w.write_many(records)
    return records


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_roundtrip_through_mcap_ros2_reader(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "a.mcap"
    records = write_log(path, compression=compression)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(records)
        assert summary.schemas[1].encoding == "ros2msg" and summary.schemas[1].name == "sensor_msgs/msg/Imu"
        chunk = next(iter(summary.chunk_indexes))
        assert chunk.compression == ("" if compression == "none" else compression)
        got = list(reader.iter_decoded_messages())
        assert [m.log_time for _, _, m, _ in got] == [r.log_time for r in records]
        assert [m.sequence for _, _, m, _ in got] == list(range(len(records)))
        first = got[0][3]
        assert first.header.frame_id == "tire_fr" and first.header.stamp.nanosec == records[0].publish_time % 10**9
        assert reader.get_header().profile == "ros2"
        meta = list(reader.iter_metadata())
        assert meta[0].name == "sov_session" and meta[0].metadata == {"rig": "test"}
        att = list(reader.iter_attachments())
        assert att[0].name == "rig.yaml" and att[0].data == b"rig: test\n"


def test_never_overwrites_an_existing_log(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    path.write_bytes(b"precious drive")
    with pytest.raises(LogExistsError, match="exists already, not overwriting"):
        LogWriter(path)
    assert path.read_bytes() == b"precious drive"


def test_truncated_log_is_read_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    records = write_log(path, n=5000, chunk_size=20_000)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    reader = LogReader(cut)
    got = [m for _, m in reader.messages()]
    assert reader.contents.truncated and not reader.contents.has_footer
    assert 1000 < len(got) < 5000
    assert [m.data for m in got] == [r.data for r in records[: len(got)]]
    assert reader.contents.metadata["sov_session"] == {"rig": "test"}


def test_disk_full_is_a_clear_error_and_keeps_what_was_flushed(tmp_path: Path) -> None:
    """A child process with RLIMIT_FSIZE: writes fail with EFBIG like on a full disk."""
    path = tmp_path / "full-disk.mcap"
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        import numpy as np
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
        from sovkit.acquisition.writer import LogWriter, WriteError
        from sovkit.record import Record, TopicSpec
        from sovkit.schemas.imu import ImuCodec
        codec = ImuCodec("tire_fr")
        w = LogWriter({str(path)!r}, chunk_size=20_000)
        w.register(TopicSpec("/tire/fr/accel", "sensor_msgs/msg/Imu"))
        i = 0
        try:
            while True:
                stamps = np.arange(i, i + 100, dtype=np.int64) * 2_000_000
                datas = codec.encode(stamps, np.zeros((100, 3)))
                recs = [Record("/tire/fr/accel", int(s), int(s), d, int(s) // 2_000_000) for s, d in zip(stamps, datas)]
                w.write_many(recs)
                w.flush()
                i += 100
        except WriteError as exc:
            w.finish()
            print(exc)
            sys.exit(3)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    assert "write failed" in proc.stdout and "File too large" in proc.stdout
    reader = LogReader(path)
    got = [m for _, m in reader.messages()]
    assert reader.contents.truncated or not reader.contents.has_footer
    assert len(got) > 300
    assert [m.sequence for m in got] == list(range(len(got)))
    assert os.path.getsize(path) <= 200_000
    assert resource.getrlimit(resource.RLIMIT_FSIZE)  # parent unaffected


def _many_chunks(out: io.BytesIO, n: int, writer: type) -> int:
    """Write ``n`` one-message chunks; the traced bytes the writer holds after them (its indexes)."""
    w = writer(out, chunk_size=1, compression=CompressionType.NONE if writer is McapWriter else "")
    w.start(profile="ros2", library="test")
    ch = w.register_channel("/t", "cdr", w.register_schema("s", "ros2msg", b""))
    ch2 = w.register_channel("/u", "cdr", w.register_schema("s2", "ros2msg", b""))
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for i in range(n):
        w.add_message(ch if i % 3 else ch2, T0 + i, b"x" * 32, T0 + i, i)
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    w.finish()
    return held


def test_chunk_indexes_are_kept_packed_and_the_summary_is_unchanged(tmp_path: Path) -> None:
    """A long drive closes thousands of chunks: their indexes must not grow the recorder's memory by objects."""
    plain, packed = io.BytesIO(), io.BytesIO()
    held_plain = _many_chunks(plain, 400, McapWriter)  # mcap's own writer keeps a ChunkIndex object a chunk
    held_packed = _many_chunks(packed, 400, ChunkedWriter)
    assert packed.getvalue() == plain.getvalue()  # byte-identical file, summary included
    assert held_packed < 0.5 * held_plain, (held_packed, held_plain)
    summary = make_reader(io.BytesIO(packed.getvalue())).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 400

    records = write_log(tmp_path / "a.mcap", n=300, chunk_size=256)  # the recorder's writer packs too
    with (tmp_path / "a.mcap").open("rb") as f:
        reader = make_reader(f)
        assert len(reader.get_summary().chunk_indexes) > 10
        assert [m.data for _, _, m in reader.iter_messages()] == [r.data for r in records]
