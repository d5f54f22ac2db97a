"""The torch runtime of the trainer's commands: a clear error without torch, device and threads.

The ``sov`` command modules call these instead of importing torch themselves, so torch is
imported only inside ``sovkit.vtsyn``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sovkit.errors import DependencyError
from sovkit.extras import install_hint, require


def require_torch(what: str = "the trainer", modules: tuple[str, ...] = ("torch", "torchvision")) -> None:
    """Raise a one-line DependencyError when torch, torchvision (or another of ``modules``) is missing."""
    require(what, "train", modules)
    try:
        import torch  # noqa: F401
        import torchvision  # noqa: F401
    except ImportError as exc:  # found but broken (a torchvision built for another torch)
        raise DependencyError(f"{what} needs torch and torchvision ({exc}): {install_hint('train')}") from exc


def pick_device(requested: str | None = None) -> str:
    """``requested``, else CUDA when present, else the CPU."""
    import torch

    return requested or ("cuda" if torch.cuda.is_available() else "cpu")


def set_threads(n: int) -> None:
    """torch's CPU threads."""
    import torch

    torch.set_num_threads(n)


def speed_tensor(rows: Sequence[dict[str, Any]]) -> Any:
    """The condition speeds (m/s: at each keyframe's exposure) of dataset rows as a float tensor [N]."""
    import torch

    from sovkit.vtsyn.training.transform import speeds_of

    return torch.from_numpy(speeds_of(rows))
