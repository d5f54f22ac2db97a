"""The fake camera at 30 fps through the Recorder into MCAP: every frame once, bytes unchanged,
stamps exact, drops counted exactly; and its errors. Also `sov fake camera`."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import threading
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.camera.codec import CompressedImageCodec
from sovkit.errors import ConfigError, DeviceError
from sovkit.schemas.registry import decoder
from sovkit.tools.info import log_info
from tests.camera_frames import camera_frames, camera_rig, write_folder, write_mjpeg
from tests.conftest import sov_cmd

IMAGE = "/camera/front/image/compressed"
INFO = "/camera/front/camera_info"
PERIOD = round(1e9 / 30)


def record(tmp_path: Path, seconds: float, **device: Any) -> tuple[dict[str, Any], dict[str, Any], list[Any]]:
    report_path = tmp_path / "camera.json"
    rig = parse_rig(camera_rig(report=str(report_path), **device))
    out = tmp_path / "drive.mcap"
    result = Recorder(rig, out).run(seconds)
    report = json.loads(report_path.read_text())
    images = [m for _, m in LogReader(out).messages([IMAGE])]
    return report, result.devices["front"], images


def check_log(
    report: dict[str, Any], stats: dict[str, Any], images: list[Any], frames: list[bytes], jitter_ms: float
) -> None:
    codec = CompressedImageCodec("camera_front")
    sent = {f["sequence"]: f for f in report["frames"]}
    seqs = [m.sequence for m in images]
    # every frame that was sent is in the log exactly once, in order
    assert seqs == sorted(sent) and len(set(seqs)) == len(seqs)
    assert len(seqs) >= 100, f"only {len(seqs)} frames in ~4 s at 30 fps"
    for m in images:
        stamp, data = codec.decode(m.data)
        truth = sent[m.sequence]
        assert data == frames[truth["index"]]  # passthrough: the source's bytes, unchanged
        assert stamp == m.publish_time == truth["true_ns"]  # the capture time, not the arrival
        assert 0 <= m.log_time - truth["true_ns"] <= (jitter_ms + 2000) * 1e6  # arrival: after capture
    stamps = np.array([m.publish_time for m in images])
    k = np.array(seqs)
    assert np.array_equal(stamps - stamps[0], (k - k[0]) * PERIOD)  # exact frame grid despite arrival jitter
    # drops: exactly the frames the fake dropped before the last recorded one
    dropped = [s for s in report["dropped"] if s < seqs[-1]]
    missing = sorted(set(range(seqs[0], seqs[-1] + 1)) - set(seqs))
    assert missing == dropped
    assert stats["frames"] == len(seqs)
    assert stats["frames_dropped"] == len(dropped) == stats["sequence_gaps"]
    assert stats["long_intervals"] == 0 and stats["rejected"] == 0


def test_image_folder_at_30fps_every_frame_once_bytes_identical_stamps_exact_drops_exact(tmp_path: Path) -> None:
    frames = camera_frames(150)
    folder = write_folder(tmp_path / "frames", frames)
    report, stats, images = record(tmp_path, 4.2, device=str(folder), loop=False, drop_every=7, jitter_ms=12.0, seed=3)
    assert report["dropped"][:3] == [6, 13, 20]
    check_log(report, stats, images, frames, jitter_ms=12.0)
    info = log_info(tmp_path / "drive.mcap")
    topics = {t.topic: t for t in info.topics}
    assert topics[IMAGE].messages == topics[INFO].messages == len(images)
    assert topics[IMAGE].sequence_missing == stats["frames_dropped"]  # gaps visible to any MCAP tool


def test_mjpeg_video_packets_are_passed_through_and_loop(tmp_path: Path) -> None:
    frames = camera_frames(40, 640, 360)
    video = write_mjpeg(tmp_path / "road.mkv", frames, 640, 360)
    report, stats, images = record(
        tmp_path, 4.0, device=str(video), width=640, height=360, drop_every=11, jitter_ms=25.0
    )
    assert report["loops"] >= 2  # 40 frames, ~120 delivered
    check_log(report, stats, images, frames, jitter_ms=25.0)
    assert stats["loops"] >= 2 and stats["format"] == "fake video"


def test_a_corrupt_file_in_the_folder_is_rejected_and_counted_and_the_rest_recorded(tmp_path: Path) -> None:
    frames = camera_frames(30, 640, 360)
    folder = write_folder(tmp_path / "frames", frames)
    (folder / "frame_00010.jpg").write_bytes(frames[10][:-2000])  # truncated: no EOI
    report, stats, images = record(tmp_path, 1.6, device=str(folder), width=640, height=360, loop=False)
    seqs = [m.sequence for m in images]
    assert 10 not in seqs and {9, 11} <= set(seqs)
    assert stats["rejected"] == 1 and stats["frames_dropped"] == 1
    assert len(seqs) == len(report["frames"]) - 1


def test_stamp_jitter_moves_stamps_within_bounds_and_long_intervals_count(tmp_path: Path) -> None:
    frames = camera_frames(60, 640, 360)
    folder = write_folder(tmp_path / "frames", frames)
    report, stats, images = record(
        tmp_path, 1.6, device=str(folder), width=640, height=360, stamp_jitter_ms=5.0, loop=False
    )
    sent = {f["sequence"]: f for f in report["frames"]}
    errors = [m.publish_time - sent[m.sequence]["true_ns"] for m in images]
    assert max(abs(e) for e in errors) <= 5_000_000 and len(set(errors)) > 10
    assert all(m.publish_time == sent[m.sequence]["stamp_ns"] for m in images)
    assert stats["frames_dropped"] == 0  # ±5 ms on 33 ms frames is no drop


def test_calibration_goes_into_camera_info_and_the_file_into_the_log(tmp_path: Path) -> None:
    cal = tmp_path / "front.yaml"
    cal.write_text(
        "image_width: 640\nimage_height: 360\ncamera_matrix: {data: [455, 0, 320, 0, 456, 180, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\ndistortion_coefficients: {data: [-0.2, 0.05, 0, 0, 0]}\n"
    )
    folder = write_folder(tmp_path / "frames", camera_frames(10, 640, 360))
    rig = parse_rig(camera_rig(device=str(folder), width=640, height=360, calibration=str(cal)))
    out = tmp_path / "cal.mcap"
    Recorder(rig, out).run(0.8)
    reader = LogReader(out)
    infos = [m for _, m in reader.messages([INFO])]
    msg = decoder("sensor_msgs/msg/CameraInfo")(infos[0].data)
    assert list(msg.k) == [455, 0, 320, 0, 456, 180, 0, 0, 1] and list(msg.d) == [-0.2, 0.05, 0, 0, 0]
    assert msg.header.frame_id == "camera_front" and msg.width == 640
    attached = {a.name: a.data for a in reader.contents.attachments}
    assert attached["camera_front_front.yaml"] == cal.read_bytes()


def test_an_unplugged_camera_is_reopened_and_the_outage_counted(tmp_path: Path) -> None:
    frames = camera_frames(15, 640, 360)
    folder = write_folder(tmp_path / "frames", frames)
    away = tmp_path / "unplugged"
    unplug = threading.Timer(1.0, folder.rename, (away,))
    replug = threading.Timer(1.6, away.rename, (folder,))  # back before the second reopen try (+1.5 s)
    unplug.start()
    replug.start()
    try:
        _, stats, images = record(tmp_path, 4.0, device=str(folder), width=640, height=360)
    finally:
        unplug.cancel()
        replug.cancel()
    assert stats["disconnects"] == 1 and stats["reconnects"] == 1
    stamps = np.array([m.publish_time for m in images])
    outage = np.diff(stamps).max()
    assert 0.5e9 < outage < 3.0e9  # unplugged until the reopen back-off finds it again
    assert stamps[0] < stamps[np.argmax(np.diff(stamps))] < stamps[-1] - 0.5e9  # frames before and after
    assert stats["long_intervals"] == 1 and stats["frames_dropped"] == round(outage / PERIOD) - 1
    assert all(
        decode == frames[m.sequence % 15]
        for m, decode in ((m, CompressedImageCodec("camera_front").decode(m.data)[1]) for m in images)
    )


def make_driver(**device: Any) -> Any:
    rig = parse_rig(camera_rig(**device))
    from sovkit.drivers.camera import CameraDriver

    return CameraDriver("front", rig.devices["front"])


def test_missing_video_or_folder_is_a_device_error(tmp_path: Path) -> None:
    with pytest.raises(DeviceError, match="no video file or image folder at"):
        make_driver(device=str(tmp_path / "nothing.mkv")).open()
    (tmp_path / "empty").mkdir()
    with pytest.raises(DeviceError, match=r"no \.jpg/\.jpeg files in"):
        make_driver(device=str(tmp_path / "empty")).open()


def test_a_video_that_is_not_mjpeg_is_refused_with_the_conversion_command(tmp_path: Path) -> None:
    path = tmp_path / "h.mkv"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=30)
        stream.width, stream.height, stream.pix_fmt = 640, 360, "yuv420p"
        for _ in range(3):
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.zeros((360, 640, 3), np.uint8), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    with pytest.raises(ConfigError, match=r"video is mpeg4; .* needs MJPEG \(convert: ffmpeg"):
        make_driver(device=str(path), width=640, height=360).open()


def test_frames_of_another_size_are_refused(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "f", camera_frames(2, 640, 360))
    with pytest.raises(ConfigError, match="image is 640x360, the rig says 1280x720"):
        make_driver(device=str(folder)).open()
    video = write_mjpeg(tmp_path / "v.avi", camera_frames(2, 640, 360), 640, 360)
    with pytest.raises(ConfigError, match="frames are 640x360, the rig says 1280x720"):
        make_driver(device=str(video)).open()


def test_sim_source_needs_the_simulator_renderer(tmp_path: Path) -> None:
    if importlib.util.find_spec("sovkit.sim.fakes.camera") is None:
        with pytest.raises(ConfigError, match=r"simulator's camera renderer \(sovkit.sim.fakes.camera\)"):
            make_driver(device="sim:road.yaml")
    else:
        with pytest.raises(DeviceError, match="no scenario file"):
            make_driver(device=f"sim:{tmp_path / 'missing.yaml'}").open()


@pytest.mark.parametrize(
    ("device", "message"),
    [
        ({"drop_every": -1}, "must not be negative"),
        ({"fps": 0}, "fps 0.0: expected more than 0"),
        ({"width": 1281}, "must be even"),
        ({"eyes": ["left", "right"]}, "eyes: only for backend zed"),
        ({"backend": "webcam"}, "devices.front.backend: expected one of 'uvc', 'zed', 'oak', 'fake'"),
        ({"jitter": 3}, "devices.front.jitter: unknown key"),
    ],
)
def test_bad_camera_config_names_the_field(device: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_rig(camera_rig(device="x", **device))


def test_sov_fake_camera_writes_what_it_delivered(tmp_path: Path) -> None:
    frames = camera_frames(20, 640, 360)
    folder = write_folder(tmp_path / "frames", frames)
    out, report = tmp_path / "out", tmp_path / "r.json"
    args = [
        "fake",
        "camera",
        str(folder),
        "--width",
        "640",
        "--height",
        "360",
        "--no-loop",
        "--drop-every",
        "4",
        "--out",
        str(out),
        "--report",
        str(report),
    ]
    done = subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert "delivered 15 frames" in done.stdout and "dropped 5 on purpose" in done.stdout
    written = sorted(out.iterdir())
    sent = json.loads(report.read_text())["frames"]
    assert [p.name for p in written] == [f"frame_{f['sequence']:06d}.jpg" for f in sent]
    assert all(p.read_bytes() == frames[f["index"]] for p, f in zip(written, sent, strict=True))
    again = subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=60, check=False)
    assert again.returncode == 1 and "not overwriting" in again.stderr and again.stderr.count("\n") == 1


def test_sov_fake_camera_writes_an_mjpeg_video_the_fake_backend_replays(tmp_path: Path) -> None:
    frames = camera_frames(12, 640, 360)
    folder = write_folder(tmp_path / "frames", frames)
    video = tmp_path / "drive.mkv"
    args = ["fake", "camera", str(folder), "--width", "640", "--height", "360", "--no-loop", "--out", str(video)]
    done = subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    with av.open(str(video)) as c:
        packets = [bytes(p) for p in c.demux(c.streams.video[0]) if p.size]
    assert packets == frames


def test_sov_fake_camera_errors_and_help(tmp_path: Path) -> None:
    done = subprocess.run(
        sov_cmd("fake", "camera", str(tmp_path / "none")), capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 1 and "no video file or image folder" in done.stderr
    assert done.stderr.count("\n") == 1
    helped = subprocess.run(
        sov_cmd("fake", "camera", "--help"), capture_output=True, text=True, timeout=60, check=False
    )
    assert helped.returncode == 0 and "--drop-every" in helped.stdout and "sim:SCENARIO.yaml" in helped.stdout
