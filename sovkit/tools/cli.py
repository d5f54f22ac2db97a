"""The ``sov`` command. Each subcommand lives in its own module and registers here."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence

from sovkit import __version__
from sovkit.errors import SovError
from sovkit.extras import dependency_error

# One module per command; each has add_parser(subparsers) that sets defaults(func=...).
COMMANDS = [
    "sovkit.tools.cmd_demo",
    "sovkit.tools.cmd_record",
    "sovkit.tools.cmd_info",
    "sovkit.tools.cmd_simulate",
    "sovkit.tools.cmd_align",
    "sovkit.tools.cmd_dataset",
    "sovkit.tools.cmd_fake",
    "sovkit.tools.cmd_replay",
    "sovkit.tools.cmd_export",
    "sovkit.tools.cmd_recover",
    "sovkit.tools.cmd_plot",
    "sovkit.tools.cmd_devices",
    "sovkit.tools.cmd_rig",
    "sovkit.tools.cmd_layout",
    "sovkit.tools.cmd_train",
    "sovkit.tools.cmd_sample",
    "sovkit.tools.cmd_evaluate",
    "sovkit.tools.cmd_predict",
]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# the extra a command's missing package is named with (others: the smallest extra that brings it)
COMMAND_EXTRA = {"demo": "demo", "simulate": "sim"}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sov``."""
    parser = argparse.ArgumentParser(
        prog="sov",
        description="Record vehicle drives (tire accelerometer, RTK GNSS, cameras) into MCAP logs "
        "and turn them into paired visual-tactile datasets.",
    )
    parser.add_argument("--version", action="version", version=f"sovkit {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in iter_modules(COMMANDS):
        module.add_parser(sub)  # type: ignore[attr-defined]
    return parser


def positive(what: str) -> Callable[[str], float]:
    """An argparse ``type`` that accepts numbers > 0 and otherwise says "expected a positive ``what``"."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text}: expected a positive {what}")
        return value

    return parse


def iter_modules(names: Sequence[str]) -> list[object]:
    """Import the command modules, in order.

    Every listed module must import: one that cannot is an error at start (with the missing
    package named), never a command that is silently absent. Commands that need an optional
    extra import it inside their function, so ``sov --help`` works without it.
    """
    return [importlib.import_module(name) for name in names]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 error, 2 usage, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        code: int = args.func(args)
    except SovError as exc:
        print(f"sov {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except ModuleNotFoundError as exc:  # an optional extra's package that no up-front check caught
        err = dependency_error(exc, COMMAND_EXTRA.get(args.command))
        if err is None:
            raise
        print(f"sov {args.command}: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"sov {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    return code


if __name__ == "__main__":
    sys.exit(main())
