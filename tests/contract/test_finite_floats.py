"""NaN and inf are refused by the message models (issue 26, item 6): a float that must be a
number is ``FiniteFloat``, so a payload carrying one is an INVALID decode, counted by the
receiving service, and a sender cannot make such a message in the first place."""

from __future__ import annotations

import threading

import msgpack
import pytest
from pydantic import ValidationError

from lrognav import codec
from lrognav import messages as m
from lrognav.codec import DecodeError, DecodeFailure
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from tests.bus.helpers import client_config, wait_for

from .samples import sample_messages

SAMPLES = sample_messages()
BAD = (float("nan"), float("inf"), float("-inf"))

# (schema, path to the field): every float the issue found open, and their neighbours.
FIELDS = [
    ("Odometry/v1", ("linear_mps",)),
    ("Odometry/v1", ("angular_radps",)),
    ("Odometry/v1", ("pose", "x_m")),
    ("RgbdFrame/v1", ("intrinsics", "fx_px")),
    ("RgbdFrame/v1", ("intrinsics", "fy_px")),
    ("RgbdFrame/v1", ("intrinsics", "cx_px")),
    ("RgbdFrame/v1", ("intrinsics", "cy_px")),
    ("RgbdFrame/v1", ("camera_height_m",)),
    ("RgbdFrame/v1", ("hfov_rad",)),
    ("RgbdFrame/v1", ("depth_min_m",)),
    ("RgbdFrame/v1", ("depth_max_m",)),
    ("BaseState/v1", ("battery_v",)),
    ("SemanticMap/v1", ("origin_x_m",)),
    ("SemanticMap/v1", ("origin_y_m",)),
    ("SemanticMap/v1", ("resolution_m",)),
    ("SemanticMapDelta/v1", ("origin_x_m",)),
    ("SemanticMapDelta/v1", ("origin_y_m",)),
    ("Potentials/v1", ("origin_x_m",)),
    ("LongTermGoal/v1", ("x_m",)),
    ("LongTermGoal/v2", ("y_m",)),
    ("VelocityCommand/v1", ("linear_mps",)),
    ("EpisodeStatus/v1", ("path_length_m",)),
    ("EpisodeStatus/v1", ("distance_to_goal_m",)),
]


def _body(schema_id: str) -> dict:
    return msgpack.unpackb(codec.encode(SAMPLES[schema_id]), raw=False)


def _set(body: dict, path: tuple[str, ...], value: float) -> None:
    for name in path[:-1]:
        body = body[name]
    assert path[-1] in body, path
    body[path[-1]] = value


@pytest.mark.parametrize("bad", BAD, ids=("nan", "inf", "-inf"))
@pytest.mark.parametrize(
    ("schema_id", "path"), FIELDS, ids=lambda v: "/".join(v) if isinstance(v, tuple) else v
)
def test_a_non_finite_float_is_an_invalid_payload(schema_id, path, bad):
    body = _body(schema_id)
    _set(body, path, bad)
    with pytest.raises(DecodeError) as info:
        codec.decode(msgpack.packb(body, use_bin_type=True))
    assert info.value.reason is DecodeFailure.INVALID
    assert "finite" in str(info.value), info.value


def test_a_sender_cannot_make_a_non_finite_message():
    with pytest.raises(ValidationError, match="finite"):
        m.Odometry(pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0), linear_mps=float("nan"))
    with pytest.raises(ValidationError, match="finite"):
        m.CameraIntrinsics(fx_px=float("inf"), fy_px=1.0, cx_px=0.0, cy_px=0.0)


def test_dts_may_be_inf_off_the_goals_reach_but_not_nan():
    base = SAMPLES["EpisodeStatus/v1"].model_dump()
    assert m.EpisodeStatus(**{**base, "dts_m": float("inf")}).dts_m == float("inf")
    with pytest.raises(ValidationError, match="dts_m"):
        m.EpisodeStatus(**{**base, "dts_m": float("nan")})


def test_a_receiving_service_counts_a_nan_odometry_as_a_decode_error(router, port):
    got: list[m.Odometry] = []
    key = topic("sensor/odom").key("robot0")
    body = _body("Odometry/v1")
    body["linear_mps"] = float("nan")
    with Service("probe", client_config(port)) as svc, Bus(client_config(port)) as bus:
        svc.subscribe(topic("sensor/odom"), got.append)
        spin = threading.Thread(target=svc.spin, kwargs={"duration_s": 10.0}, daemon=True)
        spin.start()
        pub = bus.raw_publisher(key, codec.encoding_of(m.Odometry))
        assert pub.wait_for_subscribers(5.0)
        pub.put_bytes(msgpack.packb(body, use_bin_type=True))
        pub.put_bytes(codec.encode(SAMPLES["Odometry/v1"]))
        wait_for(lambda: got, what="the good odometry")
        (counters,) = [c for c in svc.stats().topics if c.key == key]
        svc.stop()
        spin.join(10)
    assert got == [SAMPLES["Odometry/v1"]]
    assert (counters.messages, counters.decode_errors) == (2, 1)
