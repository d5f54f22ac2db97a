"""The optional extras: pyproject.toml brings what each job imports, and a missing one is one line.

``test_demo_runs_with_only_the_demo_extra`` runs ``sov demo`` in children that can import only
the distributions a fresh ``pip install 'sovkit[demo]'`` would bring (the ``demo`` extra of
this checkout's pyproject.toml, expanded and followed through the installed packages'
requirements); every other installed distribution (pytest, scikit-learn, diffusers, and
whatever an extra forgot) is made unimportable in the demo and every process it starts.
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from packaging.markers import default_environment
from packaging.requirements import Requirement

from sovkit.extras import NEEDS, PROVIDER
from tests.conftest import ROOT, sov_cmd, tire_rig

PYPROJECT = ROOT / "pyproject.toml"
# a fresh venv has these before anything is installed
VENV_SEED = {"pip", "setuptools", "wheel"}


def canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def extra_requirements(extra: str, pyproject: Path = PYPROJECT) -> list[Requirement]:
    """What ``pip install 'sovkit[extra]'`` asks for: the core's and the extra's requirements, self-references
    expanded."""
    project = tomllib.loads(pyproject.read_text())["project"]
    extras, name = project["optional-dependencies"], canon(project["name"])
    out, todo, seen = [Requirement(r) for r in project["dependencies"]], [extra], set()
    while todo:
        e = todo.pop()
        if e in seen:
            continue
        seen.add(e)
        assert e in extras, f"pyproject.toml has no extra {e!r}"
        for text in extras[e]:
            req = Requirement(text)
            if canon(req.name) == name:
                todo.extend(req.extras)
            else:
                out.append(req)
    return out


def _applies(req: Requirement, extras: set[str]) -> bool:
    if req.marker is None:
        return True
    env = default_environment()
    return any(req.marker.evaluate({**env, "extra": e}) for e in extras or {""})


@functools.cache
def closure(extra: str, pyproject: Path = PYPROJECT) -> set[str]:
    """Every distribution ``pip install 'sovkit[extra]'`` installs, by the installed packages' metadata."""
    dists: set[str] = set()
    todo = [(r, set(r.extras)) for r in extra_requirements(extra, pyproject) if _applies(r, set())]
    while todo:
        req, extras = todo.pop()
        key = canon(req.name) + "[" + ",".join(sorted(extras)) + "]"
        if key in dists:
            continue
        dists.add(key)
        try:
            requires = metadata.requires(req.name) or []
        except metadata.PackageNotFoundError:
            continue  # not installed here: nothing of it can be imported anyway
        for text in requires:
            sub = Requirement(text)
            if _applies(sub, extras):
                todo.append((sub, set(sub.extras)))
    return {d.split("[")[0] for d in dists} | VENV_SEED


@functools.cache
def providers() -> dict[str, list[str]]:
    """Top-level import name -> the installed distributions that provide it (one scan of site-packages)."""
    return dict(metadata.packages_distributions())


def blocked_modules(allowed: set[str]) -> set[str]:
    """Top-level import names that only distributions outside ``allowed`` provide."""
    out = set()
    for module, dists in providers().items():
        if module == "sovkit" or not module.isidentifier():
            continue
        if not any(canon(d) in allowed for d in dists):
            out.add(module)
    return out


SITECUSTOMIZE = """
# the path finder, wrapped so that the blocked top-level packages are not found: to the program
# (and to importlib.util.find_spec probes, as torch's make) they are absent, as in a fresh venv
import os, sys
from importlib.machinery import PathFinder
_BLOCK = set(os.environ["SOV_TEST_BLOCK"].split(","))
class _Absent:
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        return None if name.split(".")[0] in _BLOCK else PathFinder.find_spec(name, path, target)
    @classmethod
    def invalidate_caches(cls):
        PathFinder.invalidate_caches()
sys.meta_path[:] = [_Absent if f is PathFinder else f for f in sys.meta_path]
"""


def blocking_env(tmp: Path, blocked: set[str]) -> dict[str, str]:
    """An environment whose Python processes (children too) cannot import ``blocked``."""
    site = tmp / "site-block"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    path = os.pathsep.join([str(site), str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return {**os.environ, "PYTHONPATH": path, "SOV_TEST_BLOCK": ",".join(sorted(blocked))}


def test_every_provider_is_in_its_extra() -> None:
    """PROVIDER's extra of each optional import really brings its distribution."""
    for module, (dist, extra) in PROVIDER.items():
        assert canon(dist) in closure(extra), f"{module}: {dist} is not in the {extra!r} extra"
        assert module not in providers() or canon(dist) in {canon(d) for d in providers()[module]}, (
            f"{module} is not provided by {dist}"
        )


@pytest.mark.parametrize("job", sorted(NEEDS))
def test_each_job_needs_only_what_its_extra_brings(job: str) -> None:
    names = closure(job)
    for module in NEEDS[job]:
        assert canon(PROVIDER[module][0]) in names, f"{job} imports {module}, which the {job!r} extra lacks"


def test_the_closure_of_the_old_demo_extra_lacks_pytorch_fid(tmp_path: Path) -> None:
    """The check sees the defect that broke the newcomer's first command (the demo extra of stop 25)."""
    text = PYPROJECT.read_text()
    old = re.sub(r"^demo = \[.*?\]$", 'demo = ["pynmeagps>=1.0.40", "av>=12", "pillow>=10", '
                 '"opencv-python-headless>=4.8", "pyarrow>=14", "matplotlib>=3.7", "torch>=2.2", '
                 '"torchvision>=0.17"]', text, flags=re.S | re.M)  # fmt: skip
    assert old != text
    (tmp_path / "pyproject.toml").write_text(old)
    assert "pytorch-fid" not in closure("demo", tmp_path / "pyproject.toml")
    assert "pytorch_fid" in blocked_modules(closure("demo", tmp_path / "pyproject.toml"))
    assert "pytorch-fid" in closure("demo") and "pytorch_fid" not in blocked_modules(closure("demo"))


def test_the_blocker_blocks(tmp_path: Path) -> None:
    blocked = blocked_modules(closure("demo"))
    assert {"pytest", "sklearn", "diffusers"} <= blocked and not {"torch", "numpy", "PIL", "cv2"} & blocked
    env = blocking_env(tmp_path, blocked)
    probe = "import importlib.util; assert importlib.util.find_spec('sklearn') is None; import sklearn"
    proc = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True)
    assert proc.returncode == 1 and "ModuleNotFoundError: No module named 'sklearn'" in proc.stderr
    assert subprocess.run([sys.executable, "-c", "import torch, PIL"], env=env, timeout=120).returncode == 0


@pytest.mark.timeout(900)  # the whole job, four models trained and scored: ~2 min idle, the default 120 s is not enough
def test_demo_runs_with_only_the_demo_extra(tmp_path: Path) -> None:
    """`sov demo`, short, with only the demo extra importable: every step and every output."""
    out = tmp_path / "demo"
    args = [
        "demo",
        "--out",
        str(out),
        "--record-seconds",
        "4",
        "--sim-seconds",
        "60",
        "--width",
        "64",
        "--height",
        "36",
    ]
    # 60 s: about 12 road segments of 50 m; the splits are hashed, so a run may lack a test segment
    env = blocking_env(tmp_path, blocked_modules(closure("demo")))
    proc = subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "No module named" not in proc.stdout + proc.stderr
    assert all(t in proc.stdout for t in ("/tire/fr/accel", "/gnss/fix", "/camera/front/image/compressed"))
    assert "road type" in proc.stdout and "asphalt" in proc.stdout
    # the recording is labelled as an operator would (start label, then each road change): no
    # `unknown` row in Table I
    assert not re.search(r"^unknown\s", proc.stdout, flags=re.M), proc.stdout
    assert (out / "dataset" / "tactile.npy").exists() and (out / "recorded.mcap").exists()
    assert (out / "vtsyn-run" / "run.json").exists() and (out / "samples" / "samples.npy").exists()
    if "[5/5] skipped" in proc.stdout:
        assert "train and test splits" in proc.stdout and not (out / "evaluation").exists()
        return
    report = (out / "evaluation" / "report.md").read_text()
    assert "Table II" in report and "Table III: the paper's protocol" in report
    assert "train on synthetic, test on real" in report  # both Table III protocols
    for model in ("vtsyn", "cgan", "cvae", "diffwave"):
        assert model in report.lower(), model
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(linked) >= 4
    for name in linked:
        png = out / "evaluation" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000, name
    results = json.loads((out / "evaluation" / "results.json").read_text())
    assert list(results["models"]) == ["vtsyn", "cgan", "cvae", "diffwave", *results["simple"]]
    assert results["simple"] == ["class-mean", "nearest-neighbour", "vtsyn-shuffled"]
    assert all("table2" in m and "table3" in m and "table3_tstr" in m for m in results["models"].values())


def _one_line(proc: subprocess.CompletedProcess[str], command: str, dist: str, extra: str) -> None:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith(f"sov {command}: error: "), proc.stderr[-3000:]
    assert dist in lines[0] and f"pip install 'sovkit[{extra}]'" in lines[0], lines[0]


@pytest.fixture
def rig(tmp_path: Path) -> Path:
    path = tmp_path / "rig.yaml"
    rig = tire_rig(tmp_path / "no-such-tty", 500)
    rig["devices"]["front"] = {"kind": "camera", "backend": "fake", "device": str(tmp_path), "width": 64,
                               "height": 36, "fps": 10}  # fmt: skip
    path.write_text(yaml.safe_dump(rig))
    return path


CASES = [
    # (command argv with {tmp}/{rig}, blocked modules, the distribution named, the extra named)
    ("demo --out {tmp}/d", {"pytorch_fid"}, "pytorch-fid", "demo"),
    ("demo --out {tmp}/d --no-train", {"cv2"}, "opencv-python-headless", "demo"),
    ("train all {tmp}/ds --config tiny --out {tmp}/r", {"torch"}, "torch", "train"),
    ("train cgan {tmp}/ds --config tiny --out {tmp}/r", {"torchvision"}, "torchvision", "train"),
    ("sample {tmp}/r --dataset {tmp}/ds --out {tmp}/s", {"torch"}, "torch", "train"),
    ("evaluate {tmp}/r {tmp}/ds --out {tmp}/e", {"pytorch_fid"}, "pytorch-fid", "train"),
    ("evaluate {tmp}/r {tmp}/ds --out {tmp}/e", {"matplotlib"}, "matplotlib", "train"),
    ("predict {tmp}/a.mcap --run {tmp}/r --out {tmp}/b.mcap", {"torch"}, "torch", "train"),
    ("record {rig} --out {tmp}/a.mcap --predict {tmp}/r", {"torch"}, "torch", "train"),
    ("record {rig} --out {tmp}/a.mcap --live --live-port 0", {"foxglove"}, "foxglove-sdk", "live"),
]


@pytest.mark.parametrize(("argv", "blocked", "dist", "extra"), CASES, ids=[c[0].split(" {")[0] + "-" +
                         "-".join(sorted(c[1])) for c in CASES])  # fmt: skip
def test_a_missing_extra_is_one_line(  # noqa: PLR0917
    tmp_path: Path, rig: Path, argv: str, blocked: set[str], dist: str, extra: str
) -> None:
    """Each command that needs an extra says which, in one line, before it does anything."""
    args = argv.format(tmp=tmp_path, rig=rig).split()
    proc = subprocess.run(sov_cmd(*args), env=blocking_env(tmp_path, blocked), capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    _one_line(proc, args[0], dist, extra)
    assert not (tmp_path / "d").exists() and not (tmp_path / "a.mcap").exists()


def test_an_unchecked_optional_import_is_one_line_too(tmp_path: Path) -> None:
    """The `sov` entry point turns a missing optional package that no up-front check caught into the
    same line (here: the simulator's GNSS decoding without pynmeagps), naming the command's extra."""
    args = ["simulate", "--out", str(tmp_path / "a.mcap"), "--duration", "1", "--width", "64", "--height", "36"]
    proc = subprocess.run(sov_cmd(*args), env=blocking_env(tmp_path, {"pynmeagps"}), capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert "pynmeagps" in proc.stderr, proc.stderr[-2000:]
    _one_line(proc, "simulate", "pynmeagps", "sim")
