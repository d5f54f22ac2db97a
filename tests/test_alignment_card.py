"""The dataset card (issue 32 item 4): `sov align` writes README.md after every commit, `sov dataset card`
draws its figures; the numbers are those of `sov dataset stats`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from sovkit import __version__
from sovkit.alignment.card import render_card
from sovkit.alignment.dataset import PairedDataset, sha256_file
from sovkit.alignment.report import stats
from sovkit.tools.cli import main
from tests.resim_data import resimulated


def _table(card: str, header: str) -> list[list[str]]:
    """The body rows of the Markdown table under ``header`` (cells stripped)."""
    lines = card.splitlines()
    start = lines.index(header) + 2
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _table_one(card: str) -> tuple[dict[str, dict[str, int]], int]:
    """Table I read back: {road: {light: n}} (the road named on its first row only, as in the paper), total."""
    out: dict[str, dict[str, int]] = {}
    road = ""
    total = -1
    for name, light, n in _table(card, "| Road Type | Light Condition | Number of Data |"):
        if name == "**Total**":
            total = int(n.strip("*").replace(",", ""))
            continue
        road = name.removesuffix(" Road").lower() if name else road
        out.setdefault(road, {})[light.lower()] = int(n.replace(",", ""))
    return out, total


def test_align_writes_the_card_and_the_card_command_draws_its_figures(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = resimulated(tmp_path_factory)
    ds = tmp_path / "ds"
    shutil.copytree(root / "a" / "ds", ds, symlinks=True)
    card = (ds / "README.md").read_text()  # written by `sov align` at its commit
    s = stats(PairedDataset(ds))
    assert _table_one(card) == (s["table"], s["pairs"]) and len(s["table"]) == 2
    assert {k: int(v.replace(",", "")) for k, v in _table(card, "| split | pairs |")} == s["splits"]
    assert {k: int(v.replace(",", "")) for k, v in _table(card, "| reason | keyframes |")} == s["rejected"]
    params = dict(_table(card, "| parameter | value |"))
    assert params["d_far"] == "`5.0`" and params["length"] == "`256`" and params["odometry"] == "`fused`"
    log = root / "a" / "drive.mcap"
    (source,) = _table(card, "| log | sha256 | pairs | keyframes | odometry |")
    assert source[:3] == [str(log), f"`{sha256_file(log)}`", str(s["pairs"])]
    assert f"Code version: sovkit {__version__}." in card and "No figures yet" in card
    front = yaml.safe_load(card.split("---\n")[1])
    assert front["license"] == "unknown" and front["pretty_name"] == "ds"
    assert render_card(ds) == card  # nothing in it changes between renders (no clock)
    assert yaml.safe_load(render_card(ds, {"configs": ["x"]}).split("---\n")[1])["configs"] == ["x"]

    # the curator sets the license; `sov dataset card` draws the figures and keeps it
    (ds / "README.md").write_text(card.replace("license: unknown", "license: cc-by-4.0"))
    capsys.readouterr()
    assert main(["dataset", "card", str(ds), "--count", "4"]) == 0
    assert capsys.readouterr().out.strip() == str(ds / "README.md")
    card = (ds / "README.md").read_text()
    assert "license: cc-by-4.0" in card and "![pairs 0](card/pairs-00.png)" in card and "Stale" not in card
    assert (ds / "card" / "pairs-00.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((ds / "card" / "figures.json").read_text())["files"] == ["pairs-00.png"]

    # another commit (other parameters: the log is aligned again) refreshes the text, flags the figures
    config = str(root / "align.yaml")
    assert main(["align", str(log), "--out", str(ds), "--config", config, "--keyframe-every", "2", "-q"]) == 0
    again = (ds / "README.md").read_text()
    n = len(PairedDataset(ds))
    assert 0 < n < s["pairs"] and _table_one(again)[1] == n
    assert "license: cc-by-4.0" in again and "**Stale:** drawn from generation 000001" in again
    assert "generation 000002" in again

    capsys.readouterr()
    assert main(["dataset", "card", str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err
    assert "nothing" in err and "not a dataset" in err and len(err.strip().splitlines()) == 1
