"""Ending a long-running command cleanly on SIGINT or SIGTERM (Ctrl-C, ``kill``, systemd)."""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from types import FrameType
from typing import Any, Protocol, TypeVar

from sovkit.errors import ConfigError

T = TypeVar("T")


class _Report(Protocol):
    def save(self, path: str | Path) -> None: ...


class _Fake(Protocol):
    def stop(self) -> None: ...
    def run(self, seconds: float | None) -> Any: ...


def on_stop_signal(stop: Callable[[], None]) -> None:
    """Call ``stop()`` on SIGINT or SIGTERM instead of raising: the command then ends its run and reports."""

    def handler(_sig: int, _frame: FrameType | None) -> None:
        stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def serve(fake: _Fake, banner: str, args: argparse.Namespace, *, refused_on: str | None = None) -> int:
    """Run a fake device until ``--seconds`` or a stop signal, then save its report to ``--report``.

    ``refused_on``: where it sends; an exception out of the run is then a ConfigError naming it
    (python-can refusing a bus: no vcan, a bad multicast group).
    """
    on_stop_signal(fake.stop)
    print(banner, flush=True)
    try:
        report: _Report = fake.run(args.seconds)
    except Exception as exc:
        if refused_on is None:
            raise
        raise ConfigError(f"cannot send on {refused_on}: {exc}") from exc
    if args.report:
        report.save(args.report)
    return 0


def from_options(cls: type[T], args: argparse.Namespace, **given: Any) -> T:
    """The dataclass ``cls`` with each field from the command-line option of the same name (``given`` first)."""
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    return cls(**{n: getattr(args, n) for n in names if n not in given and hasattr(args, n)}, **given)
