"""The mapper service free-running (``lockstep=false``, the robot profile), messages in, maps out:
a frame waits for its own labels until the next frame comes, another episode's labels are never
used, and a new episode (frame 0, or a frame number going back) starts a fresh map."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from lrognav import messages as m
from lrognav.categories import LABEL_OFFSET, ONLINE_CATEGORY_OFFSET, goal_index
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import running_service

W, H = 160, 120
CHAIR = LABEL_OFFSET + goal_index("chair")
CHAIR_CHANNEL = ONLINE_CATEGORY_OFFSET + goal_index("chair")


def _frame(seq: int, stamp_ns: int, x_m: float = 0.0) -> m.RgbdFrame:
    # A wall 2 m ahead filling the view.
    return m.RgbdFrame(
        stamp_ns=stamp_ns,
        seq=seq,
        rgb=np.zeros((H, W, 3), np.uint8),
        depth_m=np.full((H, W), 2.0, np.float32),
        hfov_rad=math.radians(79.0),
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=x_m, y_m=0.0, yaw_rad=0.0),
    )


def _labels(frame: m.RgbdFrame, chair: bool, backend: str = "gt") -> m.SemanticFrame:
    labels = np.full((H, W), CHAIR if chair else 0, np.uint8)
    return m.SemanticFrame(stamp_ns=frame.stamp_ns, seq=frame.seq, labels=labels, backend=backend)


class _Maps:
    def __init__(self, bus: Bus) -> None:
        self.cond = threading.Condition()
        self.maps: list[m.SemanticMap] = []
        bus.subscribe(topic("map/semantic"), self._on)

    def _on(self, msg: m.SemanticMap, _raw) -> None:
        with self.cond:
            self.maps.append(msg)
            self.cond.notify_all()

    def get(self, seq: int, stamp_ns: int, timeout_s: float = 10.0) -> m.SemanticMap:
        def find():
            return next((x for x in self.maps if (x.seq, x.stamp_ns) == (seq, stamp_ns)), None)

        with self.cond:
            assert self.cond.wait_for(lambda: find() is not None, timeout_s), (
                f"no map for frame {seq}; got {[x.seq for x in self.maps]}"
            )
            return find()

    def has(self, seq: int, stamp_ns: int) -> bool:
        with self.cond:
            return any((x.seq, x.stamp_ns) == (seq, stamp_ns) for x in self.maps)


def _chair_cells(msg: m.SemanticMap) -> int:
    return int((msg.channels[CHAIR_CHANNEL] > 0).sum())


@pytest.fixture
def mapper(router, port):
    with running_service(port, "mapper", "--lockstep", "false", "--map-size-cells", "200") as (
        bus,
        out,
    ):
        frames = bus.publisher(topic("sensor/rgbd"))
        labels = bus.publisher(topic("perception/semantic"))
        assert frames.wait_for_subscribers(5.0) and labels.wait_for_subscribers(5.0)
        yield _Maps(bus), frames, labels, out


def test_the_auto_profile_follows_each_episodes_labels(mapper):
    """The default category profile ``auto``: a segmenter's labels need evidence over frames
    (``learned``), the simulator's are mapped at first sight (``gt``); decided per episode."""
    maps, frames, labels, out = mapper
    t = time.time_ns()
    a0, a1 = _frame(0, t), _frame(1, t + 1000)
    frames.put(a0)
    labels.put(_labels(a0, chair=True, backend="rednet"))
    assert _chair_cells(maps.get(0, t)) == 0  # one frame of a segmenter is not evidence
    frames.put(a1)
    labels.put(_labels(a1, chair=True, backend="rednet"))
    assert _chair_cells(maps.get(1, a1.stamp_ns)) > 0  # the second frame agrees
    b0 = _frame(0, t + 10_000, x_m=3.0)
    frames.put(b0)
    labels.put(_labels(b0, chair=True, backend="gt"))
    assert _chair_cells(maps.get(0, b0.stamp_ns)) > 0
    time.sleep(0.2)
    log = out.text()
    assert (
        "learned profile (labels from 'rednet')" in log and "gt profile (labels from 'gt')" in log
    )


def test_free_running_pairing_and_episodes(mapper):
    maps, frames, labels, _out = mapper
    t = time.time_ns()

    # Episode A. A frame and its own labels: mapped together.
    a0 = _frame(0, t)
    frames.put(a0)
    time.sleep(0.3)
    assert not maps.has(0, t)  # it waits for its labels ...
    labels.put(_labels(a0, chair=True))
    assert _chair_cells(maps.get(0, t)) > 0  # ... and is mapped with them

    # A frame whose labels never come is mapped when the next frame arrives, with the newest.
    a1, a2 = _frame(1, t + 1000), _frame(2, t + 2000)
    frames.put(a1)
    time.sleep(0.3)
    assert not maps.has(1, a1.stamp_ns)
    frames.put(a2)
    assert _chair_cells(maps.get(1, a1.stamp_ns)) > 0  # a0's labels, the newest of episode A
    labels.put(_labels(a2, chair=False))
    maps.get(2, a2.stamp_ns)

    # Episode B starts at another place. Its frame 0 has no labels yet; A's must not be used.
    b0, b1 = _frame(0, t + 10_000, x_m=3.0), _frame(1, t + 11_000, x_m=3.0)
    frames.put(b0)
    frames.put(b1)
    time.sleep(0.5)
    assert not maps.has(0, b0.stamp_ns)
    labels.put(_labels(b1, chair=False))
    first_b = maps.get(1, b1.stamp_ns)
    assert _chair_cells(first_b) == 0  # a fresh map: nothing of episode A's chair
    assert first_b.agent_pose.x_m == pytest.approx(3.0)

    # Episode C lost its first two frames: the frame number going back starts it all the same.
    b5 = _frame(5, t + 15_000, x_m=3.0)
    frames.put(b5)
    labels.put(_labels(b5, chair=True))
    assert _chair_cells(maps.get(5, b5.stamp_ns)) > 0
    c2 = _frame(2, t + 20_000, x_m=-2.0)
    labels.put(_labels(c2, chair=False))  # labels may overtake their (larger) frame
    time.sleep(0.3)
    frames.put(c2)
    first_c = maps.get(2, c2.stamp_ns)
    assert _chair_cells(first_c) == 0  # B's chair is gone
    assert first_c.origin_x_m != pytest.approx(first_b.origin_x_m)  # centred on C's start
