"""`sov export` equals mcap-ros2-support's own decode, field by field, on fast and generic topics."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from sovkit.tools.cli import main
from tests.conftest import sov_cmd

TOPICS = ["/tire/fr/accel", "/gnss/fix", "/gnss/quality", "/diagnostics", "/camera/front/image/compressed"]


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "drive.mcap"
    args = ["simulate", "-o", str(out), "-d", "3", "--width", "160", "--height", "120", "-q"]
    subprocess.run(sov_cmd(*args), check=True, timeout=120)
    return out


def resolve(msg: Any, dotted: str) -> Any:
    """The value a dotted column names, read from a decoded message."""
    value = msg
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if part == "size" and i == len(parts) - 1:
            return len(value)
        value = value[int(part)] if part.isdigit() else getattr(value, part)
    return value


def reference(path: Path, topic: str) -> list[tuple[Any, Any]]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topic])]


@pytest.mark.parametrize(("topic", "fmt"), zip(TOPICS, ["parquet", "csv", "parquet", "csv", "csv"], strict=True))
def test_export_equals_mcap_ros2_decode(drive: Path, tmp_path: Path, topic: str, fmt: str) -> None:
    out = tmp_path / f"t.{fmt}"
    assert main(["export", str(drive), "--topic", topic, "-o", str(out), "-q"]) == 0
    table = (pcsv.read_csv(out) if fmt == "csv" else pq.read_table(out)).to_pydict()
    ref = reference(drive, topic)
    assert len(table["log_time"]) == len(ref) > 0
    fields = [c for c in table if c not in ("log_time", "publish_time", "sequence")]
    assert len(fields) >= 3
    for row, (m, decoded) in enumerate(ref):
        assert (table["log_time"][row], table["publish_time"][row]) == (m.log_time, m.publish_time)
        assert table["sequence"][row] == m.sequence
        for col in fields:
            want, got = resolve(decoded, col), table[col][row]
            if isinstance(want, float) and math.isnan(want):
                assert got is None or math.isnan(got)
            elif fmt == "csv" and isinstance(want, str):  # CSV has no types: "0" reads back as 0, "" as null
                assert ("" if got is None else str(got)) == want, (topic, row, col)
            else:
                assert got == want, (topic, row, col)


def test_unknown_topic_is_one_line_error(drive: Path, tmp_path: Path) -> None:
    proc = subprocess.run(
        sov_cmd("export", str(drive), "-t", "/nope", "-o", str(tmp_path / "x.csv")), capture_output=True, text=True
    )
    assert proc.returncode == 1 and "no topic '/nope'" in proc.stderr and proc.stderr.count("\n") == 1
