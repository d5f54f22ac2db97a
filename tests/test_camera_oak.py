"""OAK: the depthai pipeline (device-side MJPEG encoder) and the no-device error path."""

from __future__ import annotations

from datetime import timedelta

import pytest

from sovkit.drivers.camera import CameraConfig, CameraDriver
from sovkit.errors import ConfigError, DeviceError

dai = pytest.importorskip("depthai", reason="depthai not installed (pip install 'sovkit[oak]')")


def oak_config(**kw: object) -> CameraConfig:
    return CameraConfig(kind="camera", backend="oak", device="auto", **kw)  # type: ignore[arg-type]


@pytest.mark.skipif(int(dai.__version__.split(".")[0]) >= 3, reason="depthai 3 builds pipelines only on a device")
@pytest.mark.parametrize(
    ("size", "resolution", "scale"),
    [((1280, 720), 0, (2, 3)), ((1920, 1080), 0, (1, 1)), ((3840, 2160), 1, (1, 1)), ((640, 360), 0, (1, 3))],
)
def test_oak_pipeline_encodes_mjpeg_on_the_device(
    size: tuple[int, int], resolution: int, scale: tuple[int, int]
) -> None:
    from sovkit.drivers.camera.oak import STREAM, build_pipeline_v2

    pipeline = build_pipeline_v2(oak_config(width=size[0], height=size[1], fps=25, jpeg_quality=85))
    doc = pipeline.serializeToJson()["pipeline"]
    nodes = {n[1]["name"]: (n[0], n[1]["properties"]) for n in doc["nodes"]}
    (cam_id, cam), (enc_id, enc), (out_id, xout) = nodes["ColorCamera"], nodes["VideoEncoder"], nodes["XLinkOut"]
    assert (cam["videoWidth"], cam["videoHeight"], cam["fps"], cam["boardSocket"]) == (*size, 25.0, 0)
    assert cam["resolution"] == resolution
    assert (cam["ispScale"]["horizNumerator"], cam["ispScale"]["horizDenominator"]) == scale
    assert enc["profile"] == int(dai.VideoEncoderProperties.Profile.MJPEG) and enc["quality"] == 85
    assert enc["frameRate"] == 25.0 and xout["streamName"] == STREAM
    links = {(c["node1Id"], c["node1Output"], c["node2Id"]) for c in doc["connections"]}
    assert links == {(cam_id, "video", enc_id), (enc_id, "bitstream", out_id)}


def test_oak_without_a_device_is_a_clear_device_error() -> None:
    if list(dai.Device.getAllAvailableDevices()):
        pytest.skip("an OAK is connected here")
    driver = CameraDriver("front", oak_config())
    with pytest.raises(DeviceError, match="no OAK device found"):
        driver.open()
    assert [s.topic for s in driver.describe()][-1] == "/camera/front/exposure"


def test_oak_sizes_it_cannot_record_are_refused() -> None:
    with pytest.raises(ConfigError, match="an OAK colour camera records 3840x2160, 1920x1080, 1280x720"):
        CameraDriver("front", oak_config(width=1024, height=768))


def test_device_timestamps_convert_exactly() -> None:
    from sovkit.drivers.camera.oak import timedelta_ns

    assert timedelta_ns(timedelta(days=3, seconds=7, microseconds=123_456)) == (3 * 86400 + 7) * 10**9 + 123_456_000
