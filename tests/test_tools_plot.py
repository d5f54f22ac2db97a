"""`sov plot`: readable PNGs of a short simulated drive; truncated logs; one-line errors."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from PIL import Image

from sovkit.errors import LogFormatError
from sovkit.tools.plot import plot_log
from tests.conftest import sov_cmd

EXPECTED = {"tactile_fr.png", "tactile_fr_spectrogram.png", "gnss.png", "track.png", "camera_front.png", "clock.png"}


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "drive.mcap"
    args = ["simulate", "-o", str(out), "-d", "5", "--width", "160", "--height", "120", "-q"]
    subprocess.run(sov_cmd(*args), check=True, timeout=120)
    return out


def _check_pngs(paths: list[Path]) -> None:
    for p in paths:
        with Image.open(p) as im:
            assert im.format == "PNG" and im.width >= 800 and im.height >= 400, p
            # not a blank canvas: a plot has many distinct colours
            assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 20, p


def test_plot_command_writes_every_figure(sim_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "plots"
    proc = subprocess.run(sov_cmd("plot", str(sim_log), "--out", str(out)), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    listed = [Path(line) for line in proc.stdout.split()]
    assert {p.name for p in listed} == EXPECTED
    assert {p.name for p in out.iterdir()} == EXPECTED
    _check_pngs(listed)


def test_truncated_log_is_plotted_up_to_the_cut(sim_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    shutil.copy(sim_log, cut)
    with cut.open("r+b") as f:
        f.truncate(int(sim_log.stat().st_size * 0.5))
    paths = plot_log(cut, tmp_path / "p")
    assert {p.name for p in paths} == EXPECTED
    _check_pngs(paths)


def test_bad_input_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log")
    proc = subprocess.run(sov_cmd("plot", str(bad), "--out", str(tmp_path / "p")), capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "not an MCAP log" in proc.stderr
    (tmp_path / "empty.mcap").touch()
    with pytest.raises(LogFormatError, match="empty file"):
        plot_log(tmp_path / "empty.mcap", tmp_path / "p")
