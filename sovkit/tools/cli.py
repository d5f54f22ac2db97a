"""The ``sov`` command. Each subcommand lives in its own module and registers here."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence

from sovkit import __version__
from sovkit.errors import SovError
from sovkit.tools import cmd_demo, cmd_fake, cmd_info, cmd_record

# Each module has add_parser(subparsers) -> sets defaults(func=...)
COMMANDS: list[Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None]] = [
    cmd_record.add_parser,
    cmd_info.add_parser,
    cmd_fake.add_parser,
    cmd_demo.add_parser,
]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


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
    for add in COMMANDS:
        add(sub)
    return parser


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
    except KeyboardInterrupt:
        print(f"sov {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    return code


if __name__ == "__main__":
    sys.exit(main())
