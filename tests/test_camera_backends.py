"""The backend registry (unknown backend, missing SDK) and how `sov record` reports a missing camera."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from sovkit.drivers.camera import source_class
from sovkit.errors import ConfigError
from tests.conftest import sov_cmd

BLOCKED_IMPORT = textwrap.dedent(
    """
    import sys
    sys.modules[{module!r}] = None  # the package is not installed
    from sovkit.drivers.camera import CameraConfig, CameraDriver
    from sovkit.errors import ConfigError
    try:
        CameraDriver("front", CameraConfig(kind="camera", backend={backend!r}, device="auto"{extra}))
    except ConfigError as exc:
        print(exc)
    """
)


def blocked(module: str, backend: str, extra: str = "") -> str:
    code = BLOCKED_IMPORT.format(module=module, backend=backend, extra=extra)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    return done.stdout.strip()


def test_unknown_backend() -> None:
    with pytest.raises(ConfigError, match="unknown camera backend 'webcam'; allowed: uvc, zed, oak, fake"):
        source_class("webcam")


def test_a_missing_sdk_is_an_error_only_for_its_backend_and_names_the_install_command() -> None:
    assert blocked("av", "uvc") == (
        "camera backend 'uvc' needs 'av', which is not installed; install it with: pip install 'sovkit[camera]'  (PyAV)"
    )
    assert blocked("depthai", "oak") == (
        "camera backend 'oak' needs 'depthai', which is not installed; "
        "install it with: pip install 'sovkit[oak]'  (depthai)"
    )
    assert "install the ZED SDK" in blocked("pyzed", "zed", ', zed_sdk="always"')
    assert blocked("depthai", "uvc") == ""  # the UVC backend does not need depthai


def test_sov_record_reports_a_missing_camera_in_one_line(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            {"rig": "r", "devices": {"front": {"kind": "camera", "backend": "uvc", "device": "/dev/video95"}}}
        )
    )
    done = subprocess.run(
        sov_cmd("record", str(rig), "--out", str(tmp_path / "x.mcap"), "-d", "1"),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 1
    assert done.stderr.startswith("sov record: error: no camera at /dev/video95") and done.stderr.count("\n") == 1
    assert not (tmp_path / "x.mcap").exists()
