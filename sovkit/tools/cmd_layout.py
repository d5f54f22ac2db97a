"""``sov layout --out FILE``: the Foxglove layout for sov logs and `sov record --live`."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from sovkit.errors import ConfigError, LogExistsError


def layout_text(camera: str = "front", wheel: str = "fr") -> str:
    """The packaged layout (image, tire plots, map, speed/fix, diagnostics, NMEA) for one camera and wheel."""
    for name, value in (("camera", camera), ("wheel", wheel)):
        if not value.replace("_", "").isalnum():
            raise ConfigError(f"--{name} {value!r}: expected a device name such as front / a wheel such as fr")
    text = (resources.files("sovkit.tools") / "layouts" / "sov.json").read_text(encoding="utf-8")
    return text.replace("{camera}", camera).replace("{wheel}", wheel)


def run(args: argparse.Namespace) -> int:
    """Write the layout (never over an existing file without --force)."""
    out = Path(args.out)
    if out.exists() and not args.force:
        raise LogExistsError(f"{out} exists already, not overwriting (--force to replace).")
    out.write_text(layout_text(args.camera, args.wheel), encoding="utf-8")
    print(f"{out}: import it in Foxglove (Layouts -> Import from file)")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "layout",
        help="write the Foxglove layout for sov logs and the live view",
        description="A Foxglove layout: the camera image, the tire's three axes, the GNSS track on a map, speed and "
        "fix quality, diagnostics and NMEA sentences. Works for logs opened in Foxglove and for `sov record --live`.",
    )
    p.add_argument("--out", "-o", required=True, help="layout file to write (.json)")
    p.add_argument("--camera", default="front", help="camera device name (default front)")
    p.add_argument("--wheel", default="fr", help="tire wheel (default fr)")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=run)
