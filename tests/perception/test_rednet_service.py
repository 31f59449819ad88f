"""The perception service with the rednet backend on a real Zenoh bus: it labels sensor/rgbd
frames exactly as the in-process backend does, and with a missing or wrong model file it says so
once at start-up and stays up publishing nothing."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("torch")  # to export the test model; the service itself runs without it

from lrognav import codec, stages
from lrognav import messages as m
from lrognav.stages import Frame, StageKind
from lrognav.topics import stats_key, topic
from tests.bus.helpers import Received, running_service, wait_for


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from tests.perception.models import export_small_rednet

    path, _, _ = export_small_rednet(tmp_path_factory.mktemp("svc") / "rednet.onnx")
    return path


def _frame(seq: int, seed: int) -> m.RgbdFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 5.0, (120, 160)).astype(np.float32)
    depth[:20] = 0.0
    return m.RgbdFrame(
        stamp_ns=1000 + seq,
        seq=seq,
        rgb=rng.integers(0, 256, (120, 160, 3), dtype=np.uint8),
        depth_m=depth,
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
    )


def test_rednet_labels_frames_as_the_in_process_backend(router, port, model):
    env = {
        "LROGNAV_PERCEPTION_BACKEND": "rednet",
        "LROGNAV_PERCEPTION_MODEL_PATH": str(model),
    }
    frames = [_frame(0, 1), _frame(1, 2)]
    with running_service(port, "perception", env=env, up_timeout_s=90) as (bus, out):
        labels = Received(bus, "perception/semantic")
        pub = bus.publisher(topic("sensor/rgbd"))
        assert pub.wait_for_subscribers(60.0)
        for i, f in enumerate(frames):
            pub.put(f)
            wait_for(lambda i=i: len(labels.got) > i, timeout_s=60, what=f"labels of frame {i}")
    local = stages.build(StageKind.SEGMENTER, "rednet", {"model_path": str(model)})
    for msg, f in zip(labels.got, frames, strict=True):
        assert (msg.seq, msg.stamp_ns, msg.backend) == (f.seq, f.stamp_ns, "rednet")
        want = local.segment(Frame.from_message(f))
        assert msg.labels.shape == (120, 160)
        assert np.array_equal(msg.labels, want)
    assert "Traceback" not in out.text()


@pytest.mark.parametrize("problem", ["missing", "not onnx"])
def test_a_bad_model_is_one_error_and_the_service_stays_up_silent(router, port, tmp_path, problem):
    path = tmp_path / "rednet.onnx"
    if problem == "not onnx":
        path.write_text("a text file, not a network")
    env = {"LROGNAV_PERCEPTION_BACKEND": "rednet", "LROGNAV_PERCEPTION_MODEL_PATH": str(path)}
    with running_service(port, "perception", env=env, up_timeout_s=90) as (bus, out):
        line = out.wait_for("cannot start, publishing nothing", timeout_s=60)
        assert str(path) in line
        assert ("no such file" if problem == "missing" else "not an ONNX model") in line
        labels = Received(bus, "perception/semantic")
        pub = bus.publisher(topic("sensor/rgbd"))
        pub.put(_frame(0, 1))
        time.sleep(1.5)
        pub.put(_frame(1, 2))
        # Alive and answering, but nothing subscribed and nothing published.
        replies = bus.get(stats_key("robot0", "perception"), timeout_s=20)
        stats = codec.decode(replies[0][1], m.ServiceStats)
        time.sleep(0.5)
        assert labels.got == []
    assert stats.service == "perception" and stats.topics == ()
    assert sum("cannot start" in ln for ln in out.lines) == 1
    assert "Traceback" not in out.text()
