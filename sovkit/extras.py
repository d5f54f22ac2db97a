"""The optional extras: which extra brings which import, and one clear line when one is missing.

``pyproject.toml`` defines the extras; :data:`PROVIDER` says, for every optional top-level
import the package makes, which distribution provides it and which extra brings that
distribution (``tests/test_extras.py`` checks the two against each other). Commands check
what they need before they start (:func:`require`), so a missing package is one line at
once, not a traceback minutes into a job; and the ``sov`` entry point turns any missing
optional import that still escapes into the same line (:func:`dependency_error`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable

from sovkit.errors import DependencyError

# optional top-level import -> (distribution on PyPI, the smallest extra that brings it)
PROVIDER: dict[str, tuple[str, str]] = {
    "can": ("python-can", "can"),
    "cantools": ("cantools", "can"),
    "msgpack": ("msgpack", "can"),
    "gs_usb": ("gs_usb", "can"),
    "pynmeagps": ("pynmeagps", "gnss"),
    "av": ("av", "camera"),
    "PIL": ("pillow", "camera"),
    "cv2": ("opencv-python-headless", "sim"),
    "depthai": ("depthai", "oak"),
    "rich": ("rich", "record"),
    "pyarrow": ("pyarrow", "dataset"),
    "matplotlib": ("matplotlib", "dataset"),
    "torch": ("torch", "train"),
    "torchvision": ("torchvision", "train"),
    "pytorch_fid": ("pytorch-fid", "train"),
    "usb": ("pyusb", "devices"),
    "foxglove": ("foxglove-sdk", "live"),
    "dask": ("dask", "cluster"),
    "distributed": ("distributed", "cluster"),
    "fsspec": ("fsspec", "export"),
    "s3fs": ("s3fs", "export"),
    "datasets": ("datasets", "export"),
    "webdataset": ("webdataset", "export"),
}

# what each user-facing job imports (the modules `require` checks before the job starts)
NEEDS: dict[str, tuple[str, ...]] = {
    "sim": ("pynmeagps", "av", "PIL", "cv2"),
    "dataset": ("pyarrow", "matplotlib", "PIL"),
    "train": ("torch", "torchvision", "pytorch_fid", "pyarrow", "matplotlib", "PIL"),
    "live": ("foxglove",),
    "cluster": ("dask", "distributed", "pyarrow"),
    "export": ("pyarrow", "fsspec", "datasets", "webdataset"),  # export; train from shards (s3fs: s3:// only)
}
NEEDS["demo"] = tuple(dict.fromkeys(NEEDS["sim"] + NEEDS["dataset"] + NEEDS["train"]))


def missing(modules: Iterable[str]) -> list[str]:
    """The modules of ``modules`` that cannot be imported (found without importing them)."""
    out = []
    for name in modules:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(name)
    return out


def install_hint(extra: str) -> str:
    """How to install an extra: ``pip install 'sovkit[EXTRA]'``."""
    return f"pip install 'sovkit[{extra}]'"


def require(what: str, extra: str, modules: Iterable[str] | None = None) -> None:
    """Raise one DependencyError naming every missing module (default: the extra's) and the extra to install."""
    gone = missing(NEEDS[extra] if modules is None else modules)
    if gone:
        names = ", ".join(PROVIDER[m][0] if m in PROVIDER else m for m in gone)
        raise DependencyError(f"{what} needs {names}, not installed: {install_hint(extra)}")


def dependency_error(exc: ModuleNotFoundError, extra: str | None = None) -> DependencyError | None:
    """The one-line error for a missing optional import (``None``: not an optional package's)."""
    top = (exc.name or "").split(".")[0]
    if top not in PROVIDER:
        return None
    dist, own = PROVIDER[top]
    return DependencyError(f"{dist} is not installed (No module named {top!r}): {install_hint(extra or own)}")
