"""The room_clip service with a learned backend on a real bus: ``trained`` reads sensor/rgbd and
publishes, per frame, exactly the belief the in-process backend computes; a missing or
wrong-format model is one clear error at start-up, after which the service stays up (alive,
answering stats) and publishes nothing."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lrognav import codec, stages
from lrognav import messages as m
from lrognav.stages import Frame, StageKind
from lrognav.topics import alive_key, alive_pattern, stats_key, topic
from tests.bus.helpers import RoomBeliefs, running_service
from tests.perception.rooms_helpers import colour_frames, trained_model

pytest.importorskip("torch", reason="the test trains and exports its room model with torch")


def _rgbd(seq: int, rgb: np.ndarray) -> m.RgbdFrame:
    return m.RgbdFrame(
        stamp_ns=1000 + seq,
        seq=seq,
        rgb=rgb,
        depth_m=np.full(rgb.shape[:2], 2.0, np.float32),
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
    )


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return trained_model(tmp_path_factory.mktemp("room_clip") / "rooms.onnx")[0]


def test_trained_beliefs_are_the_in_process_backends_frame_by_frame(router, port, model_path):
    frames = colour_frames(4, seed=5, height=120, width=160)
    env = {"LROGNAV_ROOM_CLIP_BACKEND": "trained", "LROGNAV_ROOM_CLIP_MODEL_PATH": str(model_path)}
    with running_service(port, "room_clip", env=env) as (bus, out):
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sensor/rgbd"))
        # alive comes before the backend has loaded onnxruntime and the model: wait for it
        assert pub.wait_for_subscribers(60.0)
        for seq in range(len(frames)):
            pub.put(_rgbd(seq, frames.rgb[seq]))
            beliefs.wait(seq + 1)
        got = beliefs.wait(len(frames))
    local = stages.build(StageKind.ROOMS, "trained", {"model_path": str(model_path)})
    for seq, b in enumerate(got):
        want = local.classify(Frame(seq=seq, stamp_ns=1000 + seq, rgb=frames.rgb[seq]))
        assert b.backend == "trained" and len(b.rooms) == 3
        assert (b.seq, b.stamp_ns) == (seq, 1000 + seq)
        assert [r.room for r in b.rooms] == [r.room for r in want.rooms]
        assert np.allclose([r.probability for r in b.rooms], [r.probability for r in want.rooms])
    assert "Traceback" not in out.text()


@pytest.mark.parametrize("problem", ["missing", "wrong_format"])
def test_a_bad_model_is_one_error_and_the_service_stays_up_silent(router, port, tmp_path, problem):
    path = tmp_path / "rooms.onnx"
    if problem == "wrong_format":
        path.write_bytes(b"PK\x03\x04 this is a zip, not an ONNX model")
    env = {"LROGNAV_ROOM_CLIP_BACKEND": "trained", "LROGNAV_ROOM_CLIP_MODEL_PATH": str(path)}
    with running_service(port, "room_clip", env=env) as (bus, out):
        line = out.wait_for("cannot start", timeout_s=60.0)
        assert str(path) in line and ("no such file" in line or "not an ONNX model" in line)
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sensor/rgbd"))
        rgb = colour_frames(1, height=120, width=160).rgb[0]
        for seq in range(3):
            pub.put(_rgbd(seq, rgb))
        time.sleep(1.0)
        assert beliefs.got == []
        assert alive_key("robot0", "room_clip") in bus.alive(alive_pattern())
        stats = codec.decode(
            bus.get(stats_key("robot0", "room_clip"), timeout_s=5)[0][1], m.ServiceStats
        )
        assert stats.service == "room_clip"
    text = out.text()
    assert "Traceback" not in text
    assert sum("cannot start" in ln for ln in out.lines) == 1
