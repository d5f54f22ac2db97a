"""Rig config of tire-can devices: validation names the field, a user DBC end to end, open errors."""

from __future__ import annotations

import subprocess
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.configtools import to_dict
from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.drivers.tire.can import TireCanConfig, TireCanDriver
from sovkit.errors import ConfigError, DeviceError
from sovkit.sim.fakes.can import BusSink, CanFaults, FakeCanTire
from tests.conftest import sov_cmd
from tests.test_tire_can_bus import RecorderThread, can_rig, check_against_truth, read_log, session_anchors

USER_DBC = Path(__file__).parent / "data" / "can" / "user_tire.dbc"
USER_SIGNALS = {"message": "WheelVib", "x": "Acc_Rad", "y": "Acc_Tan", "z": "Acc_Lat", "time": "Stamp"}


def test_defaults_and_yaml_round_trip() -> None:
    rig = parse_rig(
        can_rig(
            interface="slcan",
            channel="/dev/ttyACM1",
            bitrate=250000,
            filters=[{"can_id": 0x375, "can_mask": 0x7FE}],
            options={"tty_baudrate": 2000000},
        )
    )
    cfg = rig.devices["tire_fr"]
    assert isinstance(cfg, TireCanConfig)
    assert (cfg.fd, cfg.dbc, cfg.rate, cfg.layout().frame_id) == (False, None, 500.0, 0x375)
    assert cfg.filters[0].can_mask == 0x7FE and cfg.options == {"tty_baudrate": 2000000}
    again = parse_rig(yaml.safe_load(yaml.safe_dump({**can_rig(), "devices": {"tire_fr": to_dict(cfg)}})))
    assert again.devices["tire_fr"] == cfg


@pytest.mark.parametrize(
    ("device", "needle"),
    [
        ({"interface": "canbus9", "channel": "x"}, r"devices\.tire_fr: interface 'canbus9': not a python-can"),
        ({"interface": "virtual", "channel": "x", "bogus": 1}, r"devices\.tire_fr\.bogus: unknown key"),
        ({"interface": "virtual"}, r"devices\.tire_fr\.channel: missing"),
        ({"interface": "virtual", "channel": "x", "fd": "yes"}, r"devices\.tire_fr\.fd: expected true or false"),
        ({"interface": "virtual", "channel": "x", "timestamps": "gps"}, r"timestamps: expected one of 'auto', 'host'"),
        ({"interface": "virtual", "channel": "x", "dbc": str(USER_DBC)}, r"a user DBC needs 'signals'"),
        (
            {
                "interface": "virtual",
                "channel": "x",
                "dbc": str(USER_DBC),
                "signals": {**USER_SIGNALS, "message": "Nope"},
            },
            r"'Nope' is not in .*WheelVib, WheelVibFd",
        ),
        (
            {"interface": "virtual", "channel": "x", "dbc": str(USER_DBC), "signals": {**USER_SIGNALS, "units": "g"}},
            r"devices\.tire_fr\.signals\.units: unknown key",
        ),
        (
            {
                "interface": "virtual",
                "channel": "x",
                "dbc": str(USER_DBC),
                "signals": {**USER_SIGNALS, "accel_unit": "kg"},
            },
            r"signals\.accel_unit: expected one of 'count', 'g'",
        ),
        (
            {
                "interface": "virtual",
                "channel": "x",
                "dbc": str(USER_DBC),
                "signals": {"message": "WheelVibFd", "x": ["Ax_0"], "y": ["Ay_0"], "z": ["Az_0"], "time": "Time"},
            },
            r"CAN FD frame \(16 bytes\); set fd: true",
        ),
        (
            {"interface": "virtual", "channel": "x", "dbc": "/nonexistent/tire.dbc", "signals": USER_SIGNALS},
            r"no such file",
        ),
        ({"interface": "virtual", "channel": "x", "rate": 0}, r"rate 0.0: expected 1..10000 Hz"),
    ],
)
def test_bad_configs_name_the_field_and_what_is_allowed(device: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        parse_rig(can_rig(**device))


def test_user_dbc_from_the_rig_file_end_to_end(tmp_path: Path) -> None:
    """The rig maps the user's names (and big-endian mg, 0.1 ms ticks); the log decodes to the truth."""
    channel = f"sov-{uuid.uuid4().hex[:8]}"
    rig = can_rig(interface="virtual", channel=channel, dbc=str(USER_DBC), signals=USER_SIGNALS, rate=500)
    out = tmp_path / "user.mcap"
    rec = RecorderThread(rig, out)
    cfg = rec.recorder.rig.devices["tire_fr"]
    fake = FakeCanTire(BusSink("virtual", channel), cfg.layout(), faults=CanFaults(drop_every=25, jitter_ms=1), seed=9)
    report = fake.run(1.5)
    stats = rec.finish()
    log = read_log(out)
    assert check_against_truth(report.__dict__, log, stats, session_anchors(log)) > 600
    assert log["attachments"]["tire_fr/user_tire.dbc"] == USER_DBC.read_bytes()
    # sensor x is the DBC's Acc_Rad: the first value is the fake's first x count, in m/s²
    assert np.isclose(log["values"][0, 0], report.counts[0][0] * LSB_G * G0)


def test_a_missing_adapter_is_a_clear_device_error(tmp_path: Path) -> None:
    rig = parse_rig(can_rig(interface="slcan", channel=str(tmp_path / "ttyACM9"), options={"sleep_after_open": 0}))
    driver = TireCanDriver("tire_fr", rig.devices["tire_fr"])
    with pytest.raises(DeviceError, match=r"tire_fr: cannot open CAN bus slcan:.*ttyACM9"):
        driver.open()
    with pytest.raises(DeviceError, match="ttyACM9"):
        Recorder(rig, tmp_path / "x.mcap").run(1.0)
    assert not (tmp_path / "x.mcap").exists()


def test_sov_record_reports_a_bad_can_rig_in_one_line(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(can_rig(interface="virtual", channel="x", signals=USER_SIGNALS, dbc="nope.dbc")))
    proc = subprocess.run(sov_cmd("record", str(rig), "--duration", "1"), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "devices.tire_fr" in lines[0] and "nope.dbc" in lines[0]
