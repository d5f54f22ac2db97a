"""CameraRecords and its codecs: byte-identical CDR, drops counted exactly, bad frames rejected."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sovkit.drivers.camera.calibration import CameraCalibration, from_intrinsics, load_calibration
from sovkit.drivers.camera.codec import (
    EXPOSURE_SCHEMA,
    IMAGE_SCHEMA,
    INFO_SCHEMA,
    CompressedImageCodec,
    StampedTemplateCodec,
    decode_image,
)
from sovkit.drivers.camera.stream import CameraRecords
from sovkit.errors import ConfigError
from sovkit.schemas.registry import decoder, encoder, header

JPEG = b"\xff\xd8" + bytes(range(256)) * 3 + b"\xff\xd9"
PERIOD = 33_333_333
T0 = 1_700_000_000_000_000_000


@settings(max_examples=200, deadline=None)
@given(
    frame_id=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", max_size=24),
    fmt=st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8"]),
    data=st.binary(max_size=300),
    stamp=st.integers(min_value=0, max_value=(1 << 31) * 1_000_000_000 - 1),
)
def test_compressed_image_codec_is_byte_identical_to_the_generic_encoder(
    frame_id: str, fmt: str, data: bytes, stamp: int
) -> None:
    generic = encoder(IMAGE_SCHEMA)({"header": header(stamp, frame_id), "format": fmt, "data": data})
    codec = CompressedImageCodec(frame_id, fmt)
    assert codec.encode(stamp, data) == generic
    assert codec.decode(generic) == (stamp, data)
    assert decode_image(generic) == (stamp, frame_id, fmt, data)


@pytest.mark.parametrize(
    "calibration",
    [
        CameraCalibration(1280, 720),
        from_intrinsics(1280, 720, [[900.0, 0, 640.5], [0, 901.0, 360.25], [0, 0, 1]], [-0.1, 0.01, 0.001, 0, -0.002]),
        from_intrinsics(
            672, 376, (350.0, 0, 336, 0, 350.0, 188, 0, 0, 1), [0.0] * 8, model="rational_polynomial", tx=-42.0
        ),
    ],
)
def test_camera_info_template_is_byte_identical_for_every_stamp(calibration: CameraCalibration) -> None:
    codec = StampedTemplateCodec(INFO_SCHEMA, calibration.message("camera_front"))
    for stamp in (0, 1, T0, T0 + 999_999_999, (1 << 31) * 1_000_000_000 - 1):
        body = calibration.message("camera_front")
        body["header"] = header(stamp, "camera_front")
        assert codec.encode(stamp) == encoder(INFO_SCHEMA)(body)
    msg = decoder(INFO_SCHEMA)(codec.encode(T0))
    assert (msg.width, msg.height) == (calibration.width, calibration.height)
    assert list(msg.k) == list(calibration.k) and list(msg.d) == list(calibration.d)


def test_frame_records_topics_times_and_sequence() -> None:
    rec = CameraRecords("front", 1280, 720, 30.0)
    assert [s.topic for s in rec.describe()] == ["/camera/front/image/compressed", "/camera/front/camera_info"]
    out = rec.frame(JPEG, 7, T0, T0 + 4_000_000)
    assert [r.topic for r in out] == ["/camera/front/image/compressed", "/camera/front/camera_info"]
    image, info = out
    assert (image.publish_time, image.log_time, image.sequence) == (T0, T0 + 4_000_000, 7)
    assert decode_image(image.data) == (T0, "camera_front", "jpeg", JPEG)
    assert info.publish_time == T0 and info.sequence == 7
    assert decoder(INFO_SCHEMA)(info.data).header.stamp.sec == T0 // 1_000_000_000


def test_sequence_gaps_and_long_intervals_are_counted_exactly() -> None:
    rec = CameraRecords("front", 1280, 720, 30.0)
    seqs = [0, 1, 2, 5, 6, 7, 8, 20]  # lost: 3, 4 and 9..19 -> 2 + 11
    for s in seqs:
        rec.frame(JPEG, s, T0 + s * PERIOD, T0 + s * PERIOD + 1)
    # a camera whose counter is contiguous but whose frames came 3 periods apart (2 lost)
    rec.frame(JPEG, 21, T0 + 23 * PERIOD, T0 + 23 * PERIOD)
    # 1.4 periods late: jitter, not a drop
    rec.frame(JPEG, 22, T0 + 23 * PERIOD + int(1.4 * PERIOD), 0)
    s = rec.stats()
    assert (s["frames"], s["frames_dropped"], s["sequence_gaps"], s["long_intervals"]) == (10, 15, 2, 1)
    assert rec.drop_log == [(T0 + 5 * PERIOD, 2), (T0 + 20 * PERIOD, 11), (T0 + 23 * PERIOD, 2)]


def test_a_reset_camera_counter_is_no_gap_and_a_backwards_stamp_is_counted() -> None:
    rec = CameraRecords("front", 640, 360, 30.0)
    rec.frame(JPEG, 1000, T0, T0)
    rec.frame(JPEG, 0, T0 - PERIOD, T0)  # device restarted its counter and clock
    s = rec.stats()
    assert (s["frames"], s["frames_dropped"], s["stamp_backwards"]) == (2, 0, 1)


@pytest.mark.parametrize(
    "bad",
    [b"", b"not a jpeg at all", JPEG[:-300], b"\x89PNG\r\n\x1a\n" + JPEG],
    ids=["empty", "text", "truncated", "png"],
)
def test_a_frame_that_is_not_a_complete_jpeg_is_rejected_counted_and_logged(
    bad: bytes, caplog: pytest.LogCaptureFixture
) -> None:
    rec = CameraRecords("front", 1280, 720, 30.0)
    assert rec.frame(JPEG, 0, T0, T0)
    assert rec.frame(bad, 1, T0 + PERIOD, T0 + PERIOD) == []
    assert rec.frame(JPEG, 2, T0 + 2 * PERIOD, T0 + 2 * PERIOD)
    s = rec.stats()
    assert (s["frames"], s["rejected"], s["frames_dropped"]) == (2, 1, 1)  # the rejected one is not in the log
    assert "not a complete JPEG" in caplog.text


def test_padding_after_eoi_is_still_a_jpeg() -> None:
    rec = CameraRecords("front", 1280, 720, 30.0)
    assert rec.frame(JPEG + b"\0" * 16, 0, T0, T0)


def test_exposure_side_topic_when_the_backend_reports_it() -> None:
    rec = CameraRecords("front", 1280, 720, 30.0, exposure=True)
    assert rec.describe()[-1].topic == "/camera/front/exposure"
    out = rec.frame(JPEG, 3, T0, T0 + 1, exposure_us=8250.0, gain=400.0, gain_unit="iso", lens_position=130)
    assert out[-1].topic == "/camera/front/exposure"
    msg = decoder(EXPOSURE_SCHEMA)(out[-1].data)
    assert (msg.exposure_us, msg.gain, msg.gain_unit, msg.lens_position) == (8250.0, 400.0, "iso", 130)
    assert msg.white_balance_k != msg.white_balance_k  # NaN: not reported
    with pytest.raises(TypeError, match="unknown frame fields"):
        rec.frame(JPEG, 4, T0, T0, shutter="fast")


ZED_CONF = """\
[LEFT_CAM_HD]
fx=700.5
fy=700.25
cx=640.1
cy=360.2
k1=-0.17
k2=0.027
p1=0.0001
p2=-0.0002
k3=0.0

[RIGHT_CAM_HD]
fx=699.0
fy=699.5
cx=630.0
cy=355.0
k1=-0.16
k2=0.025
p1=0.0
p2=0.0
k3=0.0

[STEREO]
Baseline=119.98
"""


def test_zed_factory_calibration_left_and_right(tmp_path: Path) -> None:
    conf = tmp_path / "SN12345.conf"
    conf.write_text(ZED_CONF)
    left = load_calibration(conf, 1280, 720, "left")
    right = load_calibration(conf, 1280, 720, "right")
    assert left.k == (700.5, 0.0, 640.1, 0.0, 700.25, 360.2, 0.0, 0.0, 1.0)
    assert left.d == (-0.17, 0.027, 0.0001, -0.0002, 0.0) and left.distortion_model == "plumb_bob"
    assert left.p[3] == 0.0
    assert right.p[3] == pytest.approx(-699.0 * 0.11998)
    with pytest.raises(ConfigError, match=r"\[LEFT_CAM_FHD\] missing; sections: LEFT_CAM_HD"):
        load_calibration(conf, 1920, 1080, "left")
    with pytest.raises(ConfigError, match="no ZED calibration section for 640x480"):
        load_calibration(conf, 640, 480, "left")


def test_ros_yaml_calibration_and_its_errors(tmp_path: Path) -> None:
    good = tmp_path / "front.yaml"
    good.write_text(
        "image_width: 1280\nimage_height: 720\ncamera_name: front\n"
        "camera_matrix: {rows: 3, cols: 3, data: [910, 0, 641, 0, 911, 359, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [-0.3, 0.1, 0, 0, 0]}\n"
        "rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n"
        "projection_matrix: {rows: 3, cols: 4, data: [900, 0, 640, 0, 0, 900, 360, 0, 0, 0, 1, 0]}\n"
    )
    cal = load_calibration(good, 1280, 720)
    assert cal.k[0] == 910.0 and cal.d[0] == -0.3 and cal.p[:3] == (900.0, 0.0, 640.0)
    with pytest.raises(ConfigError, match="calibrated for 1280x720, camera records 640x360"):
        load_calibration(good, 640, 360)
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 1280\nimage_height: 720\ncamera_matrix: {data: [1, 2]}\n")
    with pytest.raises(ConfigError, match="camera_matrix: expected 9 numbers"):
        load_calibration(bad, 1280, 720)
    with pytest.raises(ConfigError, match="cannot read calibration"):
        load_calibration(tmp_path / "missing.yaml", 1280, 720)
    with pytest.raises(ConfigError, match="unknown calibration format"):
        load_calibration(tmp_path / "x.txt", 1280, 720)


def test_a_calibration_of_another_size_is_refused() -> None:
    rec = CameraRecords("front", 1280, 720, 30.0)
    with pytest.raises(ValueError, match="does not match"):
        rec.set_calibration(CameraCalibration(640, 480))
