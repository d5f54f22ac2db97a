"""CI runs the README's two commands as the README prints them, the first in a fresh venv of its own."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import ROOT


def readme_commands(readme: Path = ROOT / "README.md") -> list[str]:
    """The commands of the README's "Two commands" section, in order (one per ``sh`` block)."""
    text = readme.read_text()
    section = text.split("\n## Two commands\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```sh\n(.*?)```", section, flags=re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def ci_lines(script: Path = ROOT / ".ci" / "run") -> list[str]:
    """The script's lines without comments and blank lines, stripped."""
    return [s for s in (line.split(" #", 1)[0].strip() for line in script.read_text().splitlines()) if s and
            not s.startswith("#")]  # fmt: skip


def check(readme: Path, script: Path) -> None:
    """Raise AssertionError unless ``script`` runs the README's two commands as ``readme`` prints them."""
    commands = readme_commands(readme)
    assert len(commands) == 2, f"the README's Two commands section has {len(commands)} commands: {commands}"
    demo, tests = commands
    assert "sov demo" in demo and "pytest" in tests, commands
    lines = ci_lines(script)
    assert demo in lines, f".ci/run does not run the README's first command: {demo}"
    assert tests in lines, f".ci/run does not run the README's test command: {tests}"
    at = lines.index(demo)
    before = lines[:at]
    venv = next((i for i, s in enumerate(before) if re.search(r"python3? -m venv ", s)), None)
    assert venv is not None, ".ci/run runs the first command without making a fresh venv first"
    activate = next((i for i, s in enumerate(before) if re.search(r"(source|\.) \S*/bin/activate", s)), None)
    assert activate is not None and activate > venv, ".ci/run does not activate the fresh venv for the first command"
    assert lines.index(tests) > at, ".ci/run runs the test command before the first command"
    closing = next(i for i in range(at, len(lines)) if lines[i] == ")")
    assert lines.index(tests) > closing, ".ci/run runs the tests inside the demo's venv, not in their own install"
    checked = " ".join(lines[closing : lines.index(tests)])
    for output in ("dataset/manifest.json", "vtsyn-run/run.json", "samples/samples.npy", "evaluation/report.md"):
        assert f"sov-demo/{output}" in checked, f".ci/run does not check the demo's {output}"


def test_ci_runs_the_readmes_two_commands() -> None:
    check(ROOT / "README.md", ROOT / ".ci" / "run")


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("python3 -m pip install -e '.[demo]' && sov demo", "python3 -m pip install -e '.[dev]' && sov demo"),
        ("python3 -m pip install -e '.[dev]' && python3 -m pytest", "python3 -m pip install -e '.[dev]' && pytest"),
    ],
    ids=["demo-differs", "tests-differ"],
)
def test_the_check_fails_when_ci_runs_other_commands(tmp_path: Path, old: str, new: str) -> None:
    script = tmp_path / "run"
    text = (ROOT / ".ci" / "run").read_text()
    assert old in text
    script.write_text(text.replace(old, new))
    with pytest.raises(AssertionError, match="does not run the README's"):
        check(ROOT / "README.md", script)


def test_the_check_fails_without_the_fresh_venv(tmp_path: Path) -> None:
    script = tmp_path / "run"
    script.write_text(re.sub(r".*bin/activate.*\n", "", (ROOT / ".ci" / "run").read_text()))
    with pytest.raises(AssertionError, match="activate the fresh venv"):
        check(ROOT / "README.md", script)
