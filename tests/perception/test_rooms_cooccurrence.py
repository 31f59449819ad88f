"""The ``cooccurrence`` rooms backend: its naive-Bayes math on hand-made label images, the fit, the
shipped statistics file, and one clear error for each bad setting or file."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from lrognav import stages
from lrognav.categories import GIBSON_ROOMS, LABEL_OFFSET, object_index
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.learning.rooms_frames import RoomFrames
from lrognav.perception import rooms_objects as ro
from lrognav.stages import Frame, StageKind

N = len(GIBSON_ROOMS)
BATH, BED, KITCHEN = (GIBSON_ROOMS.index(r) for r in ("bathroom", "bedroom", "kitchen"))


def _label(obj: str) -> int:
    return object_index(obj) + LABEL_OFFSET


def _image(*patches: tuple[str, int], shape=(12, 16)) -> np.ndarray:
    """A label image with ``n`` pixels of each ``(object, n)``, the rest no object."""
    img = np.zeros(shape, np.uint8).ravel()
    at = 0
    for obj, n in patches:
        img[at : at + n] = _label(obj)
        at += n
    return img.reshape(shape)


def _model(visibility=1.0, weight=1.0, min_fraction=5 / 192) -> ro.RoomObjectModel:
    """Two features: a toilet lives in bathrooms (2 per room), a bed in bedrooms (1 per room),
    none anywhere else; a flat prior."""
    rate = np.zeros((2, N))
    rate[0, BATH] = 2.0
    rate[1, BED] = 1.0
    return ro.RoomObjectModel(
        ("toilet", "bed"),
        ((_label("toilet"),), (_label("bed"),)),
        rate,
        np.full(N, 1.0 / N),
        visibility,
        weight,
        min_fraction,
        {},
    )


def test_the_posterior_is_the_hand_computed_naive_bayes() -> None:
    model = _model(visibility=0.5, weight=1.0)
    seen = model.seen(_image(("toilet", 6)))
    assert seen.tolist() == [True, False]
    # by hand: q = 1 - exp(-0.5 * rate), floored at Q_FLOOR / capped at 1 - Q_FLOOR
    q_toilet_bath = 1 - math.exp(-1.0)
    q_bed_bed = 1 - math.exp(-0.5)
    floor = ro.Q_FLOOR
    unnorm = np.full(N, math.log(floor) + math.log(1 - floor))  # toilet seen, no bed: elsewhere
    unnorm[BATH] = math.log(q_toilet_bath) + math.log(1 - floor)
    unnorm[BED] = math.log(floor) + math.log(1 - q_bed_bed)
    want = np.exp(unnorm) / np.exp(unnorm).sum()
    got = np.exp(model.log_posterior(seen))
    assert np.allclose(got, want) and math.isclose(got.sum(), 1.0)
    assert int(np.argmax(got)) == BATH


def test_objects_name_their_rooms_and_too_few_pixels_are_not_seen() -> None:
    model = _model()
    empty = np.exp(model.log_posterior(model.seen(_image())))
    bed = np.exp(model.log_posterior(model.seen(_image(("bed", 20)))))
    assert int(np.argmax(bed)) == BED
    # a bed seen makes the bedroom likelier and the bathroom (no bed) less likely than unseen
    assert bed[BED] > empty[BED] and bed[BATH] < empty[BATH]
    # 4 pixels of toilet are under 5 of the 12 x 16 frame: the same belief as an empty frame
    few = np.exp(model.log_posterior(model.seen(_image(("toilet", 4)))))
    assert np.allclose(few, empty)
    # evidence_weight 0: the prior alone, whatever is seen
    flat = _model(weight=0.0)
    assert np.allclose(np.exp(flat.log_posterior(flat.seen(_image(("bed", 20))))), 1.0 / N)


def test_the_backend_reads_its_segmenters_labels_and_reports_its_top3(tmp_path: Path) -> None:
    path = tmp_path / "stats.json"
    model = _model()
    path.write_text(json.dumps(model.to_dict({"gt": model.params()})))
    backend = stages.build(StageKind.ROOMS, "cooccurrence", {"objects_model": str(path)})
    assert backend.input_topic == "sim/semantic"
    belief = backend.classify(Frame(seq=3, stamp_ns=9, truth_labels=_image(("toilet", 30))))
    assert belief.backend == "cooccurrence" and (belief.seq, belief.stamp_ns) == (3, 9)
    assert len(belief.rooms) == 3 and belief.rooms[0].room == "bathroom"
    probs = [r.probability for r in belief.rooms]
    assert probs == sorted(probs, reverse=True)
    # a frame without the labels its segmenter reads: the "unknown room" belief
    assert backend.classify(Frame(seq=4)).rooms == ()


def test_fit_chooses_the_grid_point_with_the_best_top1() -> None:
    # bathroom frames show a toilet over 30 pixels; bedroom frames a bed, but 3 of them also a
    # 2-pixel toilet speck: only a threshold above 2 pixels calls them all right
    rate = _model().rate
    images, rooms = [], []
    for i in range(10):
        images.append(_image(("toilet", 30)))
        rooms.append(BATH)
        images.append(_image(("bed", 30), ("toilet", 2 if i < 3 else 0)))
        rooms.append(BED)
    model, grid = ro.fit(
        rate, {}, np.array(rooms), np.stack(images),
        visibilities=(1.0,), weights=(1.0,), min_fractions=(0.0, 10 / 192),
        features=("toilet", "bed"), labels_of_features=((_label("toilet"),), (_label("bed"),)),
    )  # fmt: skip
    assert [g["min_fraction"] for g in grid] == [0.0, 10 / 192]
    assert model.min_fraction == 10 / 192 and grid[1]["top1"] == 1.0 and grid[0]["top1"] < 1.0


def test_the_shipped_statistics_load_for_gt_and_rednet_and_come_from_training_floors() -> None:
    for segmenter in ("gt", "rednet"):
        model = ro.RoomObjectModel.load(ro.shipped_model(), segmenter)
        assert model.rate.shape == (len(ro.FEATURES), N)
    data = json.loads(ro.shipped_model().read_text())
    from lrognav.world.gibson import DEVELOPMENT_FLOORS

    assert not set(data["provenance"]["fit_houses"]) & set(DEVELOPMENT_FLOORS)
    rate = model.rate
    f = list(ro.FEATURES)
    assert int(np.argmax(rate[f.index("toilet")])) == BATH
    assert int(np.argmax(rate[f.index("bed")])) == BED
    assert int(np.argmax(rate[f.index("appliances")])) == KITCHEN


@pytest.mark.shared_data
def test_rates_from_the_matterport_counts_match_the_shipped_file() -> None:
    rate, provenance = ro.mp3d_rates(os.environ["LROGNAV_DATA_DIR"])
    shipped = ro.RoomObjectModel.load(ro.shipped_model())
    assert np.allclose(rate, shipped.rate, atol=1e-6)
    assert "childs_room" in provenance["rooms_without_counterpart"]
    # a room with no Matterport3D counterpart is the average room: every feature the same
    child = GIBSON_ROOMS.index("childs_room")
    assert np.allclose(rate[:, child], rate[:, GIBSON_ROOMS.index("empty_room")])


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"segmenter": "nope"}, "segmenter must be a segmenter backend"),
        ({"segmenter_min_score": 1.0}, r"segmenter_min_score must be in \[0, 1\)"),
        ({"image_weight": -1.0}, "image_weight must be >= 0"),
        ({"segmenter_model_path": "x.onnx"}, "segmenter_model_path is for a learned segmenter"),
        ({"threads": 0}, "threads must be >= 1"),
        ({"colour": 1}, "has no setting colour"),
    ],
)
def test_a_bad_setting_is_one_clear_error(settings: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        stages.check_settings(StageKind.ROOMS, "cooccurrence", settings.items())


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, "No such file"),
        ("not json", "is not JSON"),
        (json.dumps({"format": "other/1"}), "format is 'other/1'"),
        (json.dumps({"format": ro.FORMAT, "rooms": ["x"]}), "rooms differ"),
        (
            json.dumps({"format": ro.FORMAT, "rooms": list(GIBSON_ROOMS), "params": {}}),
            "no parameters fitted for segmenter 'gt'.*fit-rooms-objects --segmenter gt",
        ),
        (
            json.dumps({"format": ro.FORMAT, "rooms": list(GIBSON_ROOMS), "params": {"gt": {}}}),
            "incomplete or malformed",
        ),
    ],
)
def test_a_bad_statistics_file_is_one_model_load_error(tmp_path: Path, content, match) -> None:
    path = tmp_path / "stats.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ModelLoadError, match=f"room-objects file {path}.*{match}"):
        stages.build(StageKind.ROOMS, "cooccurrence", {"objects_model": str(path)})


def test_frames_keep_their_depth_and_labels_through_a_file(tmp_path: Path) -> None:
    n = 3
    frames = RoomFrames(
        rgb=np.zeros((n, 12, 16, 3), np.uint8),
        room=np.array([BATH, BED, KITCHEN]),
        agent_room=np.array([BATH, BED, -1]),
        house=np.array(["a", "a", "b"]),
        pose=np.zeros((n, 3)),
        meta={"hfov_deg": 79.0},
        depth_m=np.full((n, 12, 16), 2.0, np.float32),
        labels=np.stack([_image(("toilet", 30)), _image(("bed", 30)), _image()]),
    )
    frames.save(tmp_path / "f.npz")
    back = RoomFrames.load(tmp_path / "f.npz")
    assert np.array_equal(back.labels, frames.labels) and np.array_equal(
        back.depth_m, frames.depth_m
    )
    args = back.frame_args()(1)
    assert np.array_equal(args["truth_labels"], frames.labels[1])
    from lrognav.learning.rooms_eval import score_backend

    backend = ro.ObjectRoomClassifier(
        stages.build(StageKind.SEGMENTER, "gt"), _model(), segmenter_name="gt"
    )
    scores = score_backend("cooccurrence", backend, back)
    assert scores.top1 == pytest.approx(2 / 3)  # bathroom and bedroom right; the empty frame not
    with pytest.raises(Exception, match="depth_m and labels come together"):
        RoomFrames(**{**frames.__dict__, "labels": None})


def _frames_file(path: Path, houses: list[str], with_labels: bool) -> Path:
    n = len(houses)
    RoomFrames(
        rgb=np.zeros((n, 12, 16, 3), np.uint8),
        room=np.full(n, BATH),
        agent_room=np.full(n, BATH),
        house=np.array(houses),
        pose=np.zeros((n, 3)),
        meta={},
        depth_m=np.ones((n, 12, 16), np.float32) if with_labels else None,
        labels=np.stack([_image(("toilet", 30))] * n) if with_labels else None,
    ).save(path)
    return path


def test_the_cli_refuses_development_floors_and_frames_without_labels(tmp_path, capsys) -> None:
    from lrognav.cli import main

    dev = _frames_file(tmp_path / "dev.npz", ["Allensville", "Cosmos"], with_labels=True)
    out = tmp_path / "stats.json"
    argv = ["fit-rooms-objects", "--train", str(dev), "--data-dir", str(tmp_path), "--out"]
    assert main([*argv, str(out)]) == 2
    assert "development floors (Cosmos)" in capsys.readouterr().err and not out.exists()
    plain = _frames_file(tmp_path / "plain.npz", ["Allensville"], with_labels=False)
    assert main(["fit-rooms-objects", "--train", str(plain), "--data-dir", str(tmp_path),
                 "--out", str(out)]) == 2  # fmt: skip
    assert "room-frames --with-labels" in capsys.readouterr().err
    assert main(["eval-rooms", "--frames", str(plain), "--rooms", "cooccurrence"]) == 2
    assert "room-frames --with-labels" in capsys.readouterr().err
    # frames with labels: scored (a toilet in every bathroom frame)
    good = _frames_file(tmp_path / "good.npz", ["Allensville"] * 2, with_labels=True)
    assert main(["eval-rooms", "--frames", str(good), "--rooms", "cooccurrence"]) == 0
    assert "top-1 1.000" in capsys.readouterr().out


def test_the_in_process_agent_names_rooms_with_its_own_segmenter() -> None:
    from lrognav.agent import AgentConfig, ObjectNavAgent

    # learned perception: the rooms backend runs the same rednet, never the simulator's labels
    agent = ObjectNavAgent(AgentConfig(method="lrognav", segmenter="rednet", rooms="cooccurrence"))
    assert agent.rooms.input_topic == "sensor/rgbd"
    assert type(agent.rooms.segmenter) is type(agent.segmenter)
    # ground-truth perception: the simulator's labels; an explicit setting wins
    agent = ObjectNavAgent(AgentConfig(method="lrognav", rooms="cooccurrence"))
    assert agent.rooms.input_topic == "sim/semantic"
    agent = ObjectNavAgent(
        AgentConfig(
            method="lrognav",
            segmenter="rednet",
            rooms="cooccurrence",
            rooms_settings={"segmenter": "gt"},
        )
    )
    assert agent.rooms.input_topic == "sim/semantic"


def test_the_stack_runs_perceptions_segmenter_for_rooms_behind_the_bus_too() -> None:
    # what the demo and the distributed evaluation put in room_clip's environment
    assert stages.rooms_segmenter("rednet", {"model_path": "seg.onnx", "min_score": 0.5}) == {
        "segmenter": "rednet",
        "segmenter_model_path": "seg.onnx",
    }
    assert stages.rooms_segmenter("gt", {"miss_probability": 0.1}) == {"segmenter": "gt"}
    from lrognav.config import load_config
    from services.room_clip.service import RoomClipConfig

    env = {"LROGNAV_ROOM_CLIP_BACKEND": "cooccurrence", "LROGNAV_ROOM_CLIP_SEGMENTER": "rednet"}
    cfg, _ = load_config(RoomClipConfig, "room_clip", [], env=env)
    assert stages.build(StageKind.ROOMS, cfg.backend, cfg).input_topic == "sensor/rgbd"
