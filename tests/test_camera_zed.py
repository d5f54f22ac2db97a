"""ZED: the side-by-side split gives the right halves at every resolution; config and errors."""

from __future__ import annotations

import importlib.util
import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.drivers.camera import CameraConfig, CameraDriver
from sovkit.drivers.camera.config import ZED_MODES
from sovkit.drivers.camera.jpeg import YuyvJpegEncoder, decode_rgb, rgb_to_yuyv
from sovkit.drivers.camera.uvc import PacketReader
from sovkit.drivers.camera.zed import split_eyes
from sovkit.errors import ConfigError, DeviceError
from tests.camera_frames import psnr, road_rgb, write_rawvideo

HAS_PYZED = importlib.util.find_spec("pyzed") is not None


def side_by_side(width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left = one road photo, right = another (so a swap or an offset cannot pass)."""
    left, right = road_rgb(width, height, 0), road_rgb(width, height, 1)
    return np.concatenate([left, right], axis=1), left, right


@pytest.mark.parametrize(("width", "height"), list(ZED_MODES))
def test_split_gives_the_left_and_right_halves_at_every_zed_resolution(width: int, height: int) -> None:
    rgb, left_rgb, right_rgb = side_by_side(width, height)
    yuyv = rgb_to_yuyv(rgb)  # what the ZED sends over UVC: [h, 2w, 2]
    eyes = split_eyes(yuyv.tobytes(), width, height)
    assert np.array_equal(eyes["left"], yuyv[:, :width])
    assert np.array_equal(eyes["right"], yuyv[:, width:])
    assert eyes["left"].shape == eyes["right"].shape == (height, width, 2)
    # and each encoded eye is its own photo, not the other one
    enc = YuyvJpegEncoder(width, height, 90)
    left = decode_rgb(enc.encode(eyes["left"]))
    right = decode_rgb(enc.encode(eyes["right"]))
    assert left.shape == right.shape == (height, width, 3)
    assert psnr(left, left_rgb) > 28.0 and psnr(right, right_rgb) > 28.0
    assert psnr(left, right_rgb) < 20.0 and psnr(right, left_rgb) < 20.0


def test_side_by_side_frames_through_the_uvc_packet_path(tmp_path: Path) -> None:
    width, height = 672, 376
    rgb, _, _ = side_by_side(width, height)
    yuyv = rgb_to_yuyv(rgb)
    base_ms = time.monotonic_ns() // 1_000_000 - 300
    path = write_rawvideo(tmp_path / "zed.mkv", [yuyv, yuyv, yuyv], [base_ms, base_ms + 10, base_ms + 20])
    reader = PacketReader(av.open(str(path)), period_ns=10_000_000, name="zed")
    with reader.container:
        packets = list(reader.packets(threading.Event()))
    assert [p[1] for p in packets] == [0, 1, 2]
    eyes = split_eyes(packets[2][0], width, height)
    assert np.array_equal(eyes["left"], yuyv[:, :width]) and np.array_equal(eyes["right"], yuyv[:, width:])


def test_a_frame_of_the_wrong_size_is_a_device_error() -> None:
    with pytest.raises(DeviceError, match="is not 376 rows"):
        split_eyes(bytes(2 * 672 * 2 * 375 + 1), 672, 376)


@pytest.mark.parametrize(("size", "fps"), [((1280, 720), 100.0), ((2208, 1242), 30.0), ((640, 480), 30.0)])
def test_modes_a_zed_does_not_offer_are_refused_with_the_list(size: tuple[int, int], fps: float) -> None:
    spec = {"kind": "camera", "backend": "zed", "device": "0", "width": size[0], "height": size[1], "fps": fps}
    with pytest.raises(
        ConfigError,
        match=r"a ZED offers no .*; modes: 2208x1242@15, 1920x1080@15/30, "
        r"1280x720@15/30/60, 672x376@15/30/60/100",
    ):
        parse_rig({"rig": "r", "devices": {"zed": spec}})


def test_both_eyes_get_their_own_topics() -> None:
    config = CameraConfig(kind="camera", backend="zed", device="/dev/video96", eyes=["left", "right"], zed_sdk="never")
    driver = CameraDriver("front", config)
    assert [s.topic for s in driver.describe()] == [
        "/camera/front/image/compressed",
        "/camera/front/camera_info",
        "/camera/front/right/image/compressed",
        "/camera/front/right/camera_info",
    ]
    assert driver.records["right"].frame_id == "camera_front_right"
    with pytest.raises(DeviceError, match="no camera at /dev/video96"):
        driver.open()


def test_no_zed_among_the_cameras() -> None:
    config = CameraConfig(kind="camera", backend="zed", device="auto", zed_sdk="never")
    with pytest.raises(DeviceError, match="no ZED among the V4L2 devices"):
        CameraDriver("front", config).open()


@pytest.mark.skipif(HAS_PYZED, reason="pyzed is installed here; its absence cannot be shown")
def test_zed_sdk_required_but_missing_says_how_to_install_it() -> None:
    config = CameraConfig(kind="camera", backend="zed", device="auto", zed_sdk="always")
    with pytest.raises(ConfigError, match=r"needs 'pyzed'.*install the ZED SDK, then: python3 .*get_python_api.py"):
        CameraDriver("front", config)
    # auto: without the SDK the ZED is read as the UVC camera it also is
    auto = CameraDriver("front", CameraConfig(kind="camera", backend="zed", device="0", zed_sdk="auto"))
    assert auto.source.stats()["format"] == "zed uvc yuyv422 + host jpeg"


def test_zed_calibration_file_is_used_for_camera_info(tmp_path: Path) -> None:
    conf = tmp_path / "SN1.conf"
    conf.write_text(
        "[LEFT_CAM_VGA]\nfx=350\nfy=351\ncx=336\ncy=188\n[RIGHT_CAM_VGA]\nfx=349\nfy=350\ncx=330\n"
        "cy=190\n[STEREO]\nBaseline=63\n"
    )
    config = CameraConfig(
        kind="camera",
        backend="zed",
        device="0",
        width=672,
        height=376,
        fps=100,
        eyes=["left", "right"],
        zed_sdk="never",
        calibration=str(conf),
    )
    source = CameraDriver("front", config).source
    left, right = source.calibration("left"), source.calibration("right")
    assert left is not None and right is not None
    assert left.k[0] == 350.0 and right.k[0] == 349.0 and right.p[3] == pytest.approx(-349 * 0.063)
