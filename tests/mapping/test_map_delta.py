"""Map deltas: applied in order they rebuild the mapper's map bit for bit; a missed one is a gap
that only a keyframe fills (never a wrong map); bad deltas and unknown versions are one error."""

from __future__ import annotations

import math
from pathlib import Path

import msgpack
import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.mapping.delta import Applied, MapDeltaEncoder, MapDeltaError, MapReceiver
from lrognav.mapping.stage import MappingStage, mapper_config_for
from lrognav.world.episodes import sample_episodes
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
ACTIONS = (1, 1, 2, 1, 3, 1, 1, 2, 2, 1, 1, 3)  # forward, turns: the view sweeps new cells


def _episode_deltas(steps: int, keyframe_every: int):
    """(snapshot u8 copy, snapshot f32 copy, encoded delta bytes) per frame of a real episode."""
    house = generate_house(2)
    ep = sample_episodes(house, 1, seed=0)[0]
    stage = MappingStage(mapper_config_for(math.radians(79.0), 0.88, 480))
    encoder = MapDeltaEncoder(keyframe_every)
    out = []
    with Simulator(SimulatorConfig(width=160, height=120)) as sim:
        obs = sim.reset(house, ep)
        stage.reset(obs.odometry)
        encoder.start(1_000)
        for i in range(steps):
            frame = sim.frame(obs, 1_000 + i)
            snap = stage.run(frame, obs.labels)
            delta = encoder.delta(snap, 1_000 + i, stage.mapper.last_update_box)
            out.append((snap.channels_u8.copy(), snap.channels.copy(), codec.encode(delta)))
            obs = sim.step(ACTIONS[i % len(ACTIONS)])
    return out, encoder


@pytest.fixture(scope="module")
def episode():
    return _episode_deltas(14, keyframe_every=6)


def _decode(payload: bytes) -> m.SemanticMapDelta:
    msg = codec.decode(payload, m.SemanticMapDelta, codec.encoding_of(m.SemanticMapDelta))
    assert isinstance(msg, m.SemanticMapDelta)
    return msg


def test_deltas_applied_in_order_equal_the_whole_map_every_frame(episode):
    frames, _ = episode
    receiver = MapReceiver()
    sizes = []
    for i, (u8, f32, payload) in enumerate(frames):
        delta = _decode(payload)
        assert delta.keyframe == (i % 6 == 0)
        assert receiver.apply(delta) == Applied.APPLIED
        snap = receiver.snapshot()
        assert np.array_equal(snap.channels_u8, u8)
        assert np.array_equal(snap.channels, f32)  # the dequantised map, bit for bit
        assert snap.seq == i and not snap.channels.flags.writeable
        if not delta.keyframe:
            sizes.append(len(payload))
        assert receiver.apply(delta) == Applied.REPEAT  # a resent frame changes nothing
    whole = len(frames[0][2])
    assert whole > 20 * 480 * 480  # a keyframe carries the whole map
    assert max(sizes) < whole / 5  # a frame's delta is a small part of it
    assert any(s < whole / 50 for s in sizes)


def test_a_missed_delta_is_a_gap_filled_only_by_a_keyframe(episode):
    frames, encoder = episode
    receiver = MapReceiver()
    for _, _, payload in frames[:3]:
        receiver.apply(_decode(payload))
    # update 3 is lost: update 4 does not apply on top of 2, the map stays as it was
    before = receiver.snapshot().channels_u8.copy()
    assert receiver.apply(_decode(frames[4][2])) == Applied.GAP
    assert np.array_equal(receiver.snapshot().channels_u8, before)
    assert receiver.position == (1_000, 2)
    # take() asks for the whole map: the one just before the delta, then the delta applies...
    keyframe_at_3 = _keyframe_of(frames, 3)
    assert receiver.take(_decode(frames[4][2]), lambda: keyframe_at_3) == Applied.APPLIED
    assert receiver.resyncs == 1 and receiver.position == (1_000, 4)
    assert np.array_equal(receiver.snapshot().channels_u8, frames[4][0])
    # ...one newer than the delta (the mapper moved on) is taken, and the delta is STALE
    assert receiver.apply(_decode(frames[7][2])) == Applied.GAP
    keyframe_at_8 = _keyframe_of(frames, 8)
    assert receiver.take(_decode(frames[7][2]), lambda: keyframe_at_8) == Applied.STALE
    assert receiver.position == (1_000, 8)
    assert np.array_equal(receiver.snapshot().channels_u8, frames[8][0])
    # ...and no keyframe at all leaves a gap, never a guess
    late = MapReceiver()
    assert late.take(_decode(frames[8][2]), lambda: None) == Applied.GAP
    assert late.position is None


def test_a_late_joiner_resyncs_from_the_encoders_keyframe(episode):
    frames, encoder = episode
    late = MapReceiver()
    last = _decode(frames[-1][2])
    assert not last.keyframe
    keyframe = encoder.keyframe()  # what the mapper's map/keyframe queryable answers
    assert keyframe is not None and keyframe.keyframe and keyframe.update == last.update
    assert late.take(last, lambda: _decode(codec.encode(keyframe))) == Applied.APPLIED
    assert np.array_equal(late.snapshot().channels_u8, frames[-1][0])
    assert np.array_equal(late.snapshot().channels, frames[-1][1])


def test_an_older_update_is_stale_and_another_maps_delta_is_a_gap(episode):
    frames, _ = episode
    receiver = MapReceiver()
    for _, _, payload in frames[:5]:
        receiver.apply(_decode(payload))
    assert receiver.apply(_decode(frames[2][2])) == Applied.STALE
    for stamp in (10, 2_000):  # map stamps are names, not ranks: older or newer, another map
        other_map = _decode(frames[7][2]).model_copy(update={"map_stamp_ns": stamp})
        assert not other_map.keyframe
        assert receiver.apply(other_map) == Applied.GAP  # a new map starts with its keyframe
        assert receiver.position == (1_000, 4)


def test_a_keyframe_of_any_other_map_stamp_is_a_new_map_and_the_mappers_keyframe_takes_over(
    episode,
):
    """One keyframe stamped 2**63 (or by another map's clock) made every real delta after it
    STALE, for good: map stamps were ranked across maps."""
    frames, encoder = episode
    receiver = MapReceiver()
    for _, _, payload in frames[:5]:
        receiver.apply(_decode(payload))
    poison = m.SemanticMapDelta.model_validate(
        {
            **_decode(frames[0][2]).model_dump(),
            "map_stamp_ns": 2**63,
            "map_shape": (20, 16, 16),
            "values": np.full((20, 16, 16), 255, np.uint8),  # 5 KB of "all mapped"
            "agent_row": 8,
            "agent_col": 8,
        }
    )
    assert len(codec.encode(poison)) < 6_000
    assert receiver.apply(poison) == Applied.APPLIED  # a new map, whatever its stamp
    assert receiver.position == (2**63, 0)
    # The mapper's next delta is of another map: a gap, filled by the mapper's own keyframe.
    assert receiver.take(_decode(frames[5][2]), lambda: _keyframe_of(frames, 4)) == Applied.APPLIED
    assert receiver.position == (1_000, 5)
    assert np.array_equal(receiver.snapshot().channels_u8, frames[5][0])
    # A keyframe of an older stamp is a new map too (another episode's, a restarted mapper's)
    older = _decode(frames[0][2]).model_copy(update={"map_stamp_ns": 10})
    assert receiver.apply(older) == Applied.APPLIED and receiver.position == (10, 0)
    # ... and a late delta of a map left behind is STALE once the mapper's keyframe says so.
    assert receiver.take(_decode(frames[3][2]), lambda: older) == Applied.STALE
    assert receiver.position == (10, 0)


def test_a_delta_of_another_layout_is_one_error_and_changes_nothing(episode):
    """The repo's own golden SemanticMapDelta (4 channels of another layout) is schema-valid."""
    frames, _ = episode
    receiver = MapReceiver()
    for _, _, payload in frames[:3]:
        receiver.apply(_decode(payload))
    golden = (GOLDEN / "SemanticMapDelta_v1.msgpack").read_bytes()
    other = codec.decode(golden, m.SemanticMapDelta)
    with pytest.raises(MapDeltaError, match="4 channels .* are not the SemExp layout"):
        MapReceiver.check(other)
    with pytest.raises(MapDeltaError):
        receiver.take(other, lambda: pytest.fail("no keyframe is asked for a bad delta"))
    assert receiver.position == (1_000, 2)
    assert receiver.apply(_decode(frames[3][2])) == Applied.APPLIED


def _keyframe_of(frames, update: int) -> m.SemanticMapDelta:
    d = _decode(frames[update][2])
    return d.model_copy(
        update={
            "keyframe": True,
            "row0": 0,
            "col0": 0,
            "changed": tuple(range(20)),
            "values": frames[update][0],
        }
    )


def test_bad_deltas_and_an_unknown_version_are_one_clear_error(episode):
    frames, _ = episode
    body = msgpack.unpackb(frames[3][2], raw=False)
    body["_schema"] = "SemanticMapDelta/v9"
    with pytest.raises(codec.DecodeError) as err:
        codec.decode(msgpack.packb(body, use_bin_type=True), m.SemanticMapDelta)
    assert err.value.reason == codec.DecodeFailure.UNKNOWN_VERSION
    assert "SemanticMapDelta version 9 is not known here (known: v1)" in str(err.value)
    # a window that leaves the map, and planes that do not match the channel list
    body = msgpack.unpackb(frames[3][2], raw=False)
    body["row0"] = 479
    with pytest.raises(codec.DecodeError, match="leaves the 480x480 map"):
        codec.decode(msgpack.packb(body, use_bin_type=True), m.SemanticMapDelta)
    body = msgpack.unpackb(frames[3][2], raw=False)
    body["changed"] = body["changed"][:-1]
    with pytest.raises(codec.DecodeError, match="value planes for"):
        codec.decode(msgpack.packb(body, use_bin_type=True), m.SemanticMapDelta)


def test_a_plain_msgpack_reader_rebuilds_the_window_without_lrognav(episode):
    """The wire form is plain msgpack: a reader with only msgpack and numpy applies a delta."""
    frames, _ = episode
    u8 = frames[4][0].copy()
    body = msgpack.unpackb(frames[5][2], raw=False)
    assert body["_schema"] == "SemanticMapDelta/v1" and not body["keyframe"]
    arr = body["values"]
    values = np.frombuffer(arr["data"], np.dtype(arr["dtype"])).reshape(arr["shape"])
    k, h, w = values.shape
    u8[body["changed"], body["row0"] : body["row0"] + h, body["col0"] : body["col0"] + w] = values
    assert np.array_equal(u8, frames[5][0])
