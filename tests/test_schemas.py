"""Message definitions and the precompiled codecs (byte-identical to mcap-ros2-support)."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sovkit.errors import SchemaError
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.raw import RawChunkCodec
from sovkit.schemas.registry import decoder, encoder, header, msgdef


def all_types() -> list[str]:
    root = resources.files("sovkit.schemas") / "msg"
    return sorted(
        f"{pkg.name}/msg/{m.name[:-4]}" for pkg in root.iterdir() for m in pkg.iterdir() if m.name.endswith(".msg")
    )


@pytest.mark.parametrize("name", all_types())
def test_every_shipped_definition_builds_a_codec(name: str) -> None:
    text = msgdef(name)
    assert text.startswith(
        resources.files("sovkit.schemas")
        .joinpath("msg", name.split("/", maxsplit=1)[0], name.split("/")[2] + ".msg")
        .read_text()
        .rstrip("\n")
    )
    encoder(name)
    decoder(name)


def test_dependencies_are_appended_once() -> None:
    text = msgdef("sensor_msgs/msg/Imu")
    assert text.count("MSG: geometry_msgs/Vector3") == 1
    assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text


def test_unknown_type_is_a_schema_error() -> None:
    with pytest.raises(SchemaError, match="no message definition"):
        msgdef("sensor_msgs/msg/Nope")


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=200, deadline=None)
@given(
    frame_id=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", max_size=17),
    stamp=st.integers(0, 2**31 * 10**9 - 10),
    acc=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=5),
)
def test_imu_codec_is_byte_identical_to_the_generic_serializer(frame_id: str, stamp: int, acc: list) -> None:
    var = 0.0192
    codec = ImuCodec(frame_id, (var, var, var))
    stamps = np.full(len(acc), stamp, dtype=np.int64) + np.arange(len(acc))
    ours = codec.encode(stamps, np.array(acc, dtype=np.float64))
    generic = encoder("sensor_msgs/msg/Imu")
    for s, a, data in zip(stamps.tolist(), acc, ours, strict=True):
        ref = generic(
            {
                "header": header(s, frame_id),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
                "angular_velocity_covariance": [-1.0] + [0.0] * 8,
                "linear_acceleration": {"x": a[0], "y": a[1], "z": a[2]},
                "linear_acceleration_covariance": [var, 0, 0, 0, var, 0, 0, 0, var],
            }
        )
        assert data == ref
    got_stamps, got_acc = codec.decode(ours)
    np.testing.assert_array_equal(got_stamps, stamps)
    np.testing.assert_array_equal(got_acc, np.array(acc))
    msg = decoder("sensor_msgs/msg/Imu")(ours[0])
    assert msg.header.frame_id == frame_id and msg.linear_acceleration.x == acc[0][0]


@settings(max_examples=100, deadline=None)
@given(
    frame_id=st.text(alphabet="abc_xyz", max_size=11),
    stamp=st.integers(0, 2**31 * 10**9 - 10),
    data=st.binary(max_size=300),
)
def test_raw_chunk_codec_is_byte_identical(frame_id: str, stamp: int, data: bytes) -> None:
    codec = RawChunkCodec(frame_id)
    ours = codec.encode(stamp, data)
    assert ours == encoder("sov_msgs/msg/RawChunk")({"header": header(stamp, frame_id), "data": data})
    assert codec.decode(ours) == (stamp, data)
