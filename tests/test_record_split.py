"""A split session is one drive: its parts are each valid and self-contained, and alignment
of the session gives the same pairs as the same simulated drive written unsplit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import yaml

from sovkit.acquisition.reader import LogReader
from sovkit.tools.cli import main

SCENARIO = {
    "scenario": "split",
    "seed": 5,
    "route": [{"road": "asphalt", "length": 60}, {"road": "gravel", "length": 200}],
    "speed": [{"phase": "accelerate", "to": 8.0, "accel": 3.0}, {"phase": "cruise", "duration": 60}],
    "camera": {"width": 160, "height": 90, "max_distance": 15.0},
}
T0 = 1_700_000_000_000_000_000


def test_split_session_aligns_like_the_unsplit_drive(tmp_path: Path) -> None:
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(SCENARIO))
    common = [str(sc), "--duration", "14", "--t0-ns", str(T0), "-q"]
    assert main(["simulate", *common, "--out", str(tmp_path / "whole.mcap")]) == 0
    assert main(["simulate", *common, "--out", str(tmp_path / "cut.mcap"), "--split-bytes", "400000"]) == 0
    manifest = json.loads((tmp_path / "cut.session.json").read_text())
    assert manifest["finished"] and len(manifest["parts"]) >= 3
    for part in manifest["parts"]:
        r = LogReader(tmp_path / part["file"])
        n = sum(1 for _ in r.messages())
        assert r.contents.has_footer and n == part["messages"] > 0
        assert "sov_session" in r.contents.metadata and "rig.yaml" in [a.name for a in r.contents.attachments]
        assert len(r.contents.schemas) >= 5
    assert main(["align", str(tmp_path / "whole.mcap"), "--out", str(tmp_path / "a"), "-q"]) == 0
    assert main(["align", str(tmp_path / "cut.session.json"), "--out", str(tmp_path / "b"), "-q"]) == 0
    a = pq.read_table(tmp_path / "a" / "index.parquet").to_pydict()
    b = pq.read_table(tmp_path / "b" / "index.parquet").to_pydict()
    assert len(a["t0_ns"]) > 20
    cuts = [p["cut_start_ns"] for p in manifest["parts"][1:]]
    t1, t2 = np.array(a["t1_ns"]), np.array(a["t2_ns"])
    assert any(((t1 < c) & (t2 > c)).any() for c in cuts)  # windows across a cut exist, and are kept
    for col in ("t0_ns", "t1_ns", "t2_ns", "s0_m", "road_type", "samples"):
        assert a[col] == b[col], col
    np.testing.assert_array_equal(np.load(tmp_path / "a" / "tactile.npy"), np.load(tmp_path / "b" / "tactile.npy"))
