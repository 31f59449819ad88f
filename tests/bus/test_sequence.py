"""Publisher sequence numbers and the subscriber's gap count (transport drops)."""

from __future__ import annotations

import time

from lrognav import codec
from lrognav import messages as m
from lrognav.ros2.wire import Attachment
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.sequence import MAX_SOURCES, GapCounter, SequenceStamper, parse
from lrognav.transport.service import Service

from .helpers import client_config, wait_for


def test_gaps_count_the_samples_missing_between_those_received():
    pub = SequenceStamper()
    sent = [pub.next() for _ in range(10)]
    gaps = GapCounter()
    assert [gaps.observe(sent[i]) for i in (0, 1, 4, 5, 9)] == [0, 0, 2, 0, 3]
    assert gaps.dropped == 5


def test_sources_count_apart_and_a_restart_is_no_loss():
    a, b = SequenceStamper(), SequenceStamper()
    gaps = GapCounter()
    for _ in range(3):
        gaps.observe(a.next())
        gaps.observe(b.next())
    assert gaps.dropped == 0
    restarted = SequenceStamper()  # a new process: a new source, counting from 1 again
    assert gaps.observe(restarted.next()) == 0
    a.next()
    assert gaps.observe(a.next()) == 1


def test_foreign_and_replayed_attachments_make_up_no_drops():
    gaps = GapCounter()
    rmw = Attachment(7, time.time_ns(), bytes(16)).encode()  # rmw_zenoh's 33 bytes
    for att in (None, b"", b"seq=1", rmw, b"lrs2" + bytes(16)):
        assert parse(att) is None
        assert gaps.observe(att) == 0
    pub = SequenceStamper()
    first, second = pub.next(), pub.next()
    gaps.observe(second)
    assert gaps.observe(first) == 0  # backwards: a duplicate or forged id, not a loss
    assert gaps.dropped == 0


def test_the_source_table_is_bounded():
    gaps = GapCounter()
    for _ in range(3 * MAX_SOURCES):
        gaps.observe(SequenceStamper().next())
    assert len(gaps._last) == MAX_SOURCES


def test_published_samples_carry_sequence_numbers(router, port):
    seen = []
    with Bus(client_config(port)) as bus:
        bus.subscribe_raw(topic("sensor/odom").key(), lambda raw: seen.append(raw.attachment))
        pub = bus.publisher(topic("sensor/odom"))
        assert pub.wait_for_subscribers(5)
        for i in range(3):
            pub.put(m.Odometry(seq=i, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)))
        wait_for(lambda: len(seen) == 3, what="three samples")
    parsed = [parse(a) for a in seen]
    assert [p[1] for p in parsed] == [1, 2, 3]
    assert len({p[0] for p in parsed}) == 1


def test_a_payload_beyond_the_topic_cap_is_refused_unqueued_and_counted(router, port):
    handled = []
    key = topic("sensor/odom").key()
    good = m.Odometry(seq=1, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0))
    with Service("capped", client_config(port)) as svc, Bus(client_config(port)) as bus:
        svc.subscribe(topic("sensor/odom"), handled.append)
        pub = bus.raw_publisher(key, codec.encoding_of(m.Odometry))
        assert pub.wait_for_subscribers(5)
        pub.put_bytes(bytes(topic("sensor/odom").max_bytes + 1))
        pub.put_bytes(codec.encode(good))
        wait_for(lambda: svc.stats().topics[0].messages == 2, what="both samples")
        (counters,) = [t for t in svc.stats().topics if t.key == key]
        assert counters.refused == 1 and counters.decode_errors == 0
        assert svc.pending(topic("sensor/odom")) == 1  # only the good one waits
        svc.spin(duration_s=0.2)
        counters = svc.stats().topics[0]
    assert [h.seq for h in handled] == [1]
    assert counters.handled == 1 and counters.refused == 1 and counters.transport_dropped == 0


def test_a_message_its_handler_discards_is_dropped_not_handled(router, port):
    """received = handled + dropped + refused + bad holds with a handler that discards (the
    mapper's frames with old labels, a joiner's unpaired parts): those are drops only."""
    key = topic("sensor/odom").key()
    with Service("discards", client_config(port)) as svc, Bus(client_config(port)) as bus:

        def on_odom(msg: m.Odometry) -> None:
            if msg.seq % 2:
                svc.note_dropped(topic("sensor/odom"))

        svc.subscribe(topic("sensor/odom"), on_odom)
        pub = bus.publisher(topic("sensor/odom"))
        assert pub.wait_for_subscribers(5)
        for i in range(6):
            pub.put(m.Odometry(seq=i, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)))
        wait_for(lambda: svc.stats().topics[0].messages == 6, what="six samples")
        svc.spin(duration_s=0.2)
        (c,) = [t for t in svc.stats().topics if t.key == key]
    assert (c.messages, c.handled, c.dropped) == (6, 3, 3)
    assert c.messages == c.handled + c.dropped + c.refused + c.decode_errors
