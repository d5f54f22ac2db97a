"""The package layout: every module imports on its own, and no import circle exists anywhere in sovkit/.

The graph counts every ``import`` of a sovkit module: at module level, inside a function (a
lazy import that closes a circle is still a circle) and under ``if TYPE_CHECKING:`` (a circle
that only the type checker walks still ties two modules together).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import sovkit

ROOT = Path(sovkit.__file__).parent


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module in the package."""
    names = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def import_graph() -> dict[str, set[str]]:
    """Module -> the sovkit modules it imports."""
    modules = module_names()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[str] = set()
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            edges.update(t for t in targets if t in modules and t != name)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    sys.setrecursionlimit(10000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_anywhere() -> None:
    assert cycles(import_graph()) == []


def test_the_graph_check_finds_a_circle() -> None:
    graph = import_graph()
    graph["sovkit.drivers.gnss.nmea"] = {*graph["sovkit.drivers.gnss.nmea"], "sovkit.drivers.gnss.serial"}
    assert ["sovkit.drivers.gnss.nmea", "sovkit.drivers.gnss.serial"] in cycles(graph)


@pytest.mark.timeout(600)  # one fork per module: about 20 s on an idle machine, minutes on a loaded one
def test_every_module_imports_first_in_a_fresh_interpreter() -> None:
    """Each module imported first in its own interpreter (one interpreter per module would be
    slow; a forked child per module gives the same fresh ``sys.modules``)."""
    code = """
import os, sys, importlib, traceback
# third-party libraries are imported once in the parent (the children inherit them); only
# sovkit's own modules must be absent, and they are: the parent has imported none of them
for heavy in ("numpy", "scipy.signal", "torch", "torchvision", "matplotlib.pyplot", "pyarrow", "cv2", "av", "can"):
    try:
        importlib.import_module(heavy)
    except ImportError:
        pass
assert not any(m == "sovkit" or m.startswith("sovkit.") for m in sys.modules)
bad = []
for name in sys.argv[1:]:
    pid = os.fork()
    if pid == 0:
        try:
            importlib.import_module(name)
        except BaseException:
            traceback.print_exc()
            os._exit(1)
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    if status:
        bad.append(name)
print("BAD", " ".join(bad))
"""
    names = sorted(module_names())
    # the forking parent has imported nothing of sovkit
    out = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "BAD", out.stdout + out.stderr[-3000:]  # depthai prints a line too


def test_layout_by_device_family() -> None:
    drivers = {p.name for p in (ROOT / "drivers").iterdir() if not p.name.startswith("__")}
    assert drivers == {"base.py", "registry.py", "links", "tire", "gnss", "camera"}
    sim_top = {p.name for p in (ROOT / "sim").glob("*.py")} - {"__init__.py"}
    assert sim_top == {"scenario.py", "simulate.py", "devices.py", "truth.py", "rig.py", "accuracy.py"}
    for family in ("tire", "gnss"):
        for path in (ROOT / "drivers" / family).glob("*.py"):
            assert not path.name.startswith(f"{family}_"), path
    for path in (ROOT / "tools").glob("*.py"):
        text = path.read_text()
        if "def add_parser(" in text:
            assert path.name.startswith("cmd_"), f"{path.name}: command modules are named cmd_<command>.py"


def test_vtsyn_by_role() -> None:
    """The trainer is folded by role like drivers/ by family: no model, training, sampling or live
    module lies loose at its top."""
    vtsyn = ROOT / "vtsyn"
    top = {p.name for p in vtsyn.iterdir() if not p.name.startswith("__")}
    assert top == {"models", "training", "sampling", "live", "eval", "baselines", "configs", "runtime.py",
                   "errors.py", "demo.py"}  # fmt: skip
    roles = {"models": {"vae", "unet1d", "condition", "layers", "diffusion", "template", "texture"},
             "training": {"config", "data", "objectives", "loop", "stages", "cache", "distributed", "checkpoint",
                          "rundir", "api", "transform", "stream"},
             "sampling": {"synthesizer", "samples", "cache"}, "live": {"model", "worker"}}  # fmt: skip
    for role, expected in roles.items():
        assert {p.stem for p in (vtsyn / role).glob("*.py")} - {"__init__"} == expected, role


def _imports_of(package: str) -> dict[str, set[str]]:
    """Module of ``package`` -> every top-level or sovkit module it imports (module level or lazily)."""
    out: dict[str, set[str]] = {}
    for name, path in module_names().items():
        if name != package and not name.startswith(package + "."):
            continue
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
        out[name] = names
    return out


def _offending(package: str, banned: tuple[str, ...]) -> list[str]:
    return sorted(
        f"{mod} imports {imp}"
        for mod, imps in _imports_of(package).items()
        for imp in imps
        if any(imp == b or imp.startswith(b + ".") for b in banned)
    )


@pytest.mark.parametrize("core", ["sovkit.alignment", "sovkit.acquisition", "sovkit.drivers"])
def test_the_core_never_imports_the_simulator(core: str) -> None:
    """Alignment, acquisition and drivers work on real logs and devices alone."""
    assert _offending(core, ("sovkit.sim",)) == []


def test_torch_is_imported_only_by_vtsyn() -> None:
    others = [m for m in module_names() if m.startswith("sovkit.") and not m.startswith("sovkit.vtsyn")]
    bad = [line for pkg in sorted({".".join(m.split(".")[:2]) for m in others})
           for line in _offending(pkg, ("torch", "torchvision", "pytorch_fid"))]  # fmt: skip
    assert bad == []


def test_the_rule_checks_find_an_offender(tmp_path: Path) -> None:
    """The rule helpers see a lazy import inside a function (the form accuracy.py had)."""
    assert _offending("sovkit.sim.accuracy", ("sovkit.sim",)) == ["sovkit.sim.accuracy imports sovkit.sim.truth"]
    assert _offending("sovkit.vtsyn.models.vae", ("torch",)) != []


def test_every_command_parses_without_the_optional_extras() -> None:
    """`sov --help` and every command's --help work on a core install: the optional extras
    (python-can, pynmeagps, PyAV, Pillow, OpenCV, depthai, pyarrow, matplotlib, torch) are
    made unimportable in the child, as on a machine that installed only `sovkit`."""
    code = """
import sys
BLOCK = {"can", "cantools", "pynmeagps", "av", "PIL", "cv2", "depthai", "pyarrow", "matplotlib", "torch", "torchvision"}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
        return None
sys.meta_path.insert(0, Block())
from sovkit.tools.cli import build_parser
parser = build_parser()
sub = next(a for a in parser._actions if a.dest == "command")
for name, p in sub.choices.items():
    p.format_help()
print("OK", len(sub.choices))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split()[0] == "OK"


def test_the_command_line_starts_without_the_heavy_libraries() -> None:
    """Every `sov` run builds the whole parser first: it must not import scipy, torch, Dask or
    matplotlib, which only the commands that use them load (scipy alone added ~1 s to each start,
    `sov record` on an in-car computer included, through `sov align`'s parameter classes)."""
    code = """
import sys
from sovkit.tools.cli import build_parser
build_parser()
heavy = {"scipy", "torch", "dask", "distributed", "matplotlib", "pyarrow"}
print(sorted({m.split(".")[0] for m in sys.modules} & heavy))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "[]"
