"""Labelled room frames: the room under the view centre on a house built here, real MuJoCo frames
of a procedural house whose labels agree with the geometry, a file round trip, and the scores
(top-1, top-3, confusion) counted by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav import stages
from lrognav.categories import GIBSON_ROOMS, room_index
from lrognav.learning.rooms_eval import UNKNOWN, score_backend, score_pairs
from lrognav.learning.rooms_frames import (
    RoomFrames,
    RoomFramesError,
    RoomFrameSettings,
    centre_depth_m,
    render_frames,
    sample_house_frames,
    view_centre_room,
)
from lrognav.stages import StageKind
from lrognav.world.house import NO_INSTANCE, House, Room

KITCHEN, BEDROOM = room_index("kitchen"), room_index("bedroom")


def _two_rooms() -> House:
    """A 4 m x 2 m floor at 5 cm: a kitchen (x < 2 m) and a bedroom (x >= 2 m) joined by a
    doorway in a wall at x = 2 m, and an outer wall ring that belongs to no room."""
    h, w = 40, 80
    obstacle = np.zeros((h, w), bool)
    obstacle[0, :] = obstacle[-1, :] = obstacle[:, 0] = obstacle[:, -1] = True
    obstacle[:, 40] = True
    obstacle[15:25, 40] = False  # the doorway
    room_map = np.full((h, w), NO_INSTANCE, np.int32)
    room_map[1:-1, 1:40] = 0
    room_map[1:-1, 41:-1] = 1
    room_map[15:25, 40] = 1
    return House(
        name="two-rooms",
        resolution_m=0.05,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=~obstacle,
        obstacle=obstacle,
        room_map=room_map,
        rooms=(Room(0, "kitchen"), Room(1, "bedroom")),
        object_map=np.full((h, w), NO_INSTANCE, np.int32),
        objects=(),
    )


def test_the_label_is_the_room_in_front_of_the_surface_the_centre_ray_hits():
    house = _two_rooms()
    # standing in the kitchen, looking east through the doorway at the bedroom's far wall
    assert view_centre_room(house, 1.0, 1.0, 0.0, 2.95) == BEDROOM
    # looking east at the dividing wall (hit at x = 2.0, a wall cell of no room): the kitchen
    assert view_centre_room(house, 1.0, 0.3, 0.0, 0.98) == KITCHEN
    # looking west from the bedroom at the outer kitchen wall, 3 m away
    assert view_centre_room(house, 3.5, 1.0, math.pi, 3.45) == KITCHEN
    # no depth reading: no label
    assert view_centre_room(house, 1.0, 1.0, 0.0, 0.0) == -1
    depth = np.zeros((12, 16), np.float32)
    depth[5:8, 7:10] = [[1, 2, 3], [2, 2, 0], [9, 2, 2]]
    assert centre_depth_m(depth) == 2.0  # median of the valid central readings


@pytest.fixture(scope="module")
def procedural_frames():
    from lrognav.world.procedural import generate_house

    house = generate_house(3)
    settings = RoomFrameSettings(width=64, height=48)
    return house, sample_house_frames(house, 24, seed=5, settings=settings)


def test_rendered_frames_carry_the_label_their_pose_and_depth_give(procedural_frames):
    from lrognav.world.render import Renderer

    house, frames = procedural_frames
    assert len(frames) == 24 and frames.rgb.shape == (24, 48, 64, 3)
    assert set(frames.room) <= set(range(len(GIBSON_ROOMS)))
    with Renderer(house, width=64, height=48) as renderer:
        for (x, y, yaw), label, agent, rgb in zip(
            frames.pose, frames.room, frames.agent_room, frames.rgb, strict=True
        ):
            frame = renderer.render(x, y, yaw, labels=False)
            assert np.array_equal(frame.rgb, rgb)
            assert view_centre_room(house, x, y, yaw, centre_depth_m(frame.depth_m)) == label
            assert house.room_category_at(x, y) == agent
    # looking across rooms happens: the view-centre room is not always the agent's own room
    assert np.any(frames.room != frames.agent_room)
    again = sample_house_frames(house, 24, seed=5, settings=RoomFrameSettings(width=64, height=48))
    assert np.array_equal(again.rgb, frames.rgb) and np.array_equal(again.room, frames.room)
    assert frames.labels is None and frames.depth_m is None
    # with labels: the same frames (the labels' pass draws no random number), plus the
    # renderer's depth and labels of each
    labelled = sample_house_frames(
        house, 24, seed=5, settings=RoomFrameSettings(width=64, height=48, with_labels=True)
    )
    assert np.array_equal(labelled.rgb, frames.rgb) and np.array_equal(labelled.room, frames.room)
    with Renderer(house, width=64, height=48) as renderer:
        x, y, yaw = labelled.pose[0]
        frame = renderer.render(x, y, yaw)
        assert np.array_equal(frame.labels, labelled.labels[0])
        assert np.array_equal(frame.depth_m, labelled.depth_m[0])
    assert labelled.labels.any()  # a procedural house's furniture shows in some frame


def test_frames_round_trip_and_bad_files_are_one_error(procedural_frames, tmp_path):
    _house, frames = procedural_frames
    path = tmp_path / "f.npz"
    frames.save(path)
    back = RoomFrames.load(path)
    assert np.array_equal(back.rgb, frames.rgb) and np.array_equal(back.room, frames.room)
    assert list(back.house) == list(frames.house) and back.meta == frames.meta
    (tmp_path / "junk.npz").write_bytes(b"junk")
    np.savez(tmp_path / "other.npz", rgb=frames.rgb)
    for bad in ("missing.npz", "junk.npz", "other.npz"):
        with pytest.raises(RoomFramesError, match=bad):
            RoomFrames.load(tmp_path / bad)


def test_renderer_options_reach_the_renderer():
    from lrognav.world.procedural import generate_house

    house = generate_house(3)
    settings = RoomFrameSettings(width=32, height=24, renderer_options=(("no_such_option", 1),))
    with pytest.raises(TypeError, match="no_such_option"):
        render_frames([house], 2, 0, settings)


def test_scores_are_counted_as_written():
    truth = np.array([KITCHEN, KITCHEN, BEDROOM, BEDROOM, BEDROOM])
    ranked = [
        [KITCHEN, BEDROOM, 0],  # top-1 right
        [BEDROOM, 0, KITCHEN],  # top-3 right
        [KITCHEN, 0, 2],  # wrong
        [],  # no belief: wrong, counted as "unknown"
        [BEDROOM],
    ]
    s = score_pairs("x", truth, ranked)
    assert (s.frames, s.top1, s.top3) == (5, 2 / 5, 3 / 5)
    assert s.chance_top1 == 3 / 5
    conf = np.asarray(s.confusion)
    assert conf.shape == (19, 20) and conf.sum() == 5
    assert conf[KITCHEN, KITCHEN] == 1 and conf[KITCHEN, BEDROOM] == 1
    assert conf[BEDROOM, KITCHEN] == 1 and conf[BEDROOM, UNKNOWN] == 1
    assert conf[BEDROOM, BEDROOM] == 1
    assert s.per_room_top1[KITCHEN] == 0.5 and s.per_room_top1[BEDROOM] == pytest.approx(1 / 3)
    assert "| kitchen | 2 | 0.50 |" in s.markdown()


def test_the_gt_reference_scores_its_confusion_model(procedural_frames):
    _house, frames = procedural_frames
    perfect = stages.build(StageKind.ROOMS, "gt", {"confusion_accuracy": 1.0})
    assert score_backend("gt", perfect, frames, truth="view").top1 == 1.0
    agent = score_backend("gt", perfect, frames, truth="agent")
    assert agent.top1 == pytest.approx(np.mean(frames.room == frames.agent_room))
