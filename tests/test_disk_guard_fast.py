"""Issue 30 item 13: a fast camera must not outrun the disk guard, on a real 40 MB tmpfs.

Noisy 1280x720 JPEGs at 30 fps (~27 MB/s) onto a file system 28 MB above the floor: a
check once a second came too late (ENOSPC, exit 4, no summary). The guard keeps its free
space estimate current with every write batch and a reserve file holds room for the
footer and the summary, so the drive ends by the guard (exit 3) with a whole log.
"""

from __future__ import annotations

import io
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from PIL import Image

from tests.conftest import sov_cmd, tmpfs

FLOOR = 12_000_000


@pytest.fixture
def fs_40m(tmp_path: Path) -> Iterator[Path]:
    """A real 40 MiB tmpfs (needs CAP_SYS_ADMIN, e.g. root in a container); skipped otherwise."""
    with tmpfs(tmp_path / "fs", "40m") as mnt:
        yield mnt


def noisy_frames(folder: Path, n: int = 6) -> int:
    """``n`` 1280x720 JPEGs of uniform noise (~0.9 MB each, JPEG cannot shrink noise); their mean size."""
    folder.mkdir()
    rng = np.random.default_rng(13)
    sizes = []
    for k in range(n):
        buf = io.BytesIO()
        Image.fromarray(rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)).save(buf, "JPEG", quality=90)
        (folder / f"frame_{k:03d}.jpg").write_bytes(buf.getvalue())
        sizes.append(len(buf.getvalue()))
    return sum(sizes) // n


@pytest.mark.realtime
def test_a_27_mb_s_camera_is_stopped_by_the_guard_with_a_whole_log(tmp_path: Path, fs_40m: Path) -> None:
    mean = noisy_frames(tmp_path / "frames")
    assert mean * 30 > 24_000_000, mean  # the camera writes ~27 MB/s
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            {
                "rig": "fast-camera",
                "output": {"compression": "none", "flush_seconds": 0.5, "min_free_bytes": FLOOR},
                "devices": {
                    "front": {
                        "kind": "camera",
                        "backend": "fake",
                        "device": str(tmp_path / "frames"),
                        "width": 1280,
                        "height": 720,
                        "fps": 30,
                    }
                },
            }
        )
    )
    out = fs_40m / "drive.mcap"
    proc = subprocess.run(
        sov_cmd("record", str(rig), "--out", str(out), "--duration", "30", "-q"),
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "stopped by disk guard" in proc.stdout, proc.stdout
    with out.open("rb") as f:
        reader = make_reader(f)
        frames = sum(1 for _, ch, _ in reader.iter_messages() if ch.topic.endswith("/image/compressed"))
        summary = reader.get_summary()
        metadata = {m.name for m in reader.iter_metadata()}
    assert summary is not None and summary.chunk_indexes, "no summary section"
    assert "sov_session_summary" in metadata, metadata
    with out.open("rb") as f:  # the file ends with the footer and the magic
        f.seek(-8, os.SEEK_END)
        assert f.read() == b"\x89MCAP0\r\n"
    assert frames > 5, frames
    st = os.statvfs(fs_40m)
    assert not list(fs_40m.glob(".*reserve*")), list(fs_40m.iterdir())  # the reserve is released at the end
    print(f"MARGIN fast_camera frames={frames} free_at_end_mb={st.f_bavail * st.f_frsize / 1e6:.1f}")
