"""UVC: the PyAV packet path (as for the v4l2 input) on MJPEG and YUYV files; device errors."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

from sovkit.drivers.camera import CameraConfig, CameraDriver
from sovkit.drivers.camera.jpeg import YuyvJpegEncoder, decode_rgb, rgb_to_yuyv, yuyv_array
from sovkit.drivers.camera.uvc import PacketReader, formats_text, parse_format_list, resolve_device
from sovkit.errors import DeviceError
from sovkit.timebase import HOST
from tests.camera_frames import camera_frames, psnr, road_rgb, write_mjpeg, write_rawvideo

PERIOD = round(1e9 / 30)


def read_all(path: Path, **kwargs: int) -> tuple[PacketReader, list[tuple[bytes, int, int, int]]]:
    reader = PacketReader(av.open(str(path)), period_ns=PERIOD, name="front", **kwargs)
    with reader.container:
        return reader, list(reader.packets(threading.Event()))


def test_kernel_monotonic_stamps_are_mapped_to_the_host_timeline_and_bytes_pass_through(tmp_path: Path) -> None:
    frames = camera_frames(12, 640, 360)
    base_ms = time.monotonic_ns() // 1_000_000 - 2000  # buffers captured 2 s ago, on CLOCK_MONOTONIC
    kept = [k for k in range(12) if k != 5]  # the camera lost frame 5
    pts = [base_ms + round(k * 1000 / 30) for k in kept]
    path = write_mjpeg(tmp_path / "v4l2.mkv", [frames[k] for k in kept], 640, 360, pts)
    reader, packets = read_all(path)
    assert reader.clock == "monotonic" and reader.codec == "mjpeg"
    assert [p[0] for p in packets] == [frames[k] for k in kept]  # JPEG bytes untouched
    assert [p[2] for p in packets] == [HOST.from_monotonic(t * 1_000_000) for t in pts]
    assert [p[1] for p in packets] == kept  # frame numbers inferred from the stamps: 5 is a gap
    assert all(log > stamp for _, _, stamp, log in packets)  # read now, captured 2 s ago


def test_a_measured_stamp_offset_is_subtracted(tmp_path: Path) -> None:
    base_ms = time.monotonic_ns() // 1_000_000 - 1000
    path = write_mjpeg(tmp_path / "v.mkv", camera_frames(3, 640, 360), 640, 360, [base_ms, base_ms + 33, base_ms + 67])
    _, packets = read_all(path, stamp_offset_ns=7_500_000)
    assert packets[0][2] == HOST.from_monotonic(base_ms * 1_000_000) - 7_500_000


def test_packet_times_on_no_host_clock_fall_back_to_receive_time_and_say_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = write_mjpeg(tmp_path / "file.mkv", camera_frames(5, 640, 360), 640, 360)  # pts 0, 33, ... ms
    reader, packets = read_all(path)
    assert reader.clock == "receive"
    assert all(stamp == log for _, _, stamp, log in packets)
    assert [p[1] for p in packets] == [0, 1, 2, 3, 4]
    assert "stamping frames with their receive time" in caplog.text


def test_yuyv_packets_are_raw_frames_and_encode_to_a_faithful_jpeg(tmp_path: Path) -> None:
    rgb = road_rgb(640, 360, 1)
    yuyv = rgb_to_yuyv(rgb)
    base_ms = time.monotonic_ns() // 1_000_000 - 500
    path = write_rawvideo(tmp_path / "yuyv.mkv", [yuyv, yuyv], [base_ms, base_ms + 33])
    reader, packets = read_all(path)
    assert reader.codec == "rawvideo" and reader.clock == "monotonic"
    assert packets[0][0] == yuyv.tobytes()
    enc = YuyvJpegEncoder(640, 360, 90)
    jpeg = enc.encode(yuyv_array(packets[0][0], 640, 360))
    assert jpeg[:2] == b"\xff\xd8" and enc.frames == 1
    assert psnr(decode_rgb(jpeg), rgb) > 30.0


def test_yuyv_rows_with_padding_are_cut_to_the_image() -> None:
    padded = np.zeros((4, 2 * 8 + 6), np.uint8)
    padded[:, : 2 * 8] = 7
    view = yuyv_array(padded.tobytes(), 8, 4)
    assert view.shape == (4, 8, 2) and (view == 7).all()
    with pytest.raises(DeviceError, match="smaller than"):
        yuyv_array(bytes(4 * 10), 8, 4)


FFMPEG_LISTING = (
    "Compressed:       mjpeg :          Motion-JPEG : 1920x1080 1280x720 640x480\n"
    "Raw       :     yuyv422 :           YUYV 4:2:2 : 640x480 320x240\n"
    "Raw       : Unsupported :                 GREY : Emulated : {32-1280, 2}x{32-720, 2}\n"
)


def test_ffmpeg_format_listing_is_parsed_into_what_the_camera_offers() -> None:
    formats = parse_format_list(FFMPEG_LISTING)
    assert formats[0] == ("mjpeg", "Motion-JPEG", ["1920x1080", "1280x720", "640x480"])
    assert formats[1] == ("yuyv422", "YUYV 4:2:2", ["640x480", "320x240"])
    assert formats[2][2] == ["{32-1280, 2}x{32-720, 2}"]
    assert formats_text(formats[:2]) == (
        "mjpeg (Motion-JPEG): 1920x1080 1280x720 640x480; yuyv422 (YUYV 4:2:2): 640x480 320x240"
    )


def uvc_driver(device: str) -> CameraDriver:
    return CameraDriver("front", CameraConfig(kind="camera", backend="uvc", device=device))


def test_no_camera_at_that_path_or_index() -> None:
    with pytest.raises(DeviceError, match=r"no camera at /dev/video97; V4L2 devices here: "):
        uvc_driver("/dev/video97").open()
    with pytest.raises(DeviceError, match="no camera at /dev/video42"):
        uvc_driver("42").open()
    assert resolve_device("/dev/null") == "/dev/null"


def test_a_device_that_is_not_a_camera() -> None:
    with pytest.raises(DeviceError, match="/dev/null is not a V4L2 camera"):
        uvc_driver("/dev/null").open()
