"""Rig files: validation errors name the field path and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sovkit.acquisition.config import load_rig, packaged_rig, parse_rig
from sovkit.drivers.tire.serial import TireSerialConfig
from sovkit.errors import ConfigError

GOOD = {
    "rig": "geometry-e",
    "output": {"compression": "lz4"},
    "devices": {"tire_fr": {"kind": "tire-serial", "port": "/dev/ttyACM0", "baud": 921600, "wheel": "fr"}},
    "geometry": {
        "cameras": {"front": {"x": 1.9, "height": 1.35, "pitch_deg": 12}},
        "wheels": {"fr": {"x": 1.35, "y": -0.78}},
    },
}


def with_(path: str, value: object) -> dict:
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


def test_a_good_rig_loads_into_typed_objects() -> None:
    rig = parse_rig(GOOD)
    dev = rig.devices["tire_fr"]
    assert isinstance(dev, TireSerialConfig) and dev.baud == 921600 and dev.format == "frame-v1"
    assert rig.output.compression == "lz4" and rig.geometry.cameras["front"].height == 1.35
    assert rig.geometry.wheels["fr"].y == -0.78


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("devices.tire_fr.bud", 5, r"devices\.tire_fr\.bud: unknown key; allowed: kind, port, wheel, baud"),
        ("devices.tire_fr.baud", "fast", r"devices\.tire_fr\.baud: expected an integer, got 'fast'"),
        ("devices.tire_fr.port", KeyError, r"devices\.tire_fr\.port: missing; required \(a string\)"),
        ("devices.tire_fr.format", "binary", r"devices\.tire_fr\.format: expected one of 'frame-v1', 'ascii'"),
        ("devices.tire_fr.kind", "lidar", r"devices\.tire_fr\.kind: 'lidar' is not one of tire-serial"),
        ("output.compression", "gzip", r"output\.compression: expected one of 'zstd', 'lz4', 'none', got 'gzip'"),
        ("geometry.wheels", [1, 2], r"geometry\.wheels: expected a mapping"),
        ("geometry.cameras.front", {"x": "near"}, r"geometry\.cameras\.front\.x: expected a number"),
        ("rig", KeyError, r"rig: missing; required"),
        ("colour", "blue", r"colour: unknown key"),
        ("devices", {}, r"devices: expected a mapping of device names"),
        (
            "devices.tire_fr.calibration",
            {"scale": [1, 2]},
            r"devices\.tire_fr\.calibration\.scale: expected a list of 3 numbers",
        ),
        ("devices.tire_fr.rate", 50000, r"devices\.tire_fr: rate 50000.0: expected 1\.\.10000 Hz"),
        ("devices.tire_fr.baud", True, r"devices\.tire_fr\.baud: expected an integer, got True"),
    ],
)
def test_bad_fields_are_reported_with_their_path(path: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_rig(with_(path, value))


def test_load_rig_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "rig.yaml"
    bad.write_text("rig: x\ndevices: {a: {kind: tire-serial, wheel: fr}}\n")
    with pytest.raises(ConfigError, match=r"rig\.yaml: devices\.a\.port: missing"):
        load_rig(bad)
    bad.write_text("rig: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_rig(bad)
    with pytest.raises(ConfigError, match="cannot read rig file"):
        load_rig(tmp_path / "missing.yaml")


@pytest.mark.parametrize("name", ["default", "sim-tire"])
def test_packaged_rigs_are_valid(name: str) -> None:
    rig, text = load_rig(packaged_rig(name))
    assert rig.devices and text


SECRET = "hunter2"  # noqa: S105 - the tests' own password


@pytest.mark.parametrize(
    "text",
    [
        f"rig: x\ndevices: {{g: {{kind: nmea-serial, port: 'loop://', ntrip: 'ntrip://me:{SECRET}@caster/MP'}}}}\n",
        f"rig: x\ndevices:\n  - {{kind: nmea-serial, port: 'loop://', ntrip: {{caster: c, password: {SECRET}}}}}\n",
        f"rig: x\ndevices: {{g: {{kind: nmea-serial, port: 'loop://', ntrip: {{caster: c, password: {SECRET}}}\n",
        f"rig: x\ndevices: {{g: {{kind: nmea-serial, port: 'loop://', api_token: {SECRET}, secret_key: {SECRET}}}}}\n",
        f"rig: [{{password: {SECRET}}}]\ndevices: {{}}\n",
    ],
    ids=["ntrip-url", "devices-list", "bad-yaml", "unknown-keys", "top-list"],
)
def test_config_errors_redact_credentials(tmp_path: Path, text: str) -> None:
    """Issue 30 item 8: a ConfigError printed the raw value (URL userinfo, a password key's value)."""
    rig = tmp_path / "rig.yaml"
    rig.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_rig(rig)
    assert SECRET not in str(err.value), str(err.value)


def test_redaction_keeps_field_paths_and_variable_names() -> None:
    from sovkit.errors import redact_credentials

    assert redact_credentials("ntrip.password: expected a string") == "ntrip.password: expected a string"
    assert redact_credentials("{'password_env': 'NTRIP_PW', 'password': 'x'}") == (
        "{'password_env': 'NTRIP_PW', 'password': '<redacted>'}"
    )
    assert redact_credentials("got 'ntrip://me:p@ss@caster:2101/MP'") == "got 'ntrip://me:<redacted>@caster:2101/MP'"
    assert redact_credentials("http://host/x?token=abc&n=1") == "http://host/x?token=<redacted>&n=1"


def test_a_missing_password_env_stops_the_recorder_before_the_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 30 item 8: it was found only inside the NTRIP thread, after the drive had started."""
    from sovkit.acquisition.recorder import Recorder

    monkeypatch.delenv("SOV_TEST_UNSET_PW", raising=False)
    ntrip = {"caster": "127.0.0.1", "port": 9, "mountpoint": "M", "user": "u", "password_env": "SOV_TEST_UNSET_PW"}
    rig = parse_rig({"rig": "r", "devices": {"gnss": {"kind": "nmea-serial", "port": "loop://", "ntrip": ntrip}}})
    with pytest.raises(
        ConfigError, match=r"^devices\.gnss\.ntrip\.password_env: environment variable SOV_TEST_UNSET_PW"
    ):
        Recorder(rig, tmp_path / "x.mcap").run(0.5)
    assert not (tmp_path / "x.mcap").exists()
    monkeypatch.setenv("SOV_TEST_UNSET_PW", "pw")
    Recorder(rig, tmp_path / "x.mcap").run(0.3)  # set: it records
    assert (tmp_path / "x.mcap").exists()
