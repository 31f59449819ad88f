"""The room_clip service with the ``cooccurrence`` backend on a real bus: with the ``gt``
segmenter it reads the simulator's labels on sim/semantic, with ``rednet`` the camera's
sensor/rgbd, and publishes per frame exactly the belief the in-process backend computes."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav import messages as m
from lrognav import stages
from lrognav.categories import LABEL_OFFSET, object_index
from lrognav.stages import Frame, StageKind
from lrognav.topics import topic
from tests.bus.helpers import RoomBeliefs, running_service


def _labels(obj: str | None) -> np.ndarray:
    img = np.zeros((120, 160), np.uint8)
    if obj is not None:
        img[40:80, 50:110] = object_index(obj) + LABEL_OFFSET  # 2400 px: over any min_fraction
    return img


def test_gt_segmenter_beliefs_name_the_room_of_the_labels_seen(router, port):
    objects = ["toilet", "bed", None, "oven"]
    env = {"LROGNAV_ROOM_CLIP_BACKEND": "cooccurrence"}
    with running_service(port, "room_clip", env=env) as (bus, out):
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sim/semantic"))
        assert pub.wait_for_subscribers(30.0)
        for seq, obj in enumerate(objects):
            pub.put(
                m.SemanticFrame(
                    stamp_ns=1000 + seq, seq=seq, labels=_labels(obj), backend="sim", truth_room=-1
                )
            )
            beliefs.wait(seq + 1)
        got = beliefs.wait(len(objects))
    local = stages.build(StageKind.ROOMS, "cooccurrence")
    for seq, (b, obj) in enumerate(zip(got, objects, strict=True)):
        want = local.classify(Frame(seq=seq, stamp_ns=1000 + seq, truth_labels=_labels(obj)))
        assert b.backend == "cooccurrence" and (b.seq, b.stamp_ns) == (seq, 1000 + seq)
        assert [r.room for r in b.rooms] == [r.room for r in want.rooms]
        assert np.allclose([r.probability for r in b.rooms], [r.probability for r in want.rooms])
    # the shipped statistics: a toilet is a bathroom, a bed a bedroom, an oven a kitchen
    assert [got[i].rooms[0].room for i in (0, 1, 3)] == ["bathroom", "bedroom", "kitchen"]
    assert "Traceback" not in out.text()


@pytest.mark.slow  # 30 s on a loaded machine: torch exports the RedNet first
def test_rednet_segmenter_reads_the_camera(router, port, tmp_path):
    pytest.importorskip("torch", reason="the test exports its small RedNet with torch")
    from tests.perception.models import export_small_rednet

    path, _, _ = export_small_rednet(tmp_path / "rednet.onnx")
    rng = np.random.default_rng(3)
    frames = [
        m.RgbdFrame(
            stamp_ns=500 + seq,
            seq=seq,
            rgb=rng.integers(0, 255, (120, 160, 3), dtype=np.uint8),
            depth_m=rng.uniform(0.5, 4.0, (120, 160)).astype(np.float32),
            hfov_rad=1.38,
            camera_height_m=0.88,
            pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
        )
        for seq in range(3)
    ]
    settings = {"segmenter": "rednet", "segmenter_model_path": str(path)}
    env = {
        "LROGNAV_ROOM_CLIP_BACKEND": "cooccurrence",
        "LROGNAV_ROOM_CLIP_SEGMENTER": "rednet",
        "LROGNAV_ROOM_CLIP_SEGMENTER_MODEL_PATH": str(path),
    }
    with running_service(port, "room_clip", env=env) as (bus, out):
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sensor/rgbd"))
        assert pub.wait_for_subscribers(60.0)
        for seq, frame in enumerate(frames):
            pub.put(frame)
            beliefs.wait(seq + 1)
        got = beliefs.wait(len(frames))
    local = stages.build(StageKind.ROOMS, "cooccurrence", settings)
    assert local.input_topic == "sensor/rgbd"
    for b, frame in zip(got, frames, strict=True):
        want = local.classify(Frame.from_message(frame))
        assert b.backend == "cooccurrence" and len(b.rooms) == 3
        assert [r.room for r in b.rooms] == [r.room for r in want.rooms]
        assert np.allclose([r.probability for r in b.rooms], [r.probability for r in want.rooms])
    assert "Traceback" not in out.text()
