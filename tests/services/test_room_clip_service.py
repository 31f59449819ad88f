"""The room_clip service on a real bus: one gt belief per sim/semantic frame, exactly the beliefs
the in-process backend draws; a frame without a true room is an empty belief; a resent frame
gets its belief again; a SemanticFrame/v1 publisher (no true room) is still read."""

from __future__ import annotations

import numpy as np

from lrognav import codec, stages
from lrognav import messages as m
from lrognav.categories import GIBSON_ROOMS
from lrognav.stages import Frame, StageKind
from lrognav.topics import stats_key, topic
from lrognav.transport.bus import Publisher
from tests.bus.helpers import RoomBeliefs, running_service

LABELS = np.zeros((12, 16), np.uint8)


def _truth(seq: int, stamp_ns: int, room: int) -> m.SemanticFrame:
    return m.SemanticFrame(
        stamp_ns=stamp_ns, seq=seq, labels=LABELS, backend="sim", truth_room=room
    )


def test_gt_beliefs_are_the_in_process_backends_frame_by_frame(router, port):
    rooms = [3, 3, -1, 5, 0]
    with running_service(port, "room_clip", env={"LROGNAV_ROOM_CLIP_SEED": "7"}) as (bus, out):
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sim/semantic"))
        assert pub.wait_for_subscribers(5.0)
        for seq, room in enumerate(rooms):
            pub.put(_truth(seq, 1000 + seq, room))
            beliefs.wait(seq + 1)
        pub.put(_truth(4, 1004, 0))  # the sim resends an unanswered frame: same belief
        got = beliefs.wait(len(rooms) + 1)
        # a new episode (frame 0, a new stamp) restarts the random stream
        pub.put(_truth(0, 2000, 3))
        got = beliefs.wait(len(rooms) + 2)
    # what the in-process agent computes: the registry's backend, reset, one draw per frame
    backend = stages.build(StageKind.ROOMS, "gt", {"seed": 7})
    backend.reset()
    expected = [
        backend.classify(Frame(s, stamp_ns=1000 + s, truth_room=r)) for s, r in enumerate(rooms)
    ]
    for b, e in zip(got, expected, strict=False):
        assert b.backend == "gt"
        assert (b.seq, b.stamp_ns, b.rooms) == (e.seq, e.stamp_ns, e.rooms)
    assert got[2].rooms == ()  # no true room: the empty belief ("unknown room")
    assert got[0].rooms and got[0].rooms[0].room in GIBSON_ROOMS
    probs = [r.probability for r in got[3].rooms]
    assert probs == sorted(probs, reverse=True) and all(0 <= p <= 1 for p in probs)
    assert got[5] == got[4]  # the resent frame: its belief again, no second draw
    assert (got[6].seq, got[6].stamp_ns, got[6].rooms) == (0, 2000, got[0].rooms)
    assert "Traceback" not in out.text()


def test_a_v1_semantic_frame_still_decodes_as_a_frame_without_a_true_room(router, port):
    with running_service(port, "room_clip") as (bus, out):
        beliefs = RoomBeliefs(bus)
        key = topic("sim/semantic").key("robot0")
        old = Publisher(bus, key, codec.encoding_of(m.SemanticFrameV1))
        assert old.wait_for_subscribers(5.0)
        old.put(m.SemanticFrameV1(stamp_ns=1000, seq=0, labels=LABELS, backend="sim"))
        (b,) = beliefs.wait(1)
        assert (b.seq, b.stamp_ns, b.rooms, b.backend) == (0, 1000, (), "gt")
        pub = bus.publisher(topic("sim/semantic"))  # v2 after it: a real belief, no crash
        pub.put(_truth(1, 1001, 2))
        got = beliefs.wait(2)
        assert got[1].seq == 1 and got[1].rooms
        stats = codec.decode(
            bus.get(stats_key("robot0", "room_clip"), timeout_s=5)[0][1], m.ServiceStats
        )
    assert all(c.handler_errors == 0 for c in stats.topics), stats
    assert "Traceback" not in out.text()


def test_free_running_publishes_the_newest_frames_belief_at_rate_hz(router, port):
    env = {"LROGNAV_ROOM_CLIP_LOCKSTEP": "false", "LROGNAV_ROOM_CLIP_RATE_HZ": "20"}
    with running_service(port, "room_clip", env=env) as (bus, _out):
        beliefs = RoomBeliefs(bus)
        pub = bus.publisher(topic("sim/semantic"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(_truth(0, 1000, 4))
        got = beliefs.wait(3)  # several beliefs of one frame: one per period
    assert {(b.seq, b.stamp_ns) for b in got} == {(0, 1000)}
    assert all(b.rooms and b.backend == "gt" for b in got)
