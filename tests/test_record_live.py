"""`sov record --live`: a Foxglove WebSocket client gets the tire and camera messages the log holds."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from sovkit.acquisition.live import FoxgloveLive
from sovkit.alignment.mcap_fast import read_topics
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import decoder
from tests.camera_frames import camera_frames, write_folder
from tests.conftest import sov_cmd, tire_rig
from tests.test_faults_recorder import SPEC, uint32

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # foxglove-sdk >= 0.30 speaks the former
TOPICS = {"/tire/fr/accel": 1, "/camera/front/image/compressed": 2}


Got = tuple[dict[str, dict[str, Any]], dict[str, list[bytes]], list[str]]  # channels, payloads, errors


def _client(url: str, seconds: float, until: threading.Event | None = None) -> Got:
    """Subscribe to TOPICS as soon as each is advertised, collect payloads until the server closes (the
    drive ended), ``until`` is set or for at most ``seconds``; returns the advertised channels, the payloads and the
    server's error statuses (e.g. "Unknown channel ID: 1": a subscription the server refused)."""
    channels: dict[str, dict[str, Any]] = {}
    errors: list[str] = []
    got: dict[str, list[bytes]] = {t: [] for t in TOPICS}
    by_sub = {sub: topic for topic, sub in TOPICS.items()}
    with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10, max_size=None) as ws:  # type: ignore[arg-type]
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until is not None and until.is_set()):
            try:
                msg = ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the recording ended and stopped the server
                break
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "status" and op["level"] == 2:
                    errors.append(op["message"])
                if op["op"] == "advertise":
                    new = [c for c in op["channels"] if c["topic"] in TOPICS and c["topic"] not in channels]
                    channels.update({c["topic"]: c for c in op["channels"]})
                    subs = [{"id": TOPICS[c["topic"]], "channelId": c["id"]} for c in new]
                    if subs:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg[0] == 1:  # MessageData: opcode, u32 subscription id, u64 time, payload
                (sub,) = struct.unpack_from("<I", msg, 1)
                got[by_sub[sub]].append(bytes(msg[13:]))
    return channels, got, errors


@pytest.mark.realtime
@pytest.mark.slow
def test_live_view_serves_what_the_log_holds(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--seconds", "30")
    rig = tire_rig(fake.link, 500.0)
    folder = write_folder(tmp_path / "frames", camera_frames(20, 320, 240))
    rig["devices"]["front"] = {"kind": "camera", "backend": "fake", "device": str(folder), "fps": 10, "width": 320,
                               "height": 240}  # fmt: skip
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    log = tmp_path / "live.mcap"
    args = ["record", str(tmp_path / "rig.yaml"), "-o", str(log), "-d", "6", "--live", "--live-port", "0"]
    proc = subprocess.Popen(sov_cmd(*args), stderr=subprocess.PIPE, text=True, env={**os.environ})
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("live view: ws://"), line
        # the whole drive (the line comes before the devices open: a fixed window after it saw only the
        # first 0.5 s of the recording once, under load, and no camera frame in it)
        channels, got, errors = _client(line.split()[2], 30.0)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "dropped 0 " in err  # the test's client keeps up: nothing dropped on the live side
    # every channel exists before the client connects: foxglove-sdk advertises a channel created later
    # before registering it with the client, and refused the camera's subscription (CI, under load)
    assert errors == []
    imu = channels["/tire/fr/accel"]
    assert (imu["schemaName"], imu["encoding"], imu["schemaEncoding"]) == ("sensor_msgs/msg/Imu", "cdr", "ros2msg")
    assert "geometry_msgs/Vector3 linear_acceleration" in imu["schema"]
    assert "/diagnostics" in channels and "/tire/fr/raw" in channels
    held = read_topics(log, list(TOPICS))
    for topic in TOPICS:
        payloads = set(held.topics[topic].payloads())
        assert len(got[topic]) > (200 if "tire" in topic else 5), (topic, len(got[topic]))
        assert all(p in payloads for p in got[topic]), topic  # byte for byte what the log holds
    first = decoder("sensor_msgs/msg/Imu")(got["/tire/fr/accel"][0])
    assert first.header.frame_id and abs(first.linear_acceleration.x) < 200 * 9.81
    jpeg = decoder("sensor_msgs/msg/CompressedImage")(got["/camera/front/image/compressed"][0])
    assert jpeg.format.startswith("jpeg") and bytes(jpeg.data[:2]) == b"\xff\xd8"


def test_clients_that_subscribe_at_once_get_every_topic_given_to_start() -> None:
    """The channels exist before a client can connect, so a subscription sent the moment a channel is
    advertised is never refused (the order `sov record --live` uses; see FoxgloveLive.start)."""
    specs = [TopicSpec(topic, SPEC.schema_name) for topic in TOPICS]  # std_msgs/msg/Header payloads
    live = FoxgloveLive(port=0)
    live.start(specs)
    try:
        for n in range(5):  # each client connects, subscribes at once, then the recording's batches come
            done = threading.Event()
            result: list[Any] = []
            client = threading.Thread(target=lambda r=result, d=done: r.append(_client(live.url, 10.0, until=d)))
            client.start()
            while client.is_alive() and not all(live.subscribed(topic) for topic in TOPICS):
                time.sleep(0.01)
            for topic in TOPICS:
                live.on_records([Record(topic, 1000 + n, 1000 + n, uint32(n), n)])
            while client.is_alive() and live._queue.qsize():
                time.sleep(0.01)
            time.sleep(0.2)
            done.set()
            client.join(15)
            _, got, errors = result[0]
            assert errors == [] and all(got[topic] == [uint32(n)] for topic in TOPICS), (n, got, errors)
    finally:
        live.stop()


def test_layout_command_writes_the_packaged_layout_for_the_devices(tmp_path: Path) -> None:
    out = tmp_path / "sov.json"
    proc = subprocess.run(sov_cmd("layout", "--out", str(out), "--wheel", "fl"), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    layout = json.loads(out.read_text())
    panels = layout["configById"]
    assert panels["Image!sovcam"]["imageMode"]["imageTopic"] == "/camera/front/image/compressed"
    assert panels["Plot!sovtire"]["paths"][0]["value"] == "/tire/fl/accel.linear_acceleration.x"
    assert panels["map!sovmap"]["followTopic"] == "/gnss/fix"
    assert panels["DiagnosticSummary!sovdiag"]["topicToRender"] == "/diagnostics"

    def leaves(node: Any) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == set(panels)  # every panel is placed
    again = subprocess.run(sov_cmd("layout", "--out", str(out)), capture_output=True, text=True)
    assert again.returncode == 1 and again.stderr.count("\n") == 1 and "exists already" in again.stderr
